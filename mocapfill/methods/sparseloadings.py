"""SS-GP and IBP-GP (thesis section 6.3.1.1): the Multi-GP with sparse binary-gated loadings.

Model: w_nj = h_nj * what_nj, what_nj ~ N(0, 1/gamma_j) (ARD, Gamma prior as eq. 6.12),
h_nj ~ Bernoulli(pi_j), factors with GP priors in time (the Multi-GP factor prior, shared code),
likelihood eq. 6.7.
- `ssgp` (Titsias & Lazaro-Gredilla 2011): pi_j ~ Beta(pi_a, pi_b), one per factor.
- `ibpgp`: the stick-breaking Indian buffet process pi_j = prod_{k<=j} v_k, v_k ~ Beta(alpha, 1)
  (eq. 2.47), truncated at N_h factors.

Inference: the coupled posterior q(what_nj, h_nj) = q(h_nj) q(what_nj | h_nj), fully factorised over
n and j as the thesis describes: q(h_nj = 1) = omega_nj, q(what | h = 1) = N(m_nj, s_nj) and
q(what | h = 0) = N(0, 1/<gamma_j>) (the optimum: with h = 0 the likelihood does not see what).
The gates start open (omega = omega0 = 0.999) and are held there for the first `warmup` iterations
while the means and variances of what, the factors and the precisions adapt: started half open, a
half-learned dictionary lets the slab's Occam factor switch most factors off at once, and a factor
switched off everywhere returns to its prior and never comes back (on an HDM_mm excerpt: 4 active
factors and twice the RMSE). Holding omega is a valid coordinate-ascent schedule (the bound still
never decreases). Each (n, j) is updated in closed form given the rest (sequentially in j, all n at once), with
    1/s = <gamma_j> + <beta> A_njj,   m = s <beta> r_nj,
    logit omega = <ln pi_j> - <ln(1 - pi_j)> + 1/2 ln(s <gamma_j>) + m^2 / (2 s)
(A_n = sum over the observed (t, i) of sequence n of <f_ti f_ti^T>, r_nj the residual correlation
without factor j); Titsias & Lazaro-Gredilla's eqs. with expectations for the precisions.
IBP sticks: q(v_k) = Beta(tau_k1, tau_k2) and the multinomial lower bound on <ln(1 - pi_j)> of
Doshi-Velez, Miller, Van Gael & Teh (2009, "Variational inference for the Indian buffet process",
section 4.1.2), with its closed-form updates of q(v) given the multinomial.
"""
from __future__ import annotations

import numpy as np
from scipy.special import betaln, digamma, expit, logsumexp, xlogy

from . import positive
from .gpfactor import GPFactorModel, TimeGPPrior


def _bernoulli_entropy(p):
    return -xlogy(p, p) - xlogy(1 - p, 1 - p)


def _beta_kl(a, b, a0, b0):
    """KL(Beta(a, b) || Beta(a0, b0)), elementwise."""
    return (betaln(a0, b0) - betaln(a, b) + (a - a0) * digamma(a) + (b - b0) * digamma(b)
            + (a0 - a + b0 - b) * digamma(a + b))


