"""Bayesian tensor completion by Gibbs sampling (thesis section 7.3, Appendices C and D):
`bcd-lds`, `bcd-ar1` and `pcd-ar1`.

The data are the tensor Y [N sequences, T times, D dimensions] with a canonical (CP)
decomposition, eq. 7.1: y_nti ~ N(sum_j w_nj g_ij z_tj, 1/beta_n).
- `bcd-lds` (eqs. 7.2-7.14): Normal-Wishart hyper-priors on the rows w_n and g_i, and a linear
  dynamical system on the temporal loadings: z_t ~ N(C x_t, Lambda_z^-1), x_1 ~ N(mu_x, Lambda_x^-1),
  x_t ~ N(A x_(t-1), Lambda_x^-1); matrix-normal priors on C and A with Wishart precisions;
  one noise precision per sequence.
- `bcd-ar1`: Xiong et al. 2010's Bayesian probabilistic tensor factorisation: the same
  Normal-Wishart rows and z_1 ~ N(mu_z, Lambda_z^-1), z_t ~ N(z_(t-1), Lambda_z^-1) with a
  Normal-Wishart prior on (mu_z, Lambda_z) (the LDS with A = I and no separate state); one shared
  noise precision, as in the paper.
- `pcd-ar1`: the same with spherical Gaussian priors, w_n ~ N(0, I/lambda_w), g_i ~ N(0, I/lambda_g),
  z_t ~ N(z_(t-1), I/lambda_z), whose precisions are point estimates (set to their conditional
  maximum-likelihood values after every sweep, a Monte Carlo EM step): probabilistic, not fully
  Bayesian (Appendix C).

Conditionals (Appendix D), every one vectorised: all w_n (D.1-D.5), all g_i (D.16-D.20) and, for
the LDS, all z_t (D.6-D.10) are batched Gaussian draws from their precisions; the Gram sums
sum_obs beta (u o v)(u o v)^T come from two BLAS products (`_sample_loadings`). The chains x_1..x_T
(LDS) and z_1..z_T (AR1) are drawn jointly by forward-filtering backward-sampling
(gaussian_chain.sample): the single-site conditionals of D.1.3 move one step at a time against
strongly correlated neighbours and mix slowly (ERRATA).
Fixes to the extracted Appendix D, derived from the model and checked by tests:
- D.23 and D.29: sum_t z_t x_t is the outer product z_t x_t^T (M_C is N_h x N_x).
- D.25 and D.33: M_C^T K_C M_C does not have matching shapes; the term is M_C K_C M_C^T
  (likewise M_A K_A M_A^T and M~ K~ M~^T), the residual sum of squares of a matrix-normal
  regression.
- D.26-D.27 repeat C's symbols for A (ERRATA): A ~ MN(M~_A, Lambda_x^-1, K~_A),
  mu_x ~ N(rho~_0, (beta~_0 Lambda_x)^-1), Lambda_x ~ W(W~_0, nu~_0) with D.28-D.34.
- D.1.5 defers to Xiong et al.: (mu, Lambda) | rows is Normal-Wishart with beta* = beta_0 + n,
  nu* = nu_0 + n, mu* = (beta_0 mu_0 + n xbar) / beta*,
  W*^-1 = W_0^-1 + n S + beta_0 n / beta* (xbar - mu_0)(xbar - mu_0)^T.
- The noise precisions are not in Appendix D: beta_n ~ Gamma(a + |O_n| / 2, b + SSE_n / 2).
Hyper-priors where the text is silent: mu_0 = 0, beta_0 = 1, W_0 = I, nu_0 = the dimension
(Xiong et al.), M_C = 0, M_A = I (a random walk a priori), K_C = K_A = I, a = b = 1e-3.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from .. import progress
from ..errors import MethodError
from . import Completion, Method, gaussian_chain, positive
from .packed import packed_outer, unpack


# ---------------------------------------------------------------- sampling primitives

def sample_gaussian(precision: np.ndarray, linear: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Draws from N(P^-1 h, P^-1) for a stack of precisions P [B, K, K] and h [B, K]."""
    L = np.linalg.cholesky(precision)
    mean = np.linalg.solve(precision, linear[..., None])[..., 0]
    noise = rng.standard_normal(linear.shape)
    return mean + np.linalg.solve(L.transpose(0, 2, 1), noise[..., None])[..., 0]


