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
for `local` to score the predictor on pretend gaps honestly. `movement_classes` groups the
cycles into movements by the same comparison, for `local`'s LDS of each movement.

Why not the Multi-GPDS here: a fit of the cut clips takes minutes and honest scores would need
more fits; this nearest-repetition regression costs O(N K T^2 D) and is what the dictionary
reduces to when the repetitions are alike (eq. 6.7: frame t of sequence n from the other
sequences at t).
"""
from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse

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
    frames, pieces, Z = _resampled_cycles(values, spans, rates, length)
    out = [np.full(v.shape, np.nan) for v in values]
    if Z is None:
        return out, [o.copy() for o in out]
    T = Z.shape[1]
    fold = (np.arange(T) * FOLDS // T) % 2 == 0
    # the whole cycles, and each fold predicted without its own frames, warped in one batch
    full, fold_a, fold_b = _predict(_placed(Z), nearest, [np.ones(T, bool), ~fold, fold])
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


def _resampled_cycles(values, spans, rates, length: int | None = None):
    """The recordings' frames of _cycle_frames (None for channels or without `rates`), the
    cycles as (recording, start, stop), and the cycles in those frames resampled to `length`
    (default: the median cycle length) [N, T, C]; None with fewer than two cycles."""
    frames = None
    if rates is not None and all(v.shape[1] % 3 == 0 for v in values):
        frames = _cycle_frames(values, spans)
        values = [f.to_body(v) for f, v in zip(frames, values)]
    pieces = [(r, a, b) for r, s in enumerate(spans) for a, b in s]
    if len(pieces) < 2:
        return frames, pieces, None
    T = length or max(2, int(np.median([b - a for _, a, b in pieces])))
    return frames, pieces, np.stack([Resampler(b - a, T).forward(values[r][a:b]) for r, a, b in pieces])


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


def _predict(placed, nearest: int, own_frames: list[np.ndarray]) -> list[np.ndarray]:
    """Per entry of `own_frames` ([T] each: the frames of its own a cycle may use to choose,
    warp and offset), the [N, T, C] prediction of every cycle from its `nearest` most similar
    others, each warped onto the cycle's time. `placed`: what _placed returns."""
    filled0, seen, place = placed
    chosen = [_neighbours(filled0, seen, nearest, own) for own in own_frames]
    pairs_n = np.concatenate([n for n, _ in chosen])
    pairs_m = np.concatenate([m for _, m in chosen])
    which = np.repeat(np.arange(len(chosen)), [len(n) for n, _ in chosen])
    warped, cost = _warp(filled0, seen, pairs_n, pairs_m, np.array(own_frames)[which], which)
    return [_average(filled0, seen & own[None, :, None], place, pairs_n[which == k], warped[which == k],
                     cost[which == k]) for k, own in enumerate(own_frames)]


def _neighbours(filled0, seen, nearest: int, own_frames: np.ndarray):
    """The pairs (n, m): cycle n's `nearest` most similar others m that repeat its movement,
    the cycle's own values used only at `own_frames` [T]."""
    N = len(filled0)
    diff, spread = _differences(filled0, seen, seen & own_frames[None, :, None])
    np.fill_diagonal(diff, np.inf)
    candidates = np.argsort(diff, axis=1, kind="stable")[:, :nearest]  # [N, K] by the plain distance
    pairs_n = np.repeat(np.arange(N), candidates.shape[1])
    pairs_m = candidates.ravel()
    # only repetitions of the same movement: a candidate whose difference is not well below the
    # cycle's own spread (twice its variance per entry: 0 = identical, 1 = unrelated, the
    # finder's measure) is another movement (a take's bouts of different arm circles), and
    # averaging it in misleads
    ok = np.isfinite(diff[pairs_n, pairs_m]) & (diff[pairs_n, pairs_m] <= SAME_MOVEMENT * spread[pairs_n])
    return pairs_n[ok], pairs_m[ok]


