"""Where `lds`'s sd in black-outs holds the truth: the share of true values within +-2 sd, per
black-out length and per distance from the black-out's nearer end, on development masks.

    python benchmarks/blackout_coverage.py [--files A.c3d,B.c3d] [--seeds 3,4,5,6,7,8] [--allow-test-masks]

Each seed damages a shared trial as `benchmarks/realistic_damage.py --unit frame` does (`mocapfill
mask --ratio 0.2 --units-frac 1 --segment-seconds 2 --unit frame`) and repairs it with `mocapfill
repair --method lds --no-validate`. Printed per trial: the share within +-2 sd of every removed
value (the seeds pooled, then per seed), and the share, the RMSE and the RMS sd (mm) of the
black-outs' values grouped by the black-out's length and by the frame's distance from the nearer
observed frame. Seeds 0-2 are the test masks of docs/results/lds-coverage: refused unless
--allow-test-masks.
"""
import argparse
import tempfile
from pathlib import Path

import numpy as np

from mocapfill import formats
from mocapfill.damage import MaskOptions, read_truth
from mocapfill.damage import run as mask_run
from mocapfill.recording import runs_of_true
from mocapfill.repair import RepairOptions
from mocapfill.repair import run as repair_run

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
LENGTHS = [(1, 12), (12, 36), (36, 72), (72, 241)]    # frames of a black-out
DISTANCES = [(1, 4), (4, 8), (8, 16), (16, 121)]      # frames from the nearer observed frame


class Tally:
    """Per group: values within +-2 sd, values, squared errors, variances."""

    def __init__(self):
        self.sums = {}

    def add(self, key, err, sd):
        s = self.sums.setdefault(key, np.zeros(4))
        s += [np.sum(np.abs(err) <= 2 * sd), err.size, np.sum(err ** 2), np.sum(sd ** 2)]

    def line(self, key, label):
        if key not in self.sums:
            return None
        inside, n, e2, v = self.sums[key]
        return (f"  {label:<22} {int(n):8d} values  +-2 sd {100 * inside / n:5.1f}%"
                f"  RMSE {np.sqrt(e2 / n):6.1f}  sd {np.sqrt(v / n):6.1f}")


def coverage(src: Path, seed: int, tally: Tally) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        mask_run([str(src)], tmp / "masked", MaskOptions(ratio=0.2, units_frac=1.0, unit="frame",
                                                         segment_seconds=2.0, seed=seed))
        truth, removed = read_truth(tmp / "masked" / (src.stem + ".truth.h5"))
        repair_run([str(tmp / "masked" / src.name)], tmp / "out",
                   RepairOptions(seed=seed, plots=False, validate=False, method="lds"))
        err = formats.read(tmp / "out" / src.name).values - truth
        sd = formats.read(tmp / "out" / f"{src.stem}.uncertainty.h5").values
    inside = np.abs(err[removed]) <= 2 * sd[removed]
    T = len(removed)
    for a, b in runs_of_true(removed.all(axis=1)):
        t = np.arange(a, b)
        distance = np.minimum(t - a + 1 if a > 0 else np.inf, b - t if b < T else np.inf)
        ok = removed[a:b]
        for lo, hi in LENGTHS:
            if lo <= b - a < hi:
                tally.add(("length", lo, hi), err[a:b][ok], sd[a:b][ok])
        for lo, hi in DISTANCES:
            rows = (distance >= lo) & (distance < hi)
            m = ok & rows[:, None]
            if m.any():
                tally.add(("distance", lo, hi), err[a:b][m], sd[a:b][m])
    tally.add(("all",), err[removed], sd[removed])
    return float(inside.mean())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", default="HDM_bd_05-01_01_120.c3d,HDM_mm_01-02_03_120.c3d,85_02.c3d")
    ap.add_argument("--seeds", default="3,4,5,6,7,8")
    ap.add_argument("--allow-test-masks", action="store_true")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    if not args.allow_test_masks and any(s in (0, 1, 2) for s in seeds):
        ap.error("seeds 0-2 are the test masks of docs/results/lds-coverage (--allow-test-masks)")
    for name in args.files.split(","):
        tally = Tally()
        per_seed = [coverage(DATA / name, seed, tally) for seed in seeds]
        print(f"{name}: +-2 sd {100 * tally.sums[('all',)][0] / tally.sums[('all',)][1]:.1f}% pooled; per seed "
              + ", ".join(f"{s}: {100 * c:.1f}%" for s, c in zip(seeds, per_seed)))
        for lo, hi in LENGTHS:
            line = tally.line(("length", lo, hi), f"black-outs {lo}-{hi - 1} frames")
            if line:
                print(line)
        for lo, hi in DISTANCES:
            line = tally.line(("distance", lo, hi), f"{lo}-{hi - 1} frames from an end")
            if line:
                print(line)


if __name__ == "__main__":
    main()
