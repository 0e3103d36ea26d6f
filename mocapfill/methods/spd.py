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
C-ordered upper triangle is LAPACK's (column-major) lower one, hence uplo = 'L' throughout, and
packed.py's packed rows (the upper triangle row by row) are LAPACK's 'L' packed storage.

Two entry points: factor_solve_invert works in place on unpacked matrices (the few q(w_n));
gaussian_moments goes from packed precisions to packed second moments, unpacking, factorising,
inverting, adding m m^T and repacking each matrix in turn with BLAS/LAPACK calls while it is in
the L1 cache (the T.D precisions of q(f_ti)).
"""
from __future__ import annotations

import ctypes
import functools

import numpy as np

from .packed import diagonal_positions, pack_upper, unpack, unpack_upper

# the routines used, with their C signatures in SciPy's capsules (LP64: int is 32 bits); every
# argument is passed as a pointer (Fortran calling convention)
_LAPACK = "__pyx_t_5scipy_6linalg_13cython_lapack_d *"
_BLAS = "__pyx_t_5scipy_6linalg_11cython_blas_d *"
_SIGNATURES = {
    "dposv": ("lapack", f"void (char *, int *, int *, {_LAPACK}, int *, {_LAPACK}, int *, int *)"),
    "dpotri": ("lapack", f"void (char *, int *, {_LAPACK}, int *, int *)"),
    "dtpttr": ("lapack", f"void (char *, int *, {_LAPACK}, {_LAPACK}, int *, int *)"),
    "dtrttp": ("lapack", f"void (char *, int *, {_LAPACK}, int *, {_LAPACK}, int *)"),
    "daxpy": ("blas", f"void (int *, {_BLAS}, {_BLAS}, int *, {_BLAS}, int *)"),
    "dcopy": ("blas", f"void (int *, {_BLAS}, int *, {_BLAS}, int *)"),
    "dsyr": ("blas", f"void (char *, int *, {_BLAS}, {_BLAS}, int *, {_BLAS}, int *)"),
}


@functools.cache
def _routines():
    """{name: ctypes function} for _SIGNATURES, or None when this SciPy does not export them
    with the signatures assumed (then numpy does the work, more slowly)."""
    try:
        from scipy.linalg import cython_blas, cython_lapack
        modules = {"lapack": cython_lapack.__pyx_capi__, "blas": cython_blas.__pyx_capi__}
        get_name = ctypes.pythonapi.PyCapsule_GetName
        get_name.restype, get_name.argtypes = ctypes.c_char_p, [ctypes.py_object]
        get_pointer = ctypes.pythonapi.PyCapsule_GetPointer
        get_pointer.restype, get_pointer.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
        found = {}
        for name, (module, signature) in _SIGNATURES.items():
            capsule = modules[module][name]
            if get_name(capsule).decode() != signature:
                return None
            # CFUNCTYPE (not PYFUNCTYPE): ctypes releases the GIL for the call. No argtypes: every
            # argument is a pointer and is passed as a ctypes object (c_void_p, byref, c_char_p),
            # never a Python int (ctypes would pass it as a C int); unchecked, a call costs
            # 0.8 us instead of 1.6, and in two threads that time is spent holding the GIL
            function = ctypes.CFUNCTYPE(None)(get_pointer(capsule, get_name(capsule)))
            function.argtypes = None
            found[name] = function
        return found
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
    if mats.ndim != 3 or mats.shape[1] != mats.shape[2]:
        raise ValueError(f"factor_solve_invert: mats must be [n, K, K], not {mats.shape}")
    n, K = len(mats), mats.shape[-1]
    if not (mats.flags.c_contiguous and rhs.flags.c_contiguous) or mats.dtype != np.float64 \
            or rhs.dtype != np.float64:
        raise ValueError("factor_solve_invert needs C-contiguous float64 arrays")
    _check_rows("factor_solve_invert", rhs, K, starts, counts, n)
    routines = _routines() if use_lapack else None
    if routines is None:
        return _numpy_factor_solve_invert(mats, rhs, starts, counts)
    return _lapack_factor_solve_invert(routines, mats, rhs, zip(starts.tolist(), counts.tolist()))


def _lapack_factor_solve_invert(routines, mats, rhs, rows) -> np.ndarray:
    """factor_solve_invert's LAPACK loop, its arguments checked; rows: (start, count) per matrix."""
    n, K = mats.shape[:2]
    posv, potri = routines["dposv"], routines["dpotri"]
    order, info, nrhs = ctypes.c_int(K), ctypes.c_int(0), ctypes.c_int(0)
    k, i, m = ctypes.byref(order), ctypes.byref(info), ctypes.byref(nrhs)
    uplo = ctypes.c_char_p(b"L")
    base, step = mats.ctypes.data, K * K * 8
    rhs_base, row = rhs.ctypes.data, K * 8
    # dposv factors and solves in one call, dpotri inverts from the factor: two calls per matrix,
    # each a GIL hand-over between the two threads (three calls: the iteration 7 % slower)
    matrix, vectors = ctypes.c_void_p(), ctypes.c_void_p()
    for x, (start, count) in enumerate(rows):
        nrhs.value, matrix.value, vectors.value = count, base + x * step, rhs_base + start * row
        posv(uplo, k, m, matrix, k, vectors, k, i)
        if info.value != 0:
            raise np.linalg.LinAlgError(f"matrix {x} of the batch is not positive definite")
    logdet = 2.0 * np.log(np.einsum("xii->xi", mats)).sum(axis=1)
    for x in range(n):
        matrix.value = base + x * step
        potri(uplo, k, matrix, k, i)
    return logdet


