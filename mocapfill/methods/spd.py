"""Many small symmetric positive-definite systems at once: Cholesky factor, solve, inverse.

The factor models need, for each of up to T.D precisions Lambda (N_h x N_h), log|Lambda|,
Lambda^-1 r for one or a few right-hand sides r, and the covariance Lambda^-1 itself (its second
moments enter the next masked sums, eqs. 6.22 and 6.27). numpy's batched inverse is LU-based
(2 K^3 flops) and ignores the symmetry; LAPACK's dposv (dpotrf + dpotrs) and dpotri do it in
K^3 on one triangle.
They are reached through SciPy's public `scipy.linalg.cython_lapack` function pointers and called
with ctypes, which releases the GIL during each call: scipy.linalg.lapack's wrappers and
scipy.linalg.inv(assume_a='pos') hold it (measured: two threads ran no faster than one).
Measured at K = 64, 6 510 matrices, two threads: 0.28 s against 0.55 s for numpy's
cholesky + inv (benchmarks/bench_mgpds.py prints both).

Matrices are C-ordered [n, K, K] and only their upper triangles are read and written: a
C-ordered upper triangle is LAPACK's (column-major) lower one, hence uplo = 'L' throughout.
"""
from __future__ import annotations

import ctypes
import functools

import numpy as np

_INT_P = ctypes.POINTER(ctypes.c_int)


@functools.cache
def _routines():
    """(dposv, dpotri) as ctypes functions, or None when this SciPy does not export
    them with the LP64 signatures assumed below (then numpy does the work, more slowly)."""
    try:
        from scipy.linalg import cython_lapack
        capsules = cython_lapack.__pyx_capi__
        get_name = ctypes.pythonapi.PyCapsule_GetName
        get_name.restype, get_name.argtypes = ctypes.c_char_p, [ctypes.py_object]
        get_pointer = ctypes.pythonapi.PyCapsule_GetPointer
        get_pointer.restype, get_pointer.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
        double = "__pyx_t_5scipy_6linalg_13cython_lapack_d *"
        expected = {"dposv": f"void (char *, int *, int *, {double}, int *, {double}, int *, int *)",
                    "dpotri": f"void (char *, int *, {double}, int *, int *)"}
        found = []
        for name, signature in expected.items():
            capsule = capsules[name]
            if get_name(capsule).decode() != signature:
                return None
            if name == "dposv":
                prototype = ctypes.CFUNCTYPE(None, ctypes.c_char_p, _INT_P, _INT_P, ctypes.c_void_p, _INT_P,
                                             ctypes.c_void_p, _INT_P, _INT_P)
            else:
                prototype = ctypes.CFUNCTYPE(None, ctypes.c_char_p, _INT_P, ctypes.c_void_p, _INT_P, _INT_P)
            found.append(prototype(get_pointer(capsule, get_name(capsule))))
        return tuple(found)
    except (ImportError, AttributeError, KeyError, TypeError, ValueError):
        return None


# resolved now, at import: a library first loaded inside threadpoolctl's limits is not limited
# (SciPy's OpenBLAS then ran two threads in each of two Python threads, 3 times slower)
_routines()


def lapack_available() -> bool:
    return _routines() is not None


def factor_solve_invert(mats: np.ndarray, rhs: np.ndarray, starts: np.ndarray, counts: np.ndarray,
                        use_lapack: bool = True) -> np.ndarray:
    """In place, for every SPD matrix A = mats[x] (C-ordered, upper triangle read):
    rhs[starts[x]:starts[x] + counts[x]] (rows) become A^-1 times themselves, and the upper
    triangle of mats[x] becomes that of A^-1. Returns log|A| per matrix. Raises
    np.linalg.LinAlgError for a matrix that is not positive definite."""
    n, K = len(mats), mats.shape[-1]
    if not (mats.flags.c_contiguous and rhs.flags.c_contiguous) or mats.dtype != np.float64 \
            or rhs.dtype != np.float64:
        raise ValueError("factor_solve_invert needs C-contiguous float64 arrays")
    routines = _routines() if use_lapack else None
    if routines is None:
        return _numpy_factor_solve_invert(mats, rhs, starts, counts)
    posv, potri = routines
    order, info, nrhs = ctypes.c_int(K), ctypes.c_int(0), ctypes.c_int(0)
    k, i, m = ctypes.byref(order), ctypes.byref(info), ctypes.byref(nrhs)
    uplo = b"L"
    base, step = mats.ctypes.data, K * K * 8
    rhs_base, row = rhs.ctypes.data, K * 8
    # dposv factors and solves in one call, dpotri inverts from the factor: two calls per matrix,
    # each a GIL hand-over between the two threads (three calls: the iteration 7 % slower)
    for x, (start, count) in enumerate(zip(starts.tolist(), counts.tolist())):
        nrhs.value = count
        posv(uplo, k, m, base + x * step, k, rhs_base + start * row, k, i)
        if info.value != 0:
            raise np.linalg.LinAlgError(f"matrix {x} of the batch is not positive definite")
    logdet = 2.0 * np.log(np.einsum("xii->xi", mats)).sum(axis=1)
    for x in range(n):
        potri(uplo, k, base + x * step, k, i)
    return logdet


def _numpy_factor_solve_invert(mats, rhs, starts, counts):
    """The same with numpy's batched LAPACK loops (LU inverse): both triangles are filled."""
    full = np.triu(mats) + np.swapaxes(np.triu(mats, 1), -1, -2)
    logdet = 2.0 * np.log(np.einsum("xii->xi", np.linalg.cholesky(full))).sum(axis=1)
    mats[:] = np.linalg.inv(full)
    counts = np.asarray(counts, dtype=np.intp)
    owner = np.repeat(np.arange(len(mats)), counts)
    before = np.cumsum(counts) - counts  # rows of the matrices before x, within this batch
    rows = np.repeat(np.asarray(starts, dtype=np.intp) - before, counts) + np.arange(counts.sum())
    rhs[rows] = np.einsum("xij,xj->xi", mats[owner], rhs[rows])
    return logdet
