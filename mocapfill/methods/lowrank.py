"""Nuclear-norm matrix completion on the N x (T.D) matrix (time and dimensions concatenated per
sequence, as the thesis uses them): `svt` (Cai, Candes & Shen 2010) and `fpc` (Ma, Goldfarb &
Chen 2011). Both keep at most `rank` singular values (N_h = 64, Table 6.2) and run at most
`max_iter` iterations (N_GD = 1000).
"""
from __future__ import annotations

import numpy as np

from .. import progress
from . import Completion, Method, positive


def top_svd(X: np.ndarray, rank: int):
    """Thin SVD truncated to `rank`. For a wide matrix (N << T.D) the eigen-decomposition of the
    N x N Gram matrix costs N^2 T D instead of the full SVD's; the singular values kept by the
    thresholds are the large ones, for which it is accurate."""
    n1, n2 = X.shape
    if n1 * 4 <= n2:
        gram = X @ X.T
        evals, U = np.linalg.eigh(gram)
        order = np.argsort(evals)[::-1][:rank]
        s = np.sqrt(np.maximum(evals[order], 0.0))
        U = U[:, order]
        keep = s > 1e-12 * max(s[0] if s.size else 0.0, 1e-300)
        U, s = U[:, keep], s[keep]
        Vt = (U.T @ X) / s[:, None]
        return U, s, Vt
    U, s, Vt = np.linalg.svd(X, full_matrices=False)
    return U[:, :rank], s[:rank], Vt[:rank]


def shrink(X: np.ndarray, threshold: float, rank: int) -> tuple[np.ndarray, int]:
    """Singular value soft-thresholding D_threshold(X), at most `rank` values kept."""
    U, s, Vt = top_svd(X, rank)
    s = np.maximum(s - threshold, 0.0)
    kept = int((s > 0).sum())
    return (U[:, :kept] * s[:kept]) @ Vt[:kept], kept


def loadings(X: np.ndarray, rank: int) -> np.ndarray:
    """Per-sequence loadings of the completed matrix: U S of its SVD (for eq. 6.46)."""
    U, s, _ = top_svd(X, rank)
    return U * s


def observed_matrix(Y: np.ndarray):
    """The N x (T.D) matrix's observed mask and its values with the gaps at 0, P_Omega(M)."""
    M = Y.reshape(Y.shape[0], -1)
    omega = ~np.isnan(M)
    return omega, np.where(omega, M, 0.0)


class SVT(Method):
    name = "svt"
    summary = "Singular value thresholding (Cai, Candes & Shen 2010) on the N x (T.D) matrix"
    reference = "Cai, Candes & Shen, SIAM J. Optim. 20(4), 2010"

    def __init__(self, rank: int = 64, max_iter: int = 1000, tau_factor: float = 5.0,
                 step_factor: float = 1.2, tol: float = 1e-4):
        self.rank = positive("rank", rank, integer=True)
        self.max_iter = positive("max_iter", max_iter, integer=True)
        self.tau_factor = positive("tau_factor", tau_factor)
        self.step_factor = positive("step_factor", step_factor)
        self.tol = positive("tol", tol)

    def _fit(self, Y, rng, context):
        omega, PM = observed_matrix(Y)
        n1, n2 = PM.shape
        tau = self.tau_factor * np.sqrt(n1 * n2)          # the paper's tau = 5n, for n1 x n2
        delta = self.step_factor * n1 * n2 / omega.sum()  # delta = 1.2 / p
        norm_pm = np.linalg.norm(PM)
        spectral = top_svd(PM, 1)[1][0] if norm_pm > 0 else 1.0
        k0 = int(np.ceil(tau / (delta * spectral)))        # "kicking": skip the iterations with X = 0
        Z = k0 * delta * PM
        X = np.zeros_like(PM)
        trace = []
        converged = False
        for it in range(self.max_iter):
            progress.step("svt iteration", it + 1, self.max_iter)
            X, kept = shrink(Z, tau, self.rank)
            residual = np.where(omega, PM - X, 0.0)
            rel = np.linalg.norm(residual) / max(norm_pm, 1e-300)
            trace.append(float(rel))
            if rel < self.tol:
                converged = True
                break
            Z += delta * residual
        return Completion(mean=X.reshape(Y.shape), trace=trace,
                          info={"iterations": len(trace), "converged": converged, "rank": kept,
                                "objective": "relative residual on observed",
                                "loadings": loadings(X, max(kept, 1))})


class FPC(Method):
    name = "fpc"
    summary = "Fixed-point continuation for nuclear-norm completion (Ma, Goldfarb & Chen 2011) on N x (T.D)"
    reference = "Ma, Goldfarb & Chen, Math. Program. 128, 2011"

    def __init__(self, rank: int = 64, max_iter: int = 1000, step: float = 1.0, eta: float = 0.25,
                 mu_final: float = 1e-4, xtol: float = 1e-5):
        self.rank = positive("rank", rank, integer=True)
        self.max_iter = positive("max_iter", max_iter, integer=True)
        if not 0 < step < 2:
            raise ValueError("step must be in (0, 2)")
        self.step = float(step)
        if not 0 < eta < 1:
            raise ValueError("eta must be in (0, 1)")
        self.eta = float(eta)
        self.mu_final = positive("mu_final", mu_final)
        self.xtol = positive("xtol", xtol)

    def _fit(self, Y, rng, context):
        omega, PM = observed_matrix(Y)
        spectral = top_svd(PM, 1)[1][0] if np.any(PM) else 1.0
        mu = self.eta * spectral                 # mu_1 = eta ||P(M)||_2, then mu <- max(eta mu, mu_bar)
        mu_bar = self.mu_final * spectral
        X = np.zeros_like(PM)
        trace = []
        iterations = 0
        converged = False  # the last continuation stage (mu = mu_bar) met xtol before the cap
        while iterations < self.max_iter:
            settled = False
            for _ in range(self.max_iter - iterations):
                progress.step("fpc iteration", iterations + 1, self.max_iter)
                gradient = np.where(omega, X - PM, 0.0)
                X_new, kept = shrink(X - self.step * gradient, self.step * mu, self.rank)
                iterations += 1
                change = np.linalg.norm(X_new - X) / max(1.0, np.linalg.norm(X))
                X = X_new
                # trace: the data term 1/2 ||P(X - M)||^2 (mu falls along the continuation)
                trace.append(float(0.5 * np.sum(np.where(omega, X - PM, 0.0) ** 2)))
                if change < self.xtol:
                    settled = True
                    break
            if mu <= mu_bar:
                converged = settled
                break
            mu = max(self.eta * mu, mu_bar)
        return Completion(mean=X.reshape(Y.shape), trace=trace,
                          info={"iterations": iterations, "converged": converged, "rank": kept,
                                "objective": "half squared residual on observed",
                                "loadings": loadings(X, max(kept, 1))})
