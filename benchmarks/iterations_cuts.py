"""How the VB factor models' fills change with their iteration count, on the HDM05 cut clips.

    python benchmarks/iterations_cuts.py [--ratio 0.6] [--seed 11] [--iterations 200]
                                         [--methods mgpds,multigp] [--init pca|random] [--out DIR]

The 160 clips of the thesis's experiment (benchmarks/repetitions_repair.py: cut_clips), each
resampled to T = 70, damaged by Algorithm 1 at `--ratio` with the mask the benchmark's cell of
`--seed` draws (a development mask: the tables of docs/results/hdm05-cuts* use seed 0, this one
must not). Each method is fitted once with stop="bound" for `--iterations` iterations, and after
iterations 10, 25, 50, ... its mean is scored as `mocapfill benchmark` scores it (mapped back to
the clips' frames, RMSE over the removed values in normalised units), beside the bound. Then
once with its default (stop="heldout"): the count the held-out cells chose and its RMSE. Both
models run side by side in two processes with one BLAS thread each.
"""
import argparse
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from repetitions_repair import cut_clips  # noqa: E402

CHECKPOINTS = (10, 25, 50, 75, 100, 150, 200, 300, 400, 500, 700, 1000)


def problem(ratio, seed):
    from mocapfill import benchmark, pipeline
    from mocapfill.damage import MaskOptions
    paths, _, _ = cut_clips()
    processing = pipeline.Processing(None, 0.0, 70, None, "lab")
    options = benchmark.BenchmarkOptions(methods=("mgpds",), ratios=(ratio,), mask=MaskOptions(ratio=ratio),
                                         processing=processing)
    recordings = benchmark.load(paths, options)
    cell = benchmark.cell_seed(seed, 0, 0)  # the benchmark's cell of (seed, this ratio alone, repetition 0)
    removed, damaged = benchmark.damage_cell(recordings, options.mask, cell)
    return recordings, removed, damaged, processing, cell


def curve(name, ratio, seed, iterations, init="pca"):
    from threadpoolctl import threadpool_limits

    from mocapfill import methods, pipeline
    with threadpool_limits(limits=1):
        recordings, removed, damaged, processing, cell = problem(ratio, seed)
        seqs = pipeline.build_sequences(recordings, damaged, processing)
        hole = np.isnan(seqs.Y)

        def score(mean):
            back, _ = seqs.to_frames(np.where(hole, mean, seqs.Y), None)
            err = np.concatenate([(b - r.values)[m] for b, r, m in zip(back, recordings, removed)])
            return float(np.sqrt(np.mean(err ** 2)) / seqs.scale)

        rows, count = [], [0]
        model = methods.get(name)(max_iter=iterations, stop="bound", init=init)

        def monitor(step, s):
            if step == "_update_precisions":
                count[0] += 1
                if count[0] in CHECKPOINTS:  # after the precisions the bound's parts are current
                    rows.append((count[0], score((s.mw @ s.mf.T).reshape(s.N, s.T, s.D)), model.bound(s)))

        started = time.perf_counter()
        model._fit(seqs.Y, np.random.default_rng([cell, 1]), methods.FitContext(), monitor=monitor)
        seconds_bound = time.perf_counter() - started
        started = time.perf_counter()
        filled = pipeline.complete(recordings, damaged, methods.get(name)(init=init), np.random.default_rng([cell, 1]),
                                   processing)
        seconds_heldout = time.perf_counter() - started
        err = np.concatenate([(f - r.values)[m] for f, r, m in zip(filled.values, recordings, removed)])
        chosen = (filled.completion.info["iterations"], float(np.sqrt(np.mean(err ** 2)) / filled.sequences.scale))
    return name, rows, chosen, seconds_bound, seconds_heldout


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ratio", type=float, default=0.6)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--iterations", type=int, default=200)
    ap.add_argument("--methods", default="mgpds,multigp")
    ap.add_argument("--init", choices=("pca", "random"), default="pca", help="the models' start (their `init`)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    if args.seed == 0:
        sys.exit("--seed 0 draws the masks of the benchmark tables; choose another (a development mask)")
    names = args.methods.split(",")
    with ProcessPoolExecutor(2) as pool:
        results = list(pool.map(curve, names, [args.ratio] * len(names), [args.seed] * len(names),
                                [args.iterations] * len(names), [args.init] * len(names)))
    import mocapfill
    from mocapfill import methods
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    lines = [f"# Fills against iterations: the 160 HDM05 cut clips at {args.ratio:.0%} (development mask)", "",
             "```", f"python benchmarks/iterations_cuts.py --ratio {args.ratio} --seed {args.seed} "
             f"--iterations {args.iterations} --methods {args.methods}" + (f" --init {args.init}" if args.init != "pca" else "")
             + (f" --out {args.out}" if args.out else ""), "```", "",
             f"- mocapfill {mocapfill.__version__}, commit {commit}",
             "- method versions: " + ", ".join(f"{n} {methods.get(n).version}" for n in names),
             f"- mask: the benchmark cell of seed {args.seed}, ratio {args.ratio}, repetition 0 (Algorithm 1, lambda 2)", "",
             "RMSE over the removed values in normalised units, scored as `mocapfill benchmark` scores it,",
             "after each iteration count of one stop=\"bound\" fit, and the bound (constants dropped):", ""]
    lines += ["| iterations | " + " | ".join(f"{n} RMSE | {n} bound" for n in names) + " |",
              "|---:|" + "---:|---:|" * len(names)]
    by_count = [{c: (e, b) for c, e, b in rows} for _, rows, _, _, _ in results]
    for c in CHECKPOINTS:
        if any(c in d for d in by_count):
            cells = [f"{d[c][0]:.4f} | {d[c][1]:.0f}" if c in d else " | " for d in by_count]
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
    lines += ["", "The default (stop=\"heldout\"): the count its held-out cells chose, the RMSE of that fit, and",
              "the seconds of each whole fit (one BLAS thread):", "",
              "| method | chosen count | RMSE | best RMSE above | at the last count above | s (heldout) | s (bound) |",
              "|---|---:|---:|---:|---:|---:|---:|"]
    for (name, rows, chosen, sb, sh) in results:
        best = min(e for _, e, _ in rows)
        lines.append(f"| {name} | {chosen[0]} | {chosen[1]:.4f} | {best:.4f} | {rows[-1][1]:.4f} | {sh:.0f} | {sb:.0f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "summary.md").write_text(text)


if __name__ == "__main__":
    main()