def invert(mats: np.ndarray, use_lapack: bool = True, out: np.ndarray | None = None) -> np.ndarray:
    """Every SPD matrix mats[x] (C-ordered [n, K, K], upper triangle read) inverted, both
    triangles written: in place, or with `out` (the same shape, C-ordered) into out, mats then
    overwritten (by its Cholesky factor). Returns log|A| per matrix. dposv against the identity (dpotrf,
    then two triangular solves with K right-hand sides): at K = 18 8.4 us a matrix, where dpotrf +
    dpotri and the copy of the triangle dpotri leaves unwritten took 11.7, and numpy's LU inverse
    11-16. Raises np.linalg.LinAlgError for a matrix that is not positive definite."""
    if mats.ndim != 3 or mats.shape[1] != mats.shape[2]:
        raise ValueError(f"invert: mats must be [n, K, K], not {mats.shape}")
    n, K = mats.shape[:2]
    routines = _routines() if use_lapack else None
    if not mats.flags.c_contiguous or mats.dtype != np.float64:
        raise ValueError("invert needs a C-contiguous float64 array")
    if out is not None and (out.shape != mats.shape or not out.flags.c_contiguous or out.dtype != np.float64):
        raise ValueError("invert: out must be a C-contiguous float64 array of the shape of mats")
    if routines is None:
        none = np.zeros(n, dtype=np.intp)
        logdet = _numpy_factor_solve_invert(mats, np.empty((0, K)), none, none)
        if out is not None:
            out[:] = mats
        return logdet
    solution = np.empty_like(mats) if out is None else out
    solution[:] = _identity(K)
    StepInverse(mats, solution[None])(0)
    logdet = 2.0 * np.log(np.einsum("xii->xi", mats)).sum(axis=1)
    if out is None:
        mats[:] = solution
    return logdet


@functools.cache
def _identity(K: int) -> np.ndarray:
    return np.eye(K)


