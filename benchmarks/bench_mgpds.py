"""Speed of the Multi-GPDS at the thesis's HDM05 size (N = 168, T = 70, D = 93 = 31 markers x 3,
N_h = 64), random data with 60 % missing.

    python benchmarks/bench_mgpds.py [--full] [--missing markers|entries|both]

Times one VB iteration (the closed-form updates of W, F, q(u) and the precisions) and one
hyper-parameter round, and in the same run the dense BLAS product that bounds the iteration:
the masked sums of eqs. 6.22 and 6.27 as one product of the same shape, O[N, TD] @ F2[TD, Nh^2].
Prints both times (medians of 7 runs) and their ratio (target: within 3x), and the peak memory.

Two kinds of missingness: `markers` removes whole markers (the three coordinates of a marker
share their observation pattern, as in every motion-capture gap and in Algorithms 1 and 2), so
q(f_ti) has TD/3 distinct precisions to invert; `entries` removes coordinates independently (the
worst case: TD distinct precisions). For each it also times the batched Cholesky and inverse of
that many N_h x N_h matrices alone (two threads; spd.py's LAPACK loop, and numpy's
cholesky + inv for comparison): the part of the iteration no product can bound. `--full` also
times a whole fit with the default settings (target: under 5 minutes); `--cuts DATA_DIR --N 188`
times one on the 188 HDM05 cut clips at T = 70 (target: under 5 minutes); random data converge in
a few dozen iterations, so `--real DATA_DIR` times one on real recordings of that size: both
HDM05 trials of DATA_DIR (../shared/data) cut into 70-frame windows at 30 fps overlapping by
80 % (N = 170 sequences, T = 70), the first D / 3 of their 44 markers in file order (the thesis
does not name its 31), whole markers removed by Algorithm 1 at 60 %.
"""
import argparse
import resource
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from mocapfill.methods import get, spd

REPEATS = 7


