"""Scores of a repair against ground truth, and the gap-length bins that `score`, the repair
report and the uncertainty benchmark share: a missing value belongs to the gap (the run of
frames its marker is missing) it lies in, and gaps are binned by their length in frames."""
from __future__ import annotations

import numpy as np

from .recording import largest_steps, runs_of_true

# (label, shortest, longest + 1) in frames
GAP_BINS = (("<10", 1, 10), ("10-49", 10, 50), ("50-199", 50, 200), ("200+", 200, None))


def gap_lengths(missing: np.ndarray, groups: list[np.ndarray]) -> np.ndarray:
    """For every entry of `missing` [frames, channels], the length in frames of the gap of its
    unit (a marker's XYZ, see Recording.unit_groups) that it lies in; 0 where it is not missing."""
    out = np.zeros(missing.shape, dtype=np.int64)
    for cols in groups:
        unit = missing[:, cols].any(axis=1)
        for start, stop in runs_of_true(unit):
            block = out[start:stop, cols]
            out[start:stop, cols] = np.where(missing[start:stop, cols], stop - start, block)
    return out


def bin_of(lengths: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """(label, mask of the entries whose gap falls in that bin) for every bin of GAP_BINS."""
    return [(label, (lengths >= lo) & (lengths < (hi if hi else np.iinfo(np.int64).max)))
            for label, lo, hi in GAP_BINS]


def count_gaps(missing: np.ndarray, groups: list[np.ndarray]) -> dict[str, int]:
    """How many gaps (per unit) fall in each bin."""
    counts = {label: 0 for label, _, _ in GAP_BINS}
    for cols in groups:
        for start, stop in runs_of_true(missing[:, cols].any(axis=1)):
            for label, lo, hi in GAP_BINS:
                if stop - start >= lo and (hi is None or stop - start < hi):
                    counts[label] += 1
    return counts


def score(truth: np.ndarray, removed: np.ndarray, repaired: np.ndarray, groups: list[np.ndarray]) -> dict:
    """RMSE of `repaired` against `truth` over exactly the `removed` entries, overall and per
    gap-length bin (gaps of the removed mask), with the counts of values scored and left unfilled."""
    lengths = gap_lengths(removed, groups)
    gaps = count_gaps(removed, groups)

    def part(mask):
        error = (repaired - truth)[mask]
        done = error[np.isfinite(error)]
        return {"values": int(mask.sum()), "unfilled": int(mask.sum() - done.size),
                "rmse": float(np.sqrt(np.mean(done ** 2))) if done.size else None}

    return {**part(removed), "bins": {label: {"gaps": gaps[label], **part(mask)} for label, mask in bin_of(lengths)}}


def seam_ratios(original: np.ndarray, filled: np.ndarray) -> np.ndarray:
    """Per filled interior gap, the larger of its entry and exit step over the marker's largest
    observed frame-to-frame step."""
    F = len(original)
    P, Q = original.reshape(F, -1, 3), filled.reshape(F, -1, 3)
    seen = ~np.isnan(P).any(axis=2)
    ratios = []
    for m, largest in enumerate(largest_steps(P, seen)):
        if not (seen[1:, m] & seen[:-1, m]).any():
            continue
        for a, b in runs_of_true(~seen[:, m]):
            if a == 0 or b == F or np.isnan(Q[a:b, m]).any():
                continue
            step = max(np.linalg.norm(Q[a, m] - P[a - 1, m]), np.linalg.norm(P[b, m] - Q[b - 1, m]))
            ratios.append(step / max(largest, 1e-9))
    return np.array(ratios)


def rigid_pairs_seen(original: np.ndarray, tolerance: float = 3.0, min_frames: int = 50) -> list[tuple[int, int, float]]:
    """Marker pairs whose distance stays within `tolerance` of its median in 99 % of the frames
    where both are seen (at least `min_frames`): (i, j, that median)."""
    F = len(original)
    P = original.reshape(F, -1, 3)
    seen = ~np.isnan(P).any(axis=2)
    pairs = []
    for i in range(P.shape[1]):
        for j in range(i + 1, P.shape[1]):
            both = seen[:, i] & seen[:, j]
            if both.sum() < min_frames:
                continue
            d = np.linalg.norm(P[both, i] - P[both, j], axis=1)
            ref = float(np.median(d))
            if np.quantile(np.abs(d - ref), 0.99) <= tolerance:
                pairs.append((i, j, ref))
    return pairs


def _pair_errors(filled: np.ndarray, missing: np.ndarray, pairs) -> dict[tuple[int, int, float], dict]:
    """For each pair (i, j, distance), where one of the two is `missing` [frames, M] and both have
    values in `filled`: the error of their distance, per gap-length bin (of the longer gap)."""
    F = len(filled)
    Q = filled.reshape(F, -1, 3)
    lengths = gap_lengths(missing, [np.array([m]) for m in range(missing.shape[1])])
    out = {}
    for i, j, ref in pairs:
        one = (missing[:, i] | missing[:, j]) & ~np.isnan(Q[:, [i, j]]).any(axis=(1, 2))
        if not one.any():
            continue
        err = np.abs(np.linalg.norm(Q[one, i] - Q[one, j], axis=1) - ref)
        out[(i, j, ref)] = {label: err[mask] for label, mask in bin_of(np.maximum(lengths[one, i], lengths[one, j]))
                            if mask.any()}
    return out


def _pooled(by_pair: dict) -> dict[str, list[float]]:
    errors = {label: [] for label, _, _ in GAP_BINS}
    for bins in by_pair.values():
        for label, err in bins.items():
            errors[label] += err.tolist()
    return errors


def rigid_pair_errors(original: np.ndarray, filled: np.ndarray, tolerance: float = 3.0,
                      by_pair: bool = False) -> dict:
    """Distance errors of rigid pairs (rigid_pairs_seen) where one marker is filled, per
    gap-length bin; with `by_pair`, per (i, j, distance) and bin instead."""
    missing = np.isnan(original.reshape(len(original), -1, 3)).any(axis=2)
    pairs = _pair_errors(filled, missing, rigid_pairs_seen(original, tolerance))
    return pairs if by_pair else _pooled(pairs)


def impossible_share(original: np.ndarray, i: int, j: int, d_ij: float, k: int, d_ik: float,
                     frames: np.ndarray, slack: float = 20.0) -> float | None:
    """Where marker i is missing but j and k are seen (`frames`), the share of frames in which no
    position of i keeps both |i-j| = d_ij and |i-k| = d_ik within slack / 2: the triangle
    inequality fails, |d_ij - d_ik| > |j-k| + slack or d_ij + d_ik < |j-k| - slack. None when j
    and k are never seen there together."""
    F = len(original)
    P = original.reshape(F, -1, 3)
    d = np.linalg.norm(P[frames, j] - P[frames, k], axis=1)
    d = d[np.isfinite(d)]
    if d.size == 0:
        return None
    return float(np.mean((abs(d_ij - d_ik) > d + slack) | (d_ij + d_ik < d - slack)))


def truth_rigid_pair_errors(truth: np.ndarray, removed: np.ndarray, filled: np.ndarray,
                            tolerance: float = 3.0) -> dict[str, list[float]]:
    """Distance errors of the pairs that are rigid in the ground truth (within `tolerance` of their
    median in 99 % of all frames) where one of them was removed, per gap-length bin (of the longer
    gap of the two). The honest shape score of a repair: rigidity known, not guessed."""
    F = len(truth)
    T = truth.reshape(F, -1, 3)
    pairs = []
    for i in range(T.shape[1]):
        d = np.linalg.norm(T[:, i:i + 1] - T[:, i + 1:], axis=2)  # [F, M-i-1]
        med = np.median(d, axis=0)
        rigid = (np.quantile(np.abs(d - med), 0.99, axis=0) <= tolerance) & (med > 0)
        pairs += [(i, j, med[j - i - 1]) for j in np.flatnonzero(rigid) + i + 1]
    return _pooled(_pair_errors(filled, removed.reshape(F, -1, 3).any(axis=2), pairs))
