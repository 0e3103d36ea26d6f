"""From recordings to the models' array `Y[N, T, D]` (NaN = missing) and back.

Three invertible steps (thesis 6.3.1.3):
1. cut each trial into pieces of `segment_frames` frames (optionally overlapping; a short
   remainder joins the last piece, a long one is a piece of its own), so every frame is covered;
2. resample every piece to one fixed length T: a longer piece keeps the frames nearest to T
   regular positions (data dropped at regular intervals), a shorter one is linearly interpolated
   at regular positions, and an interpolated point next to a missing frame stays missing;
3. normalise on the observed entries only: subtract each dimension's mean, divide by one total
   standard deviation.

`SequenceSet.to_frames` undoes all three: the inverse of a subsampling passes exactly through
the kept frames, the inverse of an interpolation is its least-squares inverse (so
`inverse(forward(x)) == x`), and overlapping pieces are blended with tent weights so there is no
seam at a piece boundary.
"""
from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np
import scipy.linalg

from .errors import UsageError


@dataclasses.dataclass(frozen=True)
class Piece:
    recording: int
    start: int  # first frame of the piece in its recording
    stop: int   # one past its last frame

    @property
    def length(self) -> int:
        return self.stop - self.start


def cut(frames: int, segment_frames: int | None, overlap: int = 0) -> list[tuple[int, int]]:
    """[start, stop) pieces covering 0..frames. Pieces are `segment_frames` long and start every
    segment_frames - overlap frames. Without overlap, the remainder after the last full piece
    becomes a piece of its own when it is at least half a segment, else it extends the last piece;
    with overlap, one more full piece ends at the last frame."""
    if frames <= 0:
        return []
    if not segment_frames or segment_frames >= frames:
        return [(0, frames)]
    if not 0 <= overlap < segment_frames:
        raise UsageError(f"segment overlap {overlap} must be below the segment length {segment_frames}")
    hop = segment_frames - overlap
    starts = list(range(0, frames - segment_frames + 1, hop))
    pieces = [(s, s + segment_frames) for s in starts]
    covered = pieces[-1][1]
    if covered < frames:
        if overlap:  # overlapping pieces: one more full-length piece that ends with the trial
            pieces.append((frames - segment_frames, frames))
        elif frames - covered >= segment_frames / 2:
            pieces.append((covered, frames))
        else:
            pieces[-1] = (pieces[-1][0], frames)
    return pieces


class Resampler:
    """Resample L frames to T points and back (see the module docstring)."""

    def __init__(self, L: int, T: int):
        if L < 1 or T < 1:
            raise ValueError("lengths must be positive")
        self.L, self.T = L, T
        self.positions = np.linspace(0.0, L - 1.0, T) if T > 1 else np.zeros(1)
        if L > T:
            self.kept = np.rint(self.positions).astype(int)
        else:
            lo = np.minimum(np.floor(self.positions).astype(int), max(L - 2, 0))
            self.lo = lo
            self.hi = np.minimum(lo + 1, L - 1)
            self.frac = self.positions - lo
            if L == 1:
                self.frac = np.zeros(T)

    def forward(self, x: np.ndarray) -> np.ndarray:
        """[L, D] -> [T, D]; NaN propagates to every point that depends on a missing frame."""
        if self.L == self.T:
            return x.copy()
        if self.L > self.T:
            return x[self.kept].copy()
        f = self.frac[:, None]
        lo_part = x[self.lo]
        hi_part = x[self.hi]
        # a point exactly on a frame depends on that frame only
        out = np.where(f == 0, lo_part, np.where(f == 1, hi_part, (1 - f) * lo_part + f * hi_part))
        return out

    def inverse(self, z: np.ndarray) -> np.ndarray:
        """[T, D] -> [L, D] (z complete)."""
        if self.L == self.T:
            return z.copy()
        native = np.arange(self.L, dtype=float)
        if self.L > self.T:
            return np.stack([np.interp(native, self.kept, z[:, d]) for d in range(z.shape[1])], axis=1) \
                if z.shape[1] else np.zeros((self.L, 0))
        if self.L == 1:
            return z.mean(axis=0, keepdims=True)
        bands, rt = _normal_equations(self.L, self.T)
        return scipy.linalg.solveh_banded(bands, rt @ z, lower=False)

    def _native_positions(self) -> np.ndarray:
        """Where each native frame falls on the resampled grid (0..T-1)."""
        return np.arange(self.L) * (self.T - 1) / max(self.L - 1, 1)

    def inverse_missing(self, missing: np.ndarray) -> np.ndarray:
        """Native frames whose inverse depends on a missing (unfilled) point: [T, D] -> [L, D]."""
        if self.L == self.T:
            return missing.copy()
        where = self._native_positions()
        lo = np.floor(where).astype(int)
        hi = np.minimum(np.ceil(where).astype(int), self.T - 1)
        return missing[lo] | missing[hi]

    def inverse_variance(self, v: np.ndarray) -> np.ndarray:
        """Variance at native frames: linear interpolation of the resampled variances (an
        approximation that ignores the correlation between neighbouring points)."""
        if self.L == self.T:
            return v.copy()
        where = self._native_positions()
        grid = np.arange(self.T, dtype=float)
        return np.stack([np.interp(where, grid, v[:, d]) for d in range(v.shape[1])], axis=1)


