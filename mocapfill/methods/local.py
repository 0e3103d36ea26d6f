"""`local`, the default of `repair`: each gap filled at the trial's native rate from what
surrounds it.

Predictors per gap (marker i missing on frames s..e-1):

- **rigid**: the markers that move most rigidly with i (smallest spread of their distance to i)
  and are observed throughout the gap and its two boundary frames define a moving frame (weighted
  Procrustes/Kabsch of their positions against the first boundary frame). i's coordinates in
  that frame, known at its observed frames, are interpolated across the gap and mapped back: a
  rigid body fill that also follows the slow drift of a skin marker against its neighbours.
- **pca**: PredictMissingMarkers' weighted PCA of the neighbourhood (practitioners.pmm_predictions)
  plus the residual observed - predicted interpolated across the gap.
- **template** (`template=True`, the default): where no three neighbours are seen throughout the
  gap, i is carried on a group of its nearest markers that keep their distances to one another
  through the gap as they had them where i is seen (rigid_groups), moved with whichever of them
  are seen at each frame. On 03_rolling it keeps a knee marker, lost for an 11-s roll, on its leg.
- **shape** (`shape=True`, the default): fills of gaps of 200+ frames are then moved to keep the
  distances of marker pairs that are rigid where both are seen (keep_shape), eased in from the
  data so no seam appears.
- **factors** (`factors=K`, off by default): a factor analysis of the frames about their moving
  centroid (methods/factor_frames.py), predicting i from whatever its frames observe, plus the
  same residual correction.
- **dynamics** (under heavy damage: fewer than three markers intact and 20 % or more of the
  marker-frames missing, `heavily_damaged`; `dynamics="on"/"off"` forces it): the trial's linear
  dynamical system fitted by EM on its observed entries (lds.fill_trial), which needs no
  neighbour seen through the gap, plus the same residual correction; scored on checks whose
  parameters were refitted without the entries they predict. It competes from the first pass
  where another predictor applies, alone from the last.

All meet the observed data exactly at both ends of the gap (the interpolated correction is the
exact residual at the boundary frames), so there is no step into or out of a fill. Each
predictor's error is measured on pretend gaps of the same length in i's observed frames next to
the real one, with out-of-sample predictions there (the PCA and factor models are trained on
those very frames, so in-sample they flatter themselves: two folds of alternating frame blocks),
pooled over i's gaps (under heavy damage each gap's own: its neighbours are its own; a long gap,
where some predictor has no pretend gap, weighs them all by how
far their residuals wander over the observed window instead; one longer than every frame i is seen
in nearby drops the regressions, pca and factors, for the rigid frames, which do not extrapolate);
the fill is the inverse-error weighted mean of the predictors that apply,
and its standard deviation is that error, shaped as a Brownian bridge (0 at the observed ends).
Gaps without three observed neighbours are filled in later passes, earlier fills serving as
neighbours; the line across the gap is the last resort.
"""
from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from .. import progress
from . import Completion, Method, blackouts, factor_frames, positive
from ..recording import largest_steps, runs_of_true
from .nanstats import column_median, column_quantile
from .practitioners import Spline, pmm_predictions

# pretend gaps used to score a predictor around each real gap (each side, nearest first)
PRETEND_GAPS = 3
SPEED_MARGIN = 2.0  # a fill may move twice as fast as the fastest marker seen in the trial


@dataclasses.dataclass
class LocalFill:
    values: np.ndarray   # [frames, 3M] data units, NaN where no local predictor applied
    sd: np.ndarray       # [frames, 3M] estimated error of each fill (0 where observed, NaN where unfilled)
    gaps: int            # gaps found
    covered: int         # gaps filled locally


def gaps_of(missing: np.ndarray) -> list[tuple[int, int, int]]:
    """(marker, start, stop) for every run of frames a marker is missing; missing [frames, M]."""
    out = []
    for i in np.flatnonzero(missing.any(axis=0)):
        out += [(int(i), s, e) for s, e in runs_of_true(missing[:, i])]
    return out


def distance_spread(P: np.ndarray, max_frames: int = 1000, chunk_bytes: int = 64 * 2**20) -> np.ndarray:
    """Standard deviation over time of the distance between every two markers [M, M] (inf when
    never seen together): small for markers on one rigid segment. Computed a band of rows at a
    time, so the frames x markers x markers differences never take more than `chunk_bytes`."""
    step = max(1, int(np.ceil(len(P) / max_frames)))
    S = P[::step]
    T, M = S.shape[:2]
    out = np.empty((M, M))
    rows = max(1, chunk_bytes // max(1, T * M * 3 * 8))
    for a in range(0, M, rows):
        d = np.linalg.norm(S[:, a:a + rows, None] - S[:, None], axis=3)  # [T, rows, M]
        seen = np.isfinite(d)
        count = seen.sum(axis=0)
        mean = np.where(seen, d, 0.0).sum(axis=0) / np.maximum(count, 1)
        var = np.where(seen, (d - mean) ** 2, 0.0).sum(axis=0) / np.maximum(count, 1)
        out[a:a + rows] = np.where(count >= 3, np.sqrt(var), np.inf)
    return out


def weighted_kabsch(template: np.ndarray, clouds: np.ndarray, weights: np.ndarray):
    """Rotations R [T, 3, 3] and centres c [T, 3] with clouds[t] ~ c[t] + R[t] (template - c0),
    least squares with `weights` per point (template [k, 3], clouds [T, k, 3])."""
    R, centre, _ = kabsch_per_frame(template, clouds, np.broadcast_to(weights, clouds.shape[:2]))
    return R, centre


def kabsch_per_frame(template: np.ndarray, clouds: np.ndarray, weights: np.ndarray):
    """weighted_kabsch with a weight per frame and point (0 where a point is not seen there):
    rotations R [T, 3, 3], centres c [T, 3] and template centres c0 [T, 3] with
    clouds[t] ~ c[t] + R[t] (template - c0[t]) over the points weighted in frame t."""
    w = weights / weights.sum(axis=1, keepdims=True)
    c0 = w @ template
    x = np.where(w[..., None] > 0, clouds, 0.0)
    centre = np.einsum("tk,tkj->tj", w, x)
    # H = sum_k w (template_k - c0)(x_k - c)^T = sum_k w template_k x_k^T - c0 c^T (the w sum to 1)
    H = np.matmul((w[:, :, None] * template).transpose(0, 2, 1), x) - c0[:, :, None] * centre[:, None, :]
    # sqrt(sum w |template - c0|^2 sum w |x - c|^2) >= tr(R H) for every rotation (Cauchy-Schwarz)
    bound = np.sqrt((w @ (template ** 2).sum(axis=1) - (c0 ** 2).sum(axis=1))
                    * (np.einsum("tk,tkj->t", w, x ** 2) - (centre ** 2).sum(axis=1)))
    return best_rotations(H, bound), centre, c0


# Horn's 4 x 4 matrix of the quaternion problem, N = sum_ij H_ij N_ij: _HORN[i, j] is N_ij
_HORN = np.zeros((3, 3, 4, 4))
for (_i, _j), _entries in {(0, 0): [(0, 0, 1), (1, 1, 1), (2, 2, -1), (3, 3, -1)],
                           (1, 1): [(0, 0, 1), (1, 1, -1), (2, 2, 1), (3, 3, -1)],
                           (2, 2): [(0, 0, 1), (1, 1, -1), (2, 2, -1), (3, 3, 1)],
                           (1, 2): [(0, 1, 1), (2, 3, 1)], (2, 1): [(0, 1, -1), (2, 3, 1)],
                           (2, 0): [(0, 2, 1), (1, 3, 1)], (0, 2): [(0, 2, -1), (1, 3, 1)],
                           (0, 1): [(0, 3, 1), (1, 2, 1)], (1, 0): [(0, 3, -1), (1, 2, 1)]}.items():
    for _r, _c, _v in _entries:
        _HORN[_i, _j, _r, _c] = _HORN[_i, _j, _c, _r] = _v
_HORN = _HORN.reshape(9, 16)
# the rows (and columns) of N other than each one: the 3 x 3 minors of its adjugate
_OTHERS = np.array([[r for r in range(4) if r != j] for j in range(4)])
_COFACTOR_SIGN = (-1.0) ** np.add.outer(np.arange(4), np.arange(4))
# Horn's rotation is taken where the adjugate's norm over |N|^3 (the product of the largest
# eigenvalue's gaps to the others, relatively) is above ROTATION_CONDITION and q is an eigenvector
# to RESIDUAL; elsewhere the SVD's. Newton's steps: at most NEWTON_STEPS
ROTATION_CONDITION, RESIDUAL = 1e-8, 1e-10
NEWTON_STEPS = 30
# Horn's whole-array steps cost about 1 ms a call whatever its frames: below this many the SVD is
# faster (0.7 against 1.0 ms at 100 frames, 1.3 against 1.2 at 200; the gait archive's short trials)
HORN_FRAMES = 150


def best_rotations(H: np.ndarray, bound: np.ndarray | None = None) -> np.ndarray:
    """The rotations R [T, 3, 3] maximising tr(R H[t]) (Kabsch: H = sum w a b^T, b ~ R a), by
    Horn's unit quaternion (1987): the eigenvector of the largest eigenvalue of his symmetric
    4 x 4 matrix N. That eigenvalue is the largest root of N's characteristic polynomial, reached
    by Newton's method from above (from `bound`, an upper bound on max tr(R H), or |N|), which
    then rises to it monotonically; the eigenvector is the largest column of adj(N - lambda I).
    All in whole-array steps, where numpy's batched 3 x 3 SVD took 5.5 s of a 5000-frame heavy
    repair; the same rotations to 1e-10 (a test), and the SVD itself where the rotation is
    nearly undetermined (ROTATION_CONDITION, RESIDUAL) and for fewer than HORN_FRAMES frames."""
    T = len(H)
    if T < HORN_FRAMES:
        return _svd_rotations(H)
    N = (H.reshape(T, 9) @ _HORN).reshape(T, 4, 4)
    N2 = N @ N
    p2 = np.trace(N2, axis1=1, axis2=2)               # N is traceless: the power sums give
    e2 = -0.5 * p2                                   # det(N - lambda I) = l^4 + e2 l^2 - e3 l + e4
    e3 = (N2 * N).sum(axis=(1, 2)) / 3.0
    e4 = (0.5 * p2 ** 2 - (N2 * N2).sum(axis=(1, 2))) / 4.0
    norm = np.sqrt(p2)                                # |N| >= its largest eigenvalue
    lam = norm.copy() if bound is None else np.minimum(norm, np.maximum(bound, 0.0))
    for _ in range(NEWTON_STEPS):  # Newton from above: a few steps from the Cauchy-Schwarz bound
        l2 = lam * lam
        slope = (4.0 * l2 + 2.0 * e2) * lam - e3
        with np.errstate(divide="ignore", invalid="ignore"):
            step = ((l2 + e2) * l2 - e3 * lam + e4) / slope
        step[~(slope > 0) | ~np.isfinite(step)] = 0.0
        lam -= step
        if not (np.abs(step) > 1e-14 * norm).any():
            break
    M = N - lam[:, None, None] * np.eye(4)
    minors = M[:, _OTHERS[:, None, :, None], _OTHERS[None, :, None, :]].reshape(T, 4, 4, 9)
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = np.moveaxis(minors, 3, 0)
    adjugate = _COFACTOR_SIGN * (m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20)
                                 + m02 * (m10 * m21 - m11 * m20))
    sizes = (adjugate ** 2).sum(axis=2)
    column = np.argmax(sizes, axis=1)
    frames = np.arange(T)
    q = adjugate[frames, column]
    size = np.sqrt(sizes[frames, column])
    q /= np.where(size > 0, size, 1.0)[:, None]
    q0, q1, q2, q3 = q.T
    R = np.empty((T, 3, 3))
    R[:, 0, 0] = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
    R[:, 1, 1] = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3
    R[:, 2, 2] = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3
    R[:, 0, 1], R[:, 1, 0] = 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q2 + q0 * q3)
    R[:, 0, 2], R[:, 2, 0] = 2 * (q1 * q3 + q0 * q2), 2 * (q1 * q3 - q0 * q2)
    R[:, 1, 2], R[:, 2, 1] = 2 * (q2 * q3 - q0 * q1), 2 * (q2 * q3 + q0 * q1)
    # q an eigenvector to RESIDUAL x |N| (|N q - (q^T N q) q|): near a repeated eigenvalue (points
    # nearly on a line) the power sums' polynomial, and so lam and the adjugate, lose their digits
    Nq = np.einsum("tij,tj->ti", N, q)
    residual = Nq - np.einsum("ti,ti->t", q, Nq)[:, None] * q
    poor = ~(size > ROTATION_CONDITION * norm ** 3) | ~(np.sqrt((residual ** 2).sum(axis=1)) <= RESIDUAL * norm)
    if poor.any():
        R[poor] = _svd_rotations(H[poor])
    return R


