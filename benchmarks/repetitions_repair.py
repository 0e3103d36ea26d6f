"""Repairs that use repetitions: `mocapfill repair` (local) against `mocapfill repair --cycles SPEC`
(local with its third predictor, every repetition predicted from the others) on sets of
repetitions, damaged as a user meets it (`mocapfill mask`), scored against the ground truth (mm).

    python benchmarks/repetitions_repair.py --set cuts [--seeds 1,2] [--units-fracs 1.0,0.2]
        [--ratio 0.5] [--repairs local,cycles,classes] [--out docs/results/repetitions-repair]

Sets:
- `cuts`: the HDM05 cut clips of the 8 classes of the thesis-style experiment (classes.csv; the
  8 with most clips, see docs), every file one repetition (`--cycles files`);
- `treadmill`: the treadmill walk of gait/, cut at its left foot strikes
  (`--cycles "events:Foot Strike:Left"`).
Repairs (`--repairs`, default `local,cycles`): `local` is the plain `mocapfill repair`, `cycles` adds
`--cycles SPEC`, `classes` gives `--cycles table:CUTS.csv` instead, a cut table of each file whole
with its class (the set's labels: classes.csv for the clips), so the files of a movement share
their dynamics model; `interp` is `--method interp`, the floor of the seconds measured in the same
run. The ratio column is to `local` when it ran.
Damage: `mask --ratio R --units-frac F --segment-seconds 2` (F = 1: every marker damaged).
Prints per damage the RMSE over the removed coordinates (mean and std over the seeds) overall
and per class, and the wall time; with --out writes summary.md there.
"""
import argparse
import csv
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mocapfill import formats, report
from mocapfill.damage import MaskOptions, read_truth
from mocapfill.damage import run as mask_run
from mocapfill.repair import RepairOptions
from mocapfill.repair import run as repair_run

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
# the 8 classes with most clips; of the two with 10, rotateArmsBothBackward (a thesis class,
# fig. 6.4) rather than jogLeftCircle (which travels in a circle)
CUT_CLASSES = ("squat1Reps", "hopBothLegs1hops", "depositFloorR", "elbowToKnee1RepsLelbowStart",
               "kickLFront1Reps", "grabHighR", "lieDownFloor", "rotateArmsBothBackward1Reps")


def cut_clips():
    with open(DATA / "hdm05-cuts" / "classes.csv", newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if r["class"] in CUT_CLASSES]
    return [str(DATA / "hdm05-cuts" / r["path"]) for r in rows], [r["class"] for r in rows], "files"


def treadmill():
    return [str(DATA / "gait" / "treadmill_events.c3d")], ["walk"], "events:Foot Strike:Left"


def gait_archive():
    """The 12 overground trials of 12 subjects: each one walk along the walkway (about one stride
    between their foot strikes, so each file is one repetition of the walk)."""
    files = sorted(str(p) for p in (DATA / "gait" / "biomechzoo-straight").glob("*.c3d"))
    return files, ["walk"] * len(files), "files"


SETS = {"cuts": cut_clips, "treadmill": treadmill, "gait": gait_archive}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", choices=sorted(SETS), default="cuts")
    ap.add_argument("--seeds", default="1,2")
    ap.add_argument("--ratio", type=float, default=0.5)
    ap.add_argument("--units-fracs", default="1.0,0.2")
    ap.add_argument("--repairs", default="local,cycles")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    files, classes, spec = SETS[args.set]()
    seeds = [int(s) for s in args.seeds.split(",")]
    given = f"`--cycles {spec}`" + (" (`classes`: a cut table of the files with their classes)"
                                     if "classes" in args.repairs.split(",") else "")
    lines = [f"Set `{args.set}`: {len(files)} files, {given}; damage `mask --ratio {args.ratio} "
             f"--units-frac F --segment-seconds 2`, seeds {seeds}. RMSE over the removed coordinates, mm, "
             f"mean (std) over the seeds.", ""]
    names = sorted(set(classes))
    header = "| F | repair | RMSE | ratio to local | " + " | ".join(n[:12] for n in names) + " | seconds |"
    lines += [header, "|" + "---|" * (5 + len(names))]
    print("\n".join(lines), flush=True)
    # interp: the floor of the seconds in the same run (reading, validating and writing the files
    # around the cheapest fill), for this VM whose speed varies up to fourfold
    keys = {"local": "local", "cycles": "local --cycles", "classes": "local --cycles table", "interp": "interp"}
    # the cut table of `classes`: each file whole, with its label (the masked copies keep the names)
    cut_table = "path,start,stop,class\n" + "".join(
        f"{Path(f).name},0,{formats.read(f).frames},{c}\n" for f, c in zip(files, classes))
    for frac in (float(f) for f in args.units_fracs.split(",")):
        scores = {keys[k]: [] for k in args.repairs.split(",")}
        per_class = {k: {n: [] for n in names} for k in scores}
        seconds = {k: [] for k in scores}
        for seed in seeds:
            with tempfile.TemporaryDirectory() as tmp:
                tmp = Path(tmp)
                mask_run(files, tmp / "m", MaskOptions(ratio=args.ratio, units_frac=frac, segment_seconds=2.0,
                                                       seed=seed))
                masked = [str(tmp / "m" / Path(f).name) for f in files]
                table = tmp / "cuts.csv"
                table.write_text(cut_table)
                runs = {"local": RepairOptions(seed=seed, plots=False, jobs=2),
                        "interp": RepairOptions(method="interp", seed=seed, plots=False, jobs=2),
                        "local --cycles": RepairOptions(seed=seed, plots=False, cycles=spec),
                        "local --cycles table": RepairOptions(seed=seed, plots=False, cycles=f"table:{table}")}
                for key in scores:
                    options = runs[key]
                    started = time.perf_counter()
                    repair_run(masked, tmp / key.replace(" ", ""), options)
                    seconds[key].append(time.perf_counter() - started)
                    errors = []
                    for f, c in zip(files, classes):
                        truth, removed = read_truth(tmp / "m" / (Path(f).stem + ".truth.h5"))
                        out = formats.read(tmp / key.replace(" ", "") / Path(f).name).values
                        errors.append((out - truth)[removed])
                        per_class[key][c].append(errors[-1])
                    flat = np.concatenate(errors)
                    scores[key].append(float(np.sqrt(np.nanmean(flat ** 2))))
        for key in scores:
            r = np.array(scores[key])
            ratio = f"{np.mean(r / np.array(scores['local'])):.2f}" if "local" in scores else "-"
            cls = " | ".join(f"{np.sqrt(np.nanmean(np.concatenate(per_class[key][n]) ** 2)):.1f}" for n in names)
            row = (f"| {frac:g} | `{key}` | {r.mean():.1f} ({r.std():.1f}) | {ratio} | {cls} | "
                   f"{np.mean(seconds[key]):.0f} |")
            lines.append(row)
            print(row, flush=True)
    if args.out:
        lines += ["", "Per class: the RMSE over the removed coordinates of all seeds pooled. Seconds: wall time of "
                      "the repair with --validate (the default), on the machine above."]
        report.write_result(args.out, "Repairs that use repetitions", "repetitions_repair.py", sys.argv[1:],
                            report.provenance(["local"]), lines)


if __name__ == "__main__":
    main()
