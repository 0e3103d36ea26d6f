"""Factor analysis of a trial's frames with missing entries, fitted by EM: x_t = mu + W z_t + e_t,
z_t ~ N(0, I_K), e_t ~ N(0, diag psi). Used by `local` (methods/local.py) as its third predictor:
the posterior mean of a missing marker given whatever is observed in its frame, which is what
carries a fill when most markers have gaps at once.

Every frame has its own set of observed coordinates O_t, so the E-step's posterior precision
M_t = I + sum_{d in O_t} w_d w_d^T / psi_d differs per frame; all of them come from one product of
the observation mask with the packed outer products of the scaled loadings (K(K+1)/2 columns),
and the M-step's per-coordinate sums of E[z z^T] from one more.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .packed import packed_outer, unpack


@dataclasses.dataclass
class Posterior:
    """q(z_t) for every frame: means m [F, K]; the precision depends on the frame only through its
    set of observed coordinates, so inverses and log-determinants are kept per pattern."""
    m: np.ndarray         # [F, K]
    b: np.ndarray         # [F, K] = M_t m_t
    Minv: np.ndarray      # [patterns, K, K]
    logdet: np.ndarray    # [patterns] log |M_p|
    index: np.ndarray     # [F] each frame's pattern
    counts: np.ndarray    # [patterns] frames per pattern
    patterns: np.ndarray  # [patterns, D] bool, observed coordinates


@dataclasses.dataclass
class FrameFactors:
    mu: np.ndarray    # [D]
    W: np.ndarray     # [D, K]
    psi: np.ndarray   # [D] noise variances
    trace: list       # observed-data log-likelihood before each M-step (EM never lowers it)

    def posterior(self, X: np.ndarray, drop: np.ndarray | None = None) -> Posterior:
        """q(z_t) given the observed entries of X [F, D] (less the columns `drop`, when given)."""
        O = ~np.isnan(X)
        if drop is not None:
            O[:, drop] = False
        K = self.W.shape[1]
        patterns, index, counts = observation_patterns(O)
        scaled = self.W / np.sqrt(self.psi)[:, None]
        M = unpack(patterns.astype(float) @ packed_outer(scaled), K)
        M[:, np.arange(K), np.arange(K)] += 1.0
        Minv = np.linalg.inv(M)
        b = (np.where(O, X - self.mu, 0.0) / self.psi) @ self.W
        m = np.einsum("fkl,fl->fk", Minv[index], b)
        return Posterior(m, b, Minv, np.linalg.slogdet(M)[1], index, counts, patterns)

    def predict(self, X: np.ndarray, drop: np.ndarray | None = None) -> np.ndarray:
        """E[x_t | observed entries of x_t] for every coordinate [F, D]."""
        return self.posterior(X, drop).m @ self.W.T + self.mu


def observation_patterns(O: np.ndarray):
    """The distinct rows of the mask O [F, D], each frame's row among them, and their counts
    (rows compared as packed bits: np.unique on the bool rows themselves is far slower)."""
    _, first, index, counts = np.unique(np.packbits(O, axis=1), axis=0, return_index=True,
                                        return_inverse=True, return_counts=True)
    return O[first], index.ravel(), counts


def log_likelihood(X: np.ndarray, model: FrameFactors, q: Posterior | None = None) -> float:
    """sum_t log N(x_t,O_t; mu_O, W_O W_O^T + diag psi_O), by the matrix determinant lemma and
    Woodbury through the frame's K x K posterior precision M_t (m_t^T M_t m_t = m_t^T b_t)."""
    O = ~np.isnan(X)
    q = q if q is not None else model.posterior(X)
    r = np.where(O, X - model.mu, 0.0)
    quad = (r ** 2 / model.psi).sum(axis=1) - np.einsum("fk,fk->f", q.m, q.b)
    logdet = q.logdet[q.index] + (O * np.log(model.psi)).sum(axis=1)
    return float(-0.5 * (quad + logdet + O.sum(axis=1) * np.log(2 * np.pi)).sum())


