"""Interpolation along time: the thesis's baseline (`interp`).

Each gap of each (sequence, dimension) column is filled by the discrete Laplace equation: the
second difference is zero at every frame whose stencil touches a missing value, solved in the
least-squares sense with the observed values as boundary conditions (the approach of Matlab's
`inpaint_nans`, which the thesis's "solution of a partial differential equation" refers to).
Inside a gap that is close to linear interpolation; at the ends of a sequence it extrapolates
linearly. A column with one observed value is filled with it; one with none gets the
(normalised) mean 0.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from . import Completion, Method


def laplace_fill(columns: np.ndarray) -> np.ndarray:
    """Fill the NaN of every row of `columns[C, T]` (one time series per row), all in one sparse
    least-squares solve."""
    X = np.array(columns, dtype=np.float64)
    C, T = X.shape
    missing = np.isnan(X)
    counts = (~missing).sum(axis=1)
    none = counts == 0
    X[none] = 0.0
    single = counts == 1
    if single.any():
        X[single] = np.nanmax(np.where(missing[single], -np.inf, X[single]), axis=1, keepdims=True)
    todo = missing & (counts >= 2)[:, None]
    if T < 3 or not todo.any():
        if todo.any():  # T == 2 with one missing: impossible since counts >= 2; kept for safety
            X[todo] = np.nanmean(X, axis=1, keepdims=True).repeat(T, 1)[todo]
        return X
    unknown = -np.ones((C, T), dtype=np.int64)
    unknown[todo] = np.arange(todo.sum())
    # equation at (c, t), t = 1..T-2, when any of t-1, t, t+1 is unknown: x[t-1] - 2x[t] + x[t+1] = 0
    touch = todo[:, :-2] | todo[:, 1:-1] | todo[:, 2:]
    rows_c, rows_t = np.nonzero(touch)
    rows_t = rows_t + 1
    n_eq = rows_c.size
    data, ri, ci = [], [], []
    rhs = np.zeros(n_eq)
    eq = np.arange(n_eq)
    for offset, weight in ((-1, 1.0), (0, -2.0), (1, 1.0)):
        t = rows_t + offset
        idx = unknown[rows_c, t]
        is_unknown = idx >= 0
        ri.append(eq[is_unknown])
        ci.append(idx[is_unknown])
        data.append(np.full(is_unknown.sum(), weight))
        rhs[~is_unknown] -= weight * X[rows_c[~is_unknown], t[~is_unknown]]
    A = scipy.sparse.csr_matrix((np.concatenate(data), (np.concatenate(ri), np.concatenate(ci))),
                                shape=(n_eq, int(todo.sum())))
    # normal equations: banded within each column, SPD whenever the column has two observed values
    solution = scipy.sparse.linalg.spsolve((A.T @ A).tocsc(), A.T @ rhs)
    X[todo] = solution[unknown[todo]]
    return X


class Interpolation(Method):
    name = "interp"
    summary = "Discrete Laplace (inpaint_nans-style) interpolation along time, linear extrapolation at the ends"
    reference = "thesis 6.3.1.1, 'Interpolation'"
    independent_sequences = True  # (affine in the data: normalising commutes with it)

    def __init__(self):
        pass

    def _fit(self, Y, rng, context):
        N, T, D = Y.shape
        columns = Y.transpose(0, 2, 1).reshape(N * D, T)
        filled = laplace_fill(columns).reshape(N, D, T).transpose(0, 2, 1)
        return Completion(mean=filled, info={"columns": N * D})