def _differences(filled0, seen, own_seen):
    """[N, N] the mean squared difference of cycle n (its entries in `own_seen`) from cycle m
    over the entries both observe (inf: none), and [N] each cycle's spread: twice its variance
    per entry about its own mean, over `own_seen`."""
    own0 = np.where(own_seen, filled0, 0.0)
    s_own, s_all = own_seen.astype(float), seen.astype(float)
    both = np.einsum("ntc,mtc->nm", s_own, s_all)
    diff = (np.einsum("ntc,mtc->nm", own0 ** 2, s_all) + np.einsum("ntc,mtc->nm", s_own, filled0 ** 2)
            - 2 * np.einsum("ntc,mtc->nm", own0, filled0)) / np.maximum(both, 1.0)
    diff[both < 1] = np.inf
    count = np.maximum(own_seen.sum(axis=1), 1)  # [N, C]
    centred = np.where(own_seen, filled0 - own0.sum(axis=1, keepdims=True) / count[:, None, :], 0.0)
    spread = 2 * (centred ** 2).sum(axis=(1, 2)) / np.maximum(own_seen.sum(axis=(1, 2)), 1)
    return diff, spread


def movement_classes(values: list[np.ndarray], spans: list[list[tuple[int, int]]],
                     rates: list[float | None] | None = None) -> list[str | None]:
    """Per recording, the movement its cycles repeat, found from the cycles when no cut table
    names one: the cycles (in their frames and resampled as `predictions` has them) compared by
    their difference over their spreads (_differences, the geometric mean of the two spreads:
    0 = identical, 1 = unrelated, SAME_MOVEMENT the level at which `predictions` calls two
    cycles repetitions of one movement) and grouped by the near neighbours they share (_groups).
    A recording gets the class of most of its cycle frames. All None when every cycle falls in
    one class (nothing to tell apart) or there are fewer than two cycles. On the 160 HDM05 cut
    clips of 8 classes this gives 9 groups (adjusted Rand index 0.96 against the classes) on the
    complete clips, and 9-11 (0.74-0.94) with every marker damaged at ratio 0.5 (development
    masks 3-8, docs/results/movements-found); the 12 gait trials stay one class
    (docs/repetitions.md)."""
    _, pieces, Z = _resampled_cycles(values, spans, rates)
    none = [None] * len(values)
    if Z is None:
        return none
    filled0, seen, _ = _placed(Z)
    diff, spread = _differences(filled0, seen, seen)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = diff / np.sqrt(np.maximum(spread[:, None] * spread[None, :], 1e-300))
    ratio = np.where(np.isfinite(ratio), ratio, UNRELATED)  # no entry observed by both: unrelated
    ratio = np.maximum((ratio + ratio.T) / 2, 0.0)
    np.fill_diagonal(ratio, 0.0)
    label = _groups(ratio)
    if label.max() == 1:
        return none
    weight = np.zeros((len(values), label.max() + 1))  # each recording's cycle frames per class
    np.add.at(weight, ([r for r, _, _ in pieces], label), [b - a for _, a, b in pieces])
    return [f"movement {int(w.argmax())}" if w.any() else None for w in weight]


UNRELATED = 10.0  # the difference ratio given to two cycles that observe no entry in common
# chosen on the complete clips and development masks 5 and 6 (k 8-16, cuts 0.6-0.95 tried): k 12
# and 0.9 gave ARI 0.96, 0.93 and 0.93; 0.95 or k 14 joined the kicks to the hops on one mask
# (on fresh masks 3, 4, 7 and 8 they give 0.74-0.85: docs/results/movements-found)
SHARED_NEIGHBOURS, SHARED_CUT = 12, 0.9


def _groups(ratio: np.ndarray) -> np.ndarray:
    """[N] labels 1, 2, ... of the cycles' movements from their [N, N] difference ratios: average
    linkage on the share of near neighbours they do not have in common (_unshared), cut at
    SHARED_CUT."""
    from scipy.cluster import hierarchy
    from scipy.spatial.distance import squareform
    return hierarchy.fcluster(hierarchy.linkage(squareform(_unshared(ratio), checks=False), "average"),
                              SHARED_CUT, "distance")


