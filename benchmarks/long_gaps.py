"""Long gaps with ground truth: markers lost for most of a trial, as on 03_rolling, where their
neighbours have gaps of their own.

    python benchmarks/long_gaps.py [--methods local,local:shape=False,local:template=False,pmm,interp] [--seeds 10,11]
                                   [--out docs/results/long-gaps]

Each shared complete trial is damaged three ways (seeded, the same damage for every method):

- **trailing**: a tenth of the markers lost from a random frame in the first 10-30 % of the trial to
  its end; the others damaged the realistic way (ratio 0.3, units-frac 0.3, 2-s segments).
- **trailing, all damaged**: the same lost markers; every other marker loses a fifth of its frames
  in 2-s segments, so no neighbour set is seen throughout a lost marker's gap.
- **staggered**: a twelfth of the markers lost for the last 70 %, each lost marker's six nearest
  markers losing staggered quarter-trial blocks inside that gap (plus light realistic damage).

Every repair is `mocapfill repair --method M [--param K=V]` through the library (no plots, no
validation: it does not change the fills). Reported per trial, damage and method: the RMSE over
the removed values, and the distance error of the pairs rigid in the ground truth (within 3 mm of
their distance in 99 % of all frames) where one of them was removed in a gap of 200+ frames.
"""
import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from mocapfill import formats, masking
from mocapfill.repair import RepairOptions
from mocapfill.repair import run as repair_run
from mocapfill.scoring import truth_rigid_pair_errors

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
TRIALS = ["HDM_bd_05-01_01_120.c3d", "HDM_mm_01-02_03_120.c3d", "85_02.c3d"]
DAMAGES = {"trailing": "trailing", "trailing-all": "trailing, all damaged", "staggered": "staggered"}


def damage(truth: np.ndarray, rate: float, kind: str, rng: np.random.Generator) -> np.ndarray:
    """The removal mask [frames, channels] of one damage kind (see the module docstring)."""
    F, C = truth.shape
    M = C // 3
    groups = [np.arange(3 * m, 3 * m + 3) for m in range(M)]
    two_seconds = int(2 * rate)
    if kind == "staggered":
        removed = masking.removal_mask(truth, groups, 0.2, rng, segment_frames=two_seconds, units_frac=0.2)
        centre = truth.reshape(F, M, 3).mean(axis=0)
        block = int(0.25 * F)
        for m in rng.choice(M, size=max(2, M // 12), replace=False):
            start = int(0.3 * F)
            removed[start:, 3 * m:3 * m + 3] = True
            for k, j in enumerate(np.argsort(np.linalg.norm(centre - centre[m], axis=1))[1:7]):
                a = start + int(k * (F - start - block) / 5)
                removed[a:a + block, 3 * j:3 * j + 3] = True
        return removed
    if kind == "trailing":
        removed = masking.removal_mask(truth, groups, 0.3, rng, segment_frames=two_seconds, units_frac=0.3)
    else:
        removed = masking.removal_mask(truth, groups, 0.2, rng, segment_frames=two_seconds, units_frac=1.0)
    for m in rng.choice(M, size=max(2, M // 10), replace=False):
        removed[int(rng.uniform(0.1, 0.3) * F):, 3 * m:3 * m + 3] = True
    return removed


def repair(path: Path, out: Path, method: str) -> np.ndarray:
    name, _, params = method.partition(":")
    options = RepairOptions(method=name, params=tuple(tuple(p.split("=", 1)) for p in params.split(",") if p), plots=False,
                            validate=False)
    repair_run([str(path)], out, options)
    return formats.read(out / path.name).values


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="local,local:shape=False,local:template=False,pmm,interp")
    ap.add_argument("--seeds", default="10,11")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    methods = args.methods.split(",")
    from mocapfill.report import provenance, write_result
    made_by = provenance(sorted({m.partition(":")[0] for m in methods}))
    lines = []

    def say(text=""):
        print(text, flush=True)
        lines.append(text)

    say("| trial | damage | method | RMSE (mm) | rigid pairs, 200+: median (p90) mm |")
    say("|---|---|---|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for trial in TRIALS:
            source = formats.read(DATA / trial)
            for kind, label in DAMAGES.items():
                results = {m: [[], []] for m in methods}
                for seed in args.seeds.split(","):
                    rng = np.random.default_rng([int(seed), sum(map(ord, kind))])
                    removed = damage(source.values, source.rate, kind, rng)
                    # the damaged copy, written as `mask` writes it (removed points invalid)
                    folder = tmp / f"{trial}-{kind}-{seed}"
                    folder.mkdir()
                    formats.write(source.with_values(np.where(removed, np.nan, source.values)), folder / trial)
                    truth = source.values
                    for m in methods:
                        filled = repair(folder / trial, folder / m.replace(":", "-").replace("=", ""), m)
                        results[m][0].append(((filled - truth)[removed]) ** 2)
                        results[m][1] += truth_rigid_pair_errors(truth, removed, filled)["200+"]
                for m in methods:
                    sq, shape = results[m]
                    sq = np.concatenate(sq)
                    done = sq[np.isfinite(sq)]  # pmm fills nothing when every marker has a gap
                    rmse = f"{np.sqrt(done.mean()):.1f}" if done.size else "n/a"
                    shape = np.array(shape)[np.isfinite(shape)]
                    kept = f"{np.median(shape):.1f} ({np.quantile(shape, 0.9):.1f})" if shape.size else "-"
                    say(f"| {trial} | {label} | {m} | {rmse} | {kept} |")
    if args.out:
        write_result(args.out, "Long gaps with ground truth", "long_gaps.py", sys.argv[1:], made_by, lines)


if __name__ == "__main__":
    sys.exit(main())
