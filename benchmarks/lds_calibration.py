"""How `lds` should scale its sd: the share of true values within +-2 sd of the fills for each
calibration rule, on development masks of the shared trials.

    python benchmarks/lds_calibration.py [--seeds 5,6,7] [--jobs 2] [--refit-iter 20] [--max-iter 50]
        [--excerpt FRAMES] [--out DIR]

Each case damages the three complete shared trials like `benchmarks/realistic_damage.py` (`mocapfill
mask --ratio R --units-frac F --segment-seconds 2 [--unit frame]`; seeds 0-2 are the masks of
docs/results/lds-coverage, so they are refused here). One `fill_trial` per mask, as `--method lds`
runs it (every fold's refitted checks); its checks' z-scores (error over the refit's own sd) are
kept per fold, and every rule is then applied to the same fit:
- the quantile q of the checks' |z| that is brought to a normal's (the scale of the sd outside
  black-outs; `lds` 6 to 10 use the median, q = 0.5, `lds` 11 q = 0.9), and qb, the same in black-outs
  (0.95 since `lds` 6);
- the checks of how many folds calibrate (all 4, or the first 1 or 2: each fold is a refit of
  the whole trial, so fewer refits make `lds` faster; the fills do not depend on them).
`--refit-iter` sets the EM iterations of every refit (the same fewer-is-faster trade); a run per
count compares them.
Printed per case and trial: the share within +-2 sd of the removed values, the seeds pooled, for
each rule; the RMSE (mm), the same for every rule, beside it.
"""
import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from mocapfill import formats, parallel
from mocapfill.damage import MaskOptions
from mocapfill.damage import run as mask_run
from mocapfill.methods import lds
from mocapfill.report import provenance, write_result

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
TRIALS = ["HDM_bd_05-01_01_120.c3d", "HDM_mm_01-02_03_120.c3d", "85_02.c3d"]
CASES = [(0.5, 1.0, "marker"), (0.5, 0.2, "marker"), (0.3, 1.0, "marker"), (0.3, 0.2, "marker"),
         (0.2, 1.0, "frame")]
QUANTILES = (0.5, 0.6, 0.7, 0.8, 0.9)
BLACKOUT_QUANTILES = (0.9, 0.95, 0.975)
FOLD_COUNTS = (4, 2, 1)


def one_mask(name: str, ratio: float, frac: float, unit: str, seed: int, refit_iter: int, max_iter: int,
             excerpt: int = 0, part: int = 0) -> dict:
    """The fit of one mask: the removed values' |z| under the fit's uncalibrated sd, which of them
    lie in black-outs, the checks' |z| per fold (outside and inside black-outs) and the RMSE. The
    fit runs `max_iter` EM iterations, each refit `refit_iter`. With `excerpt`, the fit is of
    `excerpt` frames of the damaged trial, the first (`part` 0) or those from its middle (1)."""
    truth = formats.read(DATA / name).values
    with tempfile.TemporaryDirectory() as tmp:
        mask_run([str(DATA / name)], Path(tmp), MaskOptions(ratio=ratio, units_frac=frac, unit=unit,
                                                            segment_seconds=2, seed=seed))
        data = formats.read(Path(tmp) / name).values
    if excerpt:
        start = int(np.linspace(0, len(data) - excerpt, 3)[part])
        data, truth = data[start:start + excerpt], truth[start:start + excerpt]
    kept = {}
    calibrate = lds._calibrate

    def keeping(fit, trial, folds, check_blackouts):
        kept["z"], kept["zb"] = lds.check_z_scores(trial, folds, check_blackouts)
        calibrate(fit, trial, folds, check_blackouts)
    lds._calibrate = keeping
    try:
        fit = lds.fill_trial(data, max_iter=max_iter, checks=True, meet_data=True, blackout_checks=True,
                             refit_iter=refit_iter)
    finally:
        lds._calibrate = calibrate
    removed = np.isnan(data) & ~np.isnan(truth)
    black = np.broadcast_to(np.isnan(data).all(axis=1, keepdims=True), data.shape)[removed]
    err = (fit.values - truth)[removed]
    return {"z": np.abs(err) / np.sqrt(fit.variance[removed]), "black": black, "checks": kept["z"],
            "black_checks": kept["zb"], "rmse": float(np.sqrt(np.mean(err ** 2))),
            "lds_folds": lds.calibration_refits(~np.isnan(data))}


