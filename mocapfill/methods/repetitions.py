"""Predictions across repetitions: every cycle (or clip) predicted from the other ones.

The third predictor of `local` when a repair is given repetitions (`--cycles`): a marker missing
in one repetition is predicted from what the other repetitions do at the same phase, even where
its neighbours are missing too.
1. Every cycle is put in a frame constant over it (its mean body centre and heading, bodyframe.py,
   the trials turned to face one way) and resampled to a common length T (its phase).
2. Its K most similar other cycles (mean squared difference over the entries both observe) are
   each time-warped onto it (dynamic time warping within a band) and averaged, weighted by the
   inverse of their warped distance; the cycle's own mean offset per coordinate is added.
3. The prediction is mapped back to the cycle's native frames and to the lab.
A cycle never predicts itself, but its own observed values choose its neighbours, their warp and
its offsets, so `predictions` also returns cross-fitted checks (two folds of alternating blocks)
for `local` to score the predictor on pretend gaps honestly.

Why not the Multi-GPDS here: a fit of the cut clips takes minutes and honest scores would need
more fits; this nearest-repetition regression costs O(N K T^2 D) and is what the dictionary
reduces to when the repetitions are alike (eq. 6.7: frame t of sequence n from the other
sequences at t).
"""
from __future__ import annotations

import warnings

import numpy as np

from .. import bodyframe
from ..sequences import Resampler

NEAREST = 8  # other cycles a cycle is predicted from
SAME_MOVEMENT = 1.0  # ... among those closer than this fraction of the cycle's spread