def damaged(rng, N, T, D, missing):
    Y = rng.normal(size=(N, T, D))
    if missing == "markers":
        gone = rng.random((N, T, D // 3)) < 0.6
        Y[np.repeat(gone, 3, axis=2)] = np.nan
    else:
        Y[rng.random(Y.shape) < 0.6] = np.nan
    return Y


def median_seconds(work, repeats=REPEATS):
    """The median of `repeats` timings: both sides of the ratio get the same statistic, and one
    slow run (another process waking) moves neither."""
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        work()
        times.append(time.perf_counter() - started)
    return float(np.median(times))


def inversion_seconds(count, K, rng):
    """Seconds for `count` K x K factorisations, solves and inverses in two threads with one BLAS
    thread each: spd.py's LAPACK loop (what the iteration runs) and numpy's cholesky + inv."""
    from threadpoolctl import threadpool_limits
    A = rng.normal(size=(count, K, 2 * K))
    P = A @ A.transpose(0, 2, 1) / K + np.eye(K)
    rhs = rng.normal(size=(count, K))
    ones = np.ones(count, dtype=np.intp)

    def lapack(part):
        spd.factor_solve_invert(P[part], rhs, np.arange(part.start, part.stop), ones[part])

    def numpy(part):
        np.linalg.cholesky(P[part])
        np.linalg.inv(P[part])

    halves = [slice(0, count // 2), slice(count // 2, count)]
    times = {}
    for name, work in (("numpy", numpy), ("lapack", lapack)):  # numpy first: lapack overwrites P
        with threadpool_limits(limits=1, user_api="blas"), ThreadPoolExecutor(2) as pool:
            started = time.perf_counter()
            list(pool.map(work, halves))
            times[name] = time.perf_counter() - started
    return times


def real_fit(data_dir: str, K: int, D: int):
    """One Multi-GPDS fit, default settings, on windows of the two HDM05 trials (the benchmark's
    damage and pipeline, repetition 0 of ratio 0.6), D / 3 markers."""
    import dataclasses
    from pathlib import Path

    from mocapfill import benchmark, pipeline
    paths = [str(Path(data_dir) / name) for name in ("HDM_bd_05-01_01_120.c3d", "HDM_mm_01-02_03_120.c3d")]
    mask = benchmark.MaskOptions(ratio=0.6, algorithm=1, lam=2.0, unit="marker", segment_seconds=2.3333333,
                                 units_frac=1.0)
    options = benchmark.BenchmarkOptions(methods=("mgpds",), ratios=(0.6,), repetitions=1, mask=mask,
                                         processing=pipeline.Processing(2.3333333, 0.8, 70, 30.0))
    recordings = [dataclasses.replace(r, values=r.values[:, :D], labels=r.labels[:D // 3], original=None)
                  for r in benchmark.load(paths, options)]
    seed = benchmark.cell_seed(0, 0, 0)
    removed = [benchmark.damage(r, mask, np.random.default_rng([seed, 0, j])) for j, r in enumerate(recordings)]
    damaged = [np.where(m, np.nan, r.values) for r, m in zip(recordings, removed)]
    model = get("mgpds")(n_factors=K)
    rounds = []  # seconds of each hyper-parameter round
    hyper_round = model._hyper_round

    def timed_round(s):
        started = time.perf_counter()
        value = hyper_round(s)
        rounds.append(time.perf_counter() - started)
        return value

    model._hyper_round = timed_round
    started = time.perf_counter()
    filled = pipeline.complete(recordings, damaged, model, np.random.default_rng([seed, 1]), options.processing)
    seconds = time.perf_counter() - started
    N, T, D = filled.completion.mean.shape
    info, trace = filled.completion.info, filled.completion.trace
    flat = np.concatenate([(f - r.values)[m] for f, r, m in zip(filled.values, recordings, removed)])
    rmse = float(np.sqrt(np.mean(flat ** 2))) / filled.sequences.scale
    print(f"real recordings (HDM05, N={N} T={T} D={D}, 60% missing by Algorithm 1): whole fit, default settings: "
          f"{seconds:.1f} s, {info['iterations']} iterations, converged {info['converged']}, "
          f"normalised RMSE {rmse:.3f}")
    print(f"  {len(rounds)} hyper-parameter rounds: {sum(rounds):.1f} s (median {np.median(rounds):.2f} s), "
          f"{info['hyper_rounds_undone']} undone; the bound's last relative change "
          f"{abs(trace[-1] - trace[-2]) / abs(trace[-2]):.1e} (tolerance {model.tol:.0e})")


def cuts_fit(data_dir: str, K: int, bound_seconds: float):
    """One Multi-GPDS fit, default settings, on every HDM05 cut clip of DATA_DIR/hdm05-cuts (188
    clips, each one sequence resampled to T = 70; D = 93), 60 % removed by Algorithm 1 per clip
    (the benchmark's damage, repetition 0)."""
    from pathlib import Path

    from mocapfill import benchmark, pipeline
    paths = sorted(str(p) for p in (Path(data_dir) / "hdm05-cuts").glob("*.c3d"))
    mask = benchmark.MaskOptions(ratio=0.6, algorithm=1, lam=2.0, unit="marker", units_frac=1.0)
    options = benchmark.BenchmarkOptions(methods=("mgpds",), ratios=(0.6,), repetitions=1, mask=mask,
                                         processing=pipeline.Processing(length=70))
    recordings = benchmark.load(paths, options)
    seed = benchmark.cell_seed(0, 0, 0)
    removed = [benchmark.damage(r, mask, np.random.default_rng([seed, 0, j])) for j, r in enumerate(recordings)]
    damaged = [np.where(m, np.nan, r.values) for r, m in zip(recordings, removed)]
    started = time.perf_counter()
    filled = pipeline.complete(recordings, damaged, get("mgpds")(n_factors=K), np.random.default_rng([seed, 1]),
                               options.processing)
    seconds = time.perf_counter() - started
    N, T, D = filled.completion.mean.shape
    info = filled.completion.info
    print(f"HDM05 cut clips (N={N} T={T} D={D}, 60% missing by Algorithm 1): whole fit, default settings: "
          f"{seconds:.1f} s (target < 300 s), {info['iterations']} iterations, converged {info['converged']}; "
          f"{seconds / bound_seconds:.0f} x the bounding product of this size, i.e. "
          f"{seconds / bound_seconds / max(info['iterations'], 1):.2f} products per iteration")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--missing", choices=["markers", "entries", "both"], default="both")
    ap.add_argument("--N", type=int, default=168)
    ap.add_argument("--T", type=int, default=70)
    ap.add_argument("--D", type=int, default=93)
    ap.add_argument("--K", type=int, default=64)
    ap.add_argument("--real", metavar="DATA_DIR", help="also time a whole fit on the HDM05 trials in DATA_DIR")
    ap.add_argument("--cuts", metavar="DATA_DIR", help="also time a whole fit on the 188 HDM05 cut clips of "
                                                       "DATA_DIR/hdm05-cuts (give --N 188)")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    N, T, D, K = args.N, args.T, args.D, args.K
    O = (rng.random((N, T * D)) > 0.6).astype(float)
    F2 = rng.normal(size=(T * D, K * K))
    O @ F2  # warm up
    bound_seconds = median_seconds(lambda: O @ F2)
    print(f"size N={N} T={T} D={D} Nh={K}, 60% missing")
    print(f"bounding product O @ F2 ({N}x{T * D} @ {T * D}x{K * K}): {bound_seconds:.3f} s")
    F2 = None  # the product's operand freed before the fits

    for missing in (["markers", "entries"] if args.missing == "both" else [args.missing]):
        Y = damaged(rng, N, T, D, missing)
        model = get("mgpds")(n_factors=K)
        s = model._init(Y, np.random.default_rng(1))
        distinct = T * D if s.pattern_first is None else len(s.pattern_first)
        for step in (model._update_w, model._update_f, model._update_u, model._update_precisions):
            step(s)  # the first pass allocates the buffers later passes reuse
        def iteration():
            for step in (model._update_w, model._update_f, model._update_u, model._update_precisions):
                step(s)

        vb_seconds = median_seconds(iteration)
        inversions = inversion_seconds(distinct, K, rng)
        print(f"missing {missing} ({distinct} distinct precisions of q(f_ti)):")
        print(f"  one VB iteration: {vb_seconds:.3f} s  (ratio to the product: {vb_seconds / bound_seconds:.2f}, "
              f"target <= 3)")
        print(f"  of which no product bounds: {distinct} Cholesky factorisations, solves and inverses of "
              f"{K}x{K}, timed alone: {inversions['lapack']:.3f} s (LAPACK dposv + dpotri, spd.py; "
              f"numpy's cholesky + inv: {inversions['numpy']:.3f} s)")
        started = time.perf_counter()
        model._optimise_hyper(s)
        print(f"  one hyper-parameter round ({K} factors x at most {model.n_gd} L-BFGS steps): "
              f"{time.perf_counter() - started:.3f} s")
        if args.full:
            started = time.perf_counter()
            c = get("mgpds")(n_factors=K).fit(Y, np.random.default_rng(2))
            print(f"  full fit, default settings: {time.perf_counter() - started:.1f} s, "
                  f"{c.info['iterations']} iterations")
        s = model = None  # freed before the next pattern
    if args.real:
        real_fit(args.real, args.K, args.D)
    if args.cuts:
        cuts_fit(args.cuts, args.K, bound_seconds)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak memory: {peak:.0f} MB (target < 2048)")


if __name__ == "__main__":
    main()