def fit(X: np.ndarray, factors: int, iterations: int = 30, tol: float = 1e-6) -> FrameFactors:
    """EM for factor analysis on the observed entries of X [F, D] (NaN = missing)."""
    F, D = X.shape
    K = max(1, min(factors, D - 1, F - 1))
    O = ~np.isnan(X)
    Of = O.astype(float)
    X0 = np.where(O, X, 0.0)
    n = np.maximum(Of.sum(axis=0), 1.0)
    mu = X0.sum(axis=0) / n
    centred = np.where(O, X - mu, 0.0)  # start: principal axes of the mean-filled frames
    _, S, Vt = np.linalg.svd(centred, full_matrices=False)
    W = Vt[:K].T * S[:K] / np.sqrt(F)
    floor = 1e-6 * max(float(np.var(centred)), 1e-300)
    psi = np.maximum(centred.var(axis=0) - (W ** 2).sum(axis=1), floor)
    iu, ju = np.triu_indices(K)
    model = FrameFactors(mu, W, psi, [])
    sx, sxx = X0.sum(axis=0), (X0 ** 2).sum(axis=0)
    for _ in range(iterations + 1):
        q = model.posterior(X)                                    # E-step
        model.trace.append(log_likelihood(X, model, q))           # of the current parameters
        if len(model.trace) > iterations or (
                len(model.trace) > 1 and abs(model.trace[-1] - model.trace[-2]) <= tol * abs(model.trace[-2])):
            break
        # per coordinate d, sum over its observed frames of E[z z^T] = M_t^-1 + m_t m_t^T
        A = unpack(q.patterns.T.astype(float) @ (q.counts[:, None] * q.Minv[:, iu, ju]) + Of.T @ packed_outer(q.m), K)
        sm, sxm = Of.T @ q.m, X0.T @ q.m
        G = np.zeros((D, K + 1, K + 1))                           # M-step: [w_d; mu_d] by regression
        G[:, :K, :K], G[:, :K, K], G[:, K, :K], G[:, K, K] = A, sm, sm, n
        sol = np.linalg.solve(G, np.concatenate([sxm, sx[:, None]], axis=1)[..., None])[..., 0]
        W, mu = sol[:, :K], sol[:, K]
        wm = np.einsum("dk,dk->d", W, sxm)
        e2 = (sxx - 2 * (wm + mu * sx) + np.einsum("dk,dkl,dl->d", W, A, W)
              + 2 * mu * np.einsum("dk,dk->d", W, sm) + n * mu ** 2)  # sum of E[(x - w.z - mu)^2]
        psi = np.maximum(e2 / n, floor)
        model = FrameFactors(mu, W, psi, model.trace)
    return model


@dataclasses.dataclass
class LeaveOut:
    """Predictions of one marker from the other observed coordinates of its frames, for every
    marker, without a new E-step each: the precision of a frame less one marker is a rank-3
    downdate of the frame's, inverted by Woodbury from the frame's inverse."""
    model: FrameFactors
    X: np.ndarray      # [F, D] the data the frames' posteriors condition on
    q: Posterior

    @classmethod
    def of(cls, model: FrameFactors, X: np.ndarray) -> LeaveOut:
        return cls(model, X, model.posterior(X))

    def predict(self, cols: np.ndarray, start: int, stop: int) -> np.ndarray:
        """E[x_t,cols | x_t's other observed entries] for frames start..stop-1 [n, len(cols)]."""
        W, mu, psi = self.model.W[cols], self.model.mu[cols], self.model.psi[cols]
        X = self.X[start:stop, cols]
        seen = ~np.isnan(X)                                      # [n, c]: the coordinates to take out
        b = self.q.b[start:stop] - (np.where(seen, X - mu, 0.0) / psi) @ W
        Minv = self.q.Minv[self.q.index[start:stop]]
        y = np.einsum("fkl,fl->fk", Minv, b)
        U = (W / np.sqrt(psi)[:, None])[None] * seen[:, :, None]  # [n, c, K], rows of unseen coordinates 0
        V = np.einsum("fkl,fcl->fkc", Minv, U)                   # M^-1 U^T
        S = np.eye(len(cols)) - np.einsum("fck,fkd->fcd", U, V)  # I - U M^-1 U^T
        y += np.einsum("fkc,fc->fk", V, np.linalg.solve(S, np.einsum("fck,fk->fc", U, y)[..., None])[..., 0])
        return y @ W.T + mu
