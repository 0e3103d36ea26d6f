"""What `--cycles auto` finds in the shared trials, and how it compares with the C3D events.

    python benchmarks/cycles_found.py [--out docs/results/cycles-found]

For every trial: the repetitions found (count, median length, share of the frames covered, the
seconds the finder took) and, where the file has foot-strike events, the cycles they give per
side and how far each found cut is from the nearest strike of the side whose strikes it matches
best (a cut at matching phase is a fixed phase of the gait cycle, not necessarily a strike).
"""
import argparse
import sys
import time
from pathlib import Path

import numpy as np

from mocapfill import cycles, formats, report
from mocapfill.errors import InputError

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
TRIALS = ["HDM_bd_05-01_01_120.c3d", "HDM_mm_01-02_03_120.c3d", "85_02.c3d", "03_rolling.c3d",
          "gait/treadmill_events.c3d", "gait/walk.c3d"] + \
         sorted(f"gait/biomechzoo-straight/{p.name}" for p in (DATA / "gait" / "biomechzoo-straight").glob("*.c3d"))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    lines = ["| trial | frames | found | median length (s) | frames covered | seconds | foot-strike cycles "
             "(left, right) | found cuts against the strikes |",
             "|---|---:|---:|---:|---:|---:|---|---|"]
    print("\n".join(lines), flush=True)
    spans_of = {}
    for name in TRIALS:
        path = DATA / name
        if not path.exists():
            continue
        r = formats.read(path)
        started = time.perf_counter()
        try:
            found = cycles.find_repetitions(r)
        except InputError as exc:
            row = f"| {name} | {r.frames} | refused: {exc.problem} | | | | | |"
            lines.append(row)
            print(row, flush=True)
            continue
        seconds = time.perf_counter() - started
        spans_of[name] = found.spans
        lengths = np.array([b - a for a, b in found.spans]) / r.rate
        covered = lengths.sum() * r.rate / r.frames
        strikes = {}
        for side in ("Left", "Right"):
            try:
                strikes[side] = cycles.from_events(r, "Foot Strike", side).spans
            except InputError:
                strikes[side] = []
        events = f"{len(strikes['Left'])}, {len(strikes['Right'])}" if r.events else "no events"
        compare = ""
        if found.spans and any(strikes.values()):
            side = max(strikes, key=lambda k: len(strikes[k]))
            if len(strikes[side]) >= 2:
                ev = np.array([b - a for a, b in strikes[side]]) / r.rate
                starts = np.array([a for a, _ in strikes[side]] + [strikes[side][-1][1]])
                phases = []
                for a, _ in found.spans:  # where each cut falls in its stride, 0..1 from the strike
                    k = np.searchsorted(starts, a, side="right") - 1
                    if 0 <= k < len(starts) - 1:
                        phases.append((a - starts[k]) / (starts[k + 1] - starts[k]))
                phases = np.array(phases)
                spread = np.abs(np.angle(np.exp(2j * np.pi * phases) / np.exp(2j * np.pi * phases.mean()))).max() \
                    / (2 * np.pi) if phases.size else np.nan
                compare = (f"found {lengths.mean():.3f} ± {lengths.std():.3f} s, {side.lower()} strikes "
                           f"{ev.mean():.3f} ± {ev.std():.3f} s; every cut at {phases.mean():.2f} of the "
                           f"{side.lower()} stride ± {spread:.3f}")
        row = (f"| {name} | {r.frames} | {len(found.spans)} | "
               f"{np.median(lengths):.2f} | {100 * covered:.0f} % | {seconds:.2f} | {events} | {compare} |"
               if found.spans else
               f"| {name} | {r.frames} | none ({found.note}) | | | {seconds:.2f} | {events} | |")
        lines.append(row)
        print(row, flush=True)
    bd = spans_of.get("HDM_bd_05-01_01_120.c3d")
    if bd:
        rate = 120.0
        lines += ["", "HDM_bd_05-01_01_120.c3d, the repetitions found (start s, length s): "
                  + ", ".join(f"{a / rate:.2f} ({(b - a) / rate:.2f})" for a, b in bd)]
    if args.out:
        report.write_result(args.out, "What --cycles auto finds", "cycles_found.py", sys.argv[1:],
                            report.provenance([]), lines)


if __name__ == "__main__":
    main()