def sample_wishart(scale: np.ndarray, df: float, rng: np.random.Generator) -> np.ndarray:
    """Lambda ~ W(scale, df) (mean df * scale) by the Bartlett decomposition."""
    K = len(scale)
    L = np.linalg.cholesky(scale)
    B = np.tril(rng.standard_normal((K, K)), -1)
    B[np.arange(K), np.arange(K)] = np.sqrt(rng.chisquare(df - np.arange(K)))
    LB = L @ B
    return LB @ LB.T


def sample_normal_wishart(rows: np.ndarray, mu0, beta0, W0_inv, nu0, rng):
    """(mu, Lambda) | rows x_1..x_n iid N(mu, Lambda^-1), prior NW(mu0, beta0, W0, nu0)."""
    n = len(rows)
    mean = rows.mean(0)
    centred = rows - mean
    beta_n = beta0 + n
    mu_n = (beta0 * mu0 + n * mean) / beta_n
    d = (mean - mu0)[:, None]
    W_inv = W0_inv + centred.T @ centred + beta0 * n / beta_n * (d @ d.T)
    Lam = sample_wishart(_spd_inverse(W_inv), nu0 + n, rng)
    mu = sample_gaussian(beta_n * Lam[None], (beta_n * Lam @ mu_n)[None], rng)[0]
    return mu, Lam


def sample_matrix_normal_regression(Yt, Xt, M0, K0, W0_inv, nu0, rng, extra_scatter=None, extra_df=0):
    """(C, Lambda) | y_t = C x_t + e, e ~ N(0, Lambda^-1), prior C ~ MN(M0, Lambda, K0) (row precision
    Lambda, column precision K0), Lambda ~ W(W0, nu0) (D.21-D.25 with the shape fixes above).
    Yt [n, p], Xt [n, q]. `extra_scatter`/`extra_df` add the terms of a further Gaussian sharing
    Lambda (the start of the LDS, D.30-D.34)."""
    K_n = K0 + Xt.T @ Xt
    M_n = (M0 @ K0 + Yt.T @ Xt) @ _spd_inverse(K_n)
    scatter = W0_inv + M0 @ K0 @ M0.T - M_n @ K_n @ M_n.T + Yt.T @ Yt
    if extra_scatter is not None:
        scatter = scatter + extra_scatter
    scatter = 0.5 * (scatter + scatter.T)
    Lam = sample_wishart(_spd_inverse(scatter), nu0 + len(Yt) + extra_df, rng)
    # C = M_n + L_Lam^-T E L_K^-1: rows covary as Lambda^-1, columns as K_n^-1
    E = rng.standard_normal(M_n.shape)
    rows = np.linalg.solve(np.linalg.cholesky(Lam).T, E)
    C = M_n + np.linalg.solve(np.linalg.cholesky(K_n).T, rows.T).T
    return C, Lam


def _spd_inverse(A):
    return np.linalg.inv(0.5 * (A + A.T))


# ---------------------------------------------------------------- the samplers

