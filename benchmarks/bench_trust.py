"""Can a user trust the fills? Seams, the body's shape in long gaps, and the calibration of the sd.

    python benchmarks/bench_trust.py [--method local] [--param KEY=VALUE]... [--seeds 0,1,2] [--segments 2,10,30]
                                     [--real examples/03_rolling.c3d] [--out docs/results/trust]

Every repair is `mocapfill repair` as a user runs it (a subprocess, defaults, plots off).

0. **Validation only measures.** 03_rolling repaired with --validate, with --no-validate, and
   after examples/gait-raw.csv in one command: the three repaired files are compared byte for byte.
1. **Seams.** For every filled interior gap: the step from the last observed frame into the fill
   and out of it, over that marker's largest observed frame-to-frame step (goal: at most 1).
2. **Shape.** Marker pairs whose distance stays within 3 mm of its median while both are observed
   (99 % of those frames; segments, clusters, the pelvis) are rigid pairs; in the frames where one
   of them is filled, the error of their distance from that median, by the length of the gap.
   Goal on 03_rolling: median at most 20 mm in gaps of 200+ frames. Per pair of that bin, the
   share of the gap's frames in which the markers seen prove the distance cannot be kept (the
   triangle inequality with another such pair fails by 20 mm). On the masked shared trials, the
   same error for the pairs rigid in the ground truth.
3. **Calibration.** On the shared complete trials damaged the realistic way (`mocapfill mask
   --ratio 0.5 --units-frac 0.2 --segment-seconds S --seed K`), the share of true values within
   +-2 sd of the fill, and the RMSE, per gap-length bin (goal: 90-98 % in every bin).
"""
import argparse
import hashlib
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from mocapfill import formats
from mocapfill.damage import read_truth
from mocapfill.scoring import (GAP_BINS, bin_of, gap_lengths, impossible_share, rigid_pair_errors, seam_ratios,
                               truth_rigid_pair_errors)

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT.parent / "shared" / "data"
CLI = [sys.executable, "-m", "mocapfill.cli"]
TRIALS = ["HDM_bd_05-01_01_120.c3d", "HDM_mm_01-02_03_120.c3d", "85_02.c3d"]


