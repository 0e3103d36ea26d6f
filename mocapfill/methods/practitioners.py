"""The methods practitioners use today, as baselines: `pmm` (weighted PCA of Gløersen & Federolf
2016), `kalman` (low-dimensional Kalman smoothing of Burke & Lasenby 2016) and `spline`
(per-coordinate interpolation, the default of commercial systems).

All three are single-trial methods: `repair` gives them each file whole at its native rate. In a
benchmark they see the resampled sequences: the PCA of `pmm` and `kalman` is learned from the
complete frames of all sequences together, and `kalman` smooths each sequence on its own.
`pmm` and `kalman` work in the data's units (mm), where their published defaults are stated.
"""
from __future__ import annotations

import numpy as np
import scipy.interpolate
import scipy.linalg

from .. import progress
from ..errors import MethodError
from . import Completion, FitContext, Method, positive


class CannotFill(Exception):
    """Raised inside a method when part of the data cannot be filled; becomes info["unfilled"]."""


def _require_markers(name: str, Y: np.ndarray, context: FitContext):
    if context.kind != "markers" or Y.shape[2] % 3:
        raise MethodError(f"{name}: needs marker coordinates (C3D or CSV, X, Y, Z per marker), not BVH channels; "
                          f"use interp, spline, svt or fpc")


def leading_components(singular_values: np.ndarray, fraction: float) -> int:
    """Smallest k whose first k singular values reach `fraction` of their sum."""
    total = singular_values.sum()
    if total <= 0:
        return 1
    return int(np.searchsorted(np.cumsum(singular_values) / total, fraction - 1e-12) + 1)


