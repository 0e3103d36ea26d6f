"""Kernels as functions of log-parameters, each with the gradient of sum(G * K) w.r.t. them.

- SE (ARD): k(x, x') = s2 exp(-1/2 sum_q (x_q - x'_q)^2 / l_q^2), parameters [log s2, log l_1..l_Q].
- compound(RBF, White, Bias) on time, the thesis's K_tt (Table 6.2):
  k(t, t') = s_rbf exp(-(t - t')^2 / (2 l^2)) + s_white [t == t'] + s_bias,
  parameters [log s_rbf, log l, log s_white, log s_bias]. "White" is the identity on the
  training inputs only (two different inputs never share it), so cross(t, Z) has no white part.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

JITTER = 1e-6


def sq_dist(A: np.ndarray, B: np.ndarray, lengthscales: np.ndarray) -> np.ndarray:
    a, b = A / lengthscales, B / lengthscales
    d = (a ** 2).sum(1)[:, None] + (b ** 2).sum(1)[None, :] - 2 * a @ b.T
    return np.maximum(d, 0.0)


def se(A: np.ndarray, B: np.ndarray, log_params: np.ndarray) -> np.ndarray:
    s2, ls = np.exp(log_params[0]), np.exp(log_params[1:])
    return s2 * np.exp(-0.5 * sq_dist(A, B, ls))


def se_grad(A: np.ndarray, B: np.ndarray, log_params: np.ndarray, G: np.ndarray):
    """Gradients of sum(G * K(A, B)) w.r.t. the log-parameters, A and B."""
    ls = np.exp(log_params[1:])
    K = se(A, B, log_params)
    GK = G * K
    g = np.empty_like(log_params)
    g[0] = GK.sum()
    diff = A[:, None, :] - B[None, :, :]  # [a, b, q]
    g[1:] = np.einsum("ab,abq->q", GK, diff ** 2) / ls ** 2
    gA = -np.einsum("ab,abq->aq", GK, diff) / ls ** 2
    gB = np.einsum("ab,abq->bq", GK, diff) / ls ** 2
    return g, gA, gB


def compound(t: np.ndarray, s: np.ndarray | None, log_params: np.ndarray) -> np.ndarray:
    """K(t, s) of the compound kernel; with s None, K(t, t) including the white noise."""
    s_rbf, l, s_white, s_bias = np.exp(log_params)
    same = s is None
    s = t if same else s
    K = s_rbf * np.exp(-0.5 * (t[:, None] - s[None, :]) ** 2 / l ** 2) + s_bias
    if same:
        K = K + s_white * np.eye(len(t))
    return K


def compound_grad(t: np.ndarray, s: np.ndarray | None, log_params: np.ndarray, G: np.ndarray):
    """Gradients of sum(G * K(t, s)) w.r.t. the log-parameters and s (None when s is None)."""
    s_rbf, l, s_white, s_bias = np.exp(log_params)
    same = s is None
    other = t if same else s
    d = t[:, None] - other[None, :]
    R = s_rbf * np.exp(-0.5 * d ** 2 / l ** 2)
    GR = G * R
    g = np.array([GR.sum(), (GR * d ** 2).sum() / l ** 2, s_white * np.trace(G) if same else 0.0,
                  s_bias * G.sum()])
    gs = None if same else (GR * d).sum(axis=0) / l ** 2
    return g, gs


def chol(K: np.ndarray) -> np.ndarray:
    """Cholesky factor, adding escalating jitter only when the matrix is not numerically positive
    definite (the matrices here are PSD up to round-off)."""
    try:
        return chol_strict(K)
    except np.linalg.LinAlgError:
        pass
    jitter = JITTER * max(np.mean(np.diag(K)), 1e-12)
    for _ in range(8):
        try:
            return chol_strict(K + jitter * np.eye(len(K)))
        except np.linalg.LinAlgError:
            jitter *= 10
    raise np.linalg.LinAlgError("matrix is not positive definite even with jitter")


# LAPACK directly: the hyper-parameter objective factors a few 20 x 20 and 70 x 70 matrices per
# evaluation, where numpy's and scipy.linalg's checking wrappers cost 3 to 8 times the work

def chol_strict(K: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor; LinAlgError when K is not numerically positive definite."""
    L, info = lapack.dpotrf(K, lower=1, clean=1)
    if info != 0:
        raise np.linalg.LinAlgError("matrix is not positive definite")
    return L


def tri_inverse(L: np.ndarray) -> np.ndarray:
    """Inverse of a lower-triangular matrix."""
    inverse, info = lapack.dtrtri(L, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("singular triangular factor")
    return inverse