def repair(path: Path, out: Path, method: str, params=()) -> tuple[np.ndarray, np.ndarray]:
    r = subprocess.run([*CLI, "repair", str(path), "-o", str(out), "--no-plots", "--method", method,
                        *[a for p in params for a in ("--param", p)]], capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(r.stderr)
    filled = formats.read(out / path.name).values
    sd_path = out / f"{path.stem}.uncertainty.h5"
    sd = formats.read(sd_path).values if sd_path.exists() else np.full(filled.shape, np.nan)
    return filled, sd


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--method", default="local")
    parser.add_argument("--param", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--segments", default="2,10,30")
    parser.add_argument("--real", default=str(ROOT / "examples" / "03_rolling.c3d"))
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    from mocapfill.report import provenance
    made_by = provenance([args.method])
    lines = []

    def say(text=""):
        print(text, flush=True)
        lines.append(text)

    labels = [label for label, _, _ in GAP_BINS]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        real = Path(args.real)
        source = formats.read(real)
        original = source.values
        filled, sd = repair(real, tmp / "real", args.method, args.param)
        ratios = seam_ratios(original, filled)
        pairs = rigid_pair_errors(original, filled)
        what = " ".join([args.method, *args.param])
        say(f"## {real.name}: real gaps, `{what}`")
        say()
        digests = {}
        for label, extra, inputs in (("--validate", [], [real]), ("--no-validate", ["--no-validate"], [real]),
                                     ("after gait-raw.csv in one command", ["--rate", "100"],
                                      [ROOT / "examples" / "gait-raw.csv", real])):
            out = tmp / f"v{len(digests)}"
            r = subprocess.run([*CLI, "repair", *map(str, inputs), "-o", str(out), "--no-plots", "--method", args.method,
                                *[a for p in args.param for a in ("--param", p)], *extra], capture_output=True, text=True)
            if r.returncode:
                raise SystemExit(r.stderr)
            digests[label] = hashlib.sha256((out / real.name).read_bytes()).hexdigest()
        same = len(set(digests.values())) == 1
        say(f"Validation and batch: the repaired {real.name} with " + ", ".join(digests) +
            f": {'byte-identical' if same else 'DIFFERENT: ' + str(digests)}.")
        say()
        say(f"Seams: {len(ratios)} filled interior gaps; step into or out of a fill over the marker's largest "
            f"observed step: largest {ratios.max():.2f}, {int((ratios > 1).sum())} gaps above 1.")
        say()
        say("| gap length (frames) | rigid-pair distance error: median (mm) | p90 (mm) | pair-frames |")
        say("|---|---:|---:|---:|")
        for label in labels:
            e = np.array(pairs[label])
            if e.size:
                say(f"| {label} | {np.median(e):.1f} | {np.quantile(e, 0.9):.1f} | {e.size} |")
        say()
        say("The pairs of the 200+ bin, and whether the markers seen during the gap let their distance be kept: "
            "'impossible' is the share of the gap's frames in which the observed distance between the pair's "
            "partner and another marker k (rigid with the missing one by the same test) breaks the triangle "
            "inequality by more than 20 mm, so no position keeps both distances.")
        say()
        say("| missing marker | partner | distance (mm) | pair-frames | median error (mm) | impossible with k | share |")
        say("|---|---|---:|---:|---:|---|---:|")
        names = source.names
        by_pair = rigid_pair_errors(original, filled, by_pair=True)
        rigid = {(i, j): d for i, j, d in by_pair} | {(j, i): d for i, j, d in by_pair}
        seen = ~np.isnan(original.reshape(len(original), -1, 3)).any(axis=2)
        for (i, j, d), bins in by_pair.items():
            if "200+" not in bins:
                continue
            x, y = (i, j) if (~seen[:, i]).sum() >= (~seen[:, j]).sum() else (j, i)
            worst, k_worst = 0.0, None
            for (a, k), d_k in rigid.items():
                if a != x or k == y:
                    continue
                share = impossible_share(original, x, y, d, k, d_k, np.flatnonzero(~seen[:, x] & seen[:, y]))
                if share is not None and share > worst:
                    worst, k_worst = share, k
            say(f"| {names[x]} | {names[y]} | {d:.0f} | {bins['200+'].size} | {np.median(bins['200+']):.1f} | "
                f"{names[k_worst] if k_worst is not None else '-'} | {100 * worst:.0f} % |")
        say()
        say(f"## Shared trials damaged the realistic way (ratio 0.5, units-frac 0.2), `{what}`")
        say()
        say("Rigid pairs here are those of the ground truth (within 3 mm of their distance in 99 % of all frames); "
            "their distance error is over the frames where one of them was removed, in gaps of 200+ frames.")
        say()
        say("| trial | segment (s) | seeds | RMSE (mm) | worst seam | rigid pairs, 200+: median (p90) mm | " +
            " | ".join(f"within 2 sd, {label}" for label in labels) + " |")
        say("|---|---:|---:|---:|---:|---:|" + "---:|" * len(labels))
        pooled = {label: [] for label in labels}
        rmse_bins = {label: [] for label in labels}
        for trial in TRIALS:
            for segment in args.segments.split(","):
                inside = {label: [] for label in labels}
                sq, worst, shape = [], 0.0, []
                for seed in args.seeds.split(","):
                    masked = tmp / f"m-{trial}-{segment}-{seed}"
                    r = subprocess.run([*CLI, "mask", str(DATA / trial), "-o", str(masked), "--ratio", "0.5",
                                        "--units-frac", "0.2", "--segment-seconds", segment, "--seed", seed],
                                       capture_output=True, text=True)
                    if r.returncode:
                        raise SystemExit(r.stderr)
                    damaged = masked / trial
                    truth, removed = read_truth(masked / f"{Path(trial).stem}.truth.h5")
                    filled, sd = repair(damaged, tmp / f"r-{trial}-{segment}-{seed}", args.method, args.param)
                    worst = max(worst, float(seam_ratios(formats.read(damaged).values, filled).max(initial=0)))
                    groups = [np.arange(3 * m, 3 * m + 3) for m in range(truth.shape[1] // 3)]
                    lengths = gap_lengths(removed, groups)
                    with np.errstate(divide="ignore", invalid="ignore"):  # sd 0: inside only if exact
                        z = np.abs(filled - truth) / sd
                    z = np.where(np.isnan(z) & (filled == truth), 0.0, z)
                    sq.append(((filled - truth)[removed]) ** 2)
                    shape += truth_rigid_pair_errors(truth, removed, filled)["200+"]
                    for label, mask in bin_of(lengths):
                        inside[label] += (z[mask] <= 2).tolist()
                        rmse_bins[label] += (((filled - truth)[mask]) ** 2).tolist()
                for label in labels:
                    pooled[label] += inside[label]
                cover = " | ".join(f"{100 * np.mean(inside[label]):.0f} % of {len(inside[label])}" if inside[label]
                                   else "-" for label in labels)
                kept = f"{np.median(shape):.1f} ({np.quantile(shape, 0.9):.1f})" if shape else "-"
                say(f"| {trial} | {segment} | {args.seeds} | {np.sqrt(np.mean(np.concatenate(sq))):.1f} | "
                    f"{worst:.2f} | {kept} | {cover} |")
        say()
        say("Pooled over trials, segment lengths and seeds:")
        say()
        say("| gap length (frames) | values | within 2 sd | RMSE (mm) |")
        say("|---|---:|---:|---:|")
        for label in labels:
            if pooled[label]:
                say(f"| {label} | {len(pooled[label])} | {100 * np.mean(pooled[label]):.1f} % | "
                    f"{np.sqrt(np.mean(rmse_bins[label])):.1f} |")
    if args.out:
        from mocapfill.report import write_result
        write_result(args.out, "Seams, shape and calibration of the fills", "bench_trust.py", sys.argv[1:], made_by, lines)


if __name__ == "__main__":
    sys.exit(main())