def _svd_rotations(H: np.ndarray) -> np.ndarray:
    """best_rotations by the SVD (Kabsch): R = V diag(1, 1, det(V U^T)) U^T."""
    U, _, Vt = np.linalg.svd(H)
    flip = np.ones((len(H), 3))
    flip[:, 2] = np.sign(np.linalg.det(U @ Vt))  # a rotation, never a reflection
    return np.einsum("tji,tj,tkj->tik", Vt, flip, U)


def _bridge_fill(r: np.ndarray, s: int, e: int) -> np.ndarray | None:
    """The correction across frames s..e-1: linear between the last known r before the gap and the
    first after it (r[s-1] and r[e] when known, so the fill meets the data), held at a trial end;
    None when r is known on neither side."""
    ok = np.isfinite(r).all(axis=1)
    before = np.flatnonzero(ok[:s])
    after = np.flatnonzero(ok[e:]) + e
    frames = np.arange(s, e)
    if before.size and after.size:
        b, a = before[-1], after[0]
        f = (frames - b) / (a - b)
        return r[b] + f[:, None] * (r[a] - r[b])
    if before.size or after.size:
        return np.repeat(r[before[-1] if before.size else after[0]][None], e - s, axis=0)
    return None


def max_speed(P: np.ndarray, seen: np.ndarray) -> float:
    """The largest distance any marker moves between two consecutive frames where it is seen
    (inf when no marker is seen twice in a row: then nothing is ruled out)."""
    if not (seen[1:] & seen[:-1]).any():
        return np.inf
    return float(largest_steps(P, seen).max())


def reachable(fill: np.ndarray, x: np.ndarray, s: int, e: int, speed: float) -> bool:
    """Whether a marker moving at most `speed` per frame could follow `fill` [e-s, 3] across the gap
    s..e-1 of its positions x [frames, 3]: within speed * k of the last position before the gap and
    of the first after it, k frames away."""
    if not np.isfinite(speed):
        return True
    k = np.arange(1, e - s + 1)
    if s > 0 and np.isfinite(x[s - 1]).all() and (np.linalg.norm(fill - x[s - 1], axis=1) > speed * k).any():
        return False
    if e < len(x) and np.isfinite(x[e]).all() and (np.linalg.norm(fill - x[e], axis=1) > speed * k[::-1]).any():
        return False
    return True