def covered(masks: list[dict], q: float, qb: float, folds: int | None) -> float:
    """The share of the removed values (the masks pooled) within +-2 sd under the rule (q, qb,
    folds); folds None: as many as `lds` refits for that mask (LDS._fit)."""
    inside = []
    for m in masks:
        folds = m["lds_folds"] if folds is None else folds
        scale = lds._scale(m["checks"][:folds], q)
        black_scale = lds._scale(m["black_checks"][:folds], qb) if sum(len(z) for z in m["black_checks"]) else scale
        inside.append(m["z"] <= 2 * np.where(m["black"], black_scale, scale))
    return 100 * float(np.concatenate(inside).mean())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="5,6,7")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--refit-iter", type=int, default=lds.CALIBRATION_REFIT_ITER,
                    help=f"EM iterations of each check's refit (`lds`: {lds.CALIBRATION_REFIT_ITER})")
    ap.add_argument("--max-iter", type=int, default=lds.LDS().max_iter,
                    help=f"EM iterations of the fit (`lds`: {lds.LDS().max_iter})")
    ap.add_argument("--excerpt", type=int, default=0,
                    help="fit excerpts of this many frames (two per mask: the first, the middle) instead of whole trials")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    if set(seeds) & {0, 1, 2}:
        sys.exit("--seeds 0, 1 and 2 draw the masks of docs/results/lds-coverage; choose others (development masks)")
    parts = (0, 1) if args.excerpt else (0,)
    tasks = [(name, *case, seed, args.refit_iter, args.max_iter, args.excerpt, part)
             for case in CASES for name in TRIALS for seed in seeds for part in parts]
    # one BLAS thread per worker (parallel.map_tasks): with two threads each, two workers on two
    # cores were not done after 80 min; so, the run took 13
    fits = dict(zip(tasks, parallel.map_tasks(one_mask, tasks, args.jobs,
                                              progress=lambda done, total: print(f"{done}/{total} masks", flush=True))))
    rules = ([(q, 0.95, 4) for q in QUANTILES] + [(0.5, qb, 4) for qb in BLACKOUT_QUANTILES if qb != 0.95]
             + [(q, 0.95, f) for f in FOLD_COUNTS[1:] for q in QUANTILES] + [(q, 0.95, None) for q in QUANTILES])
    head = ["q / qb / folds: " + ", ".join(f"{q:g}/{qb:g}/{f or 'lds'}" for q, qb, f in rules)]
    whole = (f"Excerpts of {args.excerpt} frames of the damaged trials (two per mask: the first, the middle)"
             if args.excerpt else "Whole trials")
    body = [f"{whole}; development masks (seeds {', '.join(map(str, seeds))}), 2-s segments. Per case and trial: the RMSE "
            "(mm) of the removed values, then the share of them within +-2 sd (%, the seeds pooled) under each rule "
            "(q: the quantile of the checks' |z| brought to a normal's outside black-outs; qb: the same in "
            "black-outs, only black-out cases have them; folds: how many folds' checks calibrate; each refit "
            f"ran {args.refit_iter} EM iterations, the fit {args.max_iter}). `lds` 6: 0.5/0.95/4; `lds` 7 and 8: "
            "0.5/0.95/2 without black-outs, 0.5/0.95/4 with them (`lds` 7's refits ran 30 iterations, 8's 20); "
            "folds 'lds': as many as `lds` 9 and later refit for that mask (four with black-outs, else one in a "
            "trial of 1000 frames or more, else two); "
            "`lds` 11: 0.9/0.95/lds.", "",
            "| case | trial | RMSE mm | " + " | ".join(f"{q:g}/{qb:g}/{f or 'lds'}" for q, qb, f in rules) + " |",
            "|---|---|---:|" + "---:|" * len(rules)]
    for case in CASES:
        for name in TRIALS:
            masks = [fits[(name, *case, seed, args.refit_iter, args.max_iter, args.excerpt, part)]
                     for seed in seeds for part in parts]
            label = f"R {case[0]}, F {case[1]}" + (", black-outs" if case[2] == "frame" else "")
            cells = [covered(masks, *rule) for rule in rules]
            body.append(f"| {label} | {name.split('.')[0][:6]} | {np.mean([m['rmse'] for m in masks]):.1f} | "
                        + " | ".join(f"{c:.1f}" for c in cells) + " |")
            print(body[-1], flush=True)
    if args.out:
        write_result(args.out, "`lds`: the sd's calibration rules on development masks", "lds_calibration.py",
                     sys.argv[1:], provenance(["lds"]), body)
    else:
        print("\n".join(head + body))


if __name__ == "__main__":
    main()
