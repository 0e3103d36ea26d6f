"""Speed of the Multi-GPDS at the thesis's HDM05 size (N = 168, T = 70, D = 93 = 31 markers x 3,
N_h = 64), random data with 60 % missing.

    python benchmarks/bench_mgpds.py [--full] [--missing markers|entries|both]

Times one VB iteration (the closed-form updates of W, F, q(u) and the precisions) and one
hyper-parameter round, and in the same run the dense BLAS product that bounds the iteration:
the masked sums of eqs. 6.22 and 6.27 as one product of the same shape, O[N, TD] @ F2[TD, Nh^2].
Prints both times and their ratio (target: within 3x), and the peak memory.

Two kinds of missingness: `markers` removes whole markers (the three coordinates of a marker
share their observation pattern, as in every motion-capture gap and in Algorithms 1 and 2), so
q(f_ti) has TD/3 distinct precisions to invert; `entries` removes coordinates independently (the
worst case: TD distinct precisions). For each it also times the batched Cholesky and inverse of
that many N_h x N_h matrices alone (numpy's LAPACK loops, two threads): the part of the
iteration no product can bound. `--full` also times a whole fit with the default settings
(target: under 5 minutes).
"""
import argparse
import resource
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from mocapfill.methods import get


def damaged(rng, N, T, D, missing):
    Y = rng.normal(size=(N, T, D))
    if missing == "markers":
        gone = rng.random((N, T, D // 3)) < 0.6
        Y[np.repeat(gone, 3, axis=2)] = np.nan
    else:
        Y[rng.random(Y.shape) < 0.6] = np.nan
    return Y


def inversion_seconds(count, K, rng):
    A = rng.normal(size=(count, K, 2 * K))
    P = A @ A.transpose(0, 2, 1) / K + np.eye(K)

    def factor(part):
        np.linalg.cholesky(part)
        np.linalg.inv(part)

    factor(P[:8])
    started = time.perf_counter()
    with ThreadPoolExecutor(2) as pool:
        list(pool.map(factor, np.array_split(P, 2)))
    return time.perf_counter() - started


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--missing", choices=["markers", "entries", "both"], default="both")
    ap.add_argument("--N", type=int, default=168)
    ap.add_argument("--T", type=int, default=70)
    ap.add_argument("--D", type=int, default=93)
    ap.add_argument("--K", type=int, default=64)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    N, T, D, K = args.N, args.T, args.D, args.K
    O = (rng.random((N, T * D)) > 0.6).astype(float)
    F2 = rng.normal(size=(T * D, K * K))
    O @ F2  # warm up
    started = time.perf_counter()
    for _ in range(3):
        O @ F2
    bound_seconds = (time.perf_counter() - started) / 3
    print(f"size N={N} T={T} D={D} Nh={K}, 60% missing")
    print(f"bounding product O @ F2 ({N}x{T * D} @ {T * D}x{K * K}): {bound_seconds:.3f} s")
    del F2

    for missing in (["markers", "entries"] if args.missing == "both" else [args.missing]):
        Y = damaged(rng, N, T, D, missing)
        model = get("mgpds")(n_factors=K)
        s = model._init(Y, np.random.default_rng(1))
        distinct = T * D if s.pattern_first is None else len(s.pattern_first)
        for step in (model._update_w, model._update_f, model._update_u, model._update_precisions):
            step(s)  # the first pass allocates the buffers later passes reuse
        started = time.perf_counter()
        repeats = 3
        for _ in range(repeats):
            for step in (model._update_w, model._update_f, model._update_u, model._update_precisions):
                step(s)
        vb_seconds = (time.perf_counter() - started) / repeats
        inversions = inversion_seconds(distinct, K, rng)
        print(f"missing {missing} ({distinct} distinct precisions of q(f_ti)):")
        print(f"  one VB iteration: {vb_seconds:.3f} s  (ratio to the product: {vb_seconds / bound_seconds:.2f}, "
              f"target <= 3)")
        print(f"  of which no product bounds: {distinct} Cholesky factorisations and inverses of {K}x{K}, "
              f"timed alone: {inversions:.3f} s")
        started = time.perf_counter()
        model._optimise_hyper(s)
        print(f"  one hyper-parameter round ({K} factors x at most {model.n_gd} L-BFGS steps): "
              f"{time.perf_counter() - started:.3f} s")
        if args.full:
            started = time.perf_counter()
            c = get("mgpds")(n_factors=K).fit(Y, np.random.default_rng(2))
            print(f"  full fit, default settings: {time.perf_counter() - started:.1f} s, "
                  f"{c.info['iterations']} iterations")
        del s, model
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak memory: {peak:.0f} MB (target < 2048)")


if __name__ == "__main__":
    main()
