"""Stacks of symmetric K x K matrices kept as their K(K+1)/2 upper-triangle entries.

The masked sums the factor models need (sum over observed entries of <f f^T> or <w w^T>, thesis
eqs. 6.22 and 6.27; the Gibbs samplers' conditional precisions) are linear in the entries of
symmetric matrices, so as products with packed stacks they take half the BLAS work and half the
memory of the full K^2 layout. A packed row is the upper triangle row by row, so packing,
unpacking one triangle and outer products are K slice operations; the full symmetric unpack is a
gather along one flat axis (np.take): numpy's fancy indexing measured 5 (rows) to 15 (two index
arrays) times slower on these sizes.
"""
from __future__ import annotations

import functools

import numpy as np


@functools.lru_cache(maxsize=16)
def _indices(K: int):
    iu, ju = np.triu_indices(K)
    position = np.empty((K, K), dtype=np.intp)
    position[iu, ju] = np.arange(len(iu))
    position[ju, iu] = np.arange(len(iu))
    return iu, ju, iu * K + ju, position.ravel()


@functools.lru_cache(maxsize=16)
def _row_offsets(K: int) -> np.ndarray:
    """Packed rows are the upper triangle row by row: row i of the matrix is entries
    offsets[i]:offsets[i + 1] (columns i..K-1), so packing and unpacking the upper triangle are K
    slice copies (1.5 to 2.7 times faster than one gather at K = 64, measured)."""
    return np.r_[0, np.cumsum(np.arange(K, 0, -1))]


def packed_outer(U: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The K(K+1)/2 distinct entries of u u^T for every row u of U [X, K]. Products of packed
    outer products are packed Hadamard products: (a a^T o b b^T) = (a o b)(a o b)^T."""
    K = U.shape[1]
    offsets = _row_offsets(K)
    out = np.empty((len(U), K * (K + 1) // 2)) if out is None else out
    for i in range(K):
        np.multiply(U[:, i:i + 1], U[:, i:], out=out[:, offsets[i]:offsets[i + 1]])
    return out


def unpack_upper(packed: np.ndarray, out: np.ndarray, scale: float = 1.0, diagonal=None) -> np.ndarray:
    """[X, K(K+1)/2] -> the upper triangles of out [X, K, K] (the strict lower ones untouched),
    times `scale` and with `diagonal` [K] added to every diagonal, in the same pass."""
    offsets = _row_offsets(out.shape[-1])
    for i in range(out.shape[-1]):
        np.multiply(packed[:, offsets[i]:offsets[i + 1]], scale, out=out[:, i, i:])
        if diagonal is not None:
            out[:, i, i] += diagonal[i]
    return out


def pack_upper_plus_outer(full: np.ndarray, U: np.ndarray, out: np.ndarray) -> np.ndarray:
    """The upper triangles of full [X, K, K] + u u^T for the rows u of U [X, K], packed into out:
    second moments S + m m^T in one pass (no temporary for the outer products)."""
    offsets = _row_offsets(full.shape[-1])
    for i in range(full.shape[-1]):
        row = out[:, offsets[i]:offsets[i + 1]]
        np.multiply(U[:, i:i + 1], U[:, i:], out=row)
        row += full[:, i, i:]
    return out


def pack_upper(full: np.ndarray, out: np.ndarray) -> np.ndarray:
    """The upper triangles of full [X, K, K] -> out [X, K(K+1)/2] (the strict lower ones unread)."""
    offsets = _row_offsets(full.shape[-1])
    for i in range(full.shape[-1]):
        out[:, offsets[i]:offsets[i + 1]] = full[:, i, i:]
    return out


def packed_second_moments(mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """<x x^T> = m m^T + S for every row, packed: mean [X, K], cov [X, K, K] -> [X, K(K+1)/2]."""
    return pack_upper_plus_outer(cov, mean, np.empty((len(mean), mean.shape[1] * (mean.shape[1] + 1) // 2)))


def unpack(packed: np.ndarray, K: int) -> np.ndarray:
    """[..., K(K+1)/2] -> [..., K, K], symmetric."""
    _, _, _, position = _indices(K)
    return np.take(packed, position, axis=-1).reshape(packed.shape[:-1] + (K, K))


def inner_weights(K: int) -> np.ndarray:
    """w with <A, B> = sum(w * a * b) for packed symmetric A, B: an off-diagonal entry counts twice."""
    iu, ju, _, _ = _indices(K)
    return np.where(iu == ju, 1.0, 2.0)


def diagonal_positions(K: int) -> np.ndarray:
    """Where the diagonal entries sit in a packed row."""
    iu, ju, _, _ = _indices(K)
    return np.flatnonzero(iu == ju)


def upper_positions(K: int) -> np.ndarray:
    """Flat indices (into K * K) of the packed entries: packed = full.reshape(-1, K * K)[:, these]."""
    return _indices(K)[2]
