"""Gaussian chains: a Gaussian over x_1..x_T whose precision J is block tridiagonal, in information
form (J and the linear term h, mean J^-1 h), batched over a leading axis.

This is the shape of every temporal posterior in the product: the VB posterior of the AR1
factors, and the Gibbs conditionals of the tensor models' temporal loadings and LDS states. One
forward elimination (the Schur complements S_t = J_tt - J_(t-1,t)^T S_(t-1)^-1 J_(t-1,t), an
information-form Kalman filter) then either a backward smoothing pass (Rauch-Tung-Striebel:
means, marginal and lag-one covariances, log|J|) or backward sampling (an exact joint draw,
forward-filtering backward-sampling).

`diag` [T, B, K, K] are the blocks J_tt. `offdiag` is J_(t,t+1), the same for every t: either
[B, K] (a diagonal block, as for random walks) or [B, K, K].
"""
from __future__ import annotations

import numpy as np


def random_walk_weights(T: int) -> np.ndarray:
    """The multiple of the step precision on each diagonal block J_tt of a random walk
    x_1 ~ N(mu, 1/lambda), x_t ~ N(x_(t-1), 1/lambda): 2 (its own step and the next), 1 at t = T;
    the coupling is J_(t,t+1) = -lambda."""
    weight = np.full(T, 2.0)
    weight[-1] = 1.0
    return weight


def _left(off, X):
    """off^T X for the coupling block (X [B, K] or [B, K, K])."""
    if off.ndim == 2:
        return off[:, :, None] * X if X.ndim == 3 else off * X
    offT = off.transpose(0, 2, 1)
    return offT @ X if X.ndim == 3 else _mv(offT, X)


def _mv(M, x):
    """M x for M [B, K, K], x [B, K], each row's sum in a fixed order: BLAS's matrix-vector
    kernels sum in an order that depends on where the numbers lie in memory, so a chain smoothed
    beside others (lds.run_em's batched E steps) got other last bits than alone."""
    return np.einsum("...ij,...j->...i", M, x)


def _right(X, off, out=None):
    """X off for X [B, K, K] (into `out` when given)."""
    if off.ndim == 2:
        return np.multiply(X, off[:, None, :], out=out)
    return np.matmul(X, off, out=out)


def _forward(diag, offdiag, rhs):
    """S_t^-1, the Cholesky factors of S_t, the forward information g_t, log|J|, and the products
    S_t^-1 J_(t,t+1) for t < T (the backward pass's smoother gains, computed here once)."""
    T = diag.shape[0]
    P = np.empty_like(diag)    # S_t^-1
    chol = np.empty_like(diag)  # Cholesky factors of S_t
    PJ = np.empty((max(T - 1, 0),) + diag.shape[1:])  # S_t^-1 J_(t,t+1)
    g = np.empty_like(rhs)
    for t in range(T):
        if t:
            _right(P[t - 1], offdiag, out=PJ[t - 1])
            S = diag[t] - _left(offdiag, PJ[t - 1])
            # J_(t-1,t)^T S_(t-1)^-1 g_(t-1) = (S_(t-1)^-1 J_(t-1,t))^T g_(t-1): one product a step
            g[t] = rhs[t] - _mv(PJ[t - 1].transpose(0, 2, 1), g[t - 1])
        else:
            S = diag[0]
            g[0] = rhs[0]
        S = 0.5 * (S + S.transpose(0, 2, 1))
        chol[t] = np.linalg.cholesky(S)
        P[t] = np.linalg.inv(S)
    logdet = 2.0 * np.log(np.diagonal(chol, axis1=2, axis2=3)).sum(axis=(0, 2))
    return P, chol, g, logdet, PJ


def _forward_inverses(diag, offdiag, rhs):
    """_forward for the smoother: S_t^-1 (both triangles) without the Cholesky factors, g_t,
    log|J| and S_t^-1 J_(t,t+1). Each S_t, formed in one scratch array, is inverted from its
    Cholesky factor into P[t] (spd.StepInverse: dposv against the identity, 8.4 us a matrix at
    K = 18 where numpy's LU inverse took 11-16; it reads the upper triangle, so S_t need not be
    symmetrised first)."""
    from .spd import StepInverse
    T, B, K = rhs.shape
    P = np.empty(diag.shape)   # S_t^-1, each step's blocks contiguous for LAPACK
    P[:] = np.eye(K)           # ... the identity first: the right-hand sides of its solve
    PJ = np.empty((max(T - 1, 0),) + diag.shape[1:])
    g = np.empty(rhs.shape)
    S = np.empty(diag.shape[1:])  # S_t, overwritten by its factor
    diagonals = np.empty(rhs.shape)  # the factors' diagonals, for log|J|
    invert = StepInverse(S, P)
    for t in range(T):
        if t:
            _right(P[t - 1], offdiag, out=PJ[t - 1])
            np.subtract(diag[t], _left(offdiag, PJ[t - 1]), out=S)
            g[t] = rhs[t] - _mv(PJ[t - 1].transpose(0, 2, 1), g[t - 1])
        else:
            S[:] = diag[0]
            g[0] = rhs[0]
        invert(t)
        diagonals[t] = S.diagonal(0, 1, 2)
    logdet = 2.0 * np.log(diagonals).sum(axis=(0, 2))
    return P, g, logdet, PJ