@lru_cache(maxsize=64)
def _normal_equations(L: int, T: int):
    """Banded R^T R (tridiagonal) and dense R^T of the interpolation matrix R [T, L]."""
    r = Resampler(L, T)
    R = np.zeros((T, L))
    rows = np.arange(T)
    np.add.at(R, (rows, r.lo), 1 - r.frac)
    np.add.at(R, (rows, r.hi), r.frac)
    RtR = R.T @ R
    bands = np.zeros((2, L))
    bands[1] = np.diag(RtR)
    bands[0, 1:] = np.diag(RtR, 1)
    return bands, R.T


@dataclasses.dataclass
class SequenceSet:
    """The models' input: `Y[N, T, D]` normalised, NaN = missing, and how to map it back."""

    Y: np.ndarray
    pieces: list[Piece]
    mean: np.ndarray
    scale: float
    frames: list[int]  # frames of each recording
    overlap: int = 0

    @property
    def shape(self):
        return self.Y.shape

    def denormalise(self, Z: np.ndarray) -> np.ndarray:
        return Z * self.scale + self.mean

    def normalise(self, values: np.ndarray) -> np.ndarray:
        return (values - self.mean) / self.scale

    def to_frames(self, Z: np.ndarray, variance: np.ndarray | None = None):
        """Completed `Z[N, T, D]` (normalised) -> per recording values [frames, D] in data units,
        and the variance likewise when given. Overlapping pieces are blended with tent weights.
        Entries a method left unfilled (NaN) stay NaN at the frames that depend on them, unless an
        overlapping piece fills them."""
        D = Z.shape[2]
        values = [np.zeros((f, D)) for f in self.frames]
        variances = [np.zeros((f, D)) for f in self.frames] if variance is not None else None
        weights = [np.zeros((f, D)) for f in self.frames]
        data = self.denormalise(Z)
        for n, piece in enumerate(self.pieces):
            resampler = Resampler(piece.length, Z.shape[1])
            tent = np.minimum(np.arange(1, piece.length + 1), np.arange(piece.length, 0, -1)).astype(float)
            if not self.overlap:
                tent[:] = 1.0
            unfilled = np.isnan(data[n])
            back = resampler.inverse(np.where(unfilled, 0.0, data[n]))
            w = np.where(resampler.inverse_missing(unfilled), 0.0, tent[:, None])
            sl = slice(piece.start, piece.stop)
            values[piece.recording][sl] += w * back
            if variances is not None:
                var = resampler.inverse_variance(np.where(unfilled, 0.0, variance[n])) * self.scale ** 2
                variances[piece.recording][sl] += w * var
            weights[piece.recording][sl] += w
        for r in range(len(values)):
            w = weights[r]
            values[r] = np.where(w > 0, values[r] / np.where(w > 0, w, 1.0), np.nan)
            if variances is not None:
                variances[r] = np.where(w > 0, variances[r] / np.where(w > 0, w, 1.0), np.nan)
        return values, variances


def build(values_list: list[np.ndarray], length: int | None = None, segment_frames: list[int | None] | int | None = None,
          overlap: int | list[int] = 0, fps_factor: list[float] | None = None,
          spans: list[list[tuple[int, int]]] | None = None) -> SequenceSet:
    """Cut, resample and normalise the recordings' values (each [frames, D], same D).

    `segment_frames` and `overlap` are per recording (or one value for all). T is `length`, else
    the mean piece length times the recording's `fps_factor` (internal rate / native rate).
    `spans` gives each recording's pieces instead (cycles; frames outside them are left out)."""
    if not values_list:
        raise UsageError("no recordings to build sequences from")
    D = values_list[0].shape[1]
    if any(v.shape[1] != D for v in values_list):
        raise UsageError("recordings with different channel counts cannot form one sequence set")
    count = len(values_list)
    seg = segment_frames if isinstance(segment_frames, list) else [segment_frames] * count
    ovl = overlap if isinstance(overlap, list) else [overlap] * count
    factors = fps_factor or [1.0] * count
    if spans is not None:
        pieces = [Piece(r, a, b) for r, s in enumerate(spans) for a, b in s]
        if not pieces:
            raise UsageError("no cycle to build sequences from")
    else:
        pieces = [Piece(r, a, b) for r, v in enumerate(values_list) for a, b in cut(v.shape[0], seg[r], ovl[r])]
    if length is None:
        length = int(round(np.mean([p.length * factors[p.recording] for p in pieces])))
    if length < 2:
        raise UsageError(f"a sequence length of {length} frames is too short (need at least 2)")
    raw = np.stack([Resampler(p.length, length).forward(values_list[p.recording][p.start:p.stop]) for p in pieces])
    observed = ~np.isnan(raw)
    counts = observed.sum(axis=(0, 1))
    mean = np.where(counts > 0, np.nansum(raw, axis=(0, 1)) / np.maximum(counts, 1), 0.0)
    centred = raw - mean
    scale = float(np.sqrt(np.nanmean(centred ** 2))) if observed.any() else 1.0
    if not np.isfinite(scale) or scale <= 0:
        scale = 1.0
    return SequenceSet(centred / scale, pieces, mean, scale, [v.shape[0] for v in values_list],
                       overlap=max(ovl) if ovl else 0)