def principal_axes(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right singular vectors and singular values of X [n, p] / sqrt(n - 1), via the p x p Gram
    matrix (n >> p for marker data)."""
    n, p = max(X.shape[0] - 1, 1), X.shape[1]
    # the columns that are all zero (PMM's dropped markers: under heavy damage two thirds of a
    # gait trial's 195) make zero rows and columns of the Gram matrix, whose eigenvectors are then
    # the unit vectors there (eigenvalue 0) beside those of the rest: only the rest is decomposed
    # (the 12 gait trials: 9 ms an eigh at p = 195 where about 60 columns are non-zero)
    active = np.flatnonzero((X != 0).any(axis=0))
    Xa = X[:, active]
    evals_active, V_active = np.linalg.eigh(Xa.T @ Xa / n)
    inactive = np.setdiff1d(np.arange(p), active)
    evals = np.concatenate([evals_active, np.zeros(len(inactive))])
    V = np.zeros((p, p))
    V[active, :len(active)] = V_active
    V[inactive, len(active) + np.arange(len(inactive))] = 1.0
    order = np.argsort(evals, kind="stable")[::-1]
    V = V[:, order]
    # a fixed sign per axis (its largest entry positive): eigh's signs are arbitrary, and the
    # reconstruction below is not invariant to them (a 1e-13 change of the data flipped one and
    # moved a fill by 0.4 mm)
    V = V * np.where(V[np.abs(V).argmax(axis=0), np.arange(V.shape[1])] < 0, -1.0, 1.0)
    return V, np.sqrt(np.maximum(evals[order], 0.0))


# ---------------------------------------------------------------- weighted PCA (PMM)

DISTANCES = ("observed", "octave")


def marker_distances(X: np.ndarray, markers: np.ndarray, max_frames: int = 1000,
                     distances: str = "observed") -> np.ndarray:
    """Mean Euclidean distance [len(markers), M] from each of `markers` to every marker, over up to
    `max_frames` regularly spaced frames where both are observed (inf if never together).

    `distances="octave"` averages over all the sampled frames instead, a pair counting 0 where
    either marker is missing: what the published PredictMissingMarkers computes under GNU Octave
    (its peer figures in ../shared/data/peer-masks are reproduced to 0.01 mm that way, and not
    otherwise). Under MATLAB, whose pdist2 gives NaN there and nanmean skips it, it is the mean
    over the frames where both are seen, the paper's "mean distance", and the default."""
    F = X.shape[0]
    step = max(1, int(np.ceil(F / max_frames)))
    P = X[::step].reshape(-1, X.shape[1] // 3, 3)
    d = np.linalg.norm(P[:, markers, None, :] - P[:, None, :, :], axis=3)
    seen = np.isfinite(d)
    count = seen.sum(axis=0)
    total = np.where(seen, d, 0.0).sum(axis=0)
    mean = total / (np.maximum(count, 1) if distances == "observed" else d.shape[0])
    return np.where(count > 0, mean, np.inf)


def pca_reconstruct(D: np.ndarray, distances: np.ndarray, weight_scale: float, mm_weight: float,
                    min_cum_sv: float) -> np.ndarray:
    """The reconstruction of Federolf 2013 (eq. 1) with the weights of Gløersen & Federolf 2016.

    D [frames, 3M] with NaN in its gap columns; `distances` [M] from the gapped marker(s) to each
    marker. PCA of the complete frames (normalised to unit variance, times the marker weights
    exp(-d^2 / 2 sigma^2), the gapped markers weighted `mm_weight`) and of the same frames with the
    gap columns zeroed; a frame's zeroed coordinates are projected on the second basis and mapped
    to the first through T = V^T V0. Returns D with its gap columns filled.
    """
    gap_cols = np.flatnonzero(np.isnan(D).any(axis=0))
    complete = ~np.isnan(D).any(axis=1)
    if complete.sum() < 2:
        raise CannotFill("no frame has all the markers it needs observed")
    weights = np.exp(-distances ** 2 / (2.0 * weight_scale ** 2))
    weights[np.unique(gap_cols // 3)] = mm_weight
    w = np.repeat(weights, 3)
    N = D[complete]
    N0 = N.copy()
    N0[:, gap_cols] = 0.0
    M0 = np.where(np.isnan(D), 0.0, D)
    M0[:, gap_cols] = 0.0
    mean, mean0 = N.mean(axis=0), N0.mean(axis=0)
    sd = N.std(axis=0)
    sd[sd == 0] = 1.0
    scale = w / sd
    V, sv = principal_axes((N - mean) * scale)
    V0, sv0 = principal_axes((N0 - mean0) * scale)
    k = max(leading_components(sv, min_cum_sv), leading_components(sv0, min_cum_sv))
    V, V0 = V[:, :k], V0[:, :k]
    T = V.T @ V0
    # (s0 T: the basis change written the other way, s0 T^T, was tried and is worse on the
    # realistic masks, 85_02 at ratio 0.1 with half the markers damaged 32.0 mm against 19.6;
    # the product is not invariant to the axes' signs, so principal_axes fixes them.) Only the
    # gap columns are needed (and only their weights are sure to be non-zero)
    reconstructed = ((M0 - mean0) * scale) @ V0 @ T @ V[gap_cols].T
    out = D.copy()
    out[:, gap_cols] = reconstructed / scale[gap_cols] + mean[gap_cols]
    return out


def pmm_predictions(Xc: np.ndarray, marker_gaps: np.ndarray, weight_scale=200.0, mm_weight=0.02,
                    distal_threshold=0.5, min_cum_sv=0.99, folds: np.ndarray | None = None,
                    distances: str = "observed") -> tuple[np.ndarray, list[int]]:
    """PMM's local strategy (R2) on origin-centred frames Xc [frames, 3M]: for each gapped marker,
    its reconstruction from its neighbourhood at every frame where that neighbourhood is observed
    (NaN elsewhere). Returns the predictions [frames, 3M] and the markers that could not be
    reconstructed.

    At a marker's observed frames the PCA was trained on those very frames, so the prediction
    there is in-sample and flatters the method. With `folds` (bool [frames]) every prediction is
    out-of-sample instead: the marker's frames in one fold are hidden from the PCA that predicts
    them (two fits per marker), as cross-validation needs."""
    M = Xc.shape[1] // 3
    gapped = np.flatnonzero(marker_gaps.any(axis=0))
    mean_distances = marker_distances(Xc, gapped, distances=distances)
    pred = np.full(Xc.shape, np.nan)
    failed = []
    for row, i in enumerate(gapped):
        dist = mean_distances[row]
        if not np.isfinite(np.delete(dist, i)).any():  # never seen beside another marker
            failed.append(i)
            continue
        distal = (dist > distal_threshold * np.mean(dist[np.isfinite(dist)])) & marker_gaps.any(axis=0)
        distal[i] = False
        gaps_i = marker_gaps[:, i]
        overlapping = marker_gaps[gaps_i].any(axis=0)  # other gapped markers missing when i is
        overlapping[i] = False
        if (distal | overlapping).sum() >= M - 1:  # no neighbour is seen while i is missing
            failed.append(i)
            continue
        drop = np.repeat(distal | overlapping, 3)
        reduced = Xc.copy()
        reduced[:, drop] = 0.0
        own = np.arange(3 * i, 3 * i + 3)
        rows = ~np.isnan(np.delete(reduced, own, axis=1)).any(axis=1)  # the neighbourhood is observed
        try:
            for hidden in ([None] if folds is None else [folds, ~folds]):
                fit = reduced
                if hidden is not None:  # predict this fold's frames from a PCA of the other fold's
                    fit = reduced.copy()
                    fit[np.ix_(hidden, own)] = np.nan
                filled = pca_reconstruct(fit[rows], dist, weight_scale, mm_weight, min_cum_sv)
                take = slice(None) if hidden is None else hidden[rows]  # the fitted rows this fit predicts
                pred[np.ix_(np.flatnonzero(rows)[take], own)] = filled[take][:, own]
        except CannotFill:
            pred[:, own] = np.nan
            failed.append(i)
            continue
    return pred, failed


def pmm_fill(X: np.ndarray, weight_scale=200.0, mm_weight=0.02, distal_threshold=0.5, min_cum_sv=0.99,
             strategy="local", distances="observed") -> tuple[np.ndarray, str | None]:
    """Fill X [frames, 3M] (data units). Returns the filled array (NaN where impossible) and the
    reason for what stayed unfilled, if anything did."""
    X = np.array(X, dtype=np.float64)
    F, C = X.shape
    M = C // 3
    marker_gaps = np.isnan(X).reshape(F, M, 3).any(axis=2)
    gapped = np.flatnonzero(marker_gaps.any(axis=0))
    if gapped.size == 0:
        return X, None
    # subtract the mean trajectory of the markers that are never missing (a body-fixed origin);
    # as in the published code, without such a marker there is no origin and nothing is filled
    intact = np.flatnonzero(~marker_gaps.any(axis=0))
    if intact.size == 0:
        return X, ("pmm fills nothing: every marker has a gap, so there is no complete frame and no "
                   "intact marker to define the moving origin (the method needs them)")
    origin = np.tile(X.reshape(F, M, 3)[:, intact].mean(axis=1), M)
    Xc = X - origin
    failed = []
    if strategy == "joint":  # R1: all gapped markers at once, weights from the nearest gapped marker
        try:
            nearest = marker_distances(Xc, gapped, distances=distances).min(axis=0)
            out = pca_reconstruct(Xc, nearest, weight_scale, mm_weight, min_cum_sv)
        except CannotFill:
            out, failed = Xc, list(gapped)
    else:  # R2: each gapped marker from its neighbourhood
        out, failed = pmm_predictions(Xc, marker_gaps, weight_scale, mm_weight, distal_threshold, min_cum_sv,
                                      distances=distances)
    out = np.where(np.isnan(X), out + origin, X)  # observed values exactly as given
    reason = None
    if failed:  # their gaps are still NaN in `out`
        reason = (f"pmm could not fill {len(failed)} of {gapped.size} gapped markers: no frame has every "
                  f"marker observed that their reconstruction needs")
    return out, reason


class PMM(Method):
    name = "pmm"
    summary = "Weighted-PCA reconstruction from marker intercorrelations (Gløersen & Federolf 2016, PredictMissingMarkers)"
    reference = "Gløersen & Federolf, PLoS ONE 11(3): e0152616, 2016"
    version = 2  # 2: each principal axis's sign fixed (the fill depended on eigh's arbitrary signs); fitted in mm
    single_trial = True

    def __init__(self, weight_scale: float = 200.0, mm_weight: float = 0.02, distal_threshold: float = 0.5,
                 min_cum_sv: float = 0.99, strategy: str = "local", distances: str = "observed"):
        self.weight_scale = positive("weight_scale", weight_scale)   # sigma, mm
        self.mm_weight = positive("mm_weight", mm_weight)
        self.distal_threshold = positive("distal_threshold", distal_threshold)
        if not 0 < min_cum_sv <= 1:
            raise ValueError("min_cum_sv must be in (0, 1]")
        self.min_cum_sv = float(min_cum_sv)
        if strategy not in ("local", "joint"):
            raise ValueError("strategy must be 'local' (each marker from its neighbours, R2) or 'joint' (R1)")
        self.strategy = strategy
        if distances not in DISTANCES:
            raise ValueError("distances must be 'observed' (each pair's mean over the frames where both are seen, "
                             "as in MATLAB) or 'octave' (missing frames counted as 0, as the published code runs "
                             "under GNU Octave)")
        self.distances = distances

    def _fit(self, Y, rng, context):
        _require_markers(self.name, Y, context)
        N, T, D = Y.shape
        frames = context.to_data(Y).reshape(N * T, D)  # frames of all sequences together, in data units
        filled, reason = pmm_fill(frames, self.weight_scale, self.mm_weight, self.distal_threshold,
                                  self.min_cum_sv, self.strategy, self.distances)
        info = {"strategy": self.strategy}
        if reason:
            info["unfilled"] = reason
        return Completion(mean=context.from_data(filled.reshape(N, T, D)), info=info)


# ---------------------------------------------------------------- low-dimensional Kalman smoother

MIN_COMPLETE_FRAMES = 10  # below this a PCA of the complete frames is noise, not a subspace

def kalman_subspace(frames: np.ndarray, tol: float, adjacent: np.ndarray):
    """Mean, PCA basis V [D, d] and process noise Q of Burke & Lasenby from the complete frames.

    d: the first components whose singular values reach 1 - tol of their sum. Q = V^T diag(s) V with
    s the standard deviation of each coordinate's frame-to-frame difference (the published
    choice), over pairs of consecutive frames that are both complete."""
    complete = ~np.isnan(frames).any(axis=1)
    X = frames[complete]
    if X.shape[0] < MIN_COMPLETE_FRAMES:
        raise CannotFill(f"{X.shape[0]} frames have every marker observed; the PCA subspace needs at least "
                         f"{MIN_COMPLETE_FRAMES}")
    mean = X.mean(axis=0)
    V, sv = principal_axes(X - mean)
    d = min(leading_components(sv, 1.0 - tol), X.shape[1])
    V = V[:, :d]
    pairs = complete[:-1] & complete[1:] & adjacent
    steps = np.diff(frames, axis=0)[pairs]
    if steps.shape[0] < 2:  # no two consecutive complete frames: differences of the complete frames in order
        steps = np.diff(X, axis=0)
    Q = V.T @ np.diag(steps.std(axis=0)) @ V
    return mean, V, Q


def kalman_smooth(Z: np.ndarray, mean: np.ndarray, V: np.ndarray, Q: np.ndarray, obs_noise: float,
                  initial_variance: float = 1e12):
    """RTS smoother of the random walk x_t = x_{t-1} + N(0, Q) observed through the visible
    coordinates y_t = V x_t + mean + N(0, obs_noise I). Z [T, D] with NaN. Returns the smoothed
    frames and the posterior variance of every coordinate (observation noise included)."""
    T, D = Z.shape
    d = V.shape[1]
    seen = ~np.isnan(Z)
    resid = np.where(seen, Z - mean, 0.0)
    G = np.einsum("tc,ci,cj->tij", seen.astype(float), V, V) / obs_noise   # V^T diag(o_t) V / r
    b = resid @ V / obs_noise                                               # V^T diag(o_t) (z_t - m) / r
    x_f = np.zeros((T, d))
    P_f = np.zeros((T, d, d))
    P_p = np.zeros((T, d, d))
    x, P = np.zeros(d), initial_variance * np.eye(d)  # the published vague start: 1e12
    for t in range(T):
        if t % 256 == 0:
            progress.step("kalman filter frame", t, T)
        P_pred = P + Q if t else P
        P_p[t] = P_pred
        info = np.linalg.inv(P_pred) + G[t]  # information-form update: no D x D inverse per frame
        P = np.linalg.inv(info)
        P = 0.5 * (P + P.T)
        x = P @ (np.linalg.solve(P_pred, x) + b[t])
        x_f[t], P_f[t] = x, P
    x_s, P_s = x_f.copy(), P_f.copy()
    for t in range(T - 2, -1, -1):
        J = scipy.linalg.solve(P_p[t + 1], P_f[t], assume_a="pos").T  # P_f[t] P_p[t+1]^-1
        x_s[t] = x_f[t] + J @ (x_s[t + 1] - x_f[t])
        P_s[t] = P_f[t] + J @ (P_s[t + 1] - P_p[t + 1]) @ J.T
    frames = x_s @ V.T + mean
    variance = np.einsum("ci,tij,cj->tc", V, P_s, V) + obs_noise
    return frames, variance


class Kalman(Method):
    name = "kalman"
    summary = "Low-dimensional Kalman smoothing in a PCA subspace of complete frames (Burke & Lasenby 2016)"
    reference = "Burke & Lasenby, J. Biomech. 49(9), 2016"
    single_trial = True
    has_variance = True

    def __init__(self, tol: float = 0.0025, obs_noise: float = 1e-3):
        if not 0 < tol < 1:
            raise ValueError("tol must be in (0, 1)")
        self.tol = float(tol)
        self.obs_noise = positive("obs_noise", obs_noise)  # mm^2

    def _fit(self, Y, rng, context):
        _require_markers(self.name, Y, context)
        N, T, D = Y.shape
        s = context.units_per_value
        data = context.to_data(Y)
        frames = data.reshape(N * T, D)
        adjacent = (np.arange(N * T - 1) % T) != T - 1  # consecutive frames of one sequence
        try:
            mean, V, Q = kalman_subspace(frames, self.tol, adjacent)
        except CannotFill as exc:
            return Completion(mean=Y.copy(), info={"unfilled": f"kalman: {exc}"})
        out = np.empty_like(Y)
        var = np.empty_like(Y)
        for n in range(N):
            if not np.isnan(Y[n]).any():
                out[n], var[n] = Y[n], 0.0
                continue
            smooth, v = kalman_smooth(data[n], mean, V, Q, self.obs_noise)
            out[n], var[n] = context.from_data(smooth), v / s ** 2
        return Completion(mean=out, variance=var, info={"subspace": V.shape[1]})


# ---------------------------------------------------------------- splines

def spline_fill(columns: np.ndarray, kind: str = "cubic") -> np.ndarray:
    """Interpolate the NaN of a time series [T] (or of columns [T, k] that share their gaps) with
    a cubic (or PCHIP) spline through the observed values, extrapolating linearly with the end
    slopes. No observed value: 0 (the normalised mean); one: that value."""
    vector = columns.ndim == 1
    Z = columns[:, None] if vector else columns
    missing = np.isnan(Z).any(axis=1)
    seen = np.flatnonzero(~missing)
    out = Z.copy()
    if seen.size == 0:
        out[:] = 0.0
    elif seen.size == 1:
        out[:] = Z[seen[0]]
    else:
        t = np.arange(Z.shape[0], dtype=float)
        make = scipy.interpolate.PchipInterpolator if kind == "pchip" else scipy.interpolate.CubicSpline
        f = make(seen, Z[seen], axis=0, extrapolate=False)
        inside = missing & (t > seen[0]) & (t < seen[-1])
        out[inside] = f(t[inside])
        slope = f.derivative()
        before, after = missing & (t < seen[0]), missing & (t > seen[-1])
        out[before] = Z[seen[0]] + slope(seen[0]) * (t[before] - seen[0])[:, None]
        out[after] = Z[seen[-1]] + slope(seen[-1]) * (t[after] - seen[-1])[:, None]
    return out[:, 0] if vector else out


class Spline(Method):
    name = "spline"
    summary = "Per-coordinate cubic (or PCHIP) spline across each gap, linear extrapolation at the ends"
    reference = "the gap fill of commercial capture software"
    single_trial = True
    independent_sequences = True  # (affine in the data: normalising commutes with it)

    def __init__(self, kind: str = "cubic"):
        if kind not in ("cubic", "pchip"):
            raise ValueError("kind must be 'cubic' or 'pchip'")
        self.kind = kind

    def _fit(self, Y, rng, context):
        out = Y.copy()
        for n in np.flatnonzero(np.isnan(Y).any(axis=(1, 2))):
            missing = np.isnan(Y[n])
            cols = np.flatnonzero(missing.any(axis=0))
            # columns with the same gaps (a marker's X, Y, Z) share one vector-valued spline
            patterns, group = np.unique(missing[:, cols].T, axis=0, return_inverse=True)
            for g in range(len(patterns)):
                members = cols[group.ravel() == g]
                out[n][:, members] = spline_fill(Y[n][:, members], self.kind)
        return Completion(mean=out, info={"kind": self.kind})
