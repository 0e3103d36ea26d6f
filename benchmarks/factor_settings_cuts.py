"""The VB factor models' settings on the HDM05 cut clips: does any lift `mgpds` above `multigp`?

    python benchmarks/factor_settings_cuts.py [--ratio 0.6] [--seed 11]
        [--fits "mgpds:,multigp:,mgpds:n_freq=1,..."] [--out DIR]

The 160 clips of the thesis's experiment (benchmarks/repetitions_repair.py: cut_clips), each
resampled to T = 70 and damaged by Algorithm 1 at `--ratio` with the mask of the benchmark's cell
of `--seed` (a development mask, as benchmarks/iterations_cuts.py draws it: seed 0 is the
tables'). Each fit is `NAME:key=value;key=value` (the method's parameters, as `--param` gives
them; empty: its defaults), fitted as `mocapfill benchmark` fits it (pipeline.complete, held-out
stop by default) and scored as it scores (RMSE over the removed values, normalised units). Two
fits run side by side with one BLAS thread each.
"""
import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from iterations_cuts import problem  # noqa: E402

DEFAULT_FITS = ("mgpds:,multigp:,mgpds:n_freq=1,multigp:n_freq=1,mgpds:n_freq=2,mgpds:n_factors=32,"
                "multigp:n_factors=32,mgpds:n_factors=16,mgpds:latent_dim=2")


def parse(fit: str):
    name, _, text = fit.partition(":")
    params = {}
    for item in filter(None, text.split(";")):
        key, _, value = item.partition("=")
        params[key] = int(value) if value.lstrip("-").isdigit() else float(value)
    return name, params


def run(fit, ratio, seed):
    from threadpoolctl import threadpool_limits

    from mocapfill import methods, pipeline
    name, params = parse(fit)
    with threadpool_limits(limits=1):
        recordings, removed, damaged, processing, cell = problem(ratio, seed)
        started = time.perf_counter()
        filled = pipeline.complete(recordings, damaged, methods.get(name)(**params), np.random.default_rng([cell, 1]),
                                   processing)
        seconds = time.perf_counter() - started
        err = np.concatenate([(f - r.values)[m] for f, r, m in zip(filled.values, recordings, removed)])
        return fit, float(np.sqrt(np.mean(err ** 2)) / filled.sequences.scale), filled.completion.info.get("iterations"), seconds


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ratio", type=float, default=0.6)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--fits", default=DEFAULT_FITS)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    if args.seed == 0:
        sys.exit("--seed 0 draws the masks of the benchmark tables; choose another (a development mask)")
    fits = args.fits.split(",")
    lines = [f"The 160 cut clips at T = 70, ratio {args.ratio}, the development mask of seed {args.seed} "
             "(Algorithm 1, lambda 2). RMSE over the removed values in normalised units.", "",
             "| fit | RMSE | iterations | seconds |", "|---|---:|---:|---:|"]
    print("\n".join(lines), flush=True)
    with ProcessPoolExecutor(2) as pool:
        for fit, rmse, iterations, seconds in pool.map(run, fits, [args.ratio] * len(fits), [args.seed] * len(fits)):
            lines.append(f"| `{fit}` | {rmse:.4f} | {iterations} | {seconds:.0f} |")
            print(lines[-1], flush=True)
    if args.out:
        from mocapfill import report
        names = list(dict.fromkeys(parse(f)[0] for f in fits))
        report.write_result(args.out, "Factor-model settings on the cut clips (development mask)",
                            "factor_settings_cuts.py", sys.argv[1:], report.provenance(names), lines)


if __name__ == "__main__":
    main()