class StepInverse:
    """invert's loop for the steps of a chain (gaussian_chain._forward_inverses): each call
    inverts the batch `scratch` [B, K, K] (upper triangles read, overwritten by their Cholesky
    factors) into out[t] of `out` [T, B, K, K], which must hold the identity there beforehand
    (dposv's right-hand sides). The LAPACK arguments and the arrays' addresses are made once: a
    1-matrix invert call spent about 40 of its 50 us on them. Needs LAPACK (lapack_available)."""

    def __init__(self, scratch: np.ndarray, out: np.ndarray):
        B, K = scratch.shape[:2]
        if scratch.shape != (B, K, K) or out.shape[1:] != scratch.shape:
            raise ValueError(f"StepInverse: scratch [B, K, K] and out [T, B, K, K], not {scratch.shape} and {out.shape}")
        for a in (scratch, out):
            if not a.flags.c_contiguous or a.dtype != np.float64:
                raise ValueError("StepInverse needs C-contiguous float64 arrays")
        self._posv = _routines()["dposv"]
        self._order, self._info = ctypes.c_int(K), ctypes.c_int(0)
        self._k, self._i, self._uplo = ctypes.byref(self._order), ctypes.byref(self._info), ctypes.c_char_p(b"L")
        step = K * K * 8
        base, solved = scratch.ctypes.data, out.ctypes.data
        self._matrices = [ctypes.c_void_p(base + x * step) for x in range(B)]
        self._solved, self._step, self._per_t = solved, step, B * step
        self._vector = ctypes.c_void_p()
        self._scratch = scratch  # kept alive: the addresses are into it and out
        self._out = out

    def __call__(self, t: int) -> None:
        if not 0 <= t < len(self._out):  # LAPACK would write past the array
            raise IndexError(f"StepInverse: step {t} of {len(self._out)}")
        posv, k, i, uplo, vector = self._posv, self._k, self._i, self._uplo, self._vector
        first = self._solved + t * self._per_t
        for x, matrix in enumerate(self._matrices):
            vector.value = first + x * self._step
            posv(uplo, k, k, matrix, k, vector, k, i)
            if self._info.value != 0:
                raise np.linalg.LinAlgError(f"matrix {x} of the batch is not positive definite")


def _check_rows(name: str, rhs: np.ndarray, K: int, starts, counts, n: int) -> None:
    """Every shape the LAPACK loops would trust: without this a short array is written past its
    end by the ctypes path (the numpy path raises)."""
    starts, counts = np.asarray(starts), np.asarray(counts)
    if rhs.ndim != 2 or rhs.shape[1] != K:
        raise ValueError(f"{name}: rhs must be [rows, {K}], not {rhs.shape}")
    if starts.shape != (n,) or counts.shape != (n,):
        raise ValueError(f"{name}: starts and counts must give each of the {n} matrices its rows")
    if n and (counts.min() < 0 or starts.min() < 0 or (starts + counts).max() > len(rhs)):
        raise ValueError(f"{name}: starts and counts name rows outside the {len(rhs)} rows of rhs")


def _numpy_factor_solve_invert(mats, rhs, starts, counts):
    """The same with numpy's batched LAPACK loops (LU inverse): both triangles are filled."""
    full = np.triu(mats) + np.swapaxes(np.triu(mats, 1), -1, -2)
    logdet = 2.0 * np.log(np.einsum("xii->xi", np.linalg.cholesky(full))).sum(axis=1)
    mats[:] = np.linalg.inv(full)
    owner, rows = _owned_rows(starts, counts)
    rhs[rows] = np.einsum("xij,xj->xi", mats[owner], rhs[rows])
    return logdet


def _owned_rows(starts, counts):
    """For the numpy paths: the matrix owning each right-hand side, and that row's index in rhs
    (rows starts[x] .. starts[x] + counts[x] - 1 belong to matrix x)."""
    counts = np.asarray(counts, dtype=np.intp)
    owner = np.repeat(np.arange(len(counts)), counts)
    before = np.cumsum(counts) - counts  # rows of the matrices before x, within this batch
    return owner, np.repeat(np.asarray(starts, dtype=np.intp) - before, counts) + np.arange(counts.sum())


