"""Stacks of symmetric K x K matrices kept as their K(K+1)/2 upper-triangle entries.

The masked sums the factor models need (sum over observed entries of <f f^T> or <w w^T>, thesis
eqs. 6.22 and 6.27; the Gibbs samplers' conditional precisions) are linear in the entries of
symmetric matrices, so as products with packed stacks they take half the BLAS work and half the
memory of the full K^2 layout. Packing and unpacking are gathers along one flat axis (np.take):
numpy's fancy indexing measured 5 (rows) to 15 (two index arrays) times slower on these sizes.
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


def packed_outer(U: np.ndarray) -> np.ndarray:
    """The K(K+1)/2 distinct entries of u u^T for every row u of U [X, K]. Products of packed
    outer products are packed Hadamard products: (a a^T o b b^T) = (a o b)(a o b)^T."""
    iu, ju, _, _ = _indices(U.shape[1])
    return np.take(U, iu, axis=1) * np.take(U, ju, axis=1)


def packed_second_moments(mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """<x x^T> = m m^T + S for every row, packed: mean [X, K], cov [X, K, K] -> [X, K(K+1)/2]."""
    K = mean.shape[1]
    return np.take(cov.reshape(len(cov), K * K), upper_positions(K), axis=1) + packed_outer(mean)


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