@dataclasses.dataclass(eq=False)
class GibbsState:
    """One chain's current sample of the CP model (eq. 7.1: y_nti ~ N(sum_j w_nj g_ij z_tj,
    1/beta_n)) and the fixed data it conditions on. N sequences, T times, D dimensions, K
    factors, Kx the LDS state (bcd-lds), Gr groups of dimensions observed together."""

    N: int = 0
    T: int = 0
    D: int = 0
    K: int = 0
    O: Any = None          # [N, T, D] 1 where observed
    Y: Any = None          # [N, T, D] observed values, 0 where missing
    nobs_n: Any = None     # [N] observed values per sequence
    # dimensions observed at the same (n, t) share their Gram terms
    dim_group: Any = None  # [D] the group of each dimension
    O_group: Any = None    # [N, T, Gr] the mask of each group
    group_sum: Any = None  # [Gr, D] sums dimensions into groups
    O_E: Any = None        # [N.Gr, T] the group masks by (n, g) rows, for the row updates of W
    O_F: Any = None        # [T.Gr, N] by (t, g) rows, for Z
    # the loadings (D.1-D.20)
    W: Any = None          # [N, K] sequence loadings w_n
    G: Any = None          # [D, K] dimension loadings g_i
    Z: Any = None          # [T, K] temporal loadings z_t
    beta: Any = None       # [N] noise precisions (one shared value repeated when noise="shared")
    # their priors: Normal-Wishart (mu, Lambda) per mode (Appendix C), or spherical lam (PCD)
    mu_w: Any = None       # [K]
    Lam_w: Any = None      # [K, K]
    mu_g: Any = None
    Lam_g: Any = None
    mu_z: Any = None
    Lam_z: Any = None
    lam_w: float = 1.0
    lam_g: float = 1.0
    lam_z: float = 1.0
    # bcd-lds: z_t ~ N(C x_t, Lam_z^-1), x_t ~ N(A x_(t-1), Lam_x^-1) (eqs. 7.8-7.14, D.21-D.34)
    Kx: int = 0
    X: Any = None          # [T, Kx] the states
    C: Any = None          # [K, Kx] emission
    A: Any = None          # [Kx, Kx] dynamics
    mu_x: Any = None       # [Kx] initial state mean
    Lam_x: Any = None      # [Kx, Kx] state noise precision