def _unshared(ratio: np.ndarray) -> np.ndarray:
    """[N, N] the share of their SHARED_NEIGHBOURS nearest cycles (themselves included) two cycles
    do not have in common, 1 where their difference ratio calls them unrelated (SAME_MOVEMENT
    or more): shared nearest neighbours (Jarvis & Patrick 1973). A movement whose repetitions
    vary (HDM05's kicks: each kick's nearest kick at a ratio of 0.37, the class's median 1.0)
    stays one chain of near neighbours where the ratios' average would split it."""
    N = len(ratio)
    k = min(SHARED_NEIGHBOURS, N - 1)
    nearest = np.argsort(ratio, axis=1, kind="stable")[:, :k + 1]
    member = np.zeros((N, N))
    member[np.arange(N)[:, None], nearest] = 1.0
    apart = 1.0 - member @ member.T / (k + 1)
    apart[ratio >= SAME_MOVEMENT] = 1.0
    np.fill_diagonal(apart, 0.0)
    return apart


def _average(filled0, own_seen, place, pairs_n, warped, cost) -> np.ndarray:
    """[N, T, C]: each cycle's warped neighbours averaged, weighted by the inverse of their warped
    distance, plus the cycle's own mean offset per coordinate and its place."""
    N, T, C = filled0.shape
    own0 = np.where(own_seen, filled0, 0.0)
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


