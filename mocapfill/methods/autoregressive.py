"""AR1 (thesis section 6.3.1.1): the Multi-GPDS likelihood and ARD loadings with a first-order
autoregressive prior on every factor f_ij, and a joint Normal-Gamma prior on its start mean and
precision:
    f_1ij ~ N(mu_ij, 1/lambda_ij),  f_tij ~ N(f_(t-1)ij, 1/lambda_ij),
    (mu_ij, lambda_ij) ~ N(mu_0, 1/(beta_0 lambda_ij)) G(a_0, b_0).
As written (and as ERRATA notes) the coefficient is 1: a random walk.

Inference: q(W) row-wise as in the Multi-GPDS (eqs. 6.19-6.23, the shared skeleton), and for each
output dimension i one Gaussian q(f_i) jointly over all times and all N_h factors. Its precision is
block tridiagonal (blocks N_h x N_h: the likelihood's beta sum_n <w_n w_n^T> on the diagonal, the
random walk's -diag(<lambda_i>) off it), so an information-form Kalman smoother (gaussian_chain.py)
gives the means, the marginal
covariances the W update needs, the lag-one cross-covariances the prior needs, and the
log-determinant, in O(T N_h^3) per dimension. This is richer than the row-wise q(f_ti) of the
Multi-GPDS (it keeps the correlations over time), and exact coordinate ascent.
q(mu_ij, lambda_ij) is Normal-Gamma (conjugate): beta_n = beta_0 + 1,
mu_n = (beta_0 mu_0 + <f_1>) / beta_n, a_n = a_0 + T/2,
b_n = b_0 + 1/2 [sum_t <(f_t - f_(t-1))^2> + var(f_1) + beta_0 (<f_1> - mu_0)^2 / beta_n].
"""
from __future__ import annotations

import numpy as np
from scipy.special import digamma, gammaln

from . import gaussian_chain, positive
from .gpfactor import GPFactorModel, stop_setting
from .packed import packed_outer, unpack, upper_positions


class AR1(GPFactorModel):
    name = "ar1"
    summary = "AR1: the Multi-GPDS likelihood with random-walk factor priors (Normal-Gamma), VB with a Kalman smoother"
    reference = "thesis section 6.3.1.1"

    def __init__(self, n_factors: int = 64, max_iter: int = 100, tol: float = 1e-5, a: float = 1e-3,
                 b: float = 1e-3, mu0: float = 0.0, beta0: float = 1e-3, stop: str = "heldout"):
        self.n_factors = positive("n_factors", n_factors, integer=True)
        self.max_iter = positive("max_iter", max_iter, integer=True)
        self.tol = positive("tol", tol)
        self.stop = stop_setting(stop)
        self.a, self.b = positive("a", a), positive("b", b)   # also a_0, b_0 of the Normal-Gamma
        self.mu0, self.beta0 = float(mu0), positive("beta0", beta0)
        self.n_gd, self.n_freq = 0, 1  # every update is closed-form

    def _check_sizes(self, T):
        pass

    def _init_priors(self, s, rng):
        # the starting q(f) has independent rows (no cross-covariance in time)
        F3 = s.mf.reshape(s.T, s.D, s.K)
        var = s.var_f.reshape(s.T, s.D, s.K)
        s.rw_first, s.rw_first_var = F3[0].copy(), var[0].copy()
        s.rw_steps = (np.diff(F3, axis=0) ** 2 + var[1:] + var[:-1]).sum(0)
        self._update_eta(s)

    def _update_u(self, s):
        pass

    def _f_minus_phi(self, s):
        return np.zeros(s.K)  # the factor part reads the random-walk statistics instead

    def _update_f(self, s):
        T, D, K = s.T, s.D, s.K
        self._update_masked_w2(s)
        s.var_f = s.F2 = None
        diag = s.beta * unpack(self._masked_w2_rows(s), K).reshape(T, D, K, K)
        idx = np.arange(K)
        diag[:, :, idx, idx] += gaussian_chain.random_walk_weights(T)[:, None, None] * s.lam[None]
        rhs = (s.beta * (s.Y.T @ s.mw)).reshape(T, D, K)
        rhs[0] += s.lam * s.ng_mean
        mean, cov, cross, logdet = gaussian_chain.smooth(diag, -s.lam, rhs)
        del diag
        s.mf = mean.reshape(T * D, K)
        var = np.einsum("tbkk->tbk", cov)
        s.var_f = var.reshape(T * D, K)  # the variances and packed second moments the skeleton keeps
        s.F2 = cov.reshape(T * D, K * K)[:, upper_positions(K)] + packed_outer(s.mf)
        s.rw_first, s.rw_first_var = mean[0], var[0]
        s.rw_steps = ((np.diff(mean, axis=0) ** 2) + var[1:] + var[:-1] - 2 * cross).sum(0)
        s.logdet_f = -logdet  # log|Sigma_f| per dimension

    def _update_eta(self, s):
        """The Normal-Gamma posterior of (mu_ij, lambda_ij)."""
        s.ng_beta = self.beta0 + 1.0
        s.ng_mean = (self.beta0 * self.mu0 + s.rw_first) / s.ng_beta
        s.ng_shape = self.a + s.T / 2
        s.ng_rate = self.b + 0.5 * (s.rw_steps + s.rw_first_var
                                    + self.beta0 * (s.rw_first - self.mu0) ** 2 / s.ng_beta)
        s.lam = s.ng_shape / s.ng_rate

    def _bound_factors(self, s) -> float:
        e_ln_lam = digamma(s.ng_shape) - np.log(s.ng_rate)
        start = (s.rw_first - s.ng_mean) ** 2 + s.rw_first_var
        value = np.sum(s.T / 2 * e_ln_lam - s.lam / 2 * (s.rw_steps + start) - 0.5 / s.ng_beta)
        value += 0.5 * s.logdet_f.sum()
        # - KL(NG(mu_n, beta_n, a_n, b_n) || NG(mu_0, beta_0, a_0, b_0))
        kl_gamma = ((s.ng_shape - self.a) * digamma(s.ng_shape) - gammaln(s.ng_shape) + gammaln(self.a)
                    + self.a * (np.log(s.ng_rate) - np.log(self.b)) + s.ng_shape * (self.b - s.ng_rate) / s.ng_rate)
        kl_mean = 0.5 * (self.beta0 / s.ng_beta - 1 + np.log(s.ng_beta / self.beta0)
                         + self.beta0 * s.lam * (s.ng_mean - self.mu0) ** 2)
        return float(value - np.sum(kl_gamma + kl_mean))