def gaussian_moments(packed: np.ndarray, diagonal: np.ndarray, rhs: np.ndarray, starts: np.ndarray,
                     counts: np.ndarray, rows_out: np.ndarray, second: np.ndarray, use_lapack: bool = True) -> np.ndarray:
    """Gaussian posteriors from packed precisions, their second moments written packed.

    For x in range(len(packed)): A = packed[x] (upper triangle, packed.py's layout, which is
    LAPACK's 'L' packed one) + diag(diagonal). In place, the rows r of rhs[starts[x]:starts[x] +
    counts[x]] become the means A^-1 r, and second[rows_out[r]] gets the packed A^-1 + m m^T of
    each. Returns log|A^-1| per matrix. Raises np.linalg.LinAlgError for a matrix that is not
    positive definite.

    Each matrix is unpacked (dtpttr), shifted (daxpy), factorised and solved (dposv), inverted
    (dpotri), given m m^T (dsyr) and repacked (dtrttp) while it sits in the L1 cache: as numpy
    passes over blocks of 256 matrices the same work read each block from memory four times.
    The calls are few on purpose: in two threads each ctypes call is a GIL hand-over, and each
    call per matrix more (a scaling, a copy of the diagonal) cost 25-45 ms over 6 510 matrices,
    measured; the caller folds any scale into the precisions and reads the variances off the
    second moments."""
    if packed.ndim != 2 or rhs.ndim != 2 or second.ndim != 2:
        raise ValueError("gaussian_moments: packed, rhs and second must be 2-d")
    n, P = packed.shape
    K = rhs.shape[1]
    if P != K * (K + 1) // 2 or second.shape[1] != P:
        raise ValueError(f"gaussian_moments: packed rows of {P} and second rows of {second.shape[1]} do not hold "
                         f"the {K * (K + 1) // 2} entries of a {K} x {K} triangle")
    if np.shape(diagonal) not in ((), (K,)):
        raise ValueError(f"gaussian_moments: diagonal must be a number or {K} numbers, not shape {np.shape(diagonal)}")
    if not all(a.flags.c_contiguous and a.dtype == np.float64 for a in (packed, rhs, second)):
        raise ValueError("gaussian_moments needs C-contiguous float64 arrays")
    _check_rows("gaussian_moments", rhs, K, starts, counts, n)
    rows_out = np.asarray(rows_out)
    if rows_out.shape != (len(rhs),) or (rows_out.size and (rows_out.min() < 0 or rows_out.max() >= len(second))):
        raise ValueError(f"gaussian_moments: rows_out must give each of the {len(rhs)} rows of rhs a row of "
                         f"second (which has {len(second)})")
    routines = _routines() if use_lapack else None
    if routines is None:
        return _numpy_gaussian_moments(packed, diagonal, rhs, starts, counts, rows_out, second)
    tpttr, axpy, posv, copy = routines["dtpttr"], routines["daxpy"], routines["dposv"], routines["dcopy"]
    potri, syr, trttp = routines["dpotri"], routines["dsyr"], routines["dtrttp"]
    order, square, stride, unit, nrhs, info = (ctypes.c_int(v) for v in (K, K * K, K + 1, 1, 0, 0))
    k, kk, kp, o, m, i = (ctypes.byref(v) for v in (order, square, stride, unit, nrhs, info))
    one = ctypes.c_double(1.0)
    a1 = ctypes.byref(one)
    uplo = ctypes.c_char_p(b"L")
    work = np.empty((2, K, K))
    matrix, spare = ctypes.c_void_p(work.ctypes.data), ctypes.c_void_p(work.ctypes.data + K * K * 8)
    shift = np.ascontiguousarray(np.broadcast_to(diagonal, (K,)), dtype=float)
    shift_at = ctypes.c_void_p(shift.ctypes.data)
    logdiag = np.empty((n, K))
    # every address computed before the loop: Python work in it holds the GIL
    packed_at = (packed.ctypes.data + P * 8 * np.arange(n)).tolist()
    logdiag_at = (logdiag.ctypes.data + K * 8 * np.arange(n)).tolist()
    row_at = (rhs.ctypes.data + K * 8 * np.arange(len(rhs))).tolist()
    second_at = (second.ctypes.data + P * 8 * np.asarray(rows_out)).tolist()
    source, vectors, diagonal_out, target = (ctypes.c_void_p() for _ in range(4))
    for x, (count, start) in enumerate(zip(counts.tolist(), starts.tolist())):
        source.value, vectors.value, nrhs.value = packed_at[x], row_at[start] if count else 0, count
        tpttr(uplo, k, source, matrix, k, i)
        axpy(k, a1, shift_at, o, matrix, kp)
        posv(uplo, k, m, matrix, k, vectors, k, i)
        if info.value != 0:
            raise np.linalg.LinAlgError(f"matrix {x} of the batch is not positive definite")
        diagonal_out.value = logdiag_at[x]
        copy(k, matrix, kp, diagonal_out, o)
        potri(uplo, k, matrix, k, i)
        if count == 1:
            target.value = second_at[start]
            syr(uplo, k, a1, vectors, o, matrix, k)
            trttp(uplo, k, matrix, k, target, i)
        else:  # the covariance is shared: each row's m m^T goes onto a copy
            for row in range(start, start + count):
                vectors.value, target.value = row_at[row], second_at[row]
                copy(kk, matrix, o, spare, o)
                syr(uplo, k, a1, vectors, o, spare, k)
                trttp(uplo, k, spare, k, target, i)
    return -2.0 * np.log(logdiag).sum(axis=1)