def predictions(values: list[np.ndarray], spans: list[list[tuple[int, int]]], length: int | None = None,
                nearest: int = NEAREST, rates: list[float | None] | None = None):
    """Per recording, [frames, C] predictions of every coordinate inside its cycles from the other
    cycles (of every recording); NaN outside the cycles and where no other cycle observes.
    Markers are compared in a frame of each cycle (its mean body centre and heading: clips of one
    movement face every way in the room), and the predictions mapped back to the lab.

    Returns (predictions, checks). The cycle's own observed values choose its neighbours, their
    time warp and offsets, so at its observed frames the predictions are in-sample in those
    choices and would flatter themselves on pretend gaps (at 50 % damage of HDM05 clips, 17.9 mm
    at observed frames against 30.3 mm at removed ones for squats); `checks` are cross-fitted:
    each of two folds of alternating blocks of the cycle predicted with only the other fold's
    values as the cycle's own."""
    frames = None
    if rates is not None and all(v.shape[1] % 3 == 0 for v in values):
        frames = _cycle_frames(values, spans)
        values = [f.to_body(v) for f, v in zip(frames, values)]
    pieces = [(r, a, b) for r, s in enumerate(spans) for a, b in s]
    out = [np.full(v.shape, np.nan) for v in values]
    if len(pieces) < 2:
        return out, [o.copy() for o in out]
    T = length or max(2, int(np.median([b - a for _, a, b in pieces])))
    Z = np.stack([Resampler(b - a, T).forward(values[r][a:b]) for r, a, b in pieces])  # [N, T, C]
    fold = (np.arange(T) * FOLDS // T) % 2 == 0
    placed = _placed(Z)
    full = _predict(placed, nearest, np.ones(T, bool))
    fold_a = _predict(placed, nearest, ~fold)  # the fold-A frames predicted without them
    fold_b = _predict(placed, nearest, fold)
    checks = [o.copy() for o in out]
    for n, (r, a, b) in enumerate(pieces):
        resampler = Resampler(b - a, T)
        out[r][a:b] = _native(resampler, full[n])
        nearest_point = np.rint(resampler._native_positions()).astype(int)
        in_a = fold[nearest_point][:, None]
        checks[r][a:b] = np.where(in_a, _native(resampler, fold_a[n]), _native(resampler, fold_b[n]))
    if frames is not None:
        out = [f.to_lab(o) for f, o in zip(frames, out)]
        checks = [f.to_lab(o) for f, o in zip(frames, checks)]
    return out, checks


def _cycle_frames(values, spans):
    """Per recording, a frame constant over each cycle: the body frame's (bodyframe.py) mean
    centre and heading over the cycle, the trials' frames turned to face one way. Constant, so a
    cycle's shape over time is kept (strides that travel, a body that sways) and frames where
    the cycle observes little still get its frame (a per-frame estimate there is a guess)."""
    out = []
    for frame, s in zip(bodyframe.aligned([bodyframe.estimate(v) for v in values]), spans):
        centre, heading = frame.centre.copy(), frame.heading.copy()
        for a, b in s:
            centre[a:b] = frame.centre[a:b].mean(axis=0)
            heading[a:b] = np.angle(np.exp(1j * frame.heading[a:b]).mean())
        out.append(bodyframe.BodyFrame(centre, heading, frame.up))
    return out


FOLDS = 8  # blocks of a cycle, alternating between the two folds of the cross-fitted checks


def _native(resampler: Resampler, z: np.ndarray) -> np.ndarray:
    unknown = np.isnan(z)
    back = resampler.inverse(np.where(unknown, 0.0, z))
    back[resampler.inverse_missing(unknown)] = np.nan
    return back


def _placed(Z: np.ndarray):
    """The cycles [N, T, C] about their own places (_mean_position) with 0 where missing, what is
    observed, and the places: the same for every fold, so computed once."""
    N, T, C = Z.shape
    seen = ~np.isnan(Z)
    place = _mean_position(Z)  # [N, 3] each cycle's place (markers' XYZ)
    shifted = Z - np.tile(place, C // 3)[:, None, :] if C % 3 == 0 else Z
    return np.where(seen, shifted, 0.0), seen, place


def _predict(placed, nearest: int, own_frames: np.ndarray) -> np.ndarray:
    """[N, T, C] prediction of every cycle from its `nearest` most similar others, each warped
    onto the cycle's time; the cycle's own values are used (to choose, warp and offset) only at
    `own_frames` [T]. `placed`: what _placed returns."""
    filled0, seen, place = placed
    N, T, C = filled0.shape
    own_seen = seen & own_frames[None, :, None]
    own0 = np.where(own_seen, filled0, 0.0)
    # mean squared difference over the entries both cycles observe
    s_own, s_all = own_seen.astype(float), seen.astype(float)
    both = np.einsum("ntc,mtc->nm", s_own, s_all)
    diff = (np.einsum("ntc,mtc->nm", own0 ** 2, s_all) + np.einsum("ntc,mtc->nm", s_own, filled0 ** 2)
            - 2 * np.einsum("ntc,mtc->nm", own0, filled0)) / np.maximum(both, 1.0)
    diff[both < 1] = np.inf
    np.fill_diagonal(diff, np.inf)
    candidates = np.argsort(diff, axis=1, kind="stable")[:, :nearest]  # [N, K] by the plain distance
    pairs_n = np.repeat(np.arange(N), candidates.shape[1])
    pairs_m = candidates.ravel()
    # only repetitions of the same movement: a candidate whose difference is not well below the
    # cycle's own spread (twice its variance per entry: 0 = identical, 1 = unrelated, the
    # finder's measure) is another movement (a take's bouts of different arm circles), and
    # averaging it in misleads
    count = np.maximum(own_seen.sum(axis=1), 1)  # [N, C]
    centred = np.where(own_seen, filled0 - own0.sum(axis=1, keepdims=True) / count[:, None, :], 0.0)
    spread = 2 * (centred ** 2).sum(axis=(1, 2)) / np.maximum(own_seen.sum(axis=(1, 2)), 1)
    ok = np.isfinite(diff[pairs_n, pairs_m]) & (diff[pairs_n, pairs_m] <= SAME_MOVEMENT * spread[pairs_n])
    pairs_n, pairs_m = pairs_n[ok], pairs_m[ok]
    # each candidate warped onto the cycle's own time (repetitions differ in tempo within a cycle)
    warped, cost = _warp(own0, own_seen, filled0, seen, pairs_n, pairs_m)
    out = np.full(filled0.shape, np.nan)
    for n in range(N):
        mine = np.flatnonzero(pairs_n == n)
        if not mine.size:
            continue
        w = 1.0 / (cost[mine] + 1e-9 * (1.0 + np.median(cost[mine])))
        weight = w[:, None, None] * ~np.isnan(warped[mine])
        total = weight.sum(axis=0)
        mean = (weight * np.nan_to_num(warped[mine])).sum(axis=0) / np.where(total > 0, total, 1.0)
        # the cycle's own offset per coordinate (a body of another size, a marker placed apart)
        both_ok = own_seen[n] & (total > 0)
        count = both_ok.sum(axis=0)
        offset = np.where(both_ok, own0[n] - mean, 0.0).sum(axis=0) / np.maximum(count, 1)
        mean = mean + np.where(count >= MIN_OFFSET_FRAMES, offset, 0.0)[None, :]
        if C % 3 == 0:
            mean = mean + np.tile(place[n], C // 3)[None, :]
        out[n] = np.where(total > 0, mean, np.nan)
    return out


MIN_OFFSET_FRAMES = 5
BAND = 0.2  # dynamic time warping may shift a frame by at most this fraction of the cycle


def _warp(own0: np.ndarray, own_seen: np.ndarray, Z0: np.ndarray, seen: np.ndarray, pairs_n: np.ndarray,
          pairs_m: np.ndarray):
    """Dynamic time warping of cycle m onto cycle n for every pair (n, m), within a band: returns
    the warped m [P, T, C] (NaN where m does not observe) and each path's mean frame distance.
    Frame distance: mean squared difference over the coordinates both frames observe. All pairs
    advance together along the anti-diagonals, so the loops run over frames, not pairs."""
    P = len(pairs_n)
    N, T, C = Z0.shape
    if P == 0:
        return np.zeros((0, T, C)), np.zeros(0)
    s, so = seen.astype(float), own_seen.astype(float)
    zz, oo = Z0 ** 2, own0 ** 2
    dist = np.empty((P, T, T))
    chunk = max(1, int(2e8 // max(1, T * T * 8 * 4)))
    for lo in range(0, P, chunk):
        n, m = pairs_n[lo:lo + chunk], pairs_m[lo:lo + chunk]
        both = so[n] @ s[m].transpose(0, 2, 1)
        sq = oo[n] @ s[m].transpose(0, 2, 1) + so[n] @ zz[m].transpose(0, 2, 1) - 2 * own0[n] @ Z0[m].transpose(0, 2, 1)
        dist[lo:lo + chunk] = np.where(both > 0, np.maximum(sq, 0.0) / np.maximum(both, 1.0), np.inf)
    band = max(1, int(np.ceil(BAND * T)))
    t, u = np.meshgrid(np.arange(T), np.arange(T), indexing="ij")
    dist[:, np.abs(t - u) > band] = np.inf
    finite = np.isfinite(dist)
    big = np.nanmax(np.where(finite, dist, np.nan)) if finite.any() else 1.0
    dist = np.where(finite, dist, 1e3 * (big + 1.0))  # unreachable cells: very costly, not inf
    acc = np.full((P, T, T), np.inf)
    acc[:, 0, 0] = dist[:, 0, 0]
    for k in range(1, 2 * T - 1):  # anti-diagonal t + u = k
        ts = np.arange(max(0, k - T + 1), min(k, T - 1) + 1)
        us = k - ts
        prev = np.full((P, len(ts)), np.inf)
        okt, oku = ts > 0, us > 0
        both = okt & oku
        prev[:, okt] = np.minimum(prev[:, okt], acc[:, ts[okt] - 1, us[okt]])
        prev[:, oku] = np.minimum(prev[:, oku], acc[:, ts[oku], us[oku] - 1])
        prev[:, both] = np.minimum(prev[:, both], acc[:, ts[both] - 1, us[both] - 1])
        acc[:, ts, us] = dist[:, ts, us] + prev
    # back along the cheapest path, every pair one step at a time
    ti = np.full(P, T - 1)
    ui = np.full(P, T - 1)
    rows = np.arange(P)
    sums = np.zeros((P, T, C))
    counts = np.zeros((P, T, C))
    path_cost = np.zeros(P)
    steps = np.zeros(P)
    going = np.ones(P, bool)  # pairs still on their way back to (0, 0)
    while going.any():
        g = rows[going]
        obs = seen[pairs_m[g], ui[g]]
        sums[g, ti[g]] += np.where(obs, Z0[pairs_m[g], ui[g]], 0.0)
        counts[g, ti[g]] += obs
        real = finite[g, ti[g], ui[g]]  # cells where both frames observe something
        path_cost[g] += np.where(real, dist[g, ti[g], ui[g]], 0.0)
        steps[g] += real
        going &= (ti > 0) | (ui > 0)
        diag = np.where((ti > 0) & (ui > 0), acc[rows, np.maximum(ti - 1, 0), np.maximum(ui - 1, 0)], np.inf)
        up = np.where(ti > 0, acc[rows, np.maximum(ti - 1, 0), ui], np.inf)
        left = np.where(ui > 0, acc[rows, ti, np.maximum(ui - 1, 0)], np.inf)
        choice = np.argmin(np.stack([diag, up, left]), axis=0)
        ti = ti - (going & (choice != 2))
        ui = ui - (going & (choice != 1))
    warped = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return warped, path_cost / np.maximum(steps, 1)


def _mean_position(Z: np.ndarray) -> np.ndarray:
    """[N, 3]: each cycle's place, robust to which markers it misses: per axis, the median over
    markers of (the marker's mean in the cycle - its mean over all cycles); 0 for channels."""
    N, T, C = Z.shape
    if C % 3:
        return np.zeros((N, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # markers a cycle never observes
        per_marker = np.nanmean(Z.reshape(N, T, C // 3, 3), axis=1)  # [N, M, 3]
        grand = np.nanmean(per_marker, axis=0)
        offset = np.nanmedian(per_marker - grand, axis=1)
    return np.where(np.isfinite(offset), offset, 0.0)
