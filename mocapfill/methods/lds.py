"""`lds`: a linear dynamical system fitted by EM to one trial's observed entries, its smoother
filling every gap (DynaMMo, Li, McCann, Pollard & Faloutsos, KDD 2009, without its bone
constraints).

    x_1 ~ N(m0, V0),   x_t = A x_(t-1) + N(0, Q),   y_t = C x_t + mu + N(0, diag(r))

A hidden state of K dimensions generates every coordinate (the markers' spatial correlation) and
evolves by A (their dynamics); only the observed entries of y_t enter, so no frame needs to be
complete and a frame with every marker missing (a black-out) is filled from the dynamics on both
sides. The posterior of y at a missing entry is the fill and its variance (C V_t C^T + r); the
method's fills then meet the data at both ends of each gap (meets_data: the part of a coordinate
that the K states miss changes slowly, so the residual at the gap's ends is bridged across it).

- E step: the posterior over x_1..x_T is a Gaussian chain (gaussian_chain.py): precision blocks
  J_tt = C^T diag(o_t / r) C + (V0^-1 at t = 1, else Q^-1) + (A^T Q^-1 A before T), coupling
  J_(t,t+1) = -A^T Q^-1, information h_t = C^T diag(o_t / r) (y_t - mu) (+ V0^-1 m0 at t = 1),
  o_t the observed entries of frame t. One forward elimination and one RTS pass give the means,
  covariances and lag-one covariances, and log|J|.
- The log-likelihood of the observed entries, from the same quantities:
      log p(y_o) = -1/2 sum_t [(y_o - mu_o)^T R_o^-1 (y_o - mu_o) + n_t log 2 pi + log|R_o|]
                   - 1/2 m0^T V0^-1 m0 - 1/2 log|V0| - (T-1)/2 log|Q| + 1/2 h^T J^-1 h - 1/2 log|J|
  (the integral over x of prior times likelihood in information form); EM never lowers it (a test).
- M step (Ghahramani & Hinton 1996, with missing entries per coordinate): m0, V0 from x_1; A, Q
  from the smoothed moments; each coordinate's row [c_d, mu_d] by least squares over the frames
  where it is observed, with the state's covariance, and r_d its expected residual there. Each
  is the exact maximiser given the moments (r floored at 1e-6 of the data's variance).
- A prior on each row of C, c_d ~ N(0, (r_d / lambda) I) (RIDGE, `ridge` of the method; lambda
  fixed from the PCA start): the row's M step becomes a ridge solve, so EM maximises the
  log-likelihood plus log p(C) and that sum never decreases (a MAP EM; its trace). Not in DynaMMo:
  without it a row fitted where its coordinate is seen extrapolates wildly in long gaps (RIDGE's
  comment). `fill_shared` has it too (since `local` 12: on development masks of the cut clips
  and the gait archive, every marker damaged, `repair --cycles files` 26.5 -> 25.2 mm and
  10.8 -> 10.6 mm).
- State dimension K: by default the principal components of the (linearly bridged) trial that
  reach 99.5 % of its variance, at most 32 (`state_dim` fixes it); the dynamics A are learned.
- Coordinates: by default in the body's frame (bodyframe.py: the trial's centre and heading
  removed, estimated from the observed markers, mapped back exactly), where the dynamics are
  those of the body rather than of its walk across the room; `frame="lab"` fits as recorded.
- One model for several trials (fill_shared: `local`'s dynamics predictor when `repair --cycles`
  is given two or more files): EM on all of them cut into pieces, its M step from Moments
  summed over batches of pieces.
Cost: O(T (K^3 + K^2 D)) per iteration, linear in the trial's length.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.special import ndtri  # the normal quantile, without scipy.stats' 1-2 s import

from .. import bodyframe, progress
from ..recording import gap_bridge, runs_of_true
from . import Completion, Method, gaussian_chain

LOG_2PI = np.log(2.0 * np.pi)
NOISE_FLOOR = 1e-6  # r_d >= this times the data's variance (a coordinate explained exactly: r -> 0)
MAX_CHUNKS = 32     # pieces EM learns from at once (fit_lds): beyond, the batched steps gain little
MAX_STATE_DIM = 32  # the state dimension chosen from the trial's variance (initial) is at most this
# The prior on each coordinate's row of C, c_d ~ N(0, (r_d / lambda) I), lambda = RIDGE x T x the
# initial states' mean square (initial): a ridge worth RIDGE x T frames. Unregularised, a row fitted
# on the frames where its coordinate is seen extrapolates wildly where the states go elsewhere in a
# long gap: HDM_bd, half of a fifth of the markers missing (development mask), the LFIN finger 167 mm
# off at K = 21 against 68 at K = 20, the trial 32.6 mm against 13.5. Not in DynaMMo.
RIDGE = 1e-3


@dataclasses.dataclass
class LDSParams:
    A: np.ndarray    # [K, K]
    Q: np.ndarray    # [K, K]
    C: np.ndarray    # [D, K]
    mu: np.ndarray   # [D]
    r: np.ndarray    # [D] observation noise variances
    m0: np.ndarray   # [K]
    V0: np.ndarray   # [K, K]
    # lambda of the prior on each coordinate's row of C, c_d ~ N(0, (r_d / lambda) I) (RIDGE);
    # 0: none, plain maximum likelihood
    prior: float = 0.0


@dataclasses.dataclass
class Posterior:
    mean: np.ndarray   # [T, K]
    cov: np.ndarray    # [T, K, K]
    cross: np.ndarray  # [T-1, K, K] Cov(x_t, x_(t+1))
    loglik: float      # log p(observed entries)


@dataclasses.dataclass
class MaskGroups:
    """The coordinates of Y grouped by their pattern of observed frames (a marker's X, Y and Z
    share one): the per-frame sums over observed coordinates in the E and M steps are then sums
    over the groups, three times fewer products for markers."""
    pattern: np.ndarray   # [T * B, G] 1.0 where the group's coordinates are observed
    inverse: np.ndarray   # [D] each coordinate's group
    onehot: np.ndarray    # [G, D] 1.0 where coordinate d is in group g

    @classmethod
    def of(cls, seen: np.ndarray) -> "MaskGroups":
        flat = seen.reshape(-1, seen.shape[-1])
        # np.unique(flat.T, axis=0) by the coordinates' packed bits, in its (lexicographic) order:
        # a 5000-frame trial's 123 coordinates took 0.16 s there, sorting 5000-long rows
        keys = [column.tobytes() for column in np.packbits(flat.T, axis=1)]
        group = {key: g for g, key in enumerate(sorted(set(keys)))}
        inverse = np.array([group[key] for key in keys], dtype=np.intp)
        patterns = flat.T[np.unique(inverse, return_index=True)[1]]  # a coordinate of each group
        onehot = np.zeros((len(patterns), flat.shape[1]))
        onehot[inverse, np.arange(flat.shape[1])] = 1.0
        return cls(np.ascontiguousarray(patterns.T, dtype=float), inverse, onehot)


def _inv(M: np.ndarray) -> np.ndarray:
    M = 0.5 * (M + M.T)
    return np.linalg.inv(M)


def e_step(p: LDSParams, Y: np.ndarray, seen: np.ndarray) -> Posterior:
    """The posterior over the states given the observed entries of Y [T, D] (seen: bool)."""
    return _single(e_step_batch(p, Y[:, None], seen[:, None]))


def _single(post: Posterior, b: int = 0) -> Posterior:
    """Sequence b of a batched posterior (the batch's log-likelihood kept)."""
    return Posterior(post.mean[:, b], post.cov[:, b], post.cross[:, b], post.loglik)


def e_step_batch(p: LDSParams, Y: np.ndarray, seen: np.ndarray, groups: MaskGroups | None = None) -> Posterior:
    """e_step for B independent sequences of one model, Y [T, B, D]: every array of the
    posterior gains the axis B after T, and the log-likelihood is their sum. `groups`:
    MaskGroups.of(seen), when the caller has it."""
    return e_step_models([p], [Y], [seen], [groups or MaskGroups.of(seen)])[0]


def e_step_models(models: list[LDSParams], Ys: list[np.ndarray], seens: list[np.ndarray],
                  groups: list[MaskGroups]) -> list[Posterior]:
    """e_step_batch for several models at once, each with its own sequences Y [T, B_m, D] (one
    T): their chains are smoothed in one batched pass, B_1 + B_2 + ... wide, each model's the
    same numbers as alone (every chain is computed on its own), in fewer Python-level steps."""
    parts = [_information(*args) for args in zip(models, Ys, seens, groups)]
    if len(parts) == 1:
        diag, off, rhs, _ = parts[0]
    else:  # the sequences' axis: 1 of the blocks and h, 0 of the couplings
        diag = np.concatenate([part[0] for part in parts], axis=1)
        off = np.concatenate([part[1] for part in parts], axis=0)
        rhs = np.concatenate([part[2] for part in parts], axis=1)
    mean, cov, cross, logdet = gaussian_chain.smooth(diag, off, rhs, full_cross=True)
    out, start = [], 0
    for diag, _, rhs, constant in parts:
        b = slice(start, start + diag.shape[1])
        start = b.stop
        # each model's arrays contiguous, as alone (sums over a strided view may take another order)
        m, c, x = (np.ascontiguousarray(a[:, b]) if len(parts) > 1 else a for a in (mean, cov, cross))
        loglik = constant + 0.5 * float((rhs * m).sum()) - 0.5 * float(logdet[b].sum())
        out.append(Posterior(m, c, x, float(loglik)))
    return out


def _information(p: LDSParams, Y: np.ndarray, seen: np.ndarray, groups: MaskGroups):
    """The chain of the posterior over the states of Y [T, B, D] in information form (the
    blocks J_tt, the couplings J_(t,t+1) per sequence, h_t), and the terms of the log-likelihood
    that do not need its solution."""
    T, B, D = Y.shape
    K = p.A.shape[0]
    w = seen / p.r                                            # [T, B, D] o_t / r
    resid = np.where(seen, Y - p.mu, 0.0)
    # C^T diag(o_t / r) C, summed group by group
    outer = (p.C[:, :, None] * p.C[:, None, :]).reshape(D, K * K) / p.r[:, None]
    G = (groups.pattern @ (groups.onehot @ outer)).reshape(T, B, K, K)
    b = (w * resid) @ p.C                                    # [T, B, K]
    Qi, V0i = _inv(p.Q), _inv(p.V0)
    AtQi = p.A.T @ Qi
    diag = G  # in place: one [T, B, K, K] array less to allocate each E step
    diag += Qi
    diag[0] += V0i - Qi
    diag[:-1] += AtQi @ p.A
    rhs = b.copy()
    rhs[0] += V0i @ p.m0
    n_seen = seen.sum()
    quad = float((w * resid ** 2).sum())
    log_r = float((seen * np.log(p.r)).sum())
    _, logdet_V0 = np.linalg.slogdet(p.V0)
    _, logdet_Q = np.linalg.slogdet(p.Q)
    constant = (-0.5 * (quad + n_seen * LOG_2PI + log_r) - 0.5 * B * (p.m0 @ V0i @ p.m0 + logdet_V0)
                - 0.5 * B * (T - 1) * logdet_Q)
    return diag, np.broadcast_to(-AtQi, (B, K, K)), rhs, constant


def m_step(Y: np.ndarray, seen: np.ndarray, post: Posterior, floor: float) -> LDSParams:
    """The parameters that maximise the expected complete-data log-likelihood."""
    batched = Posterior(post.mean[:, None], post.cov[:, None], post.cross[:, None], post.loglik)
    return m_step_batch(Y[:, None], seen[:, None], batched, floor)


def m_step_batch(Y: np.ndarray, seen: np.ndarray, post: Posterior, floor: float,
                 groups: MaskGroups | None = None, prior: float = 0.0) -> LDSParams:
    """m_step for B sequences of one model (Y [T, B, D], the posterior of e_step_batch): the
    sums run over every sequence's frames, and m0, V0 are those of the B first states."""
    return moments(Y, seen, post, groups).params(floor, prior)


@dataclasses.dataclass
class Moments:
    """The sums over sequences and frames of the expected statistics the M step needs. They add
    up, so sequences taken in batches (fill_shared) give the M step of all of them at once."""
    first: np.ndarray         # [K] sum over sequences of E[x_1]
    first_second: np.ndarray  # [K, K] ... of E[x_1 x_1^T]
    starts: int               # sequences
    before: np.ndarray        # [K, K] sum over t < T of E[x_t x_t^T]
    after: np.ndarray         # ... over t > 1
    lag: np.ndarray           # [K, K] sum of E[x_(t+1) x_t^T]
    steps: int                # transitions t -> t + 1
    S: np.ndarray             # [D, K+1, K+1] per coordinate, over the frames where it is observed,
    #                           sums of [[E x x^T, E x], [E x^T, 1]] (the state padded with 1)
    u: np.ndarray             # [D, K+1] sums of y_d [E x; 1] there
    yy: np.ndarray            # [D] sums of y_d^2 there
    n: np.ndarray             # [D] how many frames observe it

    def __add__(self, other: "Moments") -> "Moments":
        return Moments(**{f.name: getattr(self, f.name) + getattr(other, f.name) for f in dataclasses.fields(self)})

    def params(self, floor: float, prior: float = 0.0) -> LDSParams:
        """The parameters that maximise the expected complete-data log-likelihood plus the log
        prior of the rows of C (`prior`: its lambda, LDSParams.prior), each the exact maximiser
        given the moments; r floored at `floor`. With the prior, (c_d, mu_d, r_d) jointly: the
        ridge solve (S_d + lambda diag(1, .., 1, 0)) [c_d; mu_d] = u_d, then
        r_d = (yy_d - [c_d; mu_d] . u_d) / (n_d + K), the K from the prior's normaliser."""
        K = self.before.shape[0]
        m0 = self.first / self.starts
        V0 = _sym(self.first_second / self.starts - np.outer(m0, m0)) + 1e-9 * np.eye(K)
        A = np.linalg.solve(self.before.T, self.lag.T).T   # sum E[x_(t+1) x_t^T] (sum E[x_t x_t^T])^-1
        Q = _sym((self.after - A @ self.lag.T) / max(self.steps, 1))
        ridge = np.diag(np.r_[np.full(K, prior), 0.0]) + 1e-12 * np.eye(K + 1)
        coef = np.linalg.solve(self.S + ridge[None], self.u[..., None])[..., 0]
        r = (self.yy - (coef * self.u).sum(axis=1)) / (np.maximum(self.n, 1.0) + (K if prior > 0 else 0))
        return LDSParams(A, Q, coef[:, :K], coef[:, K], np.maximum(r, floor), m0, V0, prior)


def log_prior(p: LDSParams) -> float:
    """log p(C) under the prior of its rows, c_d ~ N(0, (r_d / lambda) I); 0 without one. EM's
    trace is the log-likelihood plus this, which then never decreases (a MAP EM)."""
    if p.prior <= 0:
        return 0.0
    K = p.C.shape[1]
    return float(np.sum(-0.5 * K * np.log(2 * np.pi * p.r / p.prior) - 0.5 * p.prior * (p.C ** 2).sum(axis=1) / p.r))


def moments(Y: np.ndarray, seen: np.ndarray, post: Posterior, groups: MaskGroups | None = None) -> Moments:
    """The M step's Moments of B sequences of one model (Y [T, B, D], the posterior of e_step_batch)."""
    T, B, D = Y.shape
    groups = groups or MaskGroups.of(seen)
    mean, cov = post.mean, post.cov
    K = mean.shape[2]
    n_rows = T * B
    flat_mean = mean.reshape(n_rows, K)
    second = mean[..., :, None] * mean[..., None, :]                     # E[x_t x_t^T], in place
    second += cov
    second = second.reshape(n_rows, K * K)
    first_second = second[:B].sum(axis=0).reshape(K, K)
    before = second[:-B].sum(axis=0).reshape(K, K)
    after = second[B:].sum(axis=0).reshape(K, K)
    # sum E[x_(t+1) x_t^T]: the lag-one covariances and the means' products (rows t + 1 and t
    # of flat_mean are B apart)
    lag = post.cross.sum(axis=(0, 1)).T + flat_mean[B:].T @ flat_mean[:-B]
    # each coordinate's sums over the frames where it is observed: per group of coordinates
    pattern_t = groups.pattern.T
    G = pattern_t.shape[0]
    S_group = np.empty((G, K + 1, K + 1))
    S_group[:, :K, :K] = (pattern_t @ second).reshape(G, K, K)
    S_group[:, :K, K] = S_group[:, K, :K] = pattern_t @ flat_mean
    S_group[:, K, K] = pattern_t.sum(axis=1)
    y0 = np.where(seen, Y, 0.0).reshape(n_rows, D)
    u = np.concatenate([y0.T @ flat_mean, y0.sum(axis=0)[:, None]], axis=1)   # [D, K+1]
    return Moments(mean[0].sum(axis=0), first_second, B, before, after, lag, B * (T - 1), S_group[groups.inverse],
                   u, (y0 ** 2).sum(axis=0), seen.reshape(n_rows, D).sum(axis=0).astype(float))


def _sym(M):
    return 0.5 * (M + M.T)


def initial(Y: np.ndarray, seen: np.ndarray, K: int | None, floor: float, ridge: float = 0.0,
            cap: int = MAX_STATE_DIM) -> LDSParams:
    """A start from the PCA of the trial with its gaps bridged by straight lines: C the leading
    axes, the states their scores, A and Q by least squares on the scores, r the residual.
    `ridge` sets the prior on the rows of C (RIDGE): lambda = ridge x T x the scores' mean square,
    fixed for the whole EM, so that the prior weighs as ridge x T frames would. K, unless given:
    the components that reach 99.5 % of the variance, at most `cap`."""
    T, D = Y.shape
    Z = bridged(Y, seen)
    mu = Z.mean(axis=0)
    U, s, Vt = np.linalg.svd(Z - mu, full_matrices=False)
    if K is None:
        share = np.cumsum(s ** 2) / max((s ** 2).sum(), 1e-300)
        K = int(min(np.searchsorted(share, 0.995) + 1, cap, D, max(T - 1, 1)))
    K = max(1, min(K, len(s)))
    C = Vt[:K].T
    x = (Z - mu) @ C
    A = np.linalg.lstsq(x[:-1], x[1:], rcond=None)[0].T if T > 1 else np.eye(K)
    step = x[1:] - x[:-1] @ A.T
    Q = _sym(np.cov(step.T).reshape(K, K)) + 1e-6 * np.eye(K) * max(np.var(x), 1e-12) if T > 2 else np.eye(K)
    r = np.maximum(np.var(Z - mu - x @ C.T, axis=0), floor)
    prior = float(ridge * T * np.mean(x ** 2)) if ridge > 0 else 0.0
    return LDSParams(A, Q, C, mu, r, x[0].copy(), _sym(np.cov(x.T).reshape(K, K)) + 1e-6 * np.eye(K), prior)


def bridged(Y: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Each coordinate's gaps bridged by straight lines (held at the ends); 0 if never seen."""
    out = np.where(seen, Y, 0.0)
    frames = np.arange(len(Y))
    for d in np.flatnonzero(~seen.all(axis=0)):
        known = seen[:, d]
        if known.any():
            out[~known, d] = np.interp(frames[~known], frames[known], Y[known, d])
    return out


def chunked(Y: np.ndarray, seen: np.ndarray, chunks: int) -> tuple[np.ndarray, np.ndarray]:
    """Y [T, D] as `chunks` consecutive pieces [T_c, chunks, D] (the last padded with unseen frames)."""
    T, D = Y.shape
    length = -(-T // chunks)
    pad = chunks * length - T
    Yp = np.concatenate([Y, np.zeros((pad, D))]).reshape(chunks, length, D).swapaxes(0, 1)
    sp = np.concatenate([seen, np.zeros((pad, D), dtype=bool)]).reshape(chunks, length, D).swapaxes(0, 1)
    return np.ascontiguousarray(Yp), np.ascontiguousarray(sp)


def fit_lds(Y: np.ndarray, seen: np.ndarray, state_dim: int | None = None, max_iter: int = 100,
            tol: float = 1e-6, chunks: int = 1, ridge: float = RIDGE) -> tuple[LDSParams, Posterior, list[float]]:
    """EM from `initial` until the objective's relative gain is below `tol`. Returns the
    parameters, the posterior of the whole trial under them, and the objective per iteration: the
    log-likelihood plus log p(C) (log_prior; `ridge` 0: the log-likelihood alone).

    With `chunks` > 1 the parameters are learned from the trial cut into that many consecutive
    pieces, taken as independent sequences of one model (EM for several sequences: the chain
    is broken at chunks - 1 of its T - 1 links): each pass over the frames is one batched pass
    over a piece's length, `chunks` times fewer Python-level steps (gaussian_chain.py). The
    objective traced, which EM never lowers, is that model's; the posterior returned is the
    whole trial's, one chain, under the learned parameters."""
    return run_em([_EMRun(Y, seen, state_dim, tol, chunks, ridge)], [max_iter])[0]


# run_em runs models side by side while their chains' blocks (frames x sequences x K^2
# numbers, several arrays of it at once) stay within this; beyond, one after another
LOCKSTEP_ELEMENTS = 4_000_000


def run_em(runs: list["_EMRun"], max_iters: list[int], finish=None) -> list:
    """The EM of each run (at most its max_iters iterations), the runs side by side: each
    iteration's E steps in one batched pass (e_step_models) while their blocks fit
    LOCKSTEP_ELEMENTS, else in turn. A short trial's E step is mostly Python-level steps, which
    the runs then share: a 222-frame gait trial's fit and its four check refits took 4.3 s one
    after another and 3.2 s so. Returns (parameters, whole-trial posterior, trace) per run, or
    what finish(index, those three) makes of them as each batch ends (so that a long trial's
    posteriors, [T, K, K] each, are not all held at once)."""
    if len({(len(f.Y), f.params.A.shape[0]) for f in runs}) > 1:
        raise ValueError("run_em: the trials must have one length and one state dimension")
    size = max((f.Yc.shape[0] * f.Yc.shape[1] * f.params.A.shape[0] ** 2 for f in runs), default=1)
    per_batch = max(1, LOCKSTEP_ELEMENTS // max(size, 1))
    for first in range(0, len(runs), per_batch):
        batch, budgets = runs[first:first + per_batch], max_iters[first:first + per_batch]
        _posteriors(batch)
        for it in range(max(budgets, default=0)):
            running = [f for f, budget in zip(batch, budgets) if not f.done and it < budget]
            if not running:
                break
            progress.step("lds EM iteration", it + 1, max(budgets))
            for f in running:
                f.params = m_step_batch(f.Yc, f.sc, f.post, f.floor, f.groups, f.params.prior)
            _posteriors(running)
        whole = e_step_models([f.params for f in batch], [f.Y[:, None] for f in batch],
                              [f.seen[:, None] for f in batch], [MaskGroups.of(f.seen[:, None]) for f in batch])
        for k, (f, post) in enumerate(zip(batch, whole), first):
            f.post = None
            f.result = (f.params, _single(post), f.trace)
            if finish is not None:
                f.result = finish(k, *f.result)
    return [f.result for f in runs]


class _EMRun:
    """One trial's EM in run_em: its data in pieces, parameters, posterior and trace."""

    def __init__(self, Y, seen, state_dim, tol, chunks, ridge=RIDGE):
        self.Y, self.seen, self.tol = Y, seen, tol
        self.floor = NOISE_FLOOR * max(float(np.var(Y[seen])) if seen.any() else 1.0, 1e-300)
        self.params = initial(Y, seen, state_dim, self.floor, ridge)
        self.Yc, self.sc = chunked(Y, seen, max(1, min(int(chunks), len(Y) // 2)))
        self.groups = MaskGroups.of(self.sc)
        self.trace, self.done, self.post, self.result = [], False, None, None

    def took(self, post: Posterior):
        self.post = post
        self.trace.append(post.loglik + log_prior(self.params))
        self.done = converged(self.trace, self.tol)


def converged(trace: list[float], tol: float) -> bool:
    """Whether EM's last step gained less than `tol` of the log-likelihood, relatively."""
    return len(trace) > 1 and abs(trace[-1] - trace[-2]) <= tol * abs(trace[-2])


def _posteriors(runs: list[_EMRun]):
    for f, post in zip(runs, e_step_models([f.params for f in runs], [f.Yc for f in runs],
                                           [f.sc for f in runs], [f.groups for f in runs])):
        f.took(post)


def predict(p: LDSParams, post: Posterior) -> tuple[np.ndarray, np.ndarray]:
    """The posterior mean [T, D] of every coordinate and its variance (C V_t C^T + r)."""
    mean = post.mean @ p.C.T + p.mu
    variance = np.empty_like(mean)
    for a in range(0, len(mean), 1000):  # c_d^T V_t c_d as products (einsum's loop took 0.7 s a call)
        block = post.cov[a:a + 1000] @ p.C.T                      # [t, K, D]
        variance[a:a + 1000] = (block * p.C.T).sum(axis=1) + p.r
    return mean, variance


@dataclasses.dataclass
class TrialFit:
    values: np.ndarray             # [T, D] the posterior mean of every coordinate, data units (NaN: never seen)
    variance: np.ndarray           # [T, D] its posterior variance
    params: LDSParams
    trace: list[float]
    checks: np.ndarray | None = None  # [T, D] cross-fitted predictions of the observed entries (fill_trial)
    sd_scale: float = 1.0             # with checks: the factor that calibrates the sd on them (fill_trial)
    blackout_sd_scale: float = 1.0    # the same in black-outs, frames where nothing is seen (_calibrate)
    blackout_shape: np.ndarray | None = None  # [T] a black-out frame's own factor on top of it (blackout_shape)

    def calibrated_variance(self, seen: np.ndarray) -> np.ndarray:
        """The variance times the squared scale: the black-out one, times the black-out's own
        factor, in frames where nothing is seen."""
        black = ~seen.any(axis=1, keepdims=True)
        shape = np.ones(len(seen)) if self.blackout_shape is None else self.blackout_shape
        return self.variance * np.where(black, self.blackout_sd_scale * shape[:, None], self.sd_scale) ** 2


def fill_trial(data: np.ndarray, state_dim: int | None = None, max_iter: int = 100, tol: float = 1e-6,
               frame: str = "body", chunk_frames: int = 240, checks: bool = False,
               meet_data: bool = False, blackout_checks: bool = False, refits: int | None = None,
               refit_iter: int | None = None, ridge: float = RIDGE) -> TrialFit:
    """The LDS of one trial [T, D] (data units, NaN where missing; markers as XYZ columns when
    `frame` is "body"), fitted by EM on its observed entries. With `checks`, every observed entry
    is also predicted with it hidden: FOLDS complementary folds (blocks of the trial's typical gap
    length, typical_gap, shifted from one marker to the next, so that at every frame a quarter of
    the markers are hidden), each predicted by parameters refitted without it (REFIT_ITER
    iterations), which is how `local` scores this predictor on its pretend gaps like the PCA's
    (local.py). With `meet_data`, every gap's fill (and every check) meets the data at both ends
    (meets_data). With `blackout_checks`, a trial with black-outs also has checks of whole frames
    (blackout_blocks), which calibrate the sd there (TrialFit.blackout_sd_scale). `refits`: how
    many of the folds are refitted (all by default); the others' entries get no check. `refit_iter`:
    the EM iterations of each refit (REFIT_ITER by default)."""
    return fill_trials([data], state_dim, max_iter, tol, frame, chunk_frames, checks, meet_data, blackout_checks,
                       refits, refit_iter, ridge)[0]


def fill_trials(datas: list[np.ndarray], state_dim: int | None = None, max_iter: int = 100, tol: float = 1e-6,
                frame: str = "body", chunk_frames: int = 240, checks: bool = False,
                meet_data: bool = False, blackout_checks: bool = False, refits: int | None = None,
                refit_iter: int | None = None, ridge: float = RIDGE) -> list[TrialFit]:
    """fill_trial of several trials, each its own model: the EMs of trials of one length (and of
    each trial's check refits) run side by side (run_em), with the same numbers as one by one.
    What gains: short trials, whose E steps are mostly Python-level steps (the 70-frame clips of
    a benchmark; a file and its --validate copy)."""
    refits = FOLDS if refits is None else refits
    if not 1 <= refits <= FOLDS:
        raise ValueError(f"refits must be 1 to {FOLDS}")
    refit_iter = REFIT_ITER if refit_iter is None else refit_iter
    if int(refit_iter) != refit_iter or refit_iter < 1:
        raise ValueError("refit_iter must be a whole number >= 1")
    refit_iter = int(refit_iter)
    prepared = [_Prepared(data, frame, chunk_frames) for data in datas]
    runs, budgets, owner = [], [], []  # owner: each run's trial
    mains = []                         # per trial: the index of its fit's run
    folds = [[] for _ in prepared]     # per trial: (index of the refit's run, the entries it hides)
    blackouts = [None] * len(prepared)  # per trial: the frames its checks hide whole (check_folds)
    for k, trial in enumerate(prepared):
        main = _EMRun(trial.Z, trial.seen, state_dim, tol, trial.chunks, ridge)
        mains.append(len(runs))
        runs.append(main), budgets.append(max_iter), owner.append(k)
        if checks:
            K = main.params.A.shape[0]
            fold, blackouts[k] = check_folds(trial.seen, blackout_checks)
            for f in range(refits):
                # parameters learned without the fold: under the full fit's own parameters the
                # hidden entries were predicted by a model that had seen them (85_02's 810
                # frames: a check RMSE of 9.9 mm against a true 83 in the real gaps)
                hide = fold == f
                kept = trial.seen & ~hide
                folds[k].append((len(runs), hide))
                runs.append(_EMRun(np.where(kept, trial.Z, 0.0), kept, K, tol, trial.chunks, ridge))
                budgets.append(refit_iter), owner.append(k)
    results = [None] * len(runs)
    shape = [(len(r.Y), r.params.A.shape[0]) for r in runs]  # run_em's chains: one length, one K
    for key in sorted(set(shape)):
        mine = [i for i, k in enumerate(shape) if k == key]

        def finish(j, params, post, trace, mine=mine):
            # each run's whole-trial posterior becomes predictions in data units as soon as it is
            # done (a long trial's posteriors are [T, K, K] each)
            return params, prepared[owner[mine[j]]].to_data(*predict(params, post)), trace
        for i, out in zip(mine, run_em([runs[i] for i in mine], [budgets[i] for i in mine], finish=finish)):
            results[i] = out
    fits = []
    for k, trial in enumerate(prepared):
        params, (values, variance), lik = results[mains[k]]
        if meet_data:
            values = meets_data(trial.data, trial.seen, values)
        fit = TrialFit(values, variance, params, lik)
        if checks:
            refits = [(hide, results[i][1]) for i, hide in folds[k]]
            if meet_data:  # each check meets the data its refit kept, as the fills meet theirs
                refits = [(hide, (meets_data(trial.data, trial.seen & ~hide, guess), var)) for hide, (guess, var) in refits]
            _calibrate(fit, trial, refits, blackouts[k])
        fits.append(fit)
    return fits


# the body frame of the shared model (fill_shared) is averaged over this many seconds of each
# trial: estimated frame by frame from damaged clips it jitters (the HDM05 cut clips, every
# marker damaged: 17 mm RMS from the complete clips' frame, median over clips), and the model
# must learn the jitter as motion. On development masks 5 and 6 of the cut clips, 1 s gave
# `repair --cycles files` 14.71 and 15.21 mm against 16.35 and 16.85 unsmoothed (an LDS alone on a
# quarter of the clips: 0.125, 0.25, 0.5 and 1 s gave 23.9, 23.0, 21.9 and 20.9 mm against 24.6,
# a constant frame per clip 21.3); the gait archive's mask 5 (100 Hz), 7.0 either way
SHARED_FRAME_SECONDS = 1.0
# the shared model (fill_shared): EM learns from pieces of SHARED_PIECE frames, at most
# SHARED_FRAMES frames of them, in SHARED_ITER iterations; a group's model (a movement class)
# continues from it for GROUP_ITER iterations on the group's pieces
SHARED_PIECE = 120
SHARED_FRAMES = 24_000
SHARED_ITER = 20
GROUP_ITER = 15
# the shared model's state dimension is at most this (initial's cap; MAX_STATE_DIM for one
# trial's): learning from thousands of frames of many trials it carries more states than one
# trial's. On development masks (seed 5, every marker losing half its frames), `local --cycles`
# on the 160 cut clips: 25.2 mm at 32, 23.0 at 48, 21.0 at 64 (and with no cap, where 99.5 % of
# the variance took 62); on the gait archive 10.6, 10.0, 10.0 and 10.3 at 96 (seed 6: 11.2,
# 10.7, 10.6). 80 states, forced: the clips 17.2 and 18.3 mm against 18.0 and 18.4 (seeds 5, 6),
# the gait archive 7.8 against 7.5 (seed 5); not kept (docs/results/repetitions-repair)
SHARED_MAX_STATE_DIM = 64


def fill_shared(datas: list[np.ndarray], state_dim: int | None = None, max_iter: int = SHARED_ITER,
                tol: float = 1e-6, frame: str = "body", checks: bool = False, meet_data: bool = False,
                blackout_checks: bool = False, groups: list | None = None, ridge: float = RIDGE,
                rates: list[float | None] | None = None) -> list[TrialFit]:
    """fill_trial for trials of one marker set that repeat one another (cut clips of movements,
    the trials of an archive): one model for all of them. Each trial in its own body frame,
    turned to face as the first's, all about one centre and in one scale; EM learns the
    parameters from the trials cut into pieces of SHARED_PIECE frames, taken as independent
    sequences of the model (at most SHARED_FRAMES frames of pieces, spread evenly over the
    trials, which bounds the time and memory of a large archive), and each trial is then
    smoothed whole under them. A clip's own LDS learns K^2 + 2 K D numbers from a few hundred
    frames, half of them missing, and overfits (the 160 HDM05 clips with every marker losing
    half its frames, a development mask: 66.8 mm, one model for all 33.3 mm).

    With `checks`, every observed entry is also predicted with it hidden: the E step of each
    check fold (check_folds) under the shared parameters, which are not refitted. fill_trial's
    refits are there because one trial's model has seen the entries it is checked on; here they
    are a small share of what the parameters were learned from.

    `groups`: a label per trial (a movement class) or None. The trials of a label held by two or
    more get their own model: EM continued from the model of all the trials for GROUP_ITER
    iterations on their pieces alone, so a class learns its own dynamics without forgetting
    what all the trials taught (the development mask of the 160 HDM05 clips, the LDS alone:
    33.3 mm with one model for all, 29.1 with each class's model fitted from scratch, and
    continued from the model of all 27.6, 26.3 and 25.7 mm after 3, 8 and 15 iterations, every
    class gaining). The other trials keep the model of all. `ridge`: the prior on the rows of C
    (RIDGE; 0: plain maximum likelihood), its lambda set from the pieces (initial). `rates`:
    each trial's frame rate (Hz), for the body frame averaged over SHARED_FRAME_SECONDS (None:
    the frame of every frame as estimated)."""
    observed = np.concatenate([d[~np.isnan(d)] for d in datas])
    unit = float(np.std(observed)) if observed.size else 1.0
    smooth = [max(1, int(round(SHARED_FRAME_SECONDS * r))) if r else 1 for r in (rates or [None] * len(datas))]
    prepared = [_Prepared(d, frame, 0, unit=unit or 1.0, smooth=k) for d, k in zip(datas, smooth)]
    if frame == "body" and all(t.body is not None for t in prepared):
        for t, body in zip(prepared, facing_one_way([t.body for t in prepared], groups)):
            t.reframe(body)
    count = sum(t.count for t in prepared)
    centre = sum(np.where(t.seen, t.X, 0.0).sum(axis=0) for t in prepared) / np.maximum(count, 1)
    spread = np.concatenate([(t.X - centre)[t.seen] for t in prepared])
    scale = float(np.std(spread)) if spread.size else 1.0
    for t in prepared:
        t.standardise(centre, scale or 1.0)
    shared, trace = _fit_pieces(_pieces(prepared), state_dim, max_iter, tol, ridge=ridge)
    models = [(shared, trace)] * len(prepared)
    labels = list(groups) if groups is not None else [None] * len(prepared)
    for label in dict.fromkeys(g for g in labels if g is not None):
        members = [k for k, g in enumerate(labels) if g == label]
        if len(members) >= 2:
            group = _fit_pieces(_pieces([prepared[k] for k in members]), state_dim, GROUP_ITER, tol, start=shared)
            for k in members:
                models[k] = group
    fits = []
    for t, (params, trace) in zip(prepared, models):
        values, variance = t.to_data(*predict(params, e_step(params, t.Z, t.seen)))
        if meet_data:
            values = meets_data(t.data, t.seen, values)
        fit = TrialFit(values, variance, params, trace)
        if checks:
            fold, blackouts = check_folds(t.seen, blackout_checks)
            hides = [fold == f for f in range(FOLDS)]
            kept = np.stack([t.seen & ~hide for hide in hides], axis=1)  # [T, FOLDS, D]
            Y = np.where(kept, t.Z[:, None], 0.0)
            # the folds' E steps as sequences of one batch while their chains fit LOCKSTEP_ELEMENTS
            # (a 230-frame gait trial's are mostly Python-level steps)
            width = max(1, LOCKSTEP_ELEMENTS // (len(t.Z) * params.A.shape[0] ** 2))
            folds = []
            for a in range(0, FOLDS, width):
                post = e_step_batch(params, Y[:, a:a + width], kept[:, a:a + width])
                for b, f in enumerate(range(a, min(a + width, FOLDS))):
                    guess, guess_var = t.to_data(*predict(params, _single(post, b)))
                    folds.append((hides[f], (meets_data(t.data, kept[:, f], guess) if meet_data else guess, guess_var)))
            _calibrate(fit, t, folds, blackouts)
        fits.append(fit)
    return fits


def facing_one_way(bodies: list["bodyframe.BodyFrame"], groups: list | None = None) -> list:
    """The trials' body frames turned to face as the first's mean shape (bodyframe.aligned), and
    the trials of each group (a movement) then to face as the group's first: fill_shared's frames.
    A trial's heading is measured from its own best-observed frame, so untreated the trials face
    any way (the cut clips of one HDM05 class: -180 to 180 degrees apart) and one model would
    learn every facing (`local` 17: the LDS alone on a development mask of the 160 clips, the
    classes given, 18.45 -> 17.15 mm, seven classes of eight gaining). Within a group like is
    compared with like: turned to face the first file, a movement unlike it stayed scattered
    (lieDownFloor clips -157 to 74 degrees apart, the others within 11; `local` 18: repairs of
    development masks 16.43 -> 16.35 and 17.04 -> 16.85 mm)."""
    frames = bodyframe.aligned(list(bodies))
    labels = list(groups) if groups is not None else [None] * len(frames)
    for label in dict.fromkeys(g for g in labels if g is not None):
        members = [k for k, g in enumerate(labels) if g == label]
        for k, body in zip(members, bodyframe.aligned([frames[k] for k in members])):
            frames[k] = body
    return frames


def _pieces(prepared: list["_Prepared"]) -> tuple[np.ndarray, np.ndarray]:
    """The trials' Z cut into pieces [SHARED_PIECE, B, D] (a trial's last piece padded with
    unseen frames), at most SHARED_FRAMES frames of them, chosen evenly along the trials."""
    starts = [(t, a) for t in prepared for a in range(0, len(t.Z), SHARED_PIECE)]
    limit = max(1, SHARED_FRAMES // SHARED_PIECE)
    if len(starts) > limit:
        starts = [starts[i] for i in np.unique(np.linspace(0, len(starts) - 1, limit).round().astype(int))]
    D = prepared[0].Z.shape[1]
    Y = np.zeros((SHARED_PIECE, len(starts), D))
    seen = np.zeros(Y.shape, bool)
    for b, (t, a) in enumerate(starts):
        n = min(SHARED_PIECE, len(t.Z) - a)
        Y[:n, b], seen[:n, b] = t.Z[a:a + n], t.seen[a:a + n]
    return Y, seen


def _fit_pieces(pieces: tuple[np.ndarray, np.ndarray], state_dim: int | None, max_iter: int,
                tol: float, start: LDSParams | None = None, ridge: float = 0.0) -> tuple[LDSParams, list[float]]:
    """EM of one model on the pieces [T, B, D] (independent sequences), from `start` or else
    from `initial` on the pieces end to end, until the log-likelihood's relative gain is below
    `tol`. The E steps run in batches of pieces whose chains fit LOCKSTEP_ELEMENTS; their
    Moments add up to the M step of all. Returns the parameters and the log-likelihood before
    each M step (EM never lowers it)."""
    Y, seen = pieces
    T, B, D = Y.shape
    floor = NOISE_FLOOR * max(float(np.var(Y[seen])) if seen.any() else 1.0, 1e-300)
    params = start if start is not None else \
        initial(Y.swapaxes(0, 1).reshape(T * B, D), seen.swapaxes(0, 1).reshape(T * B, D), state_dim, floor,
                ridge, SHARED_MAX_STATE_DIM)
    K = params.A.shape[0]
    width = max(1, LOCKSTEP_ELEMENTS // (T * K * K))
    batches = [(Y[:, a:a + width], seen[:, a:a + width], MaskGroups.of(seen[:, a:a + width]))
               for a in range(0, B, width)]
    trace = []
    for it in range(max_iter + 1):
        total, loglik = None, 0.0
        for y, s, groups in batches:
            post = e_step_batch(params, y, s, groups)
            loglik += post.loglik
            part = moments(y, s, post, groups)
            total = part if total is None else total + part
        trace.append(loglik + log_prior(params))
        if it == max_iter or converged(trace, tol):
            break
        progress.step("shared lds EM iteration", it + 1, max_iter)
        params = total.params(floor, params.prior)
    return params, trace


def chain_memory(frames: int, columns: int, state_dim: int | None = None) -> int:
    """Bytes of one trial's LDS fit at its peak: about CHAIN_ARRAYS arrays of [frames, K, K] (the E
    step's blocks, inverses, gains, covariances and lag-one covariances, the M step's moments),
    K at its largest (MAX_STATE_DIM) unless fixed: 491 MB for 5000 frames of 41 markers, whose
    fit (K = 27, without checks) peaked at 402 MB resident, the process included."""
    K = min(state_dim or MAX_STATE_DIM, columns)
    return CHAIN_ARRAYS * frames * K * K * 8


CHAIN_ARRAYS = 12


def meets_data(data: np.ndarray, seen: np.ndarray, values: np.ndarray) -> np.ndarray:
    """`values` [T, D] with each gap of `seen` (per coordinate) shifted by the model's residual
    (data - values) at the frames around it, interpolated linearly across it (held at a trial
    end), so that the fill meets the data at both ends. The rank-K reconstruction C x + mu misses
    a part of every coordinate that changes slowly (its residual is far from the white noise r of
    the model): unbridged, black-outs of under 10 frames on HDM_bd were filled 13 mm off where
    the line across them was 1.2 mm off, and every fill stepped at its ends."""
    return np.where(seen, values, values + gap_bridge(np.where(seen, data - values, np.nan)))


class _Prepared:
    """A trial as fill_trials fits it: in the body's frame (estimated on data of unit size, so
    that it scales with the data), centred and scaled; to_data maps predictions back."""

    def __init__(self, data: np.ndarray, frame: str, chunk_frames: int, unit: float | None = None, smooth: int = 1):
        T, D = data.shape
        self.data = data
        seen = ~np.isnan(data)
        self.unit = unit or (float(np.std(data[seen])) if seen.any() else 0.0) or 1.0
        self.reframe(bodyframe.estimate(data / self.unit, smooth=smooth) if frame == "body" and D % 3 == 0 else None)
        self.chunks = max(min(MAX_CHUNKS, T // chunk_frames) if chunk_frames else 1, 1)

    def reframe(self, body: "bodyframe.BodyFrame | None"):
        """The trial in the body frame `body` (None: as given), about its own centre and scale
        (fill_shared turns the trials' frames to face one way: facing_one_way)."""
        self.body = body
        self.X = body.to_body(self.data / self.unit) if body is not None else self.data / self.unit
        # turning about the vertical mixes a marker's two horizontal coordinates: one observed
        # without the other (a blank cell of a CSV export) is not observed in the body frame
        self.seen = ~np.isnan(self.X)
        self.count = self.seen.sum(axis=0)
        centre = np.where(self.seen, self.X, 0.0).sum(axis=0) / np.maximum(self.count, 1)
        self.standardise(centre, (float(np.std(self.X[self.seen])) if self.seen.any() else 0.0) or 1.0)

    def standardise(self, centre: np.ndarray, scale: float):
        """Z, the model's coordinates: X about `centre`, in units of `scale` (0 where missing)."""
        self.centre, self.scale = centre, scale
        self.Z = np.where(self.seen, (self.X - centre) / scale, 0.0)

    def to_data(self, z_mean, z_var):
        z_mean = z_mean.copy()
        z_mean[:, self.count == 0] = np.nan  # a coordinate never seen in the trial has nothing to fill from
        X_fill, X_var = z_mean * self.scale + self.centre, z_var * self.scale ** 2
        if self.body is not None:
            X_fill, X_var = self.body.to_lab(X_fill), self.body.variance_to_lab(X_var)
        return X_fill * self.unit, X_var * self.unit ** 2


def check_folds(seen: np.ndarray, blackout_checks: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """[T, D] the check fold (0..FOLDS-1) of every entry: blocks of the trial's typical gap
    length, shifted from one marker to the next (so that at every frame a quarter of the markers
    are hidden); with `blackout_checks`, the frames of blackout_blocks belong whole to their own
    fold. And [T] those frames."""
    T, D = seen.shape
    group = np.arange(D) // 3 if D % 3 == 0 else np.arange(D)
    fold = (np.arange(T)[:, None] // typical_gap(seen) + group[None, :]) % FOLDS
    blocks = blackout_blocks(seen) if blackout_checks else np.full(T, -1)
    return np.where(blocks[:, None] >= 0, blocks[:, None], fold), blocks >= 0


def _calibrate(fit: TrialFit, trial: _Prepared, folds: list, check_blackouts: np.ndarray):
    """fit.checks from the folds' refitted predictions [(hide, (guess, guess_var))], and the sd
    scales they give (check_blackouts [T]: the frames the checks hid whole)."""
    data, seen = trial.data, trial.seen
    fit.checks = np.full(data.shape, np.nan)
    for hide, (guess, _) in folds:
        fit.checks[hide & seen] = guess[hide & seen]
    z_scores, z_blackouts = check_z_scores(trial, folds, check_blackouts)
    # the model's own variance is too small where the motion is not a linear system (its
    # +-2 sd held 36-74 % of the true values on the shared trials): scaled so that the
    # checks' errors, in their own model's sd, have the SD_QUANTILE quantile of a normal's |z|
    # (docs/results/lds-calibration: the median left 85_02's +-2 sd at 82-83 %, the real gaps'
    # errors being heavier-tailed than the checks'; the 95 % quantile overshot)
    fit.sd_scale = _scale(z_scores, SD_QUANTILE)
    if not check_blackouts.any():
        fit.blackout_sd_scale = fit.sd_scale
        return
    # in a black-out the model's sd hardly depends on how far the body moves through it, while
    # its errors grow with that (on HDM_mm, development masks: error / sd from 0.05 in slow or
    # short black-outs to 6 in fast long ones; +-2 sd held 99 % of the slowest quarter's true
    # values and 77-82 % of the fastest's): the sd there gets a factor (excursion / reference)^p
    # fitted on the black-out checks (_excursion_law), frame by frame: the errors grow from the
    # black-out's ends to its middle, faster than the model's sd (HDM_mm, development masks: sd
    # 2.8 x the RMSE one to three frames from an end, 0.74 x from 16 frames on, with one factor
    # per black-out; 1.5 x and 0.96 x with one per frame; docs/results/lds-coverage)
    power, reference, check_factor = _excursion_law(trial, folds, check_blackouts)
    z_blackouts = [z / factor for z, factor in zip(z_blackouts, check_factor)]
    # ... and the scale matches the 95 % quantile of the checks' |z| so shaped to a normal's, the
    # level of the +-2 sd band itself (with the median, +-2 sd held 78-89 % of the true values),
    # below 1 too: the shape already departs from the model's own sd (held at 1 or more, HDM_bd's
    # +-2 sd held up to 99.2 % on development masks; docs/results/lds-coverage)
    fit.blackout_sd_scale = _scale(z_blackouts, BLACKOUT_QUANTILE, floor=0.0)
    fit.blackout_shape = blackout_shape(data, seen, power, reference)


def check_z_scores(trial: _Prepared, folds: list, check_blackouts: np.ndarray) -> tuple[list, list]:
    """Per fold [(hide, (guess, guess_var))], the checks' z-scores (error over the refit's own
    sd) that calibrate the sd: of the coordinates that have gaps outside the frames hidden whole
    (check_blackouts [T]), and in those frames."""
    data, seen = trial.data, trial.seen
    # the sd is for the fills, so it is calibrated on the checks of the coordinates that have
    # gaps (with a fifth of the markers damaged, all of them gave 82 % on 85_02 and 86 % on
    # HDM_bd within +-2 sd, these 93 % and 90 %: damaged markers are harder than intact ones)
    calibrated = (~seen).any(axis=0)
    in_blackout = check_blackouts[:, None]
    z_scores, z_blackouts = [], []
    for hide, (guess, guess_var) in folds:
        z = (guess - data) / np.sqrt(np.maximum(guess_var, 1e-300))
        z_scores.append(z[hide & seen & calibrated & ~in_blackout])
        z_blackouts.append(z[hide & seen & in_blackout])
    return z_scores, z_blackouts


def excursions(data: np.ndarray, runs: list[tuple[int, int]], hidden: np.ndarray) -> np.ndarray:
    """[T] per frame of each run [a, b) of frames, how far the body moves between it and the
    run's nearer end at the speed it has around the run: the frames to the nearest frame outside
    the run (1 next to an end; a run at the trial's start or end has one) times the root mean
    square frame-to-frame step of every coordinate over up to EDGE_STEPS steps on each side
    between frames outside `hidden` [T] (NaN outside the runs, or with no such step)."""
    T = len(data)
    step = np.diff(data, axis=0)  # NaN where either frame has the coordinate missing
    usable = ~hidden[:-1] & ~hidden[1:]
    out = np.full(T, np.nan)
    for a, b in runs:
        near = [i for i in (*range(a - EDGE_STEPS - 1, a - 1), *range(b, b + EDGE_STEPS)) if 0 <= i < T - 1 and usable[i]]
        steps = step[near]
        if not np.isfinite(steps).any():
            continue
        t = np.arange(a, b)
        to_start, to_stop = (t - a + 1 if a > 0 else np.inf), (b - t if b < T else np.inf)
        out[a:b] = np.minimum(to_start, to_stop) * float(np.sqrt(np.nanmean(steps ** 2)))
    return out


def _excursion_law(trial: "_Prepared", folds: list, check_blackouts: np.ndarray):
    """The power p and reference u0 of the black-out sd's factor (u / u0)^p, u a black-out
    frame's excursion (excursions), fitted on the black-out checks: least squares of log(RMS
    error / RMS sd) per check frame on log u, p within [0, MAX_EXCURSION_POWER] (0 with fewer than
    MIN_EXCURSION_BLOCKS blocks), u0 their median u. And per fold the factor of each of its
    check entries (those check_z_scores gives, in its order)."""
    data, seen = trial.data, trial.seen
    hidden = check_blackouts | ~seen.any(axis=1)
    blocks = runs_of_true(check_blackouts)
    u = excursions(data, blocks, hidden)
    ratio = np.full(len(data), np.nan)
    for a, b in blocks:
        mine = [(guess, guess_var) for hide, (guess, guess_var) in folds if hide[a].all()]
        if not mine:  # a fold not refitted (fill_trial's refits): no checks there
            continue
        (guess, guess_var), m = mine[0], seen[a:b]
        counts = m.sum(axis=1)
        err2 = np.where(m, guess[a:b] - data[a:b], 0.0) ** 2
        var = np.where(m, guess_var[a:b], 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio[a:b] = np.where(counts > 0, np.sqrt(err2.sum(axis=1) / var.sum(axis=1)), np.nan)
    ok = np.isfinite(u) & (u > 0) & np.isfinite(ratio) & (ratio > 0)
    power, reference = 0.0, float(np.median(u[ok])) if ok.any() else 1.0
    fitted_blocks = sum(bool(ok[a:b].any()) for a, b in blocks)
    if fitted_blocks >= MIN_EXCURSION_BLOCKS and np.ptp(np.log(u[ok])) > 0:
        power = float(np.clip(np.polyfit(np.log(u[ok]), np.log(ratio[ok]), 1)[0], 0.0, MAX_EXCURSION_POWER))
    frame_u = np.where(ok, u, reference)
    factors = []
    for hide, _ in folds:
        entries = hide & seen & check_blackouts[:, None]
        factors.append(np.broadcast_to((frame_u[:, None] / reference) ** power, data.shape)[entries])
    return power, reference, factors


def blackout_shape(data: np.ndarray, seen: np.ndarray, power: float, reference: float) -> np.ndarray:
    """[T] the factor (u / reference)^power of every frame of a black-out (1 elsewhere), u the
    frame's excursion (excursions; the reference where it has none)."""
    black = ~seen.any(axis=1)
    u = excursions(data, runs_of_true(black), black)
    u = np.where(np.isfinite(u) & (u > 0), u, reference)
    return np.where(black, (u / reference) ** power, 1.0)


def _scale(z_scores: list[np.ndarray], quantile: float, floor: float = 1.0) -> float:
    """The factor (at least `floor`) that brings the |z| quantile of the checks to a normal's."""
    z = np.abs(np.concatenate(z_scores))
    z = z[np.isfinite(z)]
    return max(floor, float(np.quantile(z, quantile)) / ndtri(0.5 + quantile / 2)) if z.size else 1.0


def blackout_blocks(seen: np.ndarray) -> np.ndarray:
    """[T] the check fold of each frame hidden whole, like a black-out (-1: none): when the trial
    has black-outs (frames where nothing is seen), blocks as long as their length-weighted
    BLACKOUT_CHECK_SHARE quantile, as many as cover the share of the trial they cover (at most
    BLACKOUT_SHARE), spread evenly and dealt to the FOLDS folds in turn. (Blocks of the
    black-outs' own lengths in turn, or of 0.5, 1 and 2 times the typical one, made the +-2 sd
    coverage swing more on development masks: 85_02 at 84-100 % and 87-100 %.)"""
    T = len(seen)
    black = ~seen.any(axis=1)
    out = np.full(T, -1)
    if black.sum() < 2 or black.all():
        return out
    length = typical_gap(~black[:, None], BLACKOUT_CHECK_SHARE)
    period = max(length + 1, int(round(length / min(black.mean(), BLACKOUT_SHARE))))
    for k, start in enumerate(range(period // 2, T - length + 1, period)):
        out[start:start + length] = k % FOLDS
    return out


FOLDS = 4        # each check hides a quarter of the observed entries, in gap-sized blocks
# the length-weighted quantile of the black-outs' lengths that sets their checks' length: the
# checks reach as far from a black-out's ends as its long ones do, where the excursion law would
# otherwise extrapolate (with the median, HDM_mm's +-2 sd held 89 % of the true values in its
# black-outs of 36 frames or more on development masks; docs/results/lds-calibration, part f)
BLACKOUT_CHECK_SHARE = 0.75
BLACKOUT_SHARE = 0.25    # the black-out checks hide at most this share of the frames (blackout_blocks)
SD_QUANTILE = 0.9  # the quantile of the checks' |z| that calibrates the sd outside black-outs
BLACKOUT_QUANTILE = 0.95  # the quantile of their |z| that calibrates the sd in black-outs
EDGE_STEPS = 3            # frame steps on each side of a black-out that give its speed (excursions)
MIN_EXCURSION_BLOCKS = 4  # black-out checks needed to fit the power of the excursion law
MAX_EXCURSION_POWER = 2.0
CALIBRATION_REFITS = 2    # folds refitted when the checks only calibrate the sd (LDS; all with black-outs)
LONG_TRIAL_FRAMES = 1000  # ... one in a trial of at least this many frames, whose one fold has checks enough
REFIT_ITER = 30  # EM iterations of each check's refit (the full fit's: max_iter)
# ... when the checks only calibrate the sd (LDS): on development masks 20 gave every cell's +-2 sd
# coverage within 1.1 points of 30 (docs/results/lds-calibration)
CALIBRATION_REFIT_ITER = 20


def calibration_refits(seen: np.ndarray) -> int:
    """How many check folds `--method lds` refits for a trial [T, D] (its checks only calibrate
    the sd): two folds' refits calibrate it as four did on development masks (within 0.7 points
    of +-2 sd coverage in every case), and one as two in a trial of LONG_TRIAL_FRAMES or more
    (HDM_bd and HDM_mm: within 0.9 points; 85_02, 810 frames, up to 1.6; the 200-frame fixture of
    test_lds 99.5 % against 98-99.4). Black-outs that get whole-frame checks (blackout_blocks: not
    a single black frame) keep four, those checks being few (85_02: 81.3 % within +-2 sd with
    one, 89.9 with two, 95.8 with four; docs/results/lds-calibration)."""
    if (blackout_blocks(seen) >= 0).any():
        return FOLDS
    return 1 if len(seen) >= LONG_TRIAL_FRAMES else CALIBRATION_REFITS


def typical_gap(seen: np.ndarray, share: float = 0.5) -> int:
    """The length of the gap a typical missing value lies in (the length-weighted median over
    every coordinate's gaps), at least 10 and at most 240 frames: the size of fill_trial's check
    blocks, so that the checks are as hard as the gaps (30-frame blocks flattered the dynamics on
    85_02, whose gaps run to a second)."""
    lengths = [b - a for d in range(seen.shape[1]) for a, b in runs_of_true(~seen[:, d])]
    if not lengths:
        return 30
    lengths = np.sort(lengths)
    weight = np.cumsum(lengths) / lengths.sum()
    return int(np.clip(lengths[np.searchsorted(weight, share)], 10, 240))


class LDS(Method):
    name = "lds"
    summary = ("Linear dynamical system fitted by EM to the observed entries, gaps and black-outs filled by its "
               "smoother (DynaMMo)")
    reference = "Li, McCann, Pollard & Faloutsos, KDD 2009 (DynaMMo); Ghahramani & Hinton 1996"
    # 2: the body frame estimated on data of unit size (scale-free); coordinates never seen left missing;
    # 3: EM learns from the trial cut into pieces of chunk_frames (fit_lds), about twice as fast;
    # 4: the sd calibrated on refitted checks (fill_trial; calibrate=False: the model's own);
    # 5: calibrated on the checks of the coordinates that have gaps only (the fills are unchanged);
    # 6: fills and checks meet the data at both ends of each gap (meets_data); the sd in black-outs
    # calibrated on checks of whole frames (blackout_blocks); 7: the sd calibrated on two folds'
    # refits, not four, in a trial without black-outs (the fills are unchanged); 8: each refit
    # runs CALIBRATION_REFIT_ITER = 20 EM iterations, not 30, and black-outs too short for whole-frame
    # checks no longer ask for four folds (the fills are unchanged); 9: 50 EM iterations, not 100 (on the
    # development masks of docs/results/lds-iterations the fills were as good or better in 10 of 12
    # cases, 11 % worse on HDM_bd with every marker damaged), and one fold's refit calibrates the sd
    # outside black-outs in a trial of LONG_TRIAL_FRAMES or more, not two (docs/results/lds-calibration);
    # 10: a prior on the rows of C (RIDGE, MAP EM; docs/results/lds-ridge); 11: the sd calibrated on the
    # 90 % quantile of the checks' |z| (SD_QUANTILE), not their median (the fills are unchanged);
    # 12: in a black-out the sd grows with how far the body moves through it (_excursion_law;
    # the fills are unchanged); 13: ... and with how far the body moves between the frame and the
    # black-out's nearer end (excursions per frame), its checks as long as the black-outs'
    # length-weighted 75th percentile, not their median (BLACKOUT_CHECK_SHARE; the fills are unchanged)
    version = 13
    single_trial = True
    independent_sequences = True
    has_variance = True

    def __init__(self, state_dim: int = 0, max_iter: int = 50, tol: float = 1e-6, frame: str = "body",
                 chunk_frames: int = 240, calibrate: bool = True, ridge: float = RIDGE):
        if int(state_dim) != state_dim or state_dim < 0:
            raise ValueError("state_dim must be a whole number >= 0 (0: chosen from the trial's variance)")
        if int(max_iter) != max_iter or max_iter < 1:
            raise ValueError("max_iter must be a whole number >= 1")
        if not tol > 0:
            raise ValueError("tol must be > 0")
        if frame not in ("body", "lab"):
            raise ValueError("frame must be body or lab")
        if int(chunk_frames) != chunk_frames or chunk_frames < 0:
            raise ValueError("chunk_frames must be a whole number >= 0 (0: EM on the whole trial as one chain)")
        self.state_dim, self.max_iter, self.tol, self.frame = int(state_dim), int(max_iter), float(tol), frame
        self.chunk_frames = int(chunk_frames)
        self.calibrate = bool(calibrate)
        if not ridge >= 0:
            raise ValueError("ridge must be >= 0 (0: no prior on the rows of C)")
        self.ridge = float(ridge)

    def costly(self, values):
        return True  # EM: a hundred passes over the trial

    def fit_memory(self, values):
        return super().fit_memory(values) + sum(chain_memory(len(v), v.shape[1], self.state_dim or None) for v in values)

    def for_validation(self) -> "LDS":
        # the checks calibrate the sd only (fill_trial): the fills, all that --validate scores, are
        # the same without them, at about half the time
        return LDS(self.state_dim, self.max_iter, self.tol, self.frame, self.chunk_frames, calibrate=False,
                   ridge=self.ridge)

    def _fit(self, Y, rng, context):
        N, T, D = Y.shape
        mean, var = Y.copy(), np.zeros_like(Y)
        trace, dims, iterations, scales = [], [], [], []
        markers = context.kind == "markers" and D % 3 == 0
        never = 0
        for n in range(N):
            seen = ~np.isnan(Y[n])
            if seen.all():
                continue
            if not seen.any():  # nothing to learn from in this sequence: left missing, said why
                never += D
                continue
            data = context.to_data(Y[n])
            fit = fill_trial(data, self.state_dim or None, self.max_iter, self.tol,
                             self.frame if markers else "lab", self.chunk_frames, checks=self.calibrate,
                             meet_data=True, blackout_checks=True, refits=calibration_refits(seen),
                             refit_iter=CALIBRATION_REFIT_ITER, ridge=self.ridge)
            never += int((seen.sum(axis=0) == 0).sum())
            mean[n] = context.from_data(fit.values)
            var[n] = fit.calibrated_variance(seen) / context.units_per_value ** 2
            scales.append(fit.sd_scale)
            params, lik = fit.params, fit.trace
            trace.append(lik)
            dims.append(params.A.shape[0])
            iterations.append(len(lik) - 1)
        info = {"state_dim": dims, "iterations": max(iterations, default=0),
                "converged": all(i < self.max_iter for i in iterations), "sd_scale": scales}
        if never:
            info["unfilled"] = "lds: coordinates never observed in their trial have nothing to be filled from"
        return Completion(mean=mean, variance=var, trace=trace[0] if len(trace) == 1 else [], info=info)
