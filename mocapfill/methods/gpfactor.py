"""The Multi-GPDS of thesis Chapter 6 (`mgpds`) and its GP-prior variant Multi-GP (`multigp`).

Model (eqs. 6.7-6.14): y[n,t,i] = w_n . f[t,i,:] + N(0, 1/beta); w_nj ~ N(0, 1/gamma_j) (ARD);
f_ij ~ N(phi_ij, 1/eta_j I); phi_ij = phi_j(X_j) with phi_j ~ GP(0, SE) on a latent covariate
X_j [T, Q] per factor whose dimensions have GP priors in time, compound(RBF, White, Bias)
(GPDS, eq. 6.10-6.11). Multi-GP puts the compound kernel on time directly (no X). Gamma priors
on gamma and eta, Jeffreys on beta.

Inference (6.2.3): inducing variables u_ij at Z_j (eq. 6.15-6.18); row-wise full-covariance
q(w_n) and q(f_ti) (eqs. 6.19-6.28); q(u_ij) and the phi moments (eqs. 6.29-6.35); Gamma
posteriors of the precisions (eqs. 6.36-6.42); every `n_freq` iterations at most `n_gd` L-BFGS
steps per factor on the collapsed bound (eqs. 6.43-6.45) over the kernel hyper-parameters, Z_j
and the reparametrised q(X_j) (Damianou et al. 2011, gp/latent.py), with analytic gradients.

Choices where the text is silent or garbled (each noted where it is used):
- eq. 6.31/6.32: mu_u = eta K_MM A Psi1^T mu_f (ERRATA: the eta factor).
- eq. 6.44: the psi0 and tr(K_MM^-1 Psi2) terms belong to every output dimension i, so they carry
  a factor D like ln I_ij does (the extract writes them once); eta's power in I_ij is T/2.
- The Gamma hyper-priors (a, b) are not given: a = b = 1e-3 (vague).
- The precisions get Gamma posteriors q(gamma), q(eta), q(beta) whose means are eqs. 6.36-6.38;
  the bound below uses their full expectations (digamma terms).
- Eqs. 6.29-6.35 and 6.44 are evaluated in the basis whitened by K_MM's Cholesky factor
  (`whiten`): the same quantities, but the thesis's forms (K_MM^-1 and (K_MM + eta Psi2)^-1
  apart) have no correct digit left at the factor precisions real recordings reach.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import scipy.optimize
import scipy.sparse
from scipy.special import digamma, gammaln

from ..errors import MethodError
from ..gp import kernels, latent, psi
from .. import progress
from . import Completion, Method, positive, spd
from .packed import (
    diagonal_positions,
    inner_weights,
    packed_outer,
    packed_second_moments,
    unpack,
)

JITTER = 1e-6
MAX_KMM_CONDITION = 1e10  # a hyper-parameter round leaving a K_MM worse conditioned is undone (_hyper_round)
AUTO_INDUCING_MAX, AUTO_FRAMES_PER_INDUCING = 20, 3.5  # n_inducing="auto" (_inducing_count)
LOG_BOX = 12.0  # hyper-parameters stay within e^-12..e^12 (the normalised data are O(1))
# stop="heldout" (_fit): a validation fit without a tenth of the observed (frame, marker) cells,
# held out in runs as long as the data's own gaps, stops once HELDOUT_PATIENCE iterations bring
# no better error there; the fit on all the data then runs the best count. The thesis gives no
# iteration count; the bound keeps rising long after the fills stop improving (cut clips at
# 60 %: the best fills after about 25 iterations, at 300 8 % worse for mgpds, 29 % for multigp).
HELDOUT_FRACTION, HELDOUT_PATIENCE = 0.1, 25
STOPS = ("heldout", "bound")
# init: the starting loadings and factors. "pca": the leading singular vectors of the zero-filled
# data; "random": random directions of the data's scale (docs/results/init-cuts: on a development
# mask of the cut clips both models' best fills 4 % lower, their order unchanged)
INITS = ("pca", "random")


def _unit_dims(Y, context) -> int:
    """Dimensions that go missing together: a marker's three coordinates, else one channel."""
    markers = context is None or context.kind == "markers"
    return 3 if markers and Y.shape[2] % 3 == 0 else 1


def typical_gap(missing: np.ndarray) -> int:
    """The length of the gap a typical missing value lies in (the median over missing values of
    their run's length along axis 1), at least 1; 1 when nothing is missing."""
    N, T, U = missing.shape
    runs = missing.transpose(0, 2, 1).reshape(-1, T)
    edges = np.diff(np.pad(runs, ((0, 0), (1, 1))).astype(np.int8), axis=1)
    starts, stops = np.nonzero(edges == 1), np.nonzero(edges == -1)
    lengths = stops[1] - starts[1]  # runs pair up row by row, in order
    if not len(lengths):
        return 1
    order = np.argsort(lengths, kind="stable")
    weight = np.cumsum(lengths[order])
    return max(1, int(lengths[order][np.searchsorted(weight, weight[-1] / 2)]))


