"""Repair accuracy on realistic damage, the way a user meets it: `mocapfill mask` then
`mocapfill repair --method M`, scored against the ground truth in data units (mm).

    python benchmarks/realistic_damage.py [--files A.c3d,B.c3d] [--methods pmm,interp] [--seeds 0,1,2]
        [--ratios 0.1,0.5] [--units-fracs 0.2,1.0] [--segment-seconds 2] [--unit marker|frame]
        [--no-validate] [--out docs/results/realistic-damage]

Default damage: `mask --ratio 0.5 --units-frac 0.2 --segment-seconds 2` (a fifth of the markers
lose half their frames, about 10 % of the data). Prints, per file, damage and method, the RMSE
over the removed coordinates (mean and std over the seeds), the share of them filled, the share
of the true values within +-2 sd of the fill (for methods that write an uncertainty.h5; over the
seeds pooled) and the wall time of the repair. `default` is `mocapfill repair` with no --method,
exactly as a user runs it (with --validate; `--no-validate` for every repair, which changes no
fill, only the time). `--unit frame` removes whole frames (black-outs: every marker missing
together). The repairs write no plots. With --out, the table also goes into
OUT/summary.md with the command, version, commit, method versions and machine.
"""
import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mocapfill import formats
from mocapfill.damage import MaskOptions, read_truth
from mocapfill.damage import run as mask_run
from mocapfill.repair import RepairOptions
from mocapfill.repair import run as repair_run

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", default="HDM_bd_05-01_01_120.c3d,HDM_mm_01-02_03_120.c3d,85_02.c3d")
    ap.add_argument("--methods", default="default,pmm,kalman,spline,interp")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--ratios", default="0.5")
    ap.add_argument("--units-fracs", default="0.2")
    ap.add_argument("--segment-seconds", type=float, default=2.0)
    ap.add_argument("--unit", choices=["marker", "frame"], default="marker")
    ap.add_argument("--no-validate", action="store_true")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    methods = args.methods.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    ratios = [float(r) for r in args.ratios.split(",")]
    fracs = [float(f) for f in args.units_fracs.split(",")]
    from mocapfill.report import provenance, write_result
    made_by = provenance(["local" if m == "default" else m for m in methods])
    lines = ["```"]

    def say(text):
        print(text, flush=True)
        lines.append(text)

    say(f"damage: mask --ratio R --units-frac F --segment-seconds {args.segment_seconds} --unit {args.unit}, "
        f"seeds {seeds}")
    say(f"{'file':<26} {'R':>4} {'F':>4} {'method':<8} {'RMSE mm':>14} {'filled':>8} {'+-2 sd':>7} {'seconds':>8}")
    for name in args.files.split(","):
        src = DATA / name if not Path(name).exists() else Path(name)
        for ratio in ratios:
            for frac in fracs:
                damage(src, ratio, frac, args.segment_seconds, methods, seeds, say, args.unit, not args.no_validate)
    if args.out:
        title = ("Black-outs (every marker missing together): the default repair against interpolation, splines and "
                 "PredictMissingMarkers" if args.unit == "frame" else
                 "The default repair against PredictMissingMarkers and interpolation on realistic damage")
        write_result(args.out, title,
                     "realistic_damage.py", sys.argv[1:], made_by, lines + ["```"])


def damage(src, ratio, frac, segment_seconds, methods, seeds, say=print, unit="marker", validate=True):
    results = {m: ([], [], []) for m in methods}
    inside = {m: [] for m in methods}  # per removed value with an sd: within +-2 sd of the truth
    for seed in seeds:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            mask_run([str(src)], tmp / "masked", MaskOptions(ratio=ratio, units_frac=frac, unit=unit,
                                                             segment_seconds=segment_seconds, seed=seed))
            masked = tmp / "masked" / src.name
            truth, removed = read_truth(tmp / "masked" / (src.stem + ".truth.h5"))
            for m in methods:
                options = RepairOptions(seed=seed, plots=False, validate=validate)
                if m != "default":
                    options = dataclasses.replace(options, method=m)
                started = time.perf_counter()
                repair_run([str(masked)], tmp / m, options)
                seconds = time.perf_counter() - started
                out = formats.read(tmp / m / src.name).values
                err = (out - truth)[removed]
                done = np.isfinite(err)
                sd_path = tmp / m / f"{src.stem}.uncertainty.h5"
                if sd_path.exists():
                    sd = formats.read(sd_path).values[removed]
                    inside[m].append(np.abs(err[done]) <= 2 * sd[done])
                results[m][0].append(float(np.sqrt(np.mean(err[done] ** 2))) if done.any() else float("nan"))
                results[m][1].append(done.mean())
                results[m][2].append(seconds)
    for m in methods:
        r, f, s = (np.array(v) for v in results[m])
        rm = f"{np.nanmean(r):6.1f} ({np.nanstd(r):4.1f})" if np.isfinite(r).any() else "   n/a"
        cover = f"{100 * np.concatenate(inside[m]).mean():6.1f}%" if inside[m] else f"{'-':>7}"
        say(f"{src.name:<26} {ratio:4.2f} {frac:4.2f} {m:<8} {rm:>14} {100 * f.mean():7.1f}% {cover} {s.mean():8.2f}")


if __name__ == "__main__":
    main()
