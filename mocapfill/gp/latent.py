"""The O(T) reparametrisation of q(X) of Damianou et al. 2011 and its KL term.

For each latent dimension q: p(x_q) = N(0, K_t) and q(x_q) = N(K_t mubar_q, S_q),
S_q = (K_t^-1 + diag(lambda_q))^-1; free parameters mubar_q and log lambda_q. Only diag(S_q)
enters the psi statistics; the full S_q enters

    KL_q = 1/2 [tr(B^-1) + mubar^T K_t mubar + ln|B| - T],   B = I + s K_t s,  s = diag(sqrt(lambda)),

which is KL(q(x_q) || p(x_q)) written without K_t^-1 (S = K - K s B^-1 s K).
"""
from __future__ import annotations

import numpy as np

from . import kernels


def posterior(Kt: np.ndarray, mubar: np.ndarray, log_lam: np.ndarray):
    """Means [T, Q], marginal variances diag(S) [T, Q] and the pieces the gradients need."""
    T, Q = mubar.shape
    mu = Kt @ mubar
    Sdiag = np.empty((T, Q))
    parts = []
    for q in range(Q):
        s = np.exp(0.5 * log_lam[:, q])
        B = np.eye(T) + s[:, None] * Kt * s[None, :]
        Lb = kernels.chol_strict(B)
        Lb_inv = kernels.tri_inverse(Lb)
        Binv = Lb_inv.T @ Lb_inv  # B = I + s K s has eigenvalues >= 1: the explicit inverse is safe
        Sq = Kt - (Kt * s[None, :]) @ Binv @ (s[:, None] * Kt)
        Sdiag[:, q] = np.diag(Sq)
        parts.append((s, B, Binv, Sq, Lb))
    return mu, Sdiag, parts


def kl(Kt: np.ndarray, mubar: np.ndarray, parts) -> float:
    T = Kt.shape[0]
    total = 0.0
    for q, (s, B, Binv, Sq, Lb) in enumerate(parts):
        total += 0.5 * (np.trace(Binv) + mubar[:, q] @ Kt @ mubar[:, q] + 2 * np.log(np.diag(Lb)).sum() - T)
    return float(total)


def grads(Kt, mubar, log_lam, parts, g_mu: np.ndarray, g_S: np.ndarray, kl_weight: float = -1.0):
    """Gradients of  sum(g_mu * mu) + sum(g_S * diag S) + kl_weight * KL  w.r.t. mubar, log lambda
    and K_t (the last as a T x T matrix for the time kernel's chain rule)."""
    T, Q = mubar.shape
    g_mubar = np.empty_like(mubar)
    g_loglam = np.empty_like(log_lam)
    g_K = np.zeros_like(Kt)
    for q, (s, B, Binv, Sq, Lb) in enumerate(parts):
        # mu = K mubar
        g_mubar[:, q] = Kt @ g_mu[:, q] + kl_weight * (Kt @ mubar[:, q])
        g_K += np.outer(g_mu[:, q], mubar[:, q]) + kl_weight * 0.5 * np.outer(mubar[:, q], mubar[:, q])
        # diag S: dS = S K^-1 dK K^-1 S - S dLambda S, and K^-1 S = I - s B^-1 s K
        KinvS = np.eye(T) - (s[:, None] * Binv * s[None, :]) @ Kt
        g_K += KinvS @ np.diag(g_S[:, q]) @ KinvS.T
        g_lam = -np.einsum("ta,a,ta->t", Sq, g_S[:, q], Sq)
        # KL: d[tr B^-1 + ln|B|] = tr((B^-1 - B^-2) dB), dB = s dK s + (ds K s + s K ds)
        Gb = 0.5 * (Binv - Binv @ Binv)
        g_K += kl_weight * (s[:, None] * Gb * s[None, :])
        g_s_kl = 2 * ((Gb * Kt) @ s)
        g_lam_kl = g_s_kl / (2 * s)
        g_loglam[:, q] = (g_lam + kl_weight * g_lam_kl) * np.exp(log_lam[:, q])
    return g_mubar, g_loglam, g_K