def _coupled(offdiag, x):
    """J_(t,t+1) x_(t+1) for x [B, K]."""
    if offdiag.ndim == 2:
        return offdiag * x
    return _mv(offdiag, x)


def smooth(diag: np.ndarray, offdiag: np.ndarray, rhs: np.ndarray, full_cross: bool = False):
    """Means [T, B, K], marginal covariances [T, B, K, K], the diagonals of Cov(x_t, x_(t+1))
    [T-1, B, K] (with `full_cross` the whole blocks [T-1, B, K, K]) and log|J| [B].

    Blocks of K >= LAPACK_K are inverted one by one from their Cholesky factors
    (_forward_inverses), smaller ones by numpy's batched LU (_forward). In one thread: split in
    two, the per-matrix LAPACK calls spend the time gained handing the GIL over (a 5000-frame
    trial's E step at K = 27: 0.16 s in one thread, 0.17 in two), and numpy's path with its
    einsum products gains nothing either (benchmarks/bench_lds_chain.py: 0.265 s against 0.266).
    A repair runs its fill and its validation fit side by side in two processes instead
    (repair._side_by_side)."""
    T, B = diag.shape[:2]
    K = rhs.shape[2]
    mean = np.empty_like(rhs)
    cov = np.empty_like(diag)
    cross = np.empty((max(T - 1, 0),) + (diag.shape[1:] if full_cross else rhs.shape[1:]))

    from .spd import lapack_available
    by_lapack = K >= LAPACK_K and lapack_available()

    if by_lapack:
        P, g, logdet, PJ = _forward_inverses(diag, offdiag, rhs)
    else:
        P, _, g, logdet, PJ = _forward(diag, offdiag, rhs)
    Pg = _mv(P.reshape(-1, K, K), g.reshape(-1, K)).reshape(g.shape)  # S_t^-1 g_t, every t at once
    mean[T - 1] = Pg[T - 1]
    cov[T - 1] = P[T - 1]
    gain_cov = np.empty(P.shape[1:])  # -Cov(x_t, x_(t+1)) = S_t^-1 J_(t,t+1) Cov(x_(t+1))
    for t in range(T - 2, -1, -1):
        # the smoother gain is -S_t^-1 J_(t,t+1) = -PJ[t]: the signs cancel in cov[t]
        mean[t] = Pg[t] - _mv(PJ[t], mean[t + 1])
        np.matmul(PJ[t], cov[t + 1], out=gain_cov)
        np.add(P[t], gain_cov @ PJ[t].transpose(0, 2, 1), out=cov[t])
        if full_cross:
            np.negative(gain_cov, out=cross[t])
        else:
            cross[t] = -np.einsum("bkk->bk", gain_cov)
    return mean, cov, cross, logdet


LAPACK_K = 10  # from here spd.invert beats numpy's cholesky + inv (dpotrf + dpotri: 3.7 against 6.2 us at K = 12)


def sample(diag: np.ndarray, offdiag: np.ndarray, rhs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One exact joint draw x_1..x_T [T, B, K] (forward filtering, backward sampling):
    x_T ~ N(S_T^-1 g_T, S_T^-1), x_t | x_(t+1) ~ N(S_t^-1 (g_t - J_(t,t+1) x_(t+1)), S_t^-1)."""
    T = diag.shape[0]
    P, chol, g, _, _ = _forward(diag, offdiag, rhs)
    noise = rng.standard_normal(rhs.shape)
    x = np.empty_like(rhs)
    for t in range(T - 1, -1, -1):
        target = g[t] if t == T - 1 else g[t] - _coupled(offdiag, x[t + 1])
        # L^-T eps has covariance (L L^T)^-1 = S_t^-1
        x[t] = _mv(P[t], target) + np.linalg.solve(chol[t].transpose(0, 2, 1),
                                                                       noise[t][..., None])[..., 0]
    return x