def _warp(Z0: np.ndarray, seen: np.ndarray, pairs_n: np.ndarray, pairs_m: np.ndarray,
          own_frames: np.ndarray | None = None, groups: np.ndarray | None = None):
    """Dynamic time warping of cycle m onto cycle n for every pair (n, m), within a band: returns
    the warped m [P, T, C] (NaN where m does not observe) and each path's mean frame distance.
    Frame distance: mean squared difference over the coordinates both frames observe, n's only
    at its `own_frames[p]` ([P, T], default all); a cell with nothing in common costs 1e3 times
    the largest real cost of its group of pairs (`groups` [P], default one): costly, not
    forbidden. Each unordered pair's distances are computed once (folds of the same cycles
    share them); all pairs advance together along the anti-diagonals, so the loops run over
    frames, not pairs."""
    P = len(pairs_n)
    N, T, C = Z0.shape
    if P == 0:
        return np.zeros((0, T, C)), np.zeros(0)
    own_frames = np.ones((P, T), bool) if own_frames is None else own_frames
    groups = np.zeros(P, int) if groups is None else groups
    lo, hi = np.minimum(pairs_n, pairs_m), np.maximum(pairs_n, pairs_m)
    keys, index = np.unique(lo * N + hi, return_inverse=True)
    flipped = pairs_n > pairs_m  # the pair's distances are its unordered pair's, transposed
    # [U, T, T], inf outside the band and where nothing is in common; the largest real cost of
    # each row and of each column
    dist, row_max, column_max = _frame_distances(Z0, seen, keys // N, keys % N, max(1, int(np.ceil(BAND * T))))
    # each group's largest real cost, over the rows (frames of n) its pairs may use
    by_row = np.where(flipped[:, None], column_max[index], row_max[index])  # [P, T]
    pair_max = np.where(own_frames, by_row, -np.inf).max(axis=1)
    costly = np.zeros(P)
    for g in np.unique(groups):
        big = pair_max[groups == g].max()
        costly[groups == g] = 1e3 * ((big if np.isfinite(big) else 1.0) + 1.0)
    warped, path_cost = np.empty((P, T, C)), np.empty(P)
    chunk = max(1, int(WARP_BYTES // (T * T * 8)))
    for start in range(0, P, chunk):
        c = slice(start, start + chunk)
        d = dist[index[c]]
        d = np.where(flipped[c, None, None], d.transpose(0, 2, 1), d)
        d = np.where(own_frames[c, :, None], d, np.inf)
        warped[c], path_cost[c] = _dtw(d, costly[c], Z0, seen, pairs_m[c])
    return warped, path_cost


WARP_BYTES = 5e7  # of one [pairs, T, T] array of a batch of pairs


def _frame_distances(Z0: np.ndarray, seen: np.ndarray, a: np.ndarray, b: np.ndarray, band: int):
    """[U, T, T]: for each pair (a, b), the mean squared difference between frame t of a and u of
    b over the coordinates both observe; inf where they observe nothing in common or t and u
    are more than `band` apart. And the largest finite value of each row and of each column
    [U, T] (-inf where none)."""
    U, T = len(a), Z0.shape[1]
    s, zz = seen.astype(float), Z0 ** 2
    t, u = np.meshgrid(np.arange(T), np.arange(T), indexing="ij")
    inside = np.abs(t - u) <= band
    dist, row_max, column_max = np.empty((U, T, T)), np.empty((U, T)), np.empty((U, T))
    chunk = max(1, int(WARP_BYTES // (T * T * 8)))
    for lo in range(0, U, chunk):
        c = slice(lo, lo + chunk)
        n, m = a[c], b[c]
        both = s[n] @ s[m].transpose(0, 2, 1)
        sq = zz[n] @ s[m].transpose(0, 2, 1) + s[n] @ zz[m].transpose(0, 2, 1) - 2 * Z0[n] @ Z0[m].transpose(0, 2, 1)
        real = (both > 0) & inside
        dist[c] = np.where(real, np.maximum(sq, 0.0) / np.maximum(both, 1.0), np.inf)
        finite = np.where(real, dist[c], -np.inf)
        row_max[c], column_max[c] = finite.max(axis=2), finite.max(axis=1)
    return dist, row_max, column_max


def _dtw(dist: np.ndarray, costly: np.ndarray, Z0: np.ndarray, seen: np.ndarray, pairs_m: np.ndarray):
    """The cheapest monotone path from (0, 0) to (T-1, T-1) through each pair's [T, T] frame
    distances (inf cells cost `costly` of the pair), steps diagonal before along t before along
    u; returns m's frames averaged along the path onto each t [P, T, C] and the path's mean
    distance over its real cells."""
    P, T, _ = dist.shape
    C = Z0.shape[2]
    finite = np.isfinite(dist)
    dist = np.where(finite, dist, costly[:, None, None])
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
    # back along the cheapest path, every pair one step at a time: the cells only, gathered after
    rows = np.arange(P)
    ti, ui = np.full(P, T - 1), np.full(P, T - 1)
    path_t, path_u, path_p = [ti], [ui], [rows]
    going = (ti > 0) | (ui > 0)  # pairs still on their way back to (0, 0)
    while going.any():
        g, tg, ug = rows[going], ti[going], ui[going]
        diag = np.where((tg > 0) & (ug > 0), acc[g, np.maximum(tg - 1, 0), np.maximum(ug - 1, 0)], np.inf)
        up = np.where(tg > 0, acc[g, np.maximum(tg - 1, 0), ug], np.inf)
        left = np.where(ug > 0, acc[g, tg, np.maximum(ug - 1, 0)], np.inf)
        choice = np.argmin(np.stack([diag, up, left]), axis=0)
        ti, ui = tg - (choice != 2), ug - (choice != 1)
        path_t.append(ti), path_u.append(ui), path_p.append(g)
        going = (ti > 0) | (ui > 0)
        rows = g
    p, t, u = np.concatenate(path_p), np.concatenate(path_t), np.concatenate(path_u)
    # m's frame u added onto frame t of the pair, for every cell of every path: a sparse product
    onto = scipy.sparse.csr_matrix((np.ones(len(p)), (p * T + t, pairs_m[p] * T + u)), shape=(P * T, Z0.shape[0] * T))
    sums = (onto @ np.where(seen, Z0, 0.0).reshape(-1, C)).reshape(P, T, C)
    counts = (onto @ seen.reshape(-1, C).astype(float)).reshape(P, T, C)
    real = finite[p, t, u]
    path_cost = np.bincount(p, weights=np.where(real, dist[p, t, u], 0.0), minlength=P)
    steps = np.bincount(p, weights=real, minlength=P)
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
