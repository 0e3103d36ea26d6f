"""`lds` against the strength of its prior on the rows of C (`ridge`, lds.RIDGE) on development
masks: the RMSE (mm) of the removed values, the share within +-2 sd and the seconds of each fit.

    python benchmarks/lds_ridge.py [--ridges 0,0.0003,0.001,0.003] [--seed 5]
        [--files HDM_bd_05-01_01_120.c3d,HDM_mm_01-02_03_120.c3d,85_02.c3d]
        [--cells 0.5:1,0.3:1,0.5:0.2,0.3:0.2] [--out DIR]

Damage per cell R:F: `mask --ratio R --units-frac F --segment-seconds 2 --seed SEED` (the test
masks of docs/results/lds-coverage are seeds 0-2: choose on others). Each fit is
`mocapfill.fill(trial, "lds", ridge=X)`, the method's defaults otherwise.
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import mocapfill
from mocapfill.damage import MaskOptions, read_truth
from mocapfill.damage import run as mask_run
from mocapfill.report import provenance, write_result

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ridges", default="0,0.0003,0.001,0.003")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--files", default="HDM_bd_05-01_01_120.c3d,HDM_mm_01-02_03_120.c3d,85_02.c3d")
    ap.add_argument("--cells", default="0.5:1,0.3:1,0.5:0.2,0.3:0.2")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    ridges = [float(x) for x in args.ridges.split(",")]
    lines = [f"damage: mask --ratio R --units-frac F --segment-seconds 2 --seed {args.seed}",
             f"{'file':24s} {'R':>4s} {'F':>4s} {'ridge':>7s} {'RMSE mm':>8s} {'+-2 sd':>7s} {'seconds':>8s}"]
    print("\n".join(lines), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.files.split(","):
            for cell in args.cells.split(","):
                R, F = (float(v) for v in cell.split(":"))
                out = Path(tmp) / f"{Path(name).stem}-{R}-{F}"
                mask_run([str(DATA / name)], out, MaskOptions(ratio=R, units_frac=F, segment_seconds=2,
                                                               seed=args.seed))
                trial = mocapfill.read(out / name)
                truth, removed = read_truth(out / (Path(name).stem + ".truth.h5"))
                for ridge in ridges:
                    started = time.perf_counter()
                    done = mocapfill.fill(trial, "lds", ridge=ridge)
                    seconds = time.perf_counter() - started
                    error = (done.recording.values - truth)[removed]
                    within = np.mean(np.abs(error) <= 2 * done.sd[removed]) * 100
                    line = (f"{Path(name).stem[:24]:24s} {R:4.1f} {F:4.1f} {ridge:7.4g} "
                            f"{np.sqrt(np.mean(error ** 2)):8.1f} {within:6.1f}% {seconds:8.1f}")
                    lines.append(line)
                    print(line, flush=True)
    if args.out:
        write_result(args.out, "lds against the prior on the rows of C (development masks)", "lds_ridge.py",
                     sys.argv[1:], provenance(["lds"]), ["```", *lines, "```"])


if __name__ == "__main__":
    main()