def _numpy_gaussian_moments(packed, diagonal, rhs, starts, counts, rows_out, second):
    """gaussian_moments with numpy's batched loops (LU inverse)."""
    from .packed import pack_upper_plus_outer
    K = rhs.shape[1]
    prec = unpack(packed, K) + np.diag(np.broadcast_to(diagonal, (K,)))
    cov = np.linalg.inv(prec)
    owner, rows = _owned_rows(starts, counts)
    rhs[rows] = np.einsum("xij,xj->xi", cov[owner], rhs[rows])
    second[np.asarray(rows_out)[rows]] = pack_upper_plus_outer(cov[owner], rhs[rows], np.empty((len(rows), packed.shape[1])))
    return -2.0 * np.log(np.einsum("xii->xi", np.linalg.cholesky(prec))).sum(axis=1)  # raises if not SPD


# ---- batches of Gaussian posteriors, in two threads where that pays (the GP factor models)

CHUNK = 256  # precisions per pass: temporaries of 8 MB are reused by the allocator, where
# whole-stack temporaries (200 MB at the thesis's size) cost a page fault per 4 kB every time


def solve_batch(packed: np.ndarray, rhs: np.ndarray, K: int, scale: float = 1.0, diagonal=None,
                 inverse=None, buffers: dict | None = None, packed_out: bool = False):
    """Gaussian posteriors from their precisions: covariances, means (cov @ rhs) and
    log-determinants of the covariances.

    The precisions are scale * packed with `diagonal` added (packed rows, packed.py); with
    `inverse`, they are the distinct ones and row x of the result uses precision inverse[x] (the
    coordinates of a marker share their observation pattern). The covariances come back as
    [X, K, K]; with `packed_out`, only their diagonals [X, K] (the variances), and after the
    log-determinants the packed second moments m m^T + S [X, K(K+1)/2] (gaussian_moments,
    one pass per matrix). `buffers` keeps the big outputs from one call to the next (the caller
    must be done with the previous ones)."""
    buffers = {} if buffers is None else buffers
    n, X, P = len(packed), len(rhs), K * (K + 1) // 2
    diagonal = np.zeros(K) if diagonal is None else diagonal
    if inverse is None:
        order, counts = None, np.ones(n, dtype=np.intp)
        solved = np.array(rhs, dtype=float, order="C")
    else:  # the rows sharing a precision, together: one solve with several right-hand sides
        order = np.argsort(inverse, kind="stable")
        counts = np.bincount(inverse, minlength=n)
        solved = np.ascontiguousarray(rhs[order], dtype=float)
    starts = np.cumsum(counts) - counts
    logdet = np.empty(n)
    if packed_out:
        second = buffer(buffers, "second", (X, P))
        rows_out = np.arange(X) if order is None else order  # sorted row r is row order[r]
        # spd.gaussian_moments takes unscaled precisions: callers in a hurry fold the scale in
        packed = np.ascontiguousarray(packed if scale == 1.0 else scale * packed, dtype=float)

        def moments(part):
            logdet[part] = gaussian_moments(packed[part], diagonal, solved, starts[part], counts[part],
                                                rows_out, second)

        two_threads(moments, n)
    else:
        mats = buffer(buffers, "mats", (n, K, K))  # upper triangles: each precision, then its inverse

        def factor(part):
            for start in range(part.start, part.stop, CHUNK):
                block = slice(start, min(start + CHUNK, part.stop))
                unpack_upper(packed[block], mats[block], scale, diagonal)
                logdet[block] = -factor_solve_invert(mats[block], solved, starts[block], counts[block])

        two_threads(factor, n)
    if order is None:
        mean = solved
    else:
        mean = np.empty_like(solved)
        mean[order] = solved
        logdet = logdet[inverse]
    if packed_out:
        # the variances from the second moments: (m^2 + S_kk) - m^2 loses digits only where
        # S_kk << m^2, and the sums that read var_f add m^2 back
        return second[:, diagonal_positions(K)] - mean ** 2, mean, logdet, second
    cov = unpack(pack_upper(mats, np.empty((n, P))), K)
    return (cov if inverse is None else cov[inverse]), mean, logdet


