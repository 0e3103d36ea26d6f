"""The LDS E step's chain (gaussian_chain.smooth) on a 5000-frame trial: LAPACK's Cholesky-based
inverse (spd.invert) against numpy's batched LU inverse, measured in the same run.

    python benchmarks/bench_lds_chain.py [--repeats 5] [--out DIR]

The trial is the first 5000 frames and 41 markers of HDM_bd_05-01_01_120.c3d with every marker
damaged (`mask --ratio 0.5 --units-frac 1 --segment-seconds 2 --seed 0`, as bench_repair.py's heavy
case), prepared as `lds.fill_trials` fits it (body frame, 20 chunks) and taken three EM
iterations in. Printed, each the median of --repeats runs with one BLAS thread:
- the inverses alone: spd.invert against numpy's cholesky + inv (what the chain used before), per
  27 x 27 matrix, on one step's 20 blocks;
- one E step's smoothing: the LAPACK path, and the chain with numpy's inverse (as without SciPy's
  LAPACK pointers; the rest of the chain as now), in one thread, and the latter's chains split in
  two threads of half the chunks each (spd.two_threads), which the smoother no longer does;
- the two paths' largest difference in the posterior means and covariances (rounding only).
"""
import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_repair import DATA, cut_c3d  # noqa: E402

from mocapfill import formats, parallel  # noqa: E402
from mocapfill.damage import MaskOptions  # noqa: E402
from mocapfill.damage import run as mask_run  # noqa: E402
from mocapfill.methods import gaussian_chain, lds, spd  # noqa: E402
from mocapfill.report import provenance, write_result  # noqa: E402


def median_seconds(work, repeats: int) -> float:
    work()  # warm
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def chain_of_heavy_trial(tmp: Path):
    cut_c3d(DATA / "HDM_bd_05-01_01_120.c3d", tmp / "long.c3d", 0, 5000, markers=41)
    mask_run([str(tmp / "long.c3d")], tmp / "heavy", MaskOptions(ratio=0.5, units_frac=1.0, segment_seconds=2, seed=0))
    recording = formats.read(tmp / "heavy" / "long.c3d")
    trial = lds._Prepared(recording.values.reshape(recording.frames, -1), "body", 240)
    run = lds._EMRun(trial.Z, trial.seen, None, 1e-6, trial.chunks)
    params = run.params
    for _ in range(3):
        post = lds.e_step_models([params], [run.Yc], [run.sc], [run.groups])[0]
        params = lds.m_step_batch(run.Yc, run.sc, post, run.floor, run.groups)
    diag, off, rhs, _ = lds._information(params, run.Yc, run.sc, run.groups)
    return diag, off, rhs


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", help="write what it prints to OUT/summary.md")
    args = ap.parse_args()
    lines = []

    def say(line):
        print(line, flush=True)
        lines.append(line)

    with tempfile.TemporaryDirectory() as tmp:
        diag, off, rhs = chain_of_heavy_trial(Path(tmp))
    T, B, K = rhs.shape
    say(f"chain: {T} steps x {B} chunks, K = {K} ({T * B} frames)")
    blocks = np.ascontiguousarray(diag[T // 2])
    with spd._blas().limit(limits=1, user_api="blas"):
        lapack = median_seconds(lambda: spd.invert(blocks.copy()), 200 * args.repeats)
        numpy_ = median_seconds(lambda: (np.linalg.cholesky(blocks), np.linalg.inv(blocks)), 200 * args.repeats)
    say(f"one step's {B} inverses, per matrix: spd.invert {1e6 * lapack / B:.1f} us, "
        f"numpy cholesky + inv {1e6 * numpy_ / B:.1f} us ({numpy_ / lapack:.2f} x)")

    def smooth(by_lapack: bool, threads: bool):
        def whole(part=slice(None)):
            return gaussian_chain.smooth(diag[:, part], off[part], rhs[:, part], full_cross=True)

        def work():
            saved = spd.lapack_available
            spd.lapack_available = (lambda: True) if by_lapack else (lambda: False)
            try:
                if threads:  # alone: a task with the machine's cores may split (spd.two_threads)
                    return spd.two_threads(whole, B, min_split=2)
                return whole()
            finally:
                spd.lapack_available = saved
        return lambda: parallel._call(work, (), alone=threads)
    new = median_seconds(smooth(True, False), args.repeats)
    old_one = median_seconds(smooth(False, False), args.repeats)
    old_two = median_seconds(smooth(False, True), args.repeats)
    say(f"one E step's smoothing: LAPACK's inverse {new:.3f} s (one thread); numpy's inverse {old_one:.3f} s "
        f"in one thread ({old_one / new:.2f} x), {old_two:.3f} s split in two ({old_two / new:.2f} x)")
    a = parallel._call(smooth(True, False), ())
    b = parallel._call(smooth(False, False), ())
    scale = np.abs(b[1]).max()
    say(f"largest difference between the paths: means {np.abs(a[0] - b[0]).max():.2e}, "
        f"covariances {np.abs(a[1] - b[1]).max() / scale:.2e} of their largest")
    if args.out:
        write_result(args.out, "The LDS E step's chain: LAPACK's inverse against numpy's", "bench_lds_chain.py",
                     sys.argv[1:], provenance(["lds"]), ["```", *lines, "```"])


if __name__ == "__main__":
    main()