class SpikeSlabGP(GPFactorModel):
    """The shared VB skeleton with spike-and-slab loadings; subclasses choose the prior on pi."""

    name = "ssgp"
    summary = "SS-GP: spike-and-slab loadings, GP factors in time (Titsias & Lazaro-Gredilla 2011)"
    reference = "Titsias & Lazaro-Gredilla, NIPS 2011; thesis section 6.3.1.1"
    prior_class = TimeGPPrior
    version = 7  # 2: the warm-up of the gates; 3: a hyper-parameter round that lowers the bound is undone;
    # 4: M "auto", 300 iterations; 5: q(u) and eq. 6.44 whitened (gpfactor.whiten); 6: stop="heldout";
    # 7: a round that leaves an ill-conditioned K_MM is undone too (gpfactor.MAX_KMM_CONDITION)

    def __init__(self, n_factors: int = 64, n_inducing: int | str = "auto", max_iter: int = 300, tol: float = 1e-5,
                 n_gd: int = 10, n_freq: int = 5, a: float = 1e-3, b: float = 1e-3,
                 pi_a: float = 1.0, pi_b: float = 1.0, warmup: int = 10, omega0: float = 0.999, stop: str = "heldout"):
        super().__init__(n_factors=n_factors, n_inducing=n_inducing, latent_dim=1, max_iter=max_iter, tol=tol,
                         n_gd=n_gd, n_freq=n_freq, a=a, b=b, stop=stop)
        self.pi_a, self.pi_b = positive("pi_a", pi_a), positive("pi_b", pi_b)
        self.warmup, self.omega0 = int(warmup), float(omega0)

    # ---- the prior on pi: Beta(pi_a, pi_b) per factor
    def _init_activation_prior(self, s):
        s.tau1 = np.full(s.K, self.pi_a)
        s.tau2 = np.full(s.K, self.pi_b)

    def _log_pi(self, s):
        """(<ln pi_j>, <ln(1 - pi_j)> or its lower bound) per factor."""
        total = digamma(s.tau1 + s.tau2)
        return digamma(s.tau1) - total, digamma(s.tau2) - total

    def _update_activation_prior(self, s):
        on = s.omega.sum(0)
        s.tau1 = self.pi_a + on
        s.tau2 = self.pi_b + s.N - on

    def _bound_activation_prior(self, s) -> float:
        return -float(_beta_kl(s.tau1, s.tau2, self.pi_a, self.pi_b).sum())

    # ---- loadings
    def _init_priors(self, s, rng):
        super()._init_priors(s, rng)
        s.omega = np.full((s.N, s.K), self.omega0)
        s.updates = 0
        s.m_hat = s.mw / s.omega
        s.s_hat = np.full((s.N, s.K), 0.1)
        s.q0 = np.ones(s.K)  # precision of q(what | h = 0), kept at <gamma>
        self._init_activation_prior(s)
        self._set_moments(s)

    def _set_moments(self, s):
        """<w> = omega m and the diagonal covariance omega (m^2 + s) - <w>^2 (the fully factorised q)."""
        s.mw = s.omega * s.m_hat
        var = s.omega * (s.m_hat ** 2 + s.s_hat) - s.mw ** 2
        s.Sw = np.zeros((s.N, s.K, s.K))
        s.Sw[:, np.arange(s.K), np.arange(s.K)] = np.maximum(var, 0.0)

    def _update_w(self, s):
        K = s.K
        A = self._masked_f2(s)
        b = s.Y @ s.mf
        log_pi = self._log_pi(s)
        s.updates += 1
        hold = s.updates <= self.warmup
        for j in range(K):
            self._update_loading(s, j, A, b, log_pi, hold)
        self._update_activation_prior(s)
        self._set_moments(s)

    def _update_loading(self, s, j, A, b, log_pi, hold=False):
        """The optimal q(h_nj, what_nj) for all n, the other loadings fixed (A = _masked_f2 [N, K, K],
        b = Y mf)."""
        beta, gamma = s.beta, s.gamma[j]
        mw = s.omega * s.m_hat
        Ajj = A[:, j, j]
        r = b[:, j] - np.einsum("nk,nk->n", A[:, j, :], mw) + Ajj * mw[:, j]
        var = 1.0 / (gamma + beta * Ajj)
        mean = var * beta * r
        # bound(h = 1) - bound(h = 0) for this (n, j), everything else fixed
        gain = (-0.5 * beta * (mean ** 2 + var) * Ajj + beta * mean * r + 0.5 * np.log(var)
                - 0.5 * gamma * (mean ** 2 + var) + 0.5 * gamma / s.q0[j] + 0.5 * np.log(s.q0[j]))
        if not hold:
            s.omega[:, j] = expit(log_pi[0][j] - log_pi[1][j] + gain)
        s.m_hat[:, j], s.s_hat[:, j] = mean, var

    def _update_gamma(self, s):
        """q(gamma_j) from <what^2> under both branches, then q(what | h = 0) = N(0, 1/<gamma>)."""
        what2 = s.omega * (s.m_hat ** 2 + s.s_hat) + (1 - s.omega) / s.q0[None]
        s.gamma_shape = self.a + s.N / 2
        s.gamma_rate = self.b + what2.sum(0) / 2
        s.gamma = s.gamma_shape / s.gamma_rate
        s.q0 = s.gamma.copy()

    def _bound_loadings(self, s) -> float:
        e_ln_gamma = digamma(s.gamma_shape) - np.log(s.gamma_rate)
        on = 0.5 * e_ln_gamma - 0.5 * s.gamma * (s.m_hat ** 2 + s.s_hat) + 0.5 + 0.5 * np.log(s.s_hat)
        off = 0.5 * e_ln_gamma - 0.5 * s.gamma / s.q0 + 0.5 - 0.5 * np.log(s.q0)
        ln_pi, ln_1mpi = self._log_pi(s)
        value = np.sum(s.omega * (on + ln_pi) + (1 - s.omega) * (off[None] + ln_1mpi) + _bernoulli_entropy(s.omega))
        value += self._gamma_terms(s.gamma_shape, s.gamma_rate, s.gamma)
        return float(value) + self._bound_activation_prior(s)

    def _extra_info(self, s) -> dict:
        return {"activation": s.omega.copy(), "active_factors": int((s.omega.max(axis=0) > 0.5).sum())}


