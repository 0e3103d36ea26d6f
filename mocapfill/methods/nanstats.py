"""Column medians and quantiles of 2-D arrays with NaN, in one sort: numpy's nanmedian and
nanquantile along an axis loop over the columns in Python (apply_along_axis), which was a tenth
of a heavy `local` repair (rigid_groups calls them on small arrays thousands of times). Equal to
numpy's to the bit (its 'linear' method; tests/test_local.py)."""
from __future__ import annotations

import numpy as np


def _sorted_counts(a: np.ndarray):
    return np.sort(a, axis=0), (~np.isnan(a)).sum(axis=0)  # NaN sorts last


def column_quantile(a: np.ndarray, q: float) -> np.ndarray:
    """np.nanquantile(a, q, axis=0) of a 2-D array (NaN for a column with no number)."""
    ordered, n = _sorted_counts(a)
    out = np.full(a.shape[1], np.nan)
    cols = np.flatnonzero(n > 0)
    virtual = (n[cols] - 1.0) * q
    below = np.floor(virtual)
    gamma = virtual - below
    lo = ordered[below.astype(int), cols]
    hi = ordered[np.minimum(below.astype(int) + 1, n[cols] - 1), cols]
    diff = hi - lo
    # numpy's _lerp: from the nearer end, so that q = 1 gives the largest value exactly
    out[cols] = np.where(gamma >= 0.5, hi - diff * (1 - gamma), lo + diff * gamma)
    return out


def column_median(a: np.ndarray) -> np.ndarray:
    """np.nanmedian(a, axis=0) of a 2-D array (NaN for a column with no number)."""
    ordered, n = _sorted_counts(a)
    out = np.full(a.shape[1], np.nan)
    cols = np.flatnonzero(n > 0)
    lo, hi = ordered[(n[cols] - 1) // 2, cols], ordered[n[cols] // 2, cols]
    out[cols] = np.where(n[cols] % 2 == 1, lo, (lo + hi) / 2)
    return out