class CPGibbs(Method):
    """Shared Gibbs machinery for the CP models; subclasses choose the row and temporal priors."""

    temporal = "ar1"      # "ar1" (random walk on z) or "lds"
    bayesian_rows = True  # Normal-Wishart rows, or spherical with point-estimated precisions
    version = 1
    has_variance = True

    def __init__(self, n_factors: int = 64, n_samples: int = 2000, n_average: int = 500,
                 noise: str = "shared", a: float = 1e-3, b: float = 1e-3):
        self.n_factors = positive("n_factors", n_factors, integer=True)
        self.n_samples = positive("n_samples", n_samples, integer=True)
        self.n_average = positive("n_average", n_average, integer=True)
        if self.n_average > self.n_samples:
            raise ValueError("n_average must be at most n_samples")
        if noise not in ("shared", "sequence"):
            raise ValueError("noise must be 'shared' (one precision) or 'sequence' (one per sequence)")
        self.noise = noise
        self.a, self.b = positive("a", a), positive("b", b)

    # ---- set-up
    def _init(self, Y, rng):
        N, T, D = Y.shape
        K = self.n_factors
        s = GibbsState()
        s.N, s.T, s.D, s.K = N, T, D, K
        s.O = (~np.isnan(Y)).astype(float)
        s.Y = np.where(np.isnan(Y), 0.0, Y)
        s.nobs_n = s.O.sum(axis=(1, 2))
        if s.nobs_n.sum() == 0:
            raise MethodError(f"{self.name}: nothing is observed")
        # dimensions observed at exactly the same (n, t) (the coordinates of one marker) share
        # their Gram terms: the masked sums run over these groups, not over every dimension
        flat = s.O.reshape(N * T, D)
        _, first, inverse = np.unique(flat.T, axis=0, return_index=True, return_inverse=True)
        s.dim_group = inverse.ravel()
        s.O_group = flat[:, first].reshape(N, T, len(first))
        s.group_sum = np.zeros((len(first), D))
        s.group_sum[s.dim_group, np.arange(D)] = 1.0
        Gr = len(first)
        s.O_E = s.O_group.transpose(0, 2, 1).reshape(N * Gr, T).copy()   # rows (n, g), for E
        s.O_F = s.O_group.transpose(1, 2, 0).reshape(T * Gr, N).copy()   # rows (t, g), for F
        scale = K ** (-1 / 6)  # unit-variance products of three factors summed over K
        s.W = scale * rng.standard_normal((N, K))
        s.G = scale * rng.standard_normal((D, K))
        s.Z = scale * rng.standard_normal((T, K))
        s.beta = np.ones(N)
        I = np.eye(K)
        s.mu_w, s.Lam_w = np.zeros(K), I.copy()
        s.mu_g, s.Lam_g = np.zeros(K), I.copy()
        s.mu_z, s.Lam_z = np.zeros(K), I.copy()
        s.lam_w = s.lam_g = s.lam_z = 1.0
        if self.temporal == "lds":
            self._init_lds(s)
        return s

    def _reconstruction(self, s):
        return (s.W[:, None, :] * s.Z[None, :, :]) @ s.G.T    # [N, T, D]

    # ---- the loadings (D.1-D.5, D.16-D.20, D.6-D.10)
    def _row_prior(self, s, which):
        if self.bayesian_rows:
            mu, Lam = (s.mu_w, s.Lam_w) if which == "w" else (s.mu_g, s.Lam_g)
            return Lam, Lam @ mu
        lam = s.lam_w if which == "w" else s.lam_g
        return lam * np.eye(s.K), np.zeros(s.K)

    # The Gram sums of D.4, D.19 and D.9 factor through packed outer products ((u u^T)_p for the
    # K(K+1)/2 distinct pairs p; (a a^T)_p (b b^T)_p = ((a o b)(a o b)^T)_p) and the groups g of
    # dimensions observed at the same (n, t) (a marker's coordinates), G_g = sum_{i in g} (g_i g_i^T)_p:
    #   V_n = beta_n sum_g G_g o E_ng,            E_ng = sum_t o_ntg (z_t z_t^T)_p
    #   V_i = sum_n beta_n (w_n w_n^T)_p o E_ng(i)
    #   V_t = sum_g G_g o F_tg,                   F_tg = sum_n o_ntg beta_n (w_n w_n^T)_p
    # E and F are two BLAS products; chunks of sequences bound the memory (chunk * groups * K^2 / 2).
    chunk = 64

    def _sample_loadings(self, s, rng):
        """All w_n (D.1-D.5), then all g_i (D.16-D.20), then z (D.6-D.10 or the random-walk chain)."""
        N, T, K = s.N, s.T, s.K
        Gr = s.O_group.shape[2]
        zp = packed_outer(s.Z)                                        # [T, P]
        gp = s.group_sum @ packed_outer(s.G)                          # [Gr, P]
        YG = s.Y @ s.G                                                # [N, T, K]
        P0w, h0w = self._row_prior(s, "w")
        Vg = np.zeros((Gr, zp.shape[1]))
        for lo in range(0, N, self.chunk):
            sl = slice(lo, lo + self.chunk)
            n = len(s.W[sl])
            E = (s.O_E[lo * Gr:(lo + n) * Gr] @ zp).reshape(n, Gr, -1)
            Vw = np.einsum("ngp,gp->np", E, gp) * s.beta[sl, None]
            bw = s.beta[sl, None] * np.einsum("ntk,tk->nk", YG[sl], s.Z)
            s.W[sl] = sample_gaussian(unpack(Vw, K) + P0w[None], bw + h0w[None], rng)
            Vg += np.einsum("np,ngp->gp", packed_outer(s.W[sl]) * s.beta[sl, None], E)
        F = s.O_F @ (packed_outer(s.W) * s.beta[:, None])              # [T * Gr, P]
        bg = np.einsum("nti,tk,nk->ik", s.Y * s.beta[:, None, None], s.Z, s.W, optimize=True)
        P0g, h0g = self._row_prior(s, "g")
        s.G = sample_gaussian(unpack(Vg, K)[s.dim_group] + P0g[None], bg + h0g[None], rng)
        gp = s.group_sum @ packed_outer(s.G)
        Vz = np.einsum("tgp,gp->tp", F.reshape(T, Gr, -1), gp)
        bz = np.einsum("ntk,nk->tk", (s.Y * s.beta[:, None, None]) @ s.G, s.W)
        self._sample_z(s, rng, unpack(Vz, K), bz)

    def _sample_z(self, s, rng, V, b):
        if self.temporal == "lds":      # D.6-D.8: independent over t given the states
            Lz = s.Lam_z
            s.Z = sample_gaussian(V + Lz[None], b + (s.X @ s.C.T) @ Lz, rng)
            return
        # the random walk: J_tt = V_t + 2 Lambda (Lambda at t = T), J_(t,t+1) = -Lambda, h_1 += Lambda mu
        T, K = s.T, s.K
        Lam = s.Lam_z if self.bayesian_rows else s.lam_z * np.eye(K)
        diag = V + gaussian_chain.random_walk_weights(T)[:, None, None] * Lam[None]
        rhs = b.copy()
        rhs[0] += Lam @ s.mu_z
        s.Z = gaussian_chain.sample(diag[:, None], -Lam[None], rhs[:, None], rng)[:, 0]

    # ---- hyper-parameters
    def _sample_hyper(self, s, rng):
        K = s.K
        if self.bayesian_rows:
            I = np.eye(K)
            s.mu_w, s.Lam_w = sample_normal_wishart(s.W, np.zeros(K), 1.0, I, K, rng)
            s.mu_g, s.Lam_g = sample_normal_wishart(s.G, np.zeros(K), 1.0, I, K, rng)
            if self.temporal == "ar1":
                # (mu_z, Lambda_z) | z: the start z_1 ~ N(mu, Lambda^-1) and T-1 steps ~ N(0, Lambda^-1)
                steps = np.diff(s.Z, axis=0)
                d = s.Z[0][:, None]
                scatter = I + steps.T @ steps + 0.5 * (d @ d.T)       # beta_0 / (beta_0 + 1) = 1/2
                s.Lam_z = sample_wishart(_spd_inverse(scatter), K + s.T, rng)
                s.mu_z = sample_gaussian(2.0 * s.Lam_z[None], (s.Lam_z @ s.Z[0])[None], rng)[0]
        else:
            # point estimates of the spherical precisions (conditional maximum likelihood)
            s.lam_w = s.W.size / max((s.W ** 2).sum(), 1e-12)
            s.lam_g = s.G.size / max((s.G ** 2).sum(), 1e-12)
            steps = np.diff(s.Z, axis=0)
            s.lam_z = s.Z.size / max((steps ** 2).sum() + (s.Z[0] ** 2).sum(), 1e-12)
        if self.temporal == "lds":
            self._sample_lds(s, rng)

    def _sample_noise(self, s, rng, fit):
        sse = (((s.Y - fit) * s.O) ** 2).sum(axis=(1, 2))
        if self.noise == "sequence":
            s.beta = rng.gamma(self.a + s.nobs_n / 2, 1.0 / (self.b + sse / 2))
        else:
            s.beta = np.full(s.N, rng.gamma(self.a + s.nobs_n.sum() / 2, 1.0 / (self.b + sse.sum() / 2)))
        # a sequence with nothing observed draws its precision from the vague prior; it enters nothing
        s.beta = np.clip(s.beta, 1e-8, 1e8)
        return sse

    # ---- LDS (bcd-lds only)
    def _init_lds(self, s):
        Kx = min(self.state_dim, s.K, s.T)
        s.Kx = Kx
        U, sv, Vt = np.linalg.svd(s.Z, full_matrices=False)
        s.X = U[:, :Kx] * sv[:Kx]
        s.C = Vt[:Kx].T.copy()
        s.A = np.eye(Kx)
        s.mu_x, s.Lam_x = np.zeros(Kx), np.eye(Kx)

    def _sample_lds(self, s, rng):
        T, K, Kx = s.T, s.K, s.Kx
        # x_1..x_T jointly (FFBS): J_tt = C^T Lz C + Lx + A^T Lx A (t < T), J_(t,t+1) = -A^T Lx
        CtL = s.C.T @ s.Lam_z
        AtL = s.A.T @ s.Lam_x
        diag = np.repeat((CtL @ s.C + s.Lam_x + AtL @ s.A)[None], T, axis=0)
        diag[-1] -= AtL @ s.A
        rhs = s.Z @ CtL.T
        rhs[0] += s.Lam_x @ s.mu_x
        s.X = gaussian_chain.sample(diag[:, None], -AtL[None], rhs[:, None], rng)[:, 0]
        # C, Lambda_z | z, x (D.21-D.25)
        s.C, s.Lam_z = sample_matrix_normal_regression(s.Z, s.X, np.zeros((K, Kx)), np.eye(Kx), np.eye(K), K, rng)
        # A, mu_x, Lambda_x | x (D.26-D.34, A's symbols): transitions x_(t-1) -> x_t, and the start
        beta0 = 1.0
        beta_n = beta0 + 1.0
        rho_n = s.X[0] / beta_n
        start = s.X[0][:, None] @ s.X[0][None] - beta_n * rho_n[:, None] @ rho_n[None]
        s.A, s.Lam_x = sample_matrix_normal_regression(s.X[1:], s.X[:-1], np.eye(Kx), np.eye(Kx), np.eye(Kx), Kx,
                                                       rng, extra_scatter=start, extra_df=1)
        s.mu_x = sample_gaussian(beta_n * s.Lam_x[None], (beta_n * s.Lam_x @ rho_n)[None], rng)[0]

    # ---- fit
    def _sweep(self, s, rng):
        self._sample_loadings(s, rng)
        self._sample_hyper(s, rng)
        fit = self._reconstruction(s)
        sse = self._sample_noise(s, rng, fit)
        return fit, sse

    def _log_likelihood(self, s, sse):
        return float(np.sum(0.5 * s.nobs_n * (np.log(s.beta) - np.log(2 * np.pi)) - 0.5 * s.beta * sse))

    def _fit(self, Y, rng, context, monitor=None):
        s = self._init(Y, rng)
        trace = []
        total = np.zeros(Y.shape)
        total_sq = np.zeros(Y.shape)
        noise_var = np.zeros(s.N)
        first_kept = self.n_samples - self.n_average
        for it in range(self.n_samples):
            if it % 10 == 0:
                progress.step(f"{self.name} sample", it, self.n_samples)
            fit, sse = self._sweep(s, rng)
            trace.append(self._log_likelihood(s, sse))
            if monitor:
                monitor(it, s)
            if it >= first_kept:
                total += fit
                total_sq += fit ** 2
                noise_var += 1.0 / s.beta
        n = self.n_average
        mean = total / n
        spread = np.maximum(total_sq / n - mean ** 2, 0.0)
        variance = spread + (noise_var / n)[:, None, None]
        return Completion(mean=mean, variance=variance, trace=trace,
                          info={"samples": self.n_samples, "averaged": n, "loadings": s.W.copy(),
                                "objective": "log-likelihood of the observed entries per sample"})


class BCDLDS(CPGibbs):
    name = "bcd-lds"
    summary = "BCD-LDS: Bayesian CP decomposition with an LDS prior on the temporal loadings (Gibbs)"
    reference = "thesis section 7.3, Appendices C-D"
    temporal = "lds"

    def __init__(self, n_factors: int = 64, state_dim: int = 16, n_samples: int = 2000, n_average: int = 500,
                 noise: str = "sequence", a: float = 1e-3, b: float = 1e-3):
        super().__init__(n_factors=n_factors, n_samples=n_samples, n_average=n_average, noise=noise, a=a, b=b)
        self.state_dim = positive("state_dim", state_dim, integer=True)


class BCDAR1(CPGibbs):
    name = "bcd-ar1"
    summary = "BCD-AR1: Bayesian CP decomposition with a random-walk prior in time (Xiong et al. 2010; Gibbs)"
    reference = "Xiong, Chen, Huang, Schneider & Carbonell, SDM 2010; thesis Appendix C"


class PCDAR1(CPGibbs):
    name = "pcd-ar1"
    summary = "PCD-AR1: probabilistic CP decomposition, spherical priors, random walk in time (Gibbs)"
    reference = "thesis Appendix C"
    bayesian_rows = False