class IBPGP(SpikeSlabGP):
    name = "ibpgp"
    summary = "IBP-GP: SS-GP with a stick-breaking Indian buffet process prior on the activations"
    reference = "thesis section 6.3.1.1; Doshi-Velez et al., AISTATS 2009 (variational IBP)"

    def __init__(self, n_factors: int = 64, n_inducing: int | str = "auto", max_iter: int = 300, tol: float = 1e-5,
                 n_gd: int = 10, n_freq: int = 5, a: float = 1e-3, b: float = 1e-3, alpha: float = 5.0,
                 warmup: int = 10, omega0: float = 0.999, stop: str = "heldout"):
        super().__init__(n_factors=n_factors, n_inducing=n_inducing, max_iter=max_iter, tol=tol,
                         n_gd=n_gd, n_freq=n_freq, a=a, b=b, warmup=warmup, omega0=omega0, stop=stop)
        self.alpha = positive("alpha", alpha)

    def _init_activation_prior(self, s):
        s.tau1 = np.full(s.K, self.alpha)
        s.tau2 = np.ones(s.K)

    def _stick_terms(self, s):
        """c[j, y] = <ln(1 - v_y)> + sum_{m<y} <ln v_m> for y <= j (-inf above): the multinomial
        bound is <ln(1 - pi_j)> >= logsumexp_y c[j, y], attained by q_j(y) = softmax_y c[j, y]."""
        total = digamma(s.tau1 + s.tau2)
        ln_v, ln_1mv = digamma(s.tau1) - total, digamma(s.tau2) - total
        c_row = ln_1mv + np.concatenate([[0.0], np.cumsum(ln_v)[:-1]])
        c = np.where(np.tri(s.K, dtype=bool), c_row[None, :], -np.inf)
        return ln_v, c

    def _log_pi(self, s):
        ln_v, c = self._stick_terms(s)
        return np.cumsum(ln_v), logsumexp(c, axis=1)

    def _update_activation_prior(self, s):
        """Doshi-Velez et al. (2009) eqs. for q(v) given the multinomials q_j (themselves optimal)."""
        _, c = self._stick_terms(s)
        q = np.exp(c - logsumexp(c, axis=1, keepdims=True))     # [j, y], lower triangular
        on = s.omega.sum(0)
        off = s.N - on
        right = np.cumsum(q[:, ::-1], axis=1)[:, ::-1]              # right[j, m] = sum_{y>=m} q[j, y]
        beyond = np.concatenate([right[:, 1:], np.zeros((s.K, 1))], axis=1)  # sum_{y>m} q[j, y]
        s.tau1 = self.alpha + np.cumsum(on[::-1])[::-1] + off @ beyond
        s.tau2 = 1.0 + off @ q

    def _bound_activation_prior(self, s) -> float:
        # E ln Beta(v | alpha, 1) + H(q(v)) = -KL(q(v) || Beta(alpha, 1))
        return -float(_beta_kl(s.tau1, s.tau2, self.alpha, 1.0).sum())
