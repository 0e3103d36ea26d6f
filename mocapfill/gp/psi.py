"""Psi statistics of the SE kernel under q(X) = prod_t N(x_t | mu_t, diag S_t) (Titsias &
Lawrence 2010), with their gradients; the formulas are those of the ERRATA:

    psi0 = T s2
    Psi1[t,m] = s2 prod_q (1 + S_tq/l_q^2)^(-1/2) exp(-(mu_tq - z_mq)^2 / (2 (l_q^2 + S_tq)))
    Psi2[m,m'] = sum_t s2^2 prod_q (1 + 2 S_tq/l_q^2)^(-1/2)
                 exp(-(z_mq - z_m'q)^2 / (4 l_q^2) - (mu_tq - zbar_q)^2 / (l_q^2 + 2 S_tq))

With S = 0 they are the plain kernel matrices: psi0 = tr K(X, X), Psi1 = K(X, Z),
Psi2 = K(Z, X) K(X, Z), which a test checks alongside Monte Carlo over q(X).
"""
from __future__ import annotations

import numpy as np


def psi_stats(mu: np.ndarray, S: np.ndarray, Z: np.ndarray, log_params: np.ndarray, with_parts: bool = False):
    """(psi0, Psi1, Psi2); with_parts, also the intermediate arrays psi_grads reuses at the same
    point (an L-BFGS evaluation asks for the value and the gradient together)."""
    s2, L = np.exp(log_params[0]), np.exp(2 * log_params[1:])  # L = l^2
    T = mu.shape[0]
    psi0 = T * s2
    a = L + S                                   # [T, Q]
    d = mu[:, None, :] - Z[None, :, :]          # [T, M, Q]
    psi1 = s2 * np.exp(-0.5 * np.log(a / L).sum(1))[:, None] * np.exp(-0.5 * (d ** 2 / a[:, None, :]).sum(2))
    b = L + 2 * S                               # [T, Q]
    delta = Z[:, None, :] - Z[None, :, :]       # [M, M, Q]
    zbar = 0.5 * (Z[:, None, :] + Z[None, :, :])
    e = mu[:, None, None, :] - zbar[None]       # [T, M, M, Q]
    log_t = (-0.5 * np.log(b / L).sum(1))[:, None, None] - (e ** 2 / b[:, None, None, :]).sum(3)
    psi2_t = s2 ** 2 * np.exp(log_t - (delta ** 2 / (4 * L)).sum(2)[None])
    if with_parts:
        return psi0, psi1, psi2_t.sum(0), (psi1, a, d, b, delta, e, psi2_t)
    return psi0, psi1, psi2_t.sum(0)


def psi_grads(mu, S, Z, log_params, g0: float, G1: np.ndarray, G2: np.ndarray, parts=None):
    """Gradients of g0 psi0 + sum(G1 * Psi1) + sum(G2 * Psi2) w.r.t. mu, S, Z and the
    log-parameters [log s2, log l_q]. G2 is taken symmetric. `parts`: psi_stats(...,
    with_parts=True)[3] at the same point, or None to recompute them."""
    s2, L = np.exp(log_params[0]), np.exp(2 * log_params[1:])
    T = mu.shape[0]
    G2 = 0.5 * (G2 + G2.T)
    if parts is None:
        parts = psi_stats(mu, S, Z, log_params, with_parts=True)[3]
    psi1, a, d, b, delta, e, psi2_t = parts
    W1 = G1 * psi1                               # [T, M]
    g_mu = -np.einsum("tm,tmq->tq", W1, d / a[:, None, :])
    g_Z = np.einsum("tm,tmq->mq", W1, d / a[:, None, :])
    g_S = np.einsum("tm,tmq->tq", W1, -0.5 / a[:, None, :] + 0.5 * d ** 2 / a[:, None, :] ** 2)
    g_L = np.einsum("tm,tmq->q", W1, -0.5 / a[:, None, :] + 0.5 / L + 0.5 * d ** 2 / a[:, None, :] ** 2)
    g_logs2 = g0 * T * s2 + W1.sum()
    # Psi2, term by term over t
    W2 = G2[None] * psi2_t                       # [T, M, M]
    bb = b[:, None, None, :]
    g_mu += np.einsum("tmn,tmnq->tq", W2, -2 * e / bb)
    g_S += np.einsum("tmn,tmnq->tq", W2, -1.0 / bb + 2 * e ** 2 / bb ** 2)
    g_L += np.einsum("tmn,tmnq->q", W2, -0.5 / bb + 0.5 / L + e ** 2 / bb ** 2) \
        + np.einsum("mn,mnq->q", W2.sum(0), delta ** 2 / (4 * L ** 2))
    g_Z += 2 * np.einsum("tmn,tmnq->mq", W2, -delta[None] / (2 * L) + e / bb)
    g_logs2 += 2 * W2.sum()
    g_log = np.concatenate([[g_logs2], g_L * 2 * L])  # dL/dlog l = 2 L dL/dL
    return g_mu, g_S, g_Z, g_log