def heldout_mask(Y: np.ndarray, rng: np.random.Generator, unit: int) -> np.ndarray:
    """[N, T, D] True at observed entries held out for the validation fit: about HELDOUT_FRACTION
    of the observed (frame, unit) cells, in runs of one unit (a whole marker) as long as the
    data's typical gap (at most half a sequence): held out like the gaps being filled."""
    N, T, D = Y.shape
    units = D // unit
    missing = np.isnan(Y).reshape(N, T, units, unit).any(axis=3)
    seen = ~missing
    target = int(HELDOUT_FRACTION * seen.sum())
    run = min(typical_gap(missing), max(1, T // 2))
    held = np.zeros((N, T, units), dtype=bool)
    count, rounds = 0, 0
    while count < target and rounds < 100:
        k = max(1, (target - count) // run)
        for n, u, t in zip(rng.integers(N, size=k), rng.integers(units, size=k), rng.integers(T - run + 1, size=k)):
            held[n, t:t + run, u] = True
        held &= seen
        count, rounds = int(held.sum()), rounds + 1
    return np.repeat(held[..., None], unit, axis=3).reshape(N, T, D)


# ---------------------------------------------------------------- factor priors

class GPDSPrior:
    """phi_j ~ GP(0, SE(X_j)), x_qj ~ GP(0, compound(t)): parameters packed as
    [log SE (1 + Q) | log compound (4) | Z (M Q) | mubar (T Q) | log lambda (T Q)]."""

    def __init__(self, t: np.ndarray, M: int, Q: int, F: np.ndarray, rng: np.random.Generator):
        T = len(t)
        self.t, self.M, self.Q, self.T = t, M, Q, T
        self.kt = np.log([1.0, 0.25, 1e-2, 1e-2])
        Kt = kernels.compound(t, None, self.kt)
        # latent means start as standardised time (dimension 1) plus small noise
        mu0 = np.zeros((T, Q))
        mu0[:, 0] = (t - t.mean()) / t.std()
        if Q > 1:
            mu0[:, 1:] = 0.1 * rng.normal(size=(T, Q - 1))
        self.mubar = np.linalg.solve(Kt + JITTER * np.eye(T), mu0)
        self.log_lam = np.full((T, Q), np.log(100.0))
        self.Z = np.quantile(mu0, np.linspace(0.02, 0.98, M), axis=0) + 1e-3 * rng.normal(size=(M, Q))
        var = float(np.var(F)) if np.var(F) > 0 else 1.0
        self.se = np.log(np.r_[var, np.ones(Q)])

    def pack(self):
        return np.concatenate([self.se, self.kt, self.Z.ravel(), self.mubar.ravel(), self.log_lam.ravel()])

    def bounds(self):
        """Box for L-BFGS-B: log-parameters within e^-LOG_BOX..e^LOG_BOX, locations free."""
        Q, M, T = self.Q, self.M, self.T
        box = (-LOG_BOX, LOG_BOX)
        return [box] * (1 + Q + 4) + [(None, None)] * (M * Q + T * Q) + [box] * (T * Q)

    def unpack(self, theta):
        Q, M, T = self.Q, self.M, self.T
        i = 0
        se = theta[i:i + 1 + Q]
        i += 1 + Q
        kt = theta[i:i + 4]
        i += 4
        Z = theta[i:i + M * Q].reshape(M, Q)
        i += M * Q
        mubar = theta[i:i + T * Q].reshape(T, Q)
        i += T * Q
        log_lam = theta[i:i + T * Q].reshape(T, Q)
        return se, kt, Z, mubar, log_lam

    def set(self, theta):
        self.se, self.kt, self.Z, self.mubar, self.log_lam = self.unpack(theta)

    def statistics(self, theta=None):
        se, kt, Z, mubar, log_lam = self.unpack(self.pack() if theta is None else theta)
        Kt = kernels.compound(self.t, None, kt)
        mu, S, parts = latent.posterior(Kt, mubar, log_lam)
        psi0, psi1, psi2, psi_parts = psi.psi_stats(mu, S, Z, se, with_parts=True)
        Kmm = kernels.se(Z, Z, se) + JITTER * np.eye(self.M)
        cache = (Kt, mu, S, parts, psi_parts)
        return psi0, psi1, psi2, Kmm, latent.kl(Kt, mubar, parts), cache

    def gradient(self, theta, cache, g0, G1, G2, GK):
        """Gradient of g0 psi0 + <G1, Psi1> + <G2, Psi2> + <GK, K_MM> - KL w.r.t. theta."""
        se, kt, Z, mubar, log_lam = self.unpack(theta)
        Kt, mu, S, parts, psi_parts = cache
        g_mu, g_S, g_Z, g_se = psi.psi_grads(mu, S, Z, se, g0, G1, G2, psi_parts)
        gk_se, gA, gB = kernels.se_grad(Z, Z, se, GK)
        g_se = g_se + gk_se
        g_Z = g_Z + gA + gB
        g_mubar, g_loglam, g_Kt = latent.grads(Kt, mubar, log_lam, parts, g_mu, g_S, kl_weight=-1.0)
        g_kt, _ = kernels.compound_grad(self.t, None, kt, g_Kt)
        return np.concatenate([g_se, g_kt, g_Z.ravel(), g_mubar.ravel(), g_loglam.ravel()])


class TimeGPPrior:
    """phi_j ~ GP(0, compound(t)) with inducing times Z (Multi-GP): parameters [log compound (4) | Z (M)]."""

    def __init__(self, t: np.ndarray, M: int, Q: int, F: np.ndarray, rng: np.random.Generator):
        self.t, self.M, self.T = t, M, len(t)
        var = float(np.var(F)) if np.var(F) > 0 else 1.0
        self.kt = np.log([var, 0.1, 0.05 * var, 0.01 * var])
        self.Z = np.linspace(t.min(), t.max(), M) + 1e-3 * rng.normal(size=M)

    def pack(self):
        return np.concatenate([self.kt, self.Z])

    def bounds(self):
        return [(-LOG_BOX, LOG_BOX)] * 4 + [(None, None)] * self.M

    def set(self, theta):
        self.kt, self.Z = theta[:4].copy(), theta[4:].copy()

    def statistics(self, theta=None):
        theta = self.pack() if theta is None else theta
        kt, Z = theta[:4], theta[4:]
        psi1 = kernels.compound(self.t, Z, kt)  # the white part never links t to Z
        s_rbf, _, s_white, s_bias = np.exp(kt)
        psi0 = self.T * (s_rbf + s_white + s_bias)
        Kmm = kernels.compound(Z, None, kt) + JITTER * np.eye(self.M)
        return psi0, psi1, psi1.T @ psi1, Kmm, 0.0, (psi1,)

    def gradient(self, theta, cache, g0, G1, G2, GK):
        kt, Z = theta[:4], theta[4:]
        (psi1,) = cache
        G1 = G1 + psi1 @ (G2 + G2.T)                     # Psi2 = Psi1^T Psi1
        g_kt, g_Z = kernels.compound_grad(self.t, Z, kt, G1)
        g_kt = g_kt + g0 * self.T * np.r_[np.exp(kt[0]), 0.0, np.exp(kt[2]), np.exp(kt[3])]
        gk, _ = kernels.compound_grad(Z, None, kt, GK)
        # K(Z, Z) w.r.t. Z: both arguments move (the kernel is stationary and symmetric)
        s_rbf, l = np.exp(kt[0]), np.exp(kt[1])
        d = Z[:, None] - Z[None, :]
        R = s_rbf * np.exp(-0.5 * d ** 2 / l ** 2)
        GKs = GK + GK.T
        g_Z = g_Z - (GKs * R * d).sum(axis=1) / l ** 2
        return np.concatenate([g_kt + gk, g_Z])


# ---------------------------------------------------------------- the model

def whiten(stats, strict: bool = True):
    """(L^-1, C = L^-1 Psi2 L^-T, Psi1 L^-T) where K_MM = L L^T: the whitened statistics.

    Everything the inducing outputs touch is computed in this basis. In it K_MM + eta Psi2 =
    L (I + eta C) L^T, and I + eta C has eigenvalues in [1, 1 + eta psi0]: well conditioned for
    any eta. The direct forms (K_MM^-1 and (K_MM + eta Psi2)^-1 separately, their difference in
    the gradient) lose every digit on real recordings: at eta 1e3..2e4 (HDM05, after 60
    iterations) the objective was noisy by 0.2..12 nats over steps of 1e-6 and its gradient was
    wrong by orders of magnitude, so L-BFGS line searches failed and one factor's garbage step
    (7e6 'nats' better) undid whole rounds. Not strict, K_MM gets jitter if it needs it (only a
    start can: an accepted step passed the strict Cholesky of collapsed_objective)."""
    _, psi1, psi2, Kmm = stats[:4]
    L = kernels.chol_strict(Kmm) if strict else kernels.chol(Kmm)
    L_inv = kernels.tri_inverse(L)
    C = L_inv @ psi2 @ L_inv.T
    return L_inv, 0.5 * (C + C.T), psi1 @ L_inv.T


def _whitened_precision(C, eta: float, strict: bool = True):
    """The Cholesky factor of B = I + eta C (L^-1 (K_MM + eta Psi2) L^-T, eigenvalues >= 1) and
    its inverse: eq. 6.44 and q(u) (eq. 6.30, Sigma_u = L B^-1 L^T) both start from it."""
    B = np.eye(len(C)) + eta * C
    Lb = kernels.chol_strict(B) if strict else kernels.chol(B)
    return Lb, kernels.tri_inverse(Lb)


def collapsed_objective(prior, theta, eta: float, F: np.ndarray, want_grad: bool = True):
    """Eq. 6.44 for one factor (constants in theta dropped), and its gradient.

    L = D [1/2 ln|K| - 1/2 ln|K + eta Psi2| - eta/2 psi0 + eta/2 tr(K^-1 Psi2)]
        + eta^2/2 tr(A P P^T) - KL(q(X) || p(X)),   A = (K + eta Psi2)^-1,  P = Psi1^T F,
    evaluated whitened (see `whiten`; B = I + eta C):
        = D [-1/2 ln|B| - eta/2 psi0 + eta/2 tr C] + eta^2/2 |chol(B)^-1 L^-1 P|^2 - KL.
    Raises LinAlgError where the statistics are not numerically valid (K_MM or B not positive
    definite, or tr(K^-1 Psi2) > psi0, which the Nystrom bound Q_ff <= K_ff forbids), so that a
    line search steps back instead of reading round-off as a better bound."""
    D = F.shape[1]
    stats = prior.statistics(theta)
    psi0, kl, cache = stats[0], stats[4], stats[5]
    L_inv, C, psi1w = whiten(stats)
    trace_C = np.trace(C)
    if not trace_C <= psi0 * (1 + 1e-8) + 1e-12:
        raise np.linalg.LinAlgError("tr(K^-1 Psi2) > psi0: K_MM too ill-conditioned here")
    Lb, Lb_inv = _whitened_precision(C, eta)
    Pw = psi1w.T @ F                   # L^-1 P
    R = Lb_inv @ Pw
    value = D * (-np.log(np.diag(Lb)).sum() - 0.5 * eta * psi0 + 0.5 * eta * trace_C) + 0.5 * eta ** 2 * np.sum(R * R) - kl
    if not want_grad:
        return value, None
    # with B^-1 C = C B^-1 (they commute): K^-1 - A = eta L^-T C B^-1 L^-1 and
    # K^-1 - A - eta K^-1 Psi2 K^-1 = -eta^2 L^-T C B^-1 C L^-1, free of cancellation
    B_inv = Lb_inv.T @ Lb_inv
    BiC = B_inv @ C
    BiC = 0.5 * (BiC + BiC.T)
    AP = L_inv.T @ (Lb_inv.T @ R)      # A P
    APPA = AP @ AP.T
    GK = L_inv.T @ (-0.5 * D * eta ** 2 * (C @ BiC)) @ L_inv - 0.5 * eta ** 2 * APPA
    G2 = L_inv.T @ (0.5 * D * eta ** 2 * BiC) @ L_inv - 0.5 * eta ** 3 * APPA
    G1 = eta ** 2 * F @ AP.T
    g0 = -0.5 * D * eta
    return value, prior.gradient(theta, cache, g0, G1, G2, GK)


@dataclasses.dataclass(eq=False)
class FactorState:
    """The variational state of one fit (thesis 6.2.3), shared by every model of this family.
    Shapes: N sequences, T frames, D dimensions, K factors, M inducing points; columns (t, i) of
    the T.D flattened values in frame-major order."""

    # sizes and data
    N: int = 0
    T: int = 0
    D: int = 0
    K: int = 0
    M: int = 0
    O: Any = None            # [N, T.D] 1 where observed (eq. 6.7's mask)
    Y: Any = None            # [N, T.D] observed values (normalised), 0 where missing
    nobs: float = 0.0        # number of observed values
    yy: float = 0.0          # sum of squared observed values
    t: Any = None            # [T] frame times on [0, 1], the GP's input
    # observation patterns: columns observed in the same sequences share q(f_ti)'s precision (eq. 6.27)
    pattern_first: Any = None  # [P] one column of each distinct pattern (None: every column its own)
    pattern_of: Any = None     # [T.D] the pattern of each column
    pattern_sum: Any = None    # sparse [P, T.D]: sums columns into patterns
    O_patterns: Any = None     # [N, P] the mask of each pattern
    # q(W): rows w_n ~ N(mw[n], Sw[n]) (eqs. 6.19-6.23)
    mw: Any = None           # [N, K]
    Sw: Any = None           # [N, K, K]
    logdet_w: Any = None     # [N] log|Sw[n]|
    # q(F): rows f_ti ~ N(mf, S_ti) (eqs. 6.24-6.28), S kept as variances and packed second moments
    mf: Any = None           # [T.D, K]
    var_f: Any = None        # [T.D, K] diagonal of S_ti
    F2: Any = None           # [T.D, K(K+1)/2] packed <f_ti f_ti^T> (packed.py)
    logdet_f: Any = None     # [T.D] log|S_ti|
    OW2: Any = None          # [T.D or P, K(K+1)/2] eq. 6.27's masked sum of <w_n w_n^T>, packed
    OW2_weight: Any = None   # the scale OW2 was last computed with
    weights: Any = None      # [K(K+1)/2] weights turning packed products into traces (packed.py)
    esq: float = 0.0         # <sum of squared errors over the observed values> (eq. 6.36's numerator)
    # precisions: q(gamma_j) ARD on W (eq. 6.37), q(eta_j) on F about phi (eq. 6.38), q(beta) noise (6.36)
    gamma: Any = None        # [K] <gamma>
    gamma_shape: Any = None
    gamma_rate: Any = None
    eta: Any = None          # [K] <eta>
    eta_shape: Any = None
    eta_rate: Any = None
    beta: float = 1.0        # <beta>
    beta_shape: float = 0.0
    beta_rate: float = 0.0
    # the factor priors phi_j (GPDS or GP, eqs. 6.10-6.18) and q(u_j) (eqs. 6.29-6.35)
    priors: Any = None       # [K] GPDSPrior / GPPrior: kernel, Z_j, q(X_j)
    stats: Any = None        # [K] psi statistics of each prior
    white: Any = None        # [K] each K_MM's Cholesky factor and whitened statistics (whiten)
    u_mean: Any = None       # [K] of [M, D] whitened mean of q(u_j)
    u_cov: Any = None        # [K] of [M, M] whitened covariance of q(u_j)
    u_logdet: Any = None     # [K]
    mphi: Any = None         # [T, D, K] <phi> (eq. 6.32)
    fphi: Any = None         # [K] sum_i <(f_ij - phi_ij)^T (f_ij - phi_ij)> (ERRATA, eq. 6.38)
    # SS-GP and IBP-GP (sparseloadings.py): spike-and-slab loadings
    omega: Any = None        # [N, K] q(h_nj = 1)
    m_hat: Any = None        # [N, K] slab means
    s_hat: Any = None        # [N, K] slab variances
    q0: Any = None           # [K] precision of q(w | h = 0)
    tau1: Any = None         # [K] Beta (or stick-breaking) posterior parameters of the activations
    tau2: Any = None
    updates: int = 0
    # AR1 (autoregressive.py): random-walk factors with a Normal-Gamma prior
    lam: Any = None          # [K] <lambda>, the random walk's precision
    ng_beta: Any = None
    ng_mean: Any = None
    ng_shape: Any = None
    ng_rate: Any = None
    rw_first: Any = None     # [D, K] first frame's factor means
    rw_first_var: Any = None
    rw_steps: Any = None     # [D, K] expected squared steps
    # bookkeeping
    buffers: dict = dataclasses.field(default_factory=dict)  # big outputs reused between iterations
    hyper_rounds_undone: int = 0


# the big parts of the state a hyper-parameter round leaves alone (not copied to undo one)
_UNTOUCHED_BY_HYPER = {"O", "Y", "mw", "Sw", "mf", "var_f", "F2", "OW2", "buffers", "pattern_sum", "pattern_first", "O_patterns",
                       "pattern_of", "weights", "logdet_w", "logdet_f", "priors"}


def stop_setting(value) -> str:
    if value not in STOPS:
        raise ValueError(f"stop must be one of {', '.join(STOPS)}")
    return value


def _inducing_setting(value):
    if value == "auto":
        return value
    return positive("n_inducing", value, integer=True)


class GPFactorModel(Method):
    """The shared VB skeleton; subclasses choose the factor prior."""

    prior_class = GPDSPrior
    version = 2  # 2: stop="heldout" (vbmc and ar1 inherit this number)
    has_variance = True
    init = "pca"  # the subclasses with their own __init__ (vbmc, ar1, ssgp, ibpgp) keep this start

    # latent_dim: Q of the GPDS latent space (mgpds; Multi-GP has none). Table 6.2 sets Q = 1 for
    # HDM05; Q = 2 chosen on development masks: the arm circles of HDM_bd_05-01 cut by --cycles auto
    # 22.0 mm against 23.5 at Q = 1, the cut clips level (79.2 against 79.0 mm), each fit about
    # twice as long (docs/results/hdm-bd-cycles)
    def __init__(self, n_factors: int = 64, n_inducing: int | str = "auto", latent_dim: int = 2, max_iter: int = 300,
                 tol: float = 1e-5, n_gd: int = 10, n_freq: int = 5, a: float = 1e-3, b: float = 1e-3,
                 stop: str = "heldout", init: str = "pca"):
        self.n_factors = positive("n_factors", n_factors, integer=True)
        if init not in INITS:
            raise ValueError(f"init must be one of {', '.join(INITS)}")
        self.init = init
        self.n_inducing = _inducing_setting(n_inducing)
        self.latent_dim = positive("latent_dim", latent_dim, integer=True)
        self.max_iter = positive("max_iter", max_iter, integer=True)
        self.tol = positive("tol", tol)
        self.stop = stop_setting(stop)
        if n_gd < 0 or n_freq < 1:
            raise ValueError("n_gd must be >= 0 and n_freq >= 1")
        self.n_gd, self.n_freq = int(n_gd), int(n_freq)
        self.a, self.b = positive("a", a), positive("b", b)

    # ---- set-up
    def _init(self, Y, rng):
        N, T, D = Y.shape
        K = self.n_factors
        if T < 3:
            raise MethodError(f"{self.name}: sequences of {T} frames are too short (need at least 3)")
        self._check_sizes(T)
        if K > T * D:
            raise MethodError(f"{self.name}: {K} factors for {T * D} values per sequence; use --param n_factors=N "
                              f"with N <= {T * D}")
        M = self._inducing_count(T)
        s = FactorState()
        s.N, s.T, s.D, s.K, s.M = N, T, D, K, M
        s.O = (~np.isnan(Y)).reshape(N, T * D).astype(float)
        s.Y = np.where(np.isnan(Y), 0.0, Y).reshape(N, T * D)
        s.nobs = s.O.sum()
        s.yy = float((s.Y ** 2).sum())
        s.weights = inner_weights(K)  # second moments are kept packed (packed.py)
        s.buffers = {}
        s.hyper_rounds_undone = 0
        _, first, inverse = np.unique(s.O.T, axis=0, return_index=True, return_inverse=True)
        # columns (t, i) observed in the same sequences share the masked sum of eq. 6.27 and so the
        # precision of q(f_ti): the coordinates of a marker always do
        s.pattern_first, s.pattern_of = (first, inverse.ravel()) if len(first) < T * D else (None, None)
        if s.pattern_of is not None:
            s.pattern_sum = scipy.sparse.csr_matrix((np.ones(T * D), (s.pattern_of, np.arange(T * D))),
                                                    shape=(len(first), T * D))
            s.O_patterns = np.take(s.O, first, axis=1)  # one column per distinct pattern
        if s.nobs == 0:
            raise MethodError(f"{self.name}: nothing is observed")
        if self.init == "random":
            # the thesis's "random initialisations" (6.3.1.2): orthogonal-ish random directions whose
            # product has the observed values' mean square, in place of the singular vectors
            r = min(K, N, T * D)
            U = rng.normal(size=(N, r)) / np.sqrt(N)
            Vt = rng.normal(size=(r, T * D)) / np.sqrt(T * D)
            sv = np.full(r, np.sqrt(s.yy / r))
        else:
            # PCA start on the zero-filled matrix (0 = the normalised mean)
            U, sv, Vt = np.linalg.svd(s.Y, full_matrices=False)
        r = min(K, len(sv))
        s.mw = np.zeros((N, K))
        s.mf = np.zeros((T * D, K))
        s.mw[:, :r] = U[:, :r] * np.sqrt(sv[:r])
        s.mf[:, :r] = Vt[:r].T * np.sqrt(sv[:r])
        s.mw += 0.01 * rng.normal(size=s.mw.shape)
        s.mf += 0.01 * rng.normal(size=s.mf.shape)
        s.Sw = np.tile(0.1 * np.eye(K), (N, 1, 1))
        # q(f_ti) starts with covariance 0.1 I; kept are its variances and the packed second moments
        s.var_f = np.full((T * D, K), 0.1)
        s.F2 = packed_outer(s.mf)
        s.F2[:, diagonal_positions(K)] += 0.1
        s.gamma = np.ones(K)
        s.eta = np.ones(K)
        resid = (s.Y - s.mw @ s.mf.T) * s.O
        s.beta = float(s.nobs / max((resid ** 2).sum(), 1e-12 * s.nobs)) if (resid ** 2).sum() > 0 else 1.0
        s.beta = min(s.beta, 1e4)
        s.t = np.linspace(0.0, 1.0, T)
        s.mphi = np.zeros((T, D, K))
        s.logdet_w = np.linalg.slogdet(s.Sw)[1]
        s.logdet_f = np.full(T * D, K * np.log(0.1))
        self._init_priors(s, rng)
        self._refresh(s)
        self._update_precisions(s)
        return s

    def _refresh(self, s):
        """Recompute the products the precisions and the bound read (after a W update, say)."""
        self._update_masked_w2(s)
        s.esq = self._expected_sq_error(s)
        s.fphi = self._f_minus_phi(s)

    def _inducing_count(self, T: int) -> int:
        """M, the inducing points per factor: n_inducing, or with "auto" one per 3.5 frames, at most
        20 (M << T, eq. 6.15; the thesis gives no number). Chosen by the bound, not by the RMSE: on
        70-frame HDM05 segments (35 sequences, 60 % missing, 100 iterations) M = 20 reached a
        bound 10 200 nats above M = 10 and 14 300 above M = 30, where K_MM's conditioning (SE
        kernel, points closer than its length-scale) costs more than the extra points give."""
        if not hasattr(self, "n_inducing"):
            return 0
        if self.n_inducing == "auto":
            return int(max(1, min(AUTO_INDUCING_MAX, T - 1, round(T / AUTO_FRAMES_PER_INDUCING))))
        return self.n_inducing

    def _check_sizes(self, T):
        M = self._inducing_count(T)
        if M >= T:
            raise MethodError(f"{self.name}: {M} inducing points for sequences of {T} frames; "
                              f"use --param n_inducing=N with N < {T} (or longer sequences)")

    def _init_priors(self, s, rng):
        F3 = s.mf.reshape(s.T, s.D, s.K)
        s.priors = [self.prior_class(s.t, s.M, self.latent_dim, F3[:, :, j], rng) for j in range(s.K)]
        s.stats, s.white = [None] * s.K, [None] * s.K
        for j in range(s.K):
            self._set_statistics(s, j)
        s.u_mean, s.u_cov, s.u_logdet = [None] * s.K, [None] * s.K, np.zeros(s.K)
        self._update_u(s)

    def _set_statistics(self, s, j):
        """Factor j's psi statistics and K_MM at its current parameters, and their whitened forms."""
        s.stats[j] = s.priors[j].statistics()
        s.white[j] = whiten(s.stats[j], strict=False)

    # ---- closed-form updates
    def _masked_f2(self, s):
        """Eq. 6.22's sum of <f_ti f_ti^T> over the (t, i) sequence n observes, unpacked:
        [N, Nh, Nh] (for the sparse-loading models' per-factor updates)."""
        return unpack(s.O @ s.F2, s.K)

    def _update_masked_w2(self, s, weight: float = 1.0):
        """s.OW2: eq. 6.27's sum of <w_n w_n^T> over the sequences that observe (t, i), packed,
        times `weight` (s.OW2_weight; the q(f) update folds beta in here, where it costs nothing):
        [TD, Nh(Nh+1)/2], or one row per distinct observation pattern (s.pattern_of)."""
        O = s.O if s.pattern_first is None else s.O_patterns
        W2 = packed_second_moments(s.mw, s.Sw)
        if weight != 1.0:
            W2 *= weight
        # into the same buffer every time: a fresh 100 MB result costs its page faults again
        s.OW2 = np.matmul(O.T, W2, out=spd.buffer(s.buffers, "OW2", (O.shape[1], W2.shape[1])))
        s.OW2_weight = weight

    def _masked_w2_rows(self, s):
        """s.OW2 with one row per column (t, i), still times s.OW2_weight (AR1, its one reader,
        makes it with weight 1)."""
        return s.OW2 if s.pattern_of is None else np.take(s.OW2, s.pattern_of, axis=0)

    def _update_w(self, s):
        """Eqs. 6.19-6.23: V_n = beta sum_obs <f f^T>, c_n = beta sum_obs y <f>."""
        c = s.beta * (s.Y @ s.mf)
        masked = s.O @ s.F2  # eq. 6.22 on the packed <f_ti f_ti^T>: the bounding BLAS product
        s.Sw, s.mw, s.logdet_w = spd.solve_batch(masked, c, s.K, s.beta, s.gamma)

    def _update_f(self, s):
        """Eqs. 6.24-6.28 (L_ti, z_ti for the ERRATA's L_n, z_n)."""
        K = s.K
        self._update_masked_w2(s, weight=s.beta)  # the precisions' beta sum_obs <w w^T>
        z = s.beta * (s.Y.T @ s.mw)
        rhs = s.mphi.reshape(-1, K) * s.eta[None] + z
        s.var_f, s.mf, s.logdet_f, s.F2 = spd.solve_batch(s.OW2, rhs, K, 1.0, s.eta, inverse=s.pattern_of,
                                                    buffers=s.buffers, packed_out=True)

    def _update_u(self, s):
        """Eqs. 6.29-6.35 per factor: Sigma_u = K A K, mu_u = eta K A Psi1^T mu_f (ERRATA),
        <phi> = Psi1 K^-1 mu_u; kept whitened (`whiten`): with K = L L^T and B = I + eta C,
        L^-1 Sigma_u L^-T = B^-1 (s.u_cov), L^-1 mu_u = eta B^-1 L^-1 Psi1^T mu_f (s.u_mean),
        ln|B| (s.u_logdet) and <phi> = (Psi1 L^-T) L^-1 mu_u."""
        by_factor = np.ascontiguousarray(s.mf.reshape(s.T, s.D, s.K).transpose(2, 0, 1))  # [Nh, T, D]
        mphi = np.empty_like(by_factor)
        for j in range(s.K):
            _, C, psi1w = s.white[j]
            Lb, Lb_inv = _whitened_precision(C, s.eta[j], strict=False)
            s.u_cov[j] = Lb_inv.T @ Lb_inv
            s.u_logdet[j] = 2 * np.log(np.diag(Lb)).sum()
            s.u_mean[j] = s.eta[j] * s.u_cov[j] @ (psi1w.T @ by_factor[j])  # [M, D]
            mphi[j] = psi1w @ s.u_mean[j]     # eq. 6.32
        s.mphi = np.ascontiguousarray(mphi.transpose(1, 2, 0))  # [T, D, Nh]

    def _f_minus_phi(self, s):
        """sum_i <(f_ij - phi_ij)^T (f_ij - phi_ij)> per factor (ERRATA, eq. 6.38), with the
        explicit q(u)."""
        ff = (s.mf ** 2).sum(0) + s.var_f.sum(0)
        cross = np.einsum("xk,xk->k", s.mf, s.mphi.reshape(-1, s.K))
        phiphi = np.empty(s.K)
        for j in range(s.K):
            psi0 = s.stats[j][0]
            C = s.white[j][1]
            # tr<S_j> = psi0 - tr(K^-1 Psi2) >= 0 (eq. 6.35); round-off can push it below.
            # Whitened: tr(K^-1 Psi2 K^-1 Sigma_u) = tr(C B^-1), mu_u^T K^-1 Psi2 K^-1 mu_u -> u^T C u
            trace_S = max(psi0 - np.trace(C), 0.0)
            u = s.u_mean[j]
            phiphi[j] = s.D * (trace_S + np.sum(C * s.u_cov[j])) + np.sum(u * (C @ u))
        return np.maximum(ff - 2 * cross + phiphi, 1e-12 * np.maximum(ff, 1e-300))

    def _expected_sq_error(self, s):
        """sum over observed of <(y - w^T f)^2> (eqs. 6.39-6.40), from the products already made."""
        F2 = s.F2
        if s.pattern_of is not None:
            F2 = s.pattern_sum @ F2  # summed over the columns of each pattern
        quad = np.einsum("xp,xp->p", F2, s.OW2) @ s.weights / s.OW2_weight  # sum_ti <F2_ti, sum_{n obs} W2_n>
        cross = np.vdot(s.Y @ s.mf, s.mw)  # sum_obs y <w>^T <f> (s.Y is 0 where missing)
        return float(s.yy - 2 * cross + quad)

    def _update_precisions(self, s):
        """Eqs. 6.36-6.38 as Gamma posteriors: the factor part, the loadings part, then beta."""
        self._update_eta(s)
        self._update_gamma(s)
        self._update_beta(s)

    def _update_eta(self, s):
        s.fphi = self._f_minus_phi(s)
        s.eta_shape = self.a + s.T * s.D / 2
        s.eta_rate = self.b + s.fphi / 2
        s.eta = s.eta_shape / s.eta_rate

    def _update_gamma(self, s):
        ww = (s.mw ** 2).sum(0) + np.einsum("nkk->k", s.Sw)
        s.gamma_shape = self.a + s.N / 2
        s.gamma_rate = self.b + ww / 2
        s.gamma = s.gamma_shape / s.gamma_rate

    def _update_beta(self, s):
        s.esq = self._expected_sq_error(s)
        s.beta_shape = s.nobs / 2
        s.beta_rate = max(s.esq, 1e-12 * s.nobs) / 2
        s.beta = s.beta_shape / s.beta_rate

    # ---- hyper-parameters
    def _optimise_hyper(self, s):
        # one BLAS thread: every product here is M x M or T x T; with a threaded BLAS, L-BFGS-B's
        # many tiny BLAS calls wait for busy cores (a round 2.6 times slower at the thesis's size
        # while another process ran; the same time on an idle machine)
        from threadpoolctl import threadpool_limits
        with threadpool_limits(limits=1):
            self._optimise_each_factor(s)

    def _optimise_each_factor(self, s):
        F3 = s.mf.reshape(s.T, s.D, s.K)
        for j, prior in enumerate(s.priors):
            eta = float(s.eta[j])
            F = F3[:, :, j]

            def negative(theta):
                try:
                    with np.errstate(all="ignore"):
                        value, grad = collapsed_objective(prior, theta, eta, F)
                except (np.linalg.LinAlgError, ValueError, FloatingPointError):
                    return np.inf, np.zeros_like(theta)
                if not (np.isfinite(value) and np.isfinite(grad).all()):
                    return np.inf, np.zeros_like(theta)
                return -value, -grad

            start = prior.pack()
            f0, _ = negative(start)
            result = scipy.optimize.minimize(negative, start, jac=True, method="L-BFGS-B",
                                             bounds=prior.bounds(), options={"maxiter": self.n_gd})
            if np.isfinite(result.fun) and result.fun <= f0:  # keep only an improvement of the bound
                prior.set(result.x)
                self._set_statistics(s, j)

    def _hyper_round(self, s):
        """Eqs. 6.43-6.45, then q(u) and the precisions again; the round is undone when the full
        bound came out lower. Each factor's step improves its collapsed objective, which equals
        its part of the bound only while K_MM is well conditioned: at the box's extremes (kernel
        variances of 1e5, length-scales of 1e5 on [0, 1], seen on HDM05 segments) round-off made
        a 'better' step cost the bound 6e5 nats. Returns the bound of the state it leaves."""
        before = self.bound(s)
        thetas = [prior.pack() for prior in s.priors]
        # everything the round may change: the priors (by their parameters), q(u), the precisions
        saved = {k: v.copy() if isinstance(v, (np.ndarray, list)) else v
                 for k, v in vars(s).items() if k not in _UNTOUCHED_BY_HYPER}
        self._optimise_hyper(s)
        self._update_u(s)
        self._update_precisions(s)
        after = self.bound(s)
        # ... and when a factor's K_MM came out so ill-conditioned that the bound computed there
        # means nothing: the forced extreme of test_mgpds (K_MM ~ 1e5 x ones + 1e-6 I) read as
        # higher on a Zen 5 VM with AVX-512 and was kept, after which the bound fell by 4e3 nats
        if np.isfinite(after) and after >= before - 1e-9 * abs(before) and self._well_conditioned(s):
            return after
        for prior, theta in zip(s.priors, thetas):
            prior.set(theta)
        vars(s).update(saved)
        s.hyper_rounds_undone += 1
        return before

    @staticmethod
    def _well_conditioned(s) -> bool:
        """Every factor's K_MM (the fourth of its statistics, where its prior has one) has a
        condition number within MAX_KMM_CONDITION. A fitted prior stays far inside it: with the
        jitter of 1e-6 and kernel variances near 1, cond(K_MM) <= M / 1e-6."""
        for stats in s.stats:
            Kmm = stats[3] if len(stats) > 3 else None
            if isinstance(Kmm, np.ndarray) and Kmm.ndim == 2 and Kmm.shape[0] == Kmm.shape[1] and len(Kmm) > 1:
                if not np.linalg.cond(Kmm) <= MAX_KMM_CONDITION:
                    return False
        return True

    # ---- the bound: likelihood + loadings part + factors part + beta
    def bound(self, s) -> float:
        """The variational lower bound (constants dropped)."""
        e_ln_beta = digamma(s.beta_shape) - np.log(s.beta_rate)
        value = s.nobs / 2 * e_ln_beta - s.beta * s.esq / 2
        value += self._bound_loadings(s) + self._bound_factors(s)
        # Jeffreys prior on beta (eq. 6.14) and the entropy of q(beta)
        value += -e_ln_beta + _gamma_entropy(s.beta_shape, s.beta_rate)
        return float(value)

    def _bound_loadings(self, s) -> float:
        """E ln p(W | gamma) + E ln p(gamma) + H(q(W)) + H(q(gamma)), ARD Gaussian rows (eq. 6.8)."""
        e_ln_gamma = digamma(s.gamma_shape) - np.log(s.gamma_rate)
        ww = (s.mw ** 2).sum(0) + np.einsum("nkk->k", s.Sw)
        value = np.sum(s.N / 2 * e_ln_gamma - s.gamma * ww / 2) + 0.5 * s.logdet_w.sum()
        return value + self._gamma_terms(s.gamma_shape, s.gamma_rate, s.gamma)

    def _bound_factors(self, s) -> float:
        """The factor part: f | phi (eq. 6.9), the inducing outputs q(u), KL of q(X), q(eta)."""
        e_ln_eta = digamma(s.eta_shape) - np.log(s.eta_rate)
        value = np.sum(s.T * s.D / 2 * e_ln_eta - s.eta * s.fphi / 2) + 0.5 * s.logdet_f.sum()
        for j in range(s.K):
            # KL(q(u_j) || p(u_j)) whitened: tr(K^-1 Sigma_u) = tr B^-1, ln|K| - ln|Sigma_u| = ln|B|
            value -= 0.5 * (s.D * (np.trace(s.u_cov[j]) - s.M + s.u_logdet[j]) + np.sum(s.u_mean[j] ** 2))
            value -= s.stats[j][4]  # KL(q(X_j) || p(X_j))
        return value + self._gamma_terms(s.eta_shape, s.eta_rate, s.eta)

    def _gamma_terms(self, shape, rate, mean) -> float:
        """E ln G(x | a, b) + H(G(x | shape, rate)), summed over the entries."""
        e_ln = digamma(shape) - np.log(rate)
        prior = self.a * np.log(self.b) - gammaln(self.a) + (self.a - 1) * e_ln - self.b * mean
        return float(np.sum(prior + _gamma_entropy(shape, rate)))

    # ---- fit
    def _fit(self, Y, rng, context, monitor=None):
        start = rng.integers(2 ** 63)  # the validation fit and the fit start from the same state
        iterations, heldout = self.max_iter, None
        if self.stop == "heldout":
            held = heldout_mask(Y, np.random.default_rng([start, 1]), _unit_dims(Y, context))
            if held.any():
                frames = getattr(context, "sequence_frames", None)
                weight = np.ones(len(Y)) if frames is None else np.asarray(frames, dtype=float)
                weight = np.broadcast_to(weight[:, None, None], Y.shape)[held]
                _, _, heldout, validation_stop = self._iterate(np.where(held, np.nan, Y), np.random.default_rng(start),
                                                               self.max_iter, None, (held, Y[held], weight / weight.sum()))
                iterations = int(np.argmin(heldout)) + 1
        s, trace, _, stopped = self._iterate(Y, np.random.default_rng(start), iterations, monitor)
        if heldout is not None:  # the validation fit's reason is the fit's: the count came from it
            stopped = validation_stop
        mean = (s.mw @ s.mf.T).reshape(s.N, s.T, s.D)
        W2 = packed_second_moments(s.mw, s.Sw) * s.weights
        F2 = s.F2
        variance = (W2 @ F2.T - (s.mw @ s.mf.T) ** 2 + 1.0 / s.beta).reshape(s.N, s.T, s.D)
        return Completion(mean=mean, variance=np.maximum(variance, 0.0), trace=trace,
                          info={"iterations": len(trace), "converged": stopped != "cap", "stopped": stopped,
                                "heldout_rmse": None if heldout is None else [float(v) for v in heldout],
                                "beta": s.beta,
                                "gamma": s.gamma.copy(), "loadings": s.mw.copy(),
                                "objective": "variational lower bound",
                                "hyper_rounds_undone": s.hyper_rounds_undone, "inducing_points": s.M,
                                **self._extra_info(s)})

    def _iterate(self, Y, rng, max_iter, monitor=None, heldout=None):
        """VB iterations from the starting state until the bound converges or `max_iter`; with
        `heldout` = (mask, values, weights summing to 1), also the weighted RMSE of the mean at
        those entries after every iteration (each sequence weighted by the frames it stands for),
        stopping once HELDOUT_PATIENCE iterations bring no better one. Returns (state, bound
        trace, held-out RMSE per iteration, "heldout" | "bound" | "cap")."""
        s = self._init(Y, rng)
        trace, errors = [], []
        if heldout is not None:
            mask, values, weight = heldout
            n, col = np.nonzero(mask.reshape(s.N, s.T * s.D))
        for it in range(1, max_iter + 1):
            progress.step(f"{self.name} iteration", it, max_iter)
            for step in (self._update_w, self._update_f, self._update_u, self._update_precisions):
                step(s)
                if monitor:
                    monitor(step.__name__, s)
            if self.n_gd and it % self.n_freq == 0:
                value = self._hyper_round(s)
                if monitor:
                    monitor("_optimise_hyper", s)
            else:
                value = self.bound(s)
            trace.append(value)
            if heldout is not None:
                errors.append(float(np.sqrt(weight @ (np.einsum("ik,ik->i", s.mw[n], s.mf[col]) - values) ** 2)))
                if it - (int(np.argmin(errors)) + 1) >= HELDOUT_PATIENCE:
                    return s, trace, errors, "heldout"
            if len(trace) > 1 and abs(trace[-1] - trace[-2]) <= self.tol * abs(trace[-2]):
                return s, trace, errors, "bound"
        return s, trace, errors, "cap"

    def _extra_info(self, s) -> dict:
        return {}


def _gamma_entropy(shape, rate):
    return shape - np.log(rate) + gammaln(shape) + (1 - shape) * digamma(shape)


class VBMC(GPFactorModel):
    """Variational Bayesian matrix completion (Babacan et al. 2012) on the N x (T.D) matrix: the same
    VB skeleton with spherical Gaussian priors on the rows of both factors, w_nj, f_(ti)j ~
    N(0, 1/gamma_j), one ARD precision per column shared by the two (column sparsity prunes the
    rank from the initial N_h), full-covariance row-wise posteriors."""

    name = "vbmc"
    summary = "Variational Bayesian matrix completion (Babacan et al. 2012) on N x (T.D), ARD rank from N_h"
    reference = "Babacan, Luessi, Molina & Katsaggelos, IEEE TSP 60(8), 2012"

    def __init__(self, n_factors: int = 64, max_iter: int = 200, tol: float = 1e-6, a: float = 1e-3, b: float = 1e-3,
                 stop: str = "heldout"):
        self.n_factors = positive("n_factors", n_factors, integer=True)
        self.max_iter = positive("max_iter", max_iter, integer=True)
        self.tol = positive("tol", tol)
        self.stop = stop_setting(stop)
        self.a, self.b = positive("a", a), positive("b", b)
        self.n_gd, self.n_freq = 0, 1  # nothing to learn by gradients

    def _check_sizes(self, T):
        pass

    def _init_priors(self, s, rng):
        pass  # the prior mean of every factor row is 0 (mphi stays 0)

    def _update_u(self, s):
        pass

    def _f_minus_phi(self, s):
        return (s.mf ** 2).sum(0) + s.var_f.sum(0)  # <f_j^T f_j>, eq. 6.42

    def _update_eta(self, s):
        pass  # the rows of F share the columns' precisions gamma (below)

    def _update_gamma(self, s):
        ww = (s.mw ** 2).sum(0) + np.einsum("nkk->k", s.Sw)
        s.fphi = self._f_minus_phi(s)
        s.gamma_shape = self.a + (s.N + s.T * s.D) / 2
        s.gamma_rate = self.b + (ww + s.fphi) / 2
        s.gamma = s.gamma_shape / s.gamma_rate
        s.eta = s.gamma

    def _bound_loadings(self, s) -> float:
        """W and F share the column precisions gamma: both enter here, the factor part is empty."""
        e_ln_gamma = digamma(s.gamma_shape) - np.log(s.gamma_rate)
        ww = (s.mw ** 2).sum(0) + np.einsum("nkk->k", s.Sw)
        value = np.sum((s.N + s.T * s.D) / 2 * e_ln_gamma - s.gamma * (ww + s.fphi) / 2)
        value += 0.5 * s.logdet_w.sum() + 0.5 * s.logdet_f.sum()
        return value + self._gamma_terms(s.gamma_shape, s.gamma_rate, s.gamma)

    def _bound_factors(self, s) -> float:
        return 0.0

    def _extra_info(self, s) -> dict:
        energy = (s.mw ** 2).sum(axis=0)  # a column the ARD pruned has ~0 energy
        return {"effective_rank": int((energy > 1e-6 * energy.max()).sum())}


class MultiGPDS(GPFactorModel):
    version = 7  # 2: a hyper-parameter round that lowers the bound is undone; 3: M "auto", 300 iterations;
    # 4: q(u) and eq. 6.44 whitened (whiten); 5: stop="heldout"; 6: a round that leaves a K_MM
    # conditioned worse than MAX_KMM_CONDITION is undone too (fits of the cut clips reach 7e6);
    # 7: a two-dimensional latent space by default (latent_dim 2, not Table 6.2's 1)
    name = "mgpds"
    summary = "Multi-GPDS: shared dictionary of GPDS factors, variational Bayes (thesis ch. 6)"
    reference = "thesis section 6.2"
    prior_class = GPDSPrior


class MultiGP(GPFactorModel):
    version = 6  # 2: a hyper-parameter round that lowers the bound is undone; 3: M "auto", 300 iterations;
    # 4: q(u) and eq. 6.44 whitened (whiten); 5: stop="heldout"; 6: a round that leaves a K_MM
    # conditioned worse than MAX_KMM_CONDITION is undone too (fits of the cut clips reach 7e6)
    name = "multigp"
    summary = "Multi-GP: the Multi-GPDS with plain GP priors in time on the factors"
    reference = "thesis section 6.3.1.1"
    prior_class = TimeGPPrior
