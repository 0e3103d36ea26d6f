"""How well `repair --cycles files` finds the movements of the HDM05 cut clips without a cut
table (repetitions.movement_classes), on the complete clips and on masks of every marker damaged
as repetitions_repair.py damages them, against the clips' classes (classes.csv).

    python benchmarks/movements_found.py [--seeds 0,3,4,5,6,7,8] [--ratio 0.5] [--show]
        [--out docs/results/movements-found]

Seed 0 is the complete clips; every other seed a `mask --ratio R --units-frac 1
--segment-seconds 2` of them. Prints per seed the adjusted Rand index (Hubert & Arabie 1985: 1 =
the classes exactly, 0 = what chance gives), the number of movements found and how the kicks
(the class that varies most) were split; with --show, the table of classes against movements;
with --out writes summary.md there.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from repetitions_repair import cut_clips  # noqa: E402

from mocapfill import formats, report  # noqa: E402
from mocapfill.damage import MaskOptions  # noqa: E402
from mocapfill.damage import run as mask_run  # noqa: E402
from mocapfill.methods import repetitions  # noqa: E402


def contingency(truth: list[str], found: list[str]) -> tuple[list[str], list[str], np.ndarray]:
    rows, cols = sorted(set(truth)), sorted(set(found), key=lambda f: (len(f), f))  # movement 2 before 10
    table = np.zeros((len(rows), len(cols)), int)
    np.add.at(table, ([rows.index(t) for t in truth], [cols.index(f) for f in found]), 1)
    return rows, cols, table


def adjusted_rand(truth: list[str], found: list[str]) -> float:
    """The adjusted Rand index of two labellings, from their contingency table."""
    _, _, table = contingency(truth, found)

    def pairs(counts):
        counts = np.asarray(counts, float)
        return float((counts * (counts - 1) / 2).sum())
    both, a, b, total = pairs(table), pairs(table.sum(axis=1)), pairs(table.sum(axis=0)), pairs([table.sum()])
    expected = a * b / total
    return (both - expected) / ((a + b) / 2 - expected)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,3,4,5,6,7,8")
    ap.add_argument("--ratio", type=float, default=0.5)
    ap.add_argument("--show", action="store_true")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    files, classes, _ = cut_clips()
    lines = [f"The {len(files)} cut clips of {len(set(classes))} classes; masks `mask --ratio {args.ratio} "
             "--units-frac 1 --segment-seconds 2` of the seeds below (every marker damaged).", "",
             "| mask | adjusted Rand index | movements found | the 18 kicks' groups |", "|---|---:|---:|---|"]
    print("\n".join(lines), flush=True)
    for seed in (int(s) for s in args.seeds.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            paths = files
            if seed:
                mask_run(files, Path(tmp), MaskOptions(ratio=args.ratio, units_frac=1.0, segment_seconds=2.0,
                                                       seed=seed))
                paths = [str(Path(tmp) / Path(f).name) for f in files]
            recordings = [formats.read(p) for p in paths]
        found = repetitions.movement_classes([r.values for r in recordings], [[(0, r.frames)] for r in recordings],
                                             [r.rate for r in recordings])
        found = [str(f) for f in found]
        kicks = [f for f, c in zip(found, classes) if c.startswith("kick")]
        split = sorted((kicks.count(f) for f in set(kicks)), reverse=True)
        row = (f"| {'complete' if not seed else seed} | {adjusted_rand(classes, found):.3f} | {len(set(found))} | "
               f"{' + '.join(map(str, split))} |")
        lines.append(row)
        print(row, flush=True)
        if args.show:
            rows, cols, table = contingency(classes, found)
            print("    " + " ".join(f"{c.split()[-1]:>3}" for c in cols))
            for r, line in zip(rows, table):
                print(f"    {' '.join(f'{n:3d}' for n in line)}  {r}")
    if args.out:
        report.write_result(args.out, "The movements `repair --cycles files` finds in the cut clips",
                            "movements_found.py", sys.argv[1:], report.provenance(["local"]), lines)


if __name__ == "__main__":
    main()