def two_threads(work, n: int, min_split: int = 2 * CHUNK):
    """work(slice) over range(n), split in two threads when that is worth it (n >= min_split; ctypes LAPACK calls,
    numpy's batched loops and einsum release the GIL: two threads on two cores): outside
    parallel.py's tasks where BLAS may use more than one thread, and inside a task that has the
    process's cores to itself (parallel.task_has_cores), never inside one that shares them with
    others. Every caller's halves compute exactly what the whole would: the numbers do not
    depend on the split.

    BLAS runs one thread meanwhile: the work is many small calls, and a threaded LAPACK call in
    each of two threads oversubscribes the cores (spd.py's loop ran 2.7 times slower so); even
    unsplit, small calls right after a big threaded product ran 7 times slower (168 solves of
    64 x 64: 0.13 s against 0.02 s) while OpenBLAS's idle workers still spun."""
    from concurrent.futures import ThreadPoolExecutor

    from ..parallel import task_has_cores
    split = n >= min_split and (blas_threads() > 1 or task_has_cores())
    with _blas().limit(limits=1, user_api="blas"):
        if not split:
            work(slice(0, n))
            return
        with ThreadPoolExecutor(2) as pool:
            list(pool.map(work, (slice(0, n // 2), slice(n // 2, n))))


def blas_threads() -> int:
    return max((lib.num_threads for lib in _blas().lib_controllers), default=1)


@functools.lru_cache(maxsize=1)
def _blas():
    """The BLAS libraries loaded (numpy's and SciPy's, which this module imports), found once:
    threadpoolctl's own functions search the process's libraries at every call, 3 ms each,
    which was 2.8 s of a heavy-damage repair's 900 E steps."""
    from threadpoolctl import ThreadpoolController
    return ThreadpoolController().select(user_api="blas")


def buffer(buffers: dict, name: str, shape: tuple) -> np.ndarray:
    array = buffers.get(name)
    if array is None or array.shape != shape:
        array = buffers[name] = np.empty(shape)
    return array