def pretend_starts(ok: np.ndarray, s: int, e: int, reach: int) -> list[int]:
    """Where pretend gaps of the real gap's length go: in frames where `ok` holds throughout (and
    at both neighbours), within `reach` frames of the gap, up to PRETEND_GAPS on each side,
    nearest first."""
    L = e - s
    starts = []
    for side in (-1, 1):
        found = 0
        a = s - 1 - L if side < 0 else e + 1
        while found < PRETEND_GAPS and (s - a if side < 0 else a - e) <= reach and 1 <= a and a + L < len(ok):
            if ok[a - 1:a + L + 1].all():
                starts.append(a)
                found += 1
                a += side * L
            else:
                a += side * max(1, L // 4)
    return starts


def pretend_error(r: np.ndarray, s: int, e: int, reach: int) -> float | None:
    """Mean squared error of _bridge_fill on the pretend gaps (pretend_starts) in r's observed
    frames near the gap s..e-1; None if none fits."""
    L = e - s
    errors = [((_bridge_fill(r, a, a + L) - r[a:a + L]) ** 2).mean()
              for a in pretend_starts(np.isfinite(r).all(axis=1), s, e, reach)]
    return float(np.mean(errors)) if errors else None


def wander_error(r: np.ndarray, s: int, e: int) -> float | None:
    """Mean squared distance of r's observed values in the window from the value the bridge holds
    at the gap's nearer end: how wrong a predictor corrected by a constant would be over the
    observed frames. Scores a predictor where no pretend gap fits (a long gap)."""
    ok = np.flatnonzero(np.isfinite(r).all(axis=1))
    ends = [k for k in (s - 1, e) if 0 <= k < len(r) and np.isfinite(r[k]).all()]
    if ok.size < 2 or not ends:
        return None
    nearest = np.array(ends)[np.argmin(np.abs(ok[:, None] - np.array(ends)[None]), axis=1)]
    return float(((r[ok] - r[nearest]) ** 2).mean())


def scores(r: np.ndarray, s: int, e: int, reach: int) -> tuple[float | None, float | None]:
    """(pretend_error, wander_error) of a predictor whose residual or coordinates are r."""
    return pretend_error(r, s, e, reach), wander_error(r, s, e)


def _rigid(P, seen, spread, floor, i, s, e, reach, neighbours, power):
    """Marker i's coordinates in the moving frame of its most rigid neighbours around the gap:
    (fill [L, 3], those coordinates over the window [frames, 3] for scoring, the window's first
    frame), or None when fewer than three neighbours are observed throughout the gap."""
    F = len(P)
    candidates = _seen_throughout(seen, spread, i, s, e)
    if candidates.size < 3:
        return None
    chosen = candidates[np.argsort(spread[i, candidates], kind="stable")[:neighbours]]
    weights = 1.0 / np.maximum(spread[i, chosen], floor) ** power
    a, b = max(0, s - reach), min(F, e + reach)
    window = np.arange(a, b)
    frames = window[seen[window][:, chosen].all(axis=1)]
    R, c = weighted_kabsch(P[max(s - 1, 0), chosen], P[frames][:, chosen], weights)  # against the first boundary frame
    local = np.full((b - a, 3), np.nan)  # R^T (x - c) at i's observed frames of the window
    obs = seen[frames, i]
    local[frames[obs] - a] = np.einsum("tji,tj->ti", R[obs], P[frames[obs], i] - c[obs])
    if not np.isfinite(local).any():
        return None
    in_gap = (frames >= s) & (frames < e)
    bridge = _bridge_fill(local, s - a, e - a)
    return np.einsum("tij,tj->ti", R[in_gap], bridge) + c[in_gap], local, a, chosen


# past WHOLE_TRIAL markers a trial is filled one neighbourhood at a time: blocks of at most CORE
# markers that lie together, each filled with the markers nearest it (NEAREST per core marker and
# the HALO nearest the block's centre) and keeping the fills of its own markers. The cost is then
# linear in the number of markers (benchmarks/bench_markers.py); a whole-trial fill grows with
# the cube (every gapped marker's PCA spans every marker).
WHOLE_TRIAL = 96
CORE, NEAREST, HALO = 16, 4, 32


# a long gap's carrying partners must keep their distances to one another through the gap, where
# they are seen, within GROUP_TOLERANCE of those distances where the marker itself is seen (90 %
# of the frames): on 03_rolling the markers nearest in rigidity to a knee marker seen only while
# the subject lay still include a pelvis marker and a foot marker, which the observed roll shows
# are not on one body with the thigh
GROUP_TOLERANCE = 0.10
GROUP_CANDIDATES, GROUP_SIZE = 12, 6
GROUP_TIE = 1.5
# a group carries a marker only if three of its members are seen in this share of the gap's frames
# (a foot group lost with the shin marker it carried put it up to 1.8 m off in HDM_mm)
GROUP_COVERAGE = 0.5
FILLED_WEIGHT = 0.25  # a partner's earlier fill against its observed position, in the template's frames


def rigid_groups(P, seen, spread, i, s, e, reference, candidates: int = GROUP_CANDIDATES,
                 tolerance: float = GROUP_TOLERANCE, size: int = GROUP_SIZE) -> list[np.ndarray]:
    """Groups of partners that could carry marker i through its gap s..e-1: among the `candidates`
    markers nearest i in the `reference` frames (where i is seen), groups of at least three that
    stay rigid with one another in the gap as they were in the reference frames: every two
    members' distance in the gap within `tolerance` of its reference median in 90 % of the frames
    they are both seen (at least 10, or half the gap). Each group grows greedily from one candidate,
    the candidates taken most rigid with i first (smallest distance spread)."""
    M = seen.shape[1]
    pool = np.flatnonzero(np.isfinite(spread[i]) & (np.arange(M) != i) & seen[s:e].any(axis=0)
                          & seen[reference].any(axis=0))
    if pool.size < 3:
        return []
    # the nearest candidates: a body segment is local (while the subject keeps still every marker
    # looks rigid with i: a pelvis marker with a foot marker on 03_rolling)
    with np.errstate(all="ignore"):  # pairs never seen together: NaN, not used
        near = column_median(np.linalg.norm(P[reference][:, pool] - P[reference, i][:, None], axis=2))
    pool = pool[np.argsort(near, kind="stable")[:candidates]]
    pool = pool[np.argsort(spread[i, pool], kind="stable")]
    in_gap, at_ref = P[s:e][:, pool], P[reference][:, pool]
    need = min(10, max(1, (e - s) // 2))
    n = pool.size
    with np.errstate(all="ignore"):  # every pair at once: [frames, a, b] -> columns a * n + b
        ref = column_median(np.linalg.norm(at_ref[:, :, None] - at_ref[:, None], axis=3).reshape(len(at_ref), -1))
        dev = np.abs(np.linalg.norm(in_gap[:, :, None] - in_gap[:, None], axis=3).reshape(e - s, -1) - ref) / ref
        enough = np.isfinite(dev).sum(axis=0) >= need
        q = np.full(n * n, np.inf)
        q[enough] = column_quantile(dev[:, enough], 0.9)
    consistent = (q <= tolerance).reshape(n, n)
    consistent &= consistent.T
    groups = []
    for seed in range(pool.size):
        group = [seed]
        for k in range(pool.size):
            if k != seed and len(group) < size and consistent[k, group].all():
                group.append(k)
        if len(group) >= 3 and not any(set(group) == set(g) for g in groups):
            groups.append(group)
    return [pool[g] for g in groups]


def _carried(P, seen, spread, floor, power, i, chosen, a, b, s, e, filled=None):
    """Marker i placed over frames a..b-1 on the partners `chosen`: its position beside them at the
    frame where i and the most of them are seen (nearest its gap s..e-1), moved with them (weighted
    Kabsch per frame, on at least three). Where fewer than three are seen, the members' fills of an
    earlier pass count too (`filled` [frames, M, 3], weighed FILLED_WEIGHT; taking them at every
    frame changed nothing measurable on the masked shared trials, so observed positions alone
    carry the marker wherever they can); frames still short of three get the line between placed
    frames. Returns the positions [b-a, 3], or None."""
    counts = np.where(seen[a:b, i], seen[a:b][:, chosen].sum(axis=1), 0)
    if counts.max() < 3:
        return None
    refs = np.flatnonzero(counts == counts.max()) + a
    t0 = refs[np.argmin(np.minimum(np.abs(refs - s), np.abs(refs - (e - 1))))]
    chosen = chosen[seen[t0, chosen]]
    clouds = P[a:b][:, chosen]
    trust = seen[a:b][:, chosen].astype(float)
    if filled is not None:  # only at frames where fewer than three members are seen
        short = (trust > 0).sum(axis=1) < 3
        known = ~np.isnan(filled[a:b][:, chosen]).any(axis=2) & (trust == 0) & short[:, None]
        clouds = np.where(known[..., None], filled[a:b][:, chosen], clouds)
        trust = np.where(known, FILLED_WEIGHT, trust)
    ok = (trust > 0).sum(axis=1) >= 3
    if not ok.any():
        return None
    weights = trust[ok] / np.maximum(spread[i, chosen], floor)[None] ** power
    R, c, c0 = kabsch_per_frame(P[t0, chosen], clouds[ok], weights)
    placed = np.full((b - a, 3), np.nan)
    placed[ok] = np.einsum("tij,tj->ti", R, P[t0, i][None] - c0) + c
    rows = np.flatnonzero(ok)
    for k in range(3):
        placed[:, k] = np.interp(np.arange(b - a), rows, placed[rows, k])
    return placed


def _seen_throughout(seen, spread, i, s, e) -> np.ndarray:
    """The markers with a known spread to i that are seen throughout i's gap s..e-1 and its
    boundary frames: the rigid predictor's candidates (it needs three)."""
    usable = seen[max(s - 1, 0):min(e, len(seen) - 1) + 1].all(axis=0) & np.isfinite(spread[i])
    usable[i] = False
    return np.flatnonzero(usable)


def _template(P, seen, spread, floor, i, s, e, reach, power, filled=None):
    """Marker i carried through a long gap, where no neighbour set is seen throughout it, on the
    rigid group (rigid_groups) that predicts it best where it is seen around the gap (median
    distance between i and its placed position), the nearest of those within GROUP_TIE of the
    best (on a still stretch every group predicts it as well as the noise allows). Returns
    (fill [L, 3], the residual observed - placed over the window, window start), or None."""
    F = len(P)
    a, b = max(0, s - reach), min(F, e + reach)
    reference = np.flatnonzero(seen[a:b, i]) + a
    if reference.size == 0:
        return None
    tried = []  # (error where i is seen, mean distance of the group from i, placed positions)
    for chosen in rigid_groups(P, seen, spread, i, s, e, reference):
        if np.mean(seen[s:e][:, chosen].sum(axis=1) >= 3) < GROUP_COVERAGE:
            continue  # seen too little in the gap to carry it (the rest would be a line or fills)
        placed = _carried(P, seen, spread, floor, power, i, chosen, a, b, s, e, filled)
        if placed is None or not np.isfinite(placed[s - a:e - a]).all():
            continue
        error = float(np.median(np.linalg.norm(P[reference, i] - placed[reference - a], axis=1)))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            distance = float(np.nanmean(np.linalg.norm(P[reference][:, chosen] - P[reference, i][:, None], axis=2)))
        tried.append((error, distance, placed))
    if not tried:
        return None
    # errors within GROUP_TIE of the best are a tie (on a still stretch they are all noise): the
    # nearest group then wins
    least = min(t[0] for t in tried)
    best = min((t for t in tried if t[0] <= GROUP_TIE * least + 1e-12), key=lambda t: t[1])[2]
    residual = P[a:b, i] - best  # NaN in the gap and wherever i is not seen
    correction = _bridge_fill(residual, s - a, e - a)  # meets the data at both ends of the gap
    if correction is None:
        return None
    return best[s - a:e - a] + correction, residual, a


def rigid_pairs(P: np.ndarray, seen: np.ndarray, markers: np.ndarray, relative_tolerance: float = 0.01,
                min_frames: int = 30, max_frames: int = 1000, nearest: int = 8):
    """Marker pairs (i in `markers`, j among the `nearest` markers to i) that move as one rigid
    body while both are seen: in 95 % of those frames (at least `min_frames`) their distance is
    within relative_tolerance of its median. Only near markers: a body segment is local, and a
    far pair seen together only while the subject stands still passes the test without being
    rigid (an ankle and the neck, 1.4 m apart, on 85_02). Returns arrays i, j, the median
    distance and the observed deviation (95 %)."""
    step = max(1, int(np.ceil(len(P) / max_frames)))
    S, V = P[::step], seen[::step]
    found = ([], [], [], [])
    for i in markers:
        both = V[:, [i]] & V
        both[:, i] = False
        d = np.linalg.norm(S - S[:, [i]], axis=2)  # [T, M]
        d = np.where(both, d, np.nan)
        enough = both.sum(axis=0) >= min(min_frames, max(3, len(S) // 4))
        if not enough.any():
            continue
        med = column_median(d[:, enough])
        dev = column_quantile(np.abs(d[:, enough] - med), 0.95)
        near = np.zeros(med.size, dtype=bool)
        near[np.argsort(med, kind="stable")[:nearest]] = True
        rigid = (dev <= relative_tolerance * med) & near & (med > 0)  # coincident markers carry no shape
        for j, m, v in zip(np.flatnonzero(enough)[rigid], med[rigid], dev[rigid]):
            found[0].append(i), found[1].append(j), found[2].append(m), found[3].append(v)
    return tuple(np.array(a) for a in found)


# keep_shape moves the fills of gaps at least this long (frames); shorter fills stay as they are
# (on the masked shared trials the constraints made short fills worse: pairs rigid only in the
# frames where both were seen)
SHAPE_MIN_GAP = 200


def keep_shape(X: np.ndarray, values: np.ndarray, iterations: int = 40, pull: float = 0.01,
               ease_in: bool = True, min_gap: int = SHAPE_MIN_GAP) -> np.ndarray:
    """Fills moved to keep the distances of rigid pairs (rigid_pairs), eased in from the data.

    Per frame, the filled positions minimise sum over rigid pairs (|x_i - x_j| - d_ij)^2 / tau_ij^2
    (tau: the pair's observed deviation, at least 0.5 % of d) plus a weak pull towards the fill
    (1 % of a marker's pair weights, which only settles what the pairs leave free), by damped
    block updates: each marker's exact minimiser with the directions to its partners held. The
    move from the fill to that solution is eased in over as many frames from each observed end
    of the gap as keep the step out of the data within the marker's largest observed step, so
    the result still meets the data with no seam."""
    F, C = X.shape
    M = C // 3
    P = X.reshape(F, M, 3)
    seen = ~np.isnan(P).any(axis=2)
    fill = values.reshape(F, M, 3)
    filled = np.zeros((F, M), dtype=bool)  # the fills that move: those of long gaps
    for i, s, e in gaps_of(~seen):
        if e - s >= min_gap and np.isfinite(fill[s:e, i]).all():
            filled[s:e, i] = True
    if not filled.any():
        return values
    I, J, D, dev = rigid_pairs(P, seen, np.flatnonzero(filled.any(axis=0)))
    if I.size == 0:
        return values
    w = 1.0 / np.maximum(dev, 0.005 * D) ** 2
    total = np.zeros(M)
    np.add.at(total, I, w)
    np.add.at(total, J, w)
    prior = np.where(filled, pull * total[None], 0.0)
    valid = np.isfinite(fill).all(axis=2)
    Q = np.where(valid[..., None], fill, 0.0)  # the other fills hold still and serve as partners
    for _ in range(iterations):
        diff = Q[:, I] - Q[:, J]
        u = diff / np.maximum(np.linalg.norm(diff, axis=2, keepdims=True), 1e-12)
        num = prior[..., None] * fill
        den = prior.copy()
        for own, other, sign in ((I, J, 1.0), (J, I, -1.0)):  # each pulls the other onto its sphere
            active = filled[:, own] & valid[:, other]
            np.add.at(num, (slice(None), own),
                      np.where(active[..., None], w[None, :, None] * (Q[:, other] + sign * D[None, :, None] * u), 0.0))
            np.add.at(den, (slice(None), own), np.where(active, w[None], 0.0))
        update = num / np.maximum(den, 1e-300)[..., None]
        Q = np.where(filled[..., None] & (den[..., None] > 0), 0.5 * Q + 0.5 * update, Q)
    out = fill.copy()
    steps = largest_steps(P, seen)
    for i, s, e in gaps_of(~seen):
        if not filled[s:e, i].all():
            continue
        move = Q[s:e, i] - fill[s:e, i]
        ends = [np.linalg.norm(fill[s, i] - P[s - 1, i])] if s > 0 else []
        ends += [np.linalg.norm(P[e, i] - fill[e - 1, i])] if e < F else []
        room = 0.9 * max(steps[i] - max(ends, default=0.0), 0.1 * steps[i])
        k = np.arange(1, e - s + 1, dtype=float)
        ease = np.ones(e - s)
        for side, frames in ((s > 0, k), (e < F, k[::-1])):
            # the move at the boundary frame, taken in steps of at most `room` per frame
            at_end = np.linalg.norm(move[0 if frames[0] == 1 else -1])
            if side and ease_in and at_end > 0:
                ramp = np.ceil(at_end / room) if room > 0 else np.inf
                ease = np.minimum(ease, frames / (ramp + 1))
        out[s:e, i] = fill[s:e, i] + ease[:, None] * move
    return out.reshape(F, C)


def ease_seams(X: np.ndarray, values: np.ndarray, margin: float = 0.98) -> np.ndarray:
    """No seam at the ends of a filled interior gap: where the step from the observed frame into
    the fill (or out of it) is longer than `margin` times the marker's largest observed
    frame-to-frame step, the fill is shifted by just the excess at that frame, the shift fading
    out over the next frames (at most a quarter of that step per frame). Fills within the bound
    are untouched."""
    F, C = X.shape
    M = C // 3
    P, V = X.reshape(F, M, 3), values.reshape(F, M, 3)
    seen = ~np.isnan(P).any(axis=2)
    steps = largest_steps(P, seen)
    out = V.copy()
    for i, s, e in gaps_of(~seen):
        if s == 0 or e == F or steps[i] == 0 or not np.isfinite(V[s:e, i]).all():
            continue
        limit = margin * steps[i]
        k = np.arange(e - s, dtype=float)
        for step, frames in ((V[s, i] - P[s - 1, i], k), (V[e - 1, i] - P[e, i], k[::-1])):
            length = np.linalg.norm(step)
            if length <= limit:  # (the margin keeps the bound through a C3D's float32 rounding)
                continue
            excess = step * (1.0 - limit / length)
            ramp = max(1.0, np.ceil(np.linalg.norm(excess) / (0.25 * limit)))
            out[s:e, i] -= np.maximum(0.0, 1.0 - frames / ramp)[:, None] * excess
    return out.reshape(F, C)


def local_fill(X: np.ndarray, neighbours: int = 6, power: float = 2.0, reach_factor: float = 3.0,
               pca: bool = True, weighting: str = "marker", passes: int = 4, factors: int = 0,
               template: bool = True, shape: bool = True,
               across: tuple[np.ndarray, np.ndarray] | None = None,
               dynamics: tuple[np.ndarray, np.ndarray] | None = None) -> LocalFill:
    """Fill the gaps of one trial X [frames, 3M] (data units) from each gap's surroundings.
    `across` (optional) is a pair of [frames, 3M] predictions of every coordinate from other
    repetitions of the movement (methods/repetitions.py; NaN where there is none): the
    predictions, and their cross-fitted versions at the observed frames that score them on the
    pretend gaps. A third predictor, weighed against the others like them. `dynamics`, the same
    pair from the trial's linear dynamical system (lds.fill_trial), is a predictor from the
    first pass on, alone where no other applies: it needs no neighbour seen through the gap.

    Where markers are missing at once (heavy damage), a gap may have no three neighbours
    observed throughout it; later passes let the fills of earlier passes serve as neighbours
    (on HDM_mm with every marker losing half its frames: 44 % of the missing values in the first
    pass, all of them in the second). A gap still without neighbours gets the line across it."""
    X = np.asarray(X, dtype=np.float64)
    args = (neighbours, power, reach_factor, pca, weighting, passes, factors, template, shape)
    if X.shape[1] // 3 > WHOLE_TRIAL:
        return _by_neighbourhood(X, *args, across=across, dynamics=dynamics)
    return _fill_whole(X, *args, across=across, dynamics=dynamics)


def _part(pair: tuple[np.ndarray, np.ndarray] | None, index) -> tuple[np.ndarray, np.ndarray] | None:
    """An external predictor pair (across, dynamics) restricted to rows or columns."""
    return None if pair is None else tuple(a[index] for a in pair)


def _by_neighbourhood(X: np.ndarray, *args, across: tuple[np.ndarray, np.ndarray] | None = None,
                      dynamics: tuple[np.ndarray, np.ndarray] | None = None) -> LocalFill:
    """local_fill of a trial with many markers, neighbourhood by neighbourhood (see WHOLE_TRIAL)."""
    from scipy.spatial import cKDTree
    F, C = X.shape
    M = C // 3
    P = X.reshape(F, M, 3)
    seen = ~np.isnan(P).any(axis=2)
    placed = np.flatnonzero(seen.any(axis=0))  # a marker never seen has no place to be near
    centre = np.zeros((M, 3))
    for m in placed:
        centre[m] = P[seen[:, m], m].mean(axis=0)
    values = X.copy()
    sd = np.where(np.isnan(X), np.nan, 0.0)
    if placed.size:
        tree = cKDTree(centre[placed])
        for core in _spatial_blocks(centre, placed, CORE):
            if seen[:, core].all():
                continue
            _, near = tree.query(centre[core], k=min(NEAREST + 1, placed.size))
            _, halo = tree.query(centre[core].mean(axis=0), k=min(HALO, placed.size))
            own_markers = set(core.tolist())
            members = list(core) + [m for m in dict.fromkeys(placed[np.r_[np.ravel(near), np.ravel(halo)]].tolist())
                                    if m not in own_markers]
            cols = np.concatenate([np.arange(3 * m, 3 * m + 3) for m in members])
            part = _fill_whole(X[:, cols], *args, across=_part(across, (slice(None), cols)),
                               dynamics=_part(dynamics, (slice(None), cols)))
            own = slice(0, 3 * len(core))  # the core's markers come first
            core_cols = cols[own]
            values[:, core_cols] = part.values[:, own]
            sd[:, core_cols] = part.sd[:, own]
    return LocalFill(values, sd, *_gap_counts(X, values))


def _spatial_blocks(centre: np.ndarray, markers: np.ndarray, size: int) -> list[np.ndarray]:
    """Split `markers` into blocks of at most `size` that lie together: halve along the axis of
    largest extent of their mean positions until each part is small enough (a k-d split)."""
    if len(markers) <= size:
        return [markers]
    axis = int(np.argmax(np.ptp(centre[markers], axis=0)))
    order = markers[np.argsort(centre[markers, axis], kind="stable")]
    half = len(order) // 2
    return _spatial_blocks(centre, order[:half], size) + _spatial_blocks(centre, order[half:], size)


def _fill_whole(X: np.ndarray, neighbours: int = 6, power: float = 2.0, reach_factor: float = 3.0,
                pca: bool = True, weighting: str = "marker", passes: int = 4, factors: int = 0,
                template: bool = True, shape: bool = True,
                across: tuple[np.ndarray, np.ndarray] | None = None,
                dynamics: tuple[np.ndarray, np.ndarray] | None = None) -> LocalFill:
    """local_fill over every marker of the trial at once."""
    empty = np.isnan(X).all(axis=1)
    if empty.any() and not empty.all():
        # frames where nothing is seen carry no neighbours: fill the others, then the black-outs
        # from the motion on both sides (blackouts.py; the line where that cannot be done)
        inner = _fill_whole(X[~empty], neighbours, power, reach_factor, pca, weighting, passes, factors, template,
                            shape, _part(across, ~empty), _part(dynamics, ~empty))
        values = np.full(X.shape, np.nan)
        values[~empty] = inner.values
        sd = np.full(X.shape, np.nan)
        sd[~empty] = inner.sd
        frames, kept = np.arange(len(X)), np.flatnonzero(~empty)
        for c in range(X.shape[1]):
            ok = kept[np.isfinite(values[kept, c])]
            if ok.size:
                values[empty, c] = np.interp(frames[empty], ok, values[ok, c])
                sd[empty, c] = np.interp(frames[empty], ok, sd[ok, c])
        known = ~np.isnan(values[~empty]).any(axis=0)  # coordinates filled at every other frame
        if known.any():
            bridged, bridged_sd = blackouts.fill(np.where(empty[:, None], np.nan, values[:, known]), X[:, known], empty)
            values[:, known] = bridged
            sd[:, known] = np.where(np.isnan(bridged_sd), sd[:, known], bridged_sd)
        return LocalFill(values, sd, *_gap_counts(X, values))
    frame_model = None
    if factors and np.isnan(X).any():
        # the factor model of the frames, on coordinates about the moving centroid (so the body's
        # travel through the room is not a factor), fitted once on the data as given
        P = X.reshape(len(X), -1, 3)
        origin = np.tile(robust_origin(P, ~np.isnan(P).any(axis=2)), P.shape[1])
        Xc = X - origin
        full = factor_frames.LeaveOut.of(factor_frames.fit(Xc, factors), Xc)
        # for the pretend gaps, out-of-sample predictions: each fold's frames predicted by a model
        # fitted without them (the in-sample ones flattered the model badly on 85_02)
        folds = _folds(len(X))
        checks = []
        for fold in (folds, ~folds):
            hidden = np.where(fold[:, None], np.nan, Xc)
            checks.append(factor_frames.LeaveOut.of(factor_frames.fit(hidden, factors), Xc))
        frame_model = (full, checks, folds, origin)
    args = (neighbours, power, reach_factor, pca, weighting, frame_model)
    # the trial as given, with its observed markers and distance spreads: computed once, for the
    # first pass and for the template predictor of every later one
    P0 = X.reshape(len(X), -1, 3)
    original = (P0, ~np.isnan(P0).any(axis=2), distance_spread(P0)) if np.isnan(X).any() else None
    result = _local_pass(X, *args, line=False, template=template, across=across, original=original,
                         dynamics=dynamics)
    stalled = not (np.isnan(X) & ~np.isnan(result.values)).any()
    for k in range(passes):
        # the line goes in on the last pass, or as soon as a pass fills nothing new (the same
        # input gives the same pass again; version 2 stopped there and left those gaps empty)
        last = k == passes - 1 or stalled or not np.isnan(result.values).any()
        more = _local_pass(result.values, *args, line=last, template=template, across=across, original=original,
                           dynamics=dynamics, fill_sd=result.sd)
        newly = np.isnan(result.values) & ~np.isnan(more.values)
        result.sd = np.where(newly, more.sd, result.sd)
        stalled = not newly.any()
        result.values = more.values
        if last:
            break
    if shape:
        result.values = keep_shape(X, result.values)
    result.values = ease_seams(X, result.values)
    result.gaps, result.covered = _gap_counts(X, result.values)
    return result


def _folds(frames: int, blocks: int = 8) -> np.ndarray:
    """Two folds of a trial for out-of-sample checks: alternating blocks of frames (True, False, ...)."""
    return (np.arange(frames) * blocks // max(frames, 1)) % 2 == 0


def _gap_counts(X: np.ndarray, values: np.ndarray) -> tuple[int, int]:
    """How many gaps X has and how many of them `values` fills completely."""
    gaps = gaps_of(np.isnan(X).reshape(len(X), -1, 3).any(axis=2))
    done = ~np.isnan(values).reshape(len(X), -1, 3).any(axis=2)
    return len(gaps), sum(bool(done[s:e, i].all()) for i, s, e in gaps)


def _external(pair: tuple[np.ndarray, np.ndarray], P: np.ndarray, i: int, s: int, e: int, reach: int):
    """A predictor given from outside the neighbourhood (`across`, `dynamics`: predictions [frames,
    3M] and their cross-fitted versions) for marker i's gap s..e-1: the prediction corrected to
    meet the data at the gap's ends, with its pretend-gap and wander scores on the cross-fitted
    residual; None where it predicts nothing in the gap or there is no end to meet."""
    a, b = max(0, s - reach), min(len(P), e + reach)
    pred = pair[0][a:b, 3 * i:3 * i + 3]
    if not np.isfinite(pred[s - a:e - a]).all():
        return None
    correction = _bridge_fill(P[a:b, i] - pred, s - a, e - a)
    if correction is None:
        return None
    check = P[a:b, i] - pair[1][a:b, 3 * i:3 * i + 3]
    return (pred[s - a:e - a] + correction, *scores(check, s - a, e - a, reach))


def _inheriting(fill, pretend, wander, carried):
    """A predictor built on other markers' positions, whose pretend gaps (where those markers
    are mostly observed) cannot see the error of their earlier fills inside the real gap: that
    error, carried [gap frames, markers] (each marker's mean squared fill sd, 0 where observed),
    is added to its pretend-gap MSE. Under heavy damage the rigid frames of later passes stand on
    fills. (Measured alone it changed nothing on HDM_mm with every marker losing half its frames,
    30.3 mm either way: there the rigid frames' flattering scores, 7.6 mm against a true 32.4,
    came from pooling over a marker's gaps, which heavy damage now turns off.)"""
    extra = float(np.mean(carried)) if carried.size else 0.0
    return fill, (None if pretend is None else pretend + extra), wander


def _local_pass(X, neighbours, power, reach_factor, pca, weighting, frame_model, line, template=False,
                across=None, original=None, dynamics=None, fill_sd=None) -> LocalFill:
    """One pass of local_fill: the gaps of X with neighbours observed throughout (and, with
    `line`, the line across every other gap). `original`: the trial as given (X holds the fills of
    earlier passes) as (positions [frames, M, 3], seen [frames, M], distance_spread), on whose
    observed values alone the template predictor carries a marker."""
    X = np.asarray(X, dtype=np.float64)
    F, C = X.shape
    M = C // 3
    P = X.reshape(F, M, 3)
    seen = ~np.isnan(P).any(axis=2)
    out = X.copy()
    sd = np.where(np.isnan(X), np.nan, 0.0)
    inherited = np.zeros((F, M)) if fill_sd is None else \
        np.nan_to_num(fill_sd.reshape(F, M, 3) ** 2).mean(axis=2)  # earlier passes' fills (_inheriting)
    gaps = gaps_of(~seen)
    if not gaps:
        return LocalFill(out, sd, 0, 0)
    O, observed, spread_observed = original if original is not None else (P, seen, None)
    same = spread_observed is not None and not (observed != seen).any()
    spread = spread_observed if same else distance_spread(P)
    spread_observed = spread if spread_observed is None else spread_observed
    finite = spread[np.isfinite(spread)]
    floor = 1e-3 * (np.median(finite) if finite.size else 0.0) + 1e-12  # a rigid pair's weight stays finite
    pca_pred = _pca_predictions(X, ~seen) if pca else None
    top_speed = SPEED_MARGIN * max_speed(P, seen)
    # out-of-sample PCA predictions for the pretend gaps
    pca_check = _pca_predictions(X, ~seen, folds=_folds(F)) if pca else None
    outgrown = set()  # gaps longer than the frames their marker is seen in within reach
    found = []  # per gap: (marker, start, stop, {predictor: (fill, pretend-gap MSE or None, wander MSE or None)})
    for count, (i, s, e) in enumerate(gaps, 1):
        progress.step("local gap", count, len(gaps))
        reach = int(reach_factor * (e - s)) + 2
        options = {}
        rigid = _rigid(P, seen, spread, floor, i, s, e, reach, neighbours, power)
        if rigid is not None:
            fill, local, a, chosen = rigid
            options["rigid"] = _inheriting(fill, *scores(local, s - a, e - a, reach), inherited[s:e, chosen])
        if pca_pred is not None:
            pred = pca_pred[:, 3 * i:3 * i + 3]
            a, b = max(0, s - reach), min(F, e + reach)
            if np.isfinite(pred[s:e]).all():
                r = P[a:b, i] - pred[a:b]  # NaN in the gap and where the neighbourhood is not seen
                correction = _bridge_fill(r, s - a, e - a)
                if correction is not None:
                    check = P[a:b, i] - pca_check[a:b, 3 * i:3 * i + 3]
                    others = np.r_[0:i, i + 1:M]
                    options["pca"] = _inheriting(pred[s:e] + correction, *scores(check, s - a, e - a, reach),
                                                 inherited[s:e, others])
        if frame_model is not None:  # the frames' factor model, from whatever its frames observe
            leave_out, checks, folds, origin = frame_model
            a, b = max(0, s - reach), min(F, e + reach)
            cols = np.arange(3 * i, 3 * i + 3)
            data = leave_out.X[a:b, cols]  # about the centroid; NaN where the data miss i
            pred = leave_out.predict(cols, a, b)
            correction = _bridge_fill(data - pred, s - a, e - a)
            if correction is not None and np.isfinite(pred[s - a:e - a]).all():
                check = np.where(folds[a:b, None], checks[0].predict(cols, a, b), checks[1].predict(cols, a, b))
                options["factors"] = (pred[s - a:e - a] + correction + origin[s:e, cols],
                                      *scores(data - check, s - a, e - a, reach))
        # the other repetitions at the same phase, scored cross-fitted: a third predictor where
        # another applies, and alone only on the last pass, before the line (alone from the
        # first pass it took gaps that later passes fill better from earlier fills: HDM05
        # lieDownFloor clips at 50 % damage, 39.2 mm without it, 61.0 with it; letting it alone
        # where it beat the line on the pretend gaps did no better, 44.3 against 43.7 mm overall)
        # the trial's dynamics (lds.fill_trial), scored cross-fitted, by the same rule: beside
        # another predictor, alone on the last pass
        for name, pair in (("repetitions", across), ("dynamics", dynamics)):
            if pair is not None and (options or line):
                option = _external(pair, P, i, s, e, reach)
                if option is not None:
                    options[name] = option
        # no neighbour set seen throughout the gap: its rigid group, whose members are seen frame
        # by frame, carries the marker; beside another predictor, or alone on the last pass (alone
        # from the first pass it took gaps that the rigid frame fills far better a pass later,
        # once the neighbours' own gaps are filled)
        if template and (options or line) and _seen_throughout(observed, spread_observed, i, s, e).size < 3:
            carried = _template(O, observed, spread_observed, floor, i, s, e, reach, power, filled=P)
            if carried is not None:
                fill, residual, a = carried
                options["template"] = (fill, *scores(residual, s - a, e - a, reach))
        # a predictor whose fill no marker of this trial could reach from the gap's ends in time is
        # dropped (a PCA regression on a few frames can put a marker metres away)
        options = {name: o for name, o in options.items() if reachable(o[0], P[:, i], s, e, top_speed)}
        # no neighbour-based predictor applies: the plain line across the gap (the same bridge on
        # the positions themselves). Weighing it against the others by pretend-gap errors made
        # the fills worse on the shared trials, so it is a fallback only.
        if line and not options and seen[:, i].any():
            options["line"] = (_bridge_fill(P[:, i], s, e), *scores(P[:, i], s, e, reach))
        if options:
            found.append((i, s, e, options))
            if e - s > observed[max(0, s - reach):min(F, e + reach), i].sum():
                outgrown.add((i, s, e))
    # one gap's pretend gaps are few and noisy: a predictor's score for a gap is its mean pretend
    # error over every gap of that marker (relative to the gap's own length, errors grow with it)
    # (pooling by gap length, or over gaps of similar length only, did no better on the shared trials)
    pooled: dict[tuple[int, str], list[float]] = {}
    for i, s, e, options in found:
        for name, (_, mse, _) in options.items():
            if mse is not None:
                pooled.setdefault((i, name), []).append(mse)
    errors = []
    for i, s, e, options in found:
        names = list(options)
        own = [options[n][1] for n in names]
        pool = [float(np.mean(pooled[(i, n)])) if (i, n) in pooled else None for n in names]
        score = pool if weighting == "marker" and all(m is not None for m in pool) else own
        wander = [options[n][2] for n in names]
        allowed = np.ones(len(names), bool)
        if any(m is None for m in score) and any(m is not None for m in wander):
            # some predictor has no pretend gap (a long gap): all are judged alike, by how far
            # their residuals wander over the observed window (a predictor scored worst by
            # default got half the weight beside a PCA off by 200 mm on 03_rolling)
            score = wander
            not_regressions = np.array([n in ("rigid", "template", "repetitions", "dynamics") for n in names])
            if (i, s, e) in outgrown and not_regressions.any():
                # a gap longer than all the frames the marker is seen in nearby: a regression on
                # the neighbours (pca, factors) extrapolates, the rigid frames and the other
                # repetitions do not (masked shared trials with a marker lost for its last
                # 70-90 %: 102 mm with them, 68 without)
                allowed = not_regressions
                score = [m if ok else np.inf for m, ok in zip(score, allowed)]
        known = [m for m in score if m is not None]
        if known:  # a predictor that could not be scored gets the worst score of the others
            score = np.maximum([m if m is not None else max(known) for m in score], 1e-12)
            inverse = np.where(np.isfinite(score), 1.0 / score, 0.0)
            # every score infinite (the regressions ruled out beside rigid frames that could not
            # be scored either): the weights were 0/0, NaN; the frames left count alike
            w = inverse / inverse.sum() if inverse.sum() > 0 else allowed / allowed.sum()
        else:
            w = np.full(len(names), 1.0 / len(names))
        out[s:e, 3 * i:3 * i + 3] = np.tensordot(w, np.stack([options[n][0] for n in names]), axes=1)
        # the fill's error: the weighted mean's error with the predictors' errors taken as fully
        # correlated, (sum_k w_k rmse_k)^2 (they draw on the same neighbours; taking them as
        # independent, 1 / sum 1/mse, put 75 % of true values within 2 sd instead of 95 %)
        rmse = [options[n][1] if options[n][1] is not None else pool[k] for k, n in enumerate(names)]
        errors.append(float(np.dot(w, np.sqrt(rmse)) ** 2) if all(m is not None for m in rmse) else None)
    # a gap that allowed no pretend gap (a long one, typically): the error per frame of gap length
    # of the scored gaps (a bridge's error variance grows with the length it spans), times its own
    # and one whose own estimate rests on fewer than PRETEND_GAPS pretend gaps, or that touches
    # a trial end (its pretend gaps are interior ones: no extrapolation), gets at least that
    per_frame = [m / (e - s) for (i, s, e, _), m in zip(found, errors) if m is not None]
    fallback = float(np.median(per_frame)) if per_frame else np.nan
    for (i, s, e, _), error in zip(found, errors):
        expected = fallback * (e - s)
        if error is None:
            error = expected
        elif np.isfinite(expected):
            count = len(pretend_starts(seen[:, i], s, e, int(reach_factor * (e - s)) + 2))
            if count < PRETEND_GAPS or s == 0 or e == F:
                error = max(error, expected)
        sd[s:e, 3 * i:3 * i + 3] = np.sqrt(error * _bridge_shape(s, e, F))[:, None]
    return LocalFill(out, sd, len(gaps), len(found))


def _bridge_shape(s: int, e: int, frames: int) -> np.ndarray:
    """Relative error variance across a gap, mean 1: a Brownian bridge between two observed ends,
    a growing walk at a trial end."""
    k = np.arange(1, e - s + 1, dtype=float)
    shape = k * (e - s + 1 - k) if (s > 0 and e < frames) else (k if s > 0 else k[::-1])
    return shape / shape.mean()


def robust_origin(P: np.ndarray, seen: np.ndarray, iterations: int = 5) -> np.ndarray:
    """The centroid of all markers per frame, estimated from the observed ones: each marker's mean
    offset from the centroid is learned and removed, so a missing marker does not move it."""
    W = seen[..., None]
    centre = np.where(W, P, 0.0).sum(axis=1) / np.maximum(seen.sum(axis=1), 1)[:, None]
    for _ in range(iterations):
        offset = np.where(W, P - centre[:, None], 0.0).sum(axis=0) / np.maximum(seen.sum(axis=0), 1)[:, None]
        centre = np.where(W, P - offset[None], 0.0).sum(axis=1) / np.maximum(seen.sum(axis=1), 1)[:, None]
    return centre


def _pca_predictions(X: np.ndarray, marker_gaps: np.ndarray, folds: np.ndarray | None = None) -> np.ndarray:
    F, C = X.shape
    M = C // 3
    P = X.reshape(F, M, 3)
    intact = np.flatnonzero(~marker_gaps.any(axis=0))
    # PMM's origin (the intact markers' mean), or a robust centroid when every marker has a gap
    origin = P[:, intact].mean(axis=1) if intact.size else robust_origin(P, ~marker_gaps)
    origin = np.where(np.isfinite(origin), origin, 0.0)
    pred, _ = pmm_predictions(X - np.tile(origin, M), marker_gaps, folds=folds)
    return pred + np.tile(origin, M)


class Local(Method):
    name = "local"
    summary = ("Each gap from its surroundings: rigid-neighbour frame and weighted PCA, corrected to meet "
               "the data at both ends, weighted by their errors on nearby pretend gaps")
    reference = "rigid body fill; Gløersen & Federolf 2016 (PCA part); this tool's docs"
    # 2: fills no marker could reach in time are dropped; 3: the line after a pass that fills nothing;
    # 4: no seam (ease_seams), the sd of a weighted fill with its predictors' errors correlated and
    # scaled with gap length where no pretend gap fits; opt-in template and shape; 5: the template
    # (a rigid group checked through the gap) and keep_shape on by default, predictors of long
    # gaps weighed by their wander, no regression where a gap outgrows the frames its marker is seen in;
    # 6: the PCA predictor's axes with fixed signs (practitioners.principal_axes), markers fitted in mm;
    # 7: black-outs bridged by splines weighted on pretend black-outs (blackouts.py), not the line;
    # 8: under heavy damage (heavily_damaged) the trial's LDS as a predictor and each gap scored alone;
    # 9: with --cycles over two or more files, that LDS is one model shared by the files (shared_dynamics);
    # 10: one per movement class (continued from the model of all) when a cut table names classes;
    # 11: the trial's own LDS with the prior on C's rows of `lds` 10 (lds.RIDGE; on development
    # masks with every marker damaged 12-18 % lower RMSE: docs/results/heavy-damage); 12: black-out
    # frames do not count towards heavy damage (heavily_damaged): black-outs alone bring in no LDS; the
    # LDS of a trial of LONG_DYNAMICS_FRAMES or more runs 50 EM iterations, not 100, and every check's
    # refit 20, not 30 (DYNAMICS_ITER); with --cycles, the LDS shared by the files has the prior on C too
    # (lds.fill_shared's ridge); 13: that LDS of a long trial runs 20 EM iterations, not 50; the rigid
    # groups' rotations by Horn's quaternion (best_rotations; the fills within 0.05 mm); 14: with
    # --cycles, the LDS shared by the files has up to 64 states, not 32 (lds.SHARED_MAX_STATE_DIM);
    # 15: without a cut table's classes, the files' cycles grouped into movements by their likeness
    # (repetitions.movement_classes), each movement's LDS continued from the model of all; 16: the
    # movements grouped by their shared nearest neighbours (repetitions._groups), not the average ratio;
    # 17: the files' body frames turned to face one way before the shared LDS is fitted (lds.fill_shared);
    # 18: and the files of each movement to face as its first (lds.facing_one_way); 19: that LDS's
    # body frame averaged over a second (lds.SHARED_FRAME_SECONDS)
    version = 19
    single_trial = True
    has_variance = True
    independent_sequences = True  # (each sequence in data units)
    memory_factor = 16  # values, sd, two passes' copies; neighbourhoods and distance bands are bounded

    def __init__(self, neighbours: int = 6, power: float = 2.0, reach: float = 3.0, pca: bool = True,
                 weighting: str = "auto", factors: int = 0, template: bool = True, shape: bool = True,
                 dynamics: str = "auto", repetitions: bool = False):
        self.neighbours = positive("neighbours", neighbours, integer=True)
        if self.neighbours < 3:
            raise ValueError("neighbours must be at least 3 (a rigid frame needs three points)")
        self.power = float(power)
        self.reach = positive("reach", reach)
        self.pca = bool(pca)
        if weighting not in ("auto", "marker", "gap"):
            raise ValueError("weighting must be 'marker' (pretend-gap errors pooled over a marker's gaps), 'gap' "
                             "(each gap's own) or 'auto' (gap under heavy damage, else marker)")
        self.weighting = weighting
        if int(factors) != factors or factors < 0:
            raise ValueError("factors must be a whole number >= 0 (0: no factor model of the frames)")
        self.factors = int(factors)
        self.template = bool(template)
        self.shape = bool(shape)
        if dynamics not in ("auto", "on", "off"):
            raise ValueError("dynamics must be auto (under heavy damage: heavily_damaged), on or off")
        self.dynamics = dynamics
        # the sequences given together repeat one another (a benchmark of clips or cycles): each is
        # also filled from the others, with the predictors of `repair --cycles` (_fill_local_across)
        self.repetitions = bool(repetitions)
        self.independent_sequences = not self.repetitions

    def _fit(self, Y, rng, context):
        if context.kind != "markers" or Y.shape[2] % 3:
            # BVH joint channels have no neighbouring markers: each channel's gaps get a PCHIP
            # spline (monotone between samples, so no overshoot of an angle)
            mean = Spline(kind="pchip").fit(Y, rng, context).mean
            return Completion(mean=mean, info={"channels": "pchip spline per channel (no markers to use)"})
        mean = Y.copy()
        var = np.zeros_like(Y)
        gaps = covered = 0
        s = context.units_per_value
        Xs = [context.to_data(Y[n]) for n in range(len(Y))]
        acrosses, dynamics = self.across_sequences(Xs, context.sequence_rates) if self.repetitions else (None, None)
        for n, result in enumerate(self.fill_trials(Xs, acrosses, dynamics)):
            mean[n] = context.from_data(result.values)
            var[n] = np.where(np.isnan(result.sd), np.nan, (result.sd / s) ** 2)
            gaps, covered = gaps + result.gaps, covered + result.covered
        info = {"gaps": gaps, "covered": covered}
        if covered < gaps:
            info["unfilled"] = (f"local filled {covered} of {gaps} gaps: the others have fewer than three "
                                f"neighbours observed throughout them and no PCA neighbourhood")
        return Completion(mean=mean, variance=var, info=info)

    def _wants_dynamics(self, X: np.ndarray, heavy: bool | None = None) -> bool:
        """Whether a marker trial X [frames, 3M] gets the trial's LDS as a predictor (`heavy`:
        heavily_damaged(X), when the caller has it)."""
        if X.shape[1] % 3 or self.dynamics == "off":
            return False
        return self.dynamics == "on" or (heavily_damaged(X) if heavy is None else heavy)

    def fit_memory(self, values):
        from .lds import SHARED_MAX_STATE_DIM, chain_memory
        wanted = [v for v in values if self._wants_dynamics(v)]
        # each trial's own LDS, or (with --cycles) one shared model, larger, smoothing them one by one
        own = sum(chain_memory(len(v), v.shape[1]) for v in wanted)
        shared = max((chain_memory(len(v), v.shape[1], SHARED_MAX_STATE_DIM) for v in wanted), default=0)
        return super().fit_memory(values) + max(own, shared)

    def costly(self, values):
        # the neighbour-based fill takes seconds; under heavy damage the trial's LDS, minutes
        return any(self._wants_dynamics(v) for v in values)

    def fill_trial(self, X: np.ndarray, across: tuple[np.ndarray, np.ndarray] | None = None) -> LocalFill:
        """local_fill of one marker trial (data units) with this method's settings; `across`:
        predictions from other repetitions (see local_fill). Under heavy damage (or with
        dynamics="on") the trial's LDS is fitted first and given as the `dynamics` predictor."""
        return self.fill_trials([X], [across])[0]

    def fill_trials(self, Xs: list[np.ndarray], acrosses: list | None = None,
                    dynamics: list | None = None) -> list[LocalFill]:
        """fill_trial of each trial, their LDS fits side by side (lds.fill_trials: the same
        numbers as one by one, in fewer Python-level steps for short trials of one length).
        `dynamics`: per trial, a (predictions, checks) pair already made (shared_dynamics) to
        use instead of the trial's own LDS, or None."""
        from .lds import fill_trials as lds_fill_trials
        acrosses = acrosses or [None] * len(Xs)
        given = dynamics or [None] * len(Xs)
        heavy = [heavily_damaged(X) for X in Xs]
        wanted = [self._wants_dynamics(X, h) for X, h in zip(Xs, heavy)]
        own = [w and g is None for w, g in zip(wanted, given)]
        fits = {}
        for long in (False, True):
            mine = [k for k, X in enumerate(Xs) if own[k] and (len(X) >= LONG_DYNAMICS_FRAMES) == long]
            if mine:
                done = lds_fill_trials([Xs[k] for k in mine], max_iter=DYNAMICS_ITER[long], checks=True,
                                       refit_iter=DYNAMICS_REFIT_ITER)
                fits.update(zip(mine, done))
        out = []
        for k, (X, across, h, w, g) in enumerate(zip(Xs, acrosses, heavy, wanted, given)):
            fit = g if w else None
            if w and g is None:
                own_fit = fits[k]
                fit = (own_fit.values, own_fit.checks)
            # pooling a marker's pretend-gap errors over its gaps assumes a predictor is the same in
            # each; under heavy damage each gap has its own few neighbours seen through it, and the
            # pooled scores (mostly short gaps') flattered the rigid frames of long ones: HDM_mm, every
            # marker losing half its frames, 30.3 mm pooled against 16.0 scored gap by gap
            weighting = self.weighting if self.weighting != "auto" else "gap" if h else "marker"
            out.append(local_fill(X, self.neighbours, self.power, self.reach, self.pca, weighting,
                                  factors=self.factors, template=self.template, shape=self.shape, across=across,
                                  dynamics=fit))
        return out

    def across_sequences(self, Xs: list[np.ndarray], rates=None) -> tuple[list | None, list | None]:
        """fill_trials's `acrosses` and `dynamics` for trials that are each one repetition (as
        `repair --cycles files` has them): every trial predicted from the others
        (repetitions.predictions) and, under heavy damage, the LDS shared by each movement found
        among them (repetitions.movement_classes, shared_dynamics). `rates`: frames per second of
        each trial, or None. (None, None) for fewer than two trials."""
        from . import repetitions
        if len(Xs) < 2:
            return None, None
        spans = [[(0, len(X))] for X in Xs]
        rates = [None] * len(Xs) if rates is None else [float(r) for r in rates]
        (predicted, checks), dynamics = self.repetition_predictors(
            Xs, spans, rates, repetitions.movement_classes(Xs, spans, rates))
        return list(zip(predicted, checks)), dynamics

    def repetition_predictors(self, Xs: list[np.ndarray], spans: list, rates: list, movements: list | None):
        """The trials' cycles (`spans`) predicted from the other cycles, as (predictions, checks)
        (repetitions.predictions), and shared_dynamics: what `repair --cycles` and
        across_sequences add to fill_trials."""
        from . import repetitions
        return repetitions.predictions(Xs, spans, rates=rates), self.shared_dynamics(Xs, movements, rates)

    def shared_dynamics(self, Xs: list[np.ndarray], movements: list | None = None,
                        rates: list[float | None] | None = None) -> list:
        """Per trial, the `dynamics` pair of fill_trials from an LDS shared by the trials
        (lds.fill_shared: repetitions of a movement, whose model learns from all of them), for
        the trials that want dynamics (_wants_dynamics); None for the others, and for every
        trial when there are fewer than two (a trial alone keeps its own LDS). `movements`: a
        class per trial (a cut table's) or None; the trials of a class held by two or more get
        that class's model, continued from the model of all (fill_shared's `groups`); `rates`
        their frame rates (fill_shared's body frame is averaged over a second)."""
        from .lds import fill_shared
        wanted = [self._wants_dynamics(X) for X in Xs]
        if len(Xs) < 2 or not any(wanted):
            return [None] * len(Xs)
        fits = fill_shared(Xs, checks=True, groups=movements, rates=rates)
        return [(f.values, f.checks) if w else None for f, w in zip(fits, wanted)]


# of the marker-frames: with every marker losing a tenth of its frames (HDM_bd) the dynamics
# changed nothing (2.9 mm either way) and cost 12 times the time; from 30 % on they pay
HEAVY_MISSING = 0.2
# the EM iterations of the trial's own LDS (fill_trials): DYNAMICS_ITER[trial of LONG_DYNAMICS_FRAMES
# or more], each check's refit DYNAMICS_REFIT_ITER. On development masks with every marker damaged
# (seed 5, ratios 0.3 and 0.5) 50 and 20 iterations gave the RMSE of 100 and 30 on HDM_bd (6.3
# and 10.9 mm either way) and HDM_mm (9.0 against 9.3, 14.1 either way) at 0.6-0.7 x the time; on
# 85_02 (810 frames) the fit's 50 cost 6 % (68.4 against 64.7 mm at ratio 0.5), the refits' 20 nothing.
# `local` 13: in a long trial the fit's 20 iterations were level with its 50 on those masks (HDM_bd
# 10.8 and 6.4 mm, HDM_mm 13.8 and 8.9, against 10.9, 6.3, 14.1 and 9.0; 30 gave 10.8, 6.4, 13.9 and
# 9.0), 100 of the 130 E steps of the trial; the refits' 10 were not (11.4, 6.4, 14.9 and 8.2)
LONG_DYNAMICS_FRAMES = 1000
DYNAMICS_ITER = {False: 100, True: 20}
DYNAMICS_REFIT_ITER = 20


def heavily_damaged(X: np.ndarray) -> bool:
    """Damage the neighbour-based predictors handle poorly: fewer than three markers seen in
    every frame (PredictMissingMarkers' PCA has no intact markers to stand on, and most gaps few
    neighbours seen through them) and at least HEAVY_MISSING of the marker-frames missing, in a
    trial long enough to learn dynamics from (60 frames). Black-outs (frames where nothing is
    seen) do not count: their fill comes from the frames around them (blackouts.py, after the
    other frames' gaps are filled), so the LDS would be fitted for nothing; with a fifth of the
    frames blacked out it took 116 s a trial of HDM_bd, and the fill was the same."""
    seen = ~np.isnan(X.reshape(len(X), -1, 3)).any(axis=2)
    seen = seen[seen.any(axis=1)]
    return len(seen) >= 60 and seen.all(axis=0).sum() < 3 and (~seen).mean() >= HEAVY_MISSING


def template_fill(X: np.ndarray, marker: int, donors: list[np.ndarray], neighbours: int = 6,
                  power: float = 2.0) -> tuple[np.ndarray, np.ndarray] | None:
    """Positions [frames, 3] of a marker that trial X [frames, 3M] never observes, from other
    trials of the same marker set that do (`donors`, same marker order): the marker's mean
    coordinates in the moving frame of its most rigid neighbours, learned in the donors, placed
    on those neighbours in X. Also returns the sd [frames, 3] of the donors' coordinates about
    that mean. None when no neighbour set is observed both in X and in a donor."""
    F, C = X.shape
    M = C // 3
    P = X.reshape(F, M, 3)
    spreads = [distance_spread(D.reshape(len(D), M, 3)) for D in donors]
    spread = np.nanmin(np.stack([s[marker] for s in spreads]), axis=0)
    seen_x = ~np.isnan(P).any(axis=2)
    usable = np.isfinite(spread) & (seen_x.mean(axis=0) > 0.5)
    usable[marker] = False
    candidates = np.flatnonzero(usable)
    if candidates.size < 3:
        return None
    chosen = candidates[np.argsort(spread[candidates], kind="stable")[:neighbours]]
    weights = 1.0 / np.maximum(spread[chosen], 1e-6) ** power
    local, template = [], None
    for D in donors:
        Q = D.reshape(len(D), M, 3)
        ok = ~np.isnan(Q[:, list(chosen) + [marker]]).any(axis=(1, 2))
        if not ok.any():
            continue
        if template is None:
            template = Q[np.flatnonzero(ok)[0], chosen]
        R, c = weighted_kabsch(template, Q[ok][:, chosen], weights)
        local.append(np.einsum("tji,tj->ti", R, Q[ok, marker] - c))
    if template is None:
        return None
    local = np.concatenate(local)
    frames = np.flatnonzero(seen_x[:, chosen].all(axis=1))
    if frames.size == 0:
        return None
    R, c = weighted_kabsch(template, P[frames][:, chosen], weights)
    out = np.full((F, 3), np.nan)
    out[frames] = np.einsum("tij,j->ti", R, local.mean(axis=0)) + c
    for k in range(3):  # frames where a neighbour is missing: the line between the placed frames
        out[:, k] = np.interp(np.arange(F), frames, out[frames, k])
    spread_sd = np.full((F, 3), float(np.sqrt(np.mean(local.var(axis=0)))))
    return out, spread_sd
