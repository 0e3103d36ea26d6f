"""`pmm` and the default repair on the peer masks: the damaged copies of the shared trials on which
the original PredictMissingMarkers was run (../shared/data/peer-masks, its README has the scores).

    python benchmarks/peer_masks.py [--out docs/results/peer-masks]

Each damaged C3D is repaired as a user would (`mocapfill repair`, no plots) by every row below and
scored as the README scores it: the RMSE over the removed coordinates, in mm, against the `.npz`
truth. `linear` (computed here: each coordinate's gaps bridged by a straight line, held at the
ends) is the README's "linear" column, a check that the scoring is the same: it must give the
README's figures to the second decimal. `pmm distances=octave` counts a pair's
distance as 0 in frames where either marker is missing, as the published code computes it under GNU
Octave, where the README's figures were obtained; plain `pmm` is the paper's mean distance over the
frames where both are seen (the code under MATLAB). Prints each row's RMSE beside the README's, with
the ratio, and the seconds of each repair. Then, for short trials, the two readings of `pmm` on
202-frame windows of the damaged trials (one every 400 frames): the ratio of their RMSEs.
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mocapfill import formats
from mocapfill.methods.lds import bridged
from mocapfill.methods.practitioners import pmm_fill
from mocapfill.repair import RepairOptions
from mocapfill.repair import run as repair_run

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "peer-masks"
STEMS = ("HDM_bd_05-01_01_120", "HDM_mm_01-02_03_120", "85_02")
# (label, method, params, the README's column it is compared with)
ROWS = (("pmm", "pmm", (), "pmm"),
        ("pmm distances=octave", "pmm", (("distances", "octave"),), "pmm"),
        ("default (local)", "local", (), None),
        ("default --validate", "local", (), None))


def published() -> dict:
    """The README's table: {stem: {"pmm": rmse, "linear": rmse}}."""
    table = {}
    for line in (DATA / "README.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0].endswith("_s0"):
            table[cells[0].rsplit("_r50", 1)[0]] = {"pmm": float(cells[1]), "linear": float(cells[2])}
    return table


def score(out: np.ndarray, truth: np.ndarray, removed: np.ndarray) -> float:
    err = (out.reshape(truth.shape) - truth)[removed]
    return float(np.sqrt(np.mean(err ** 2)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    from mocapfill.report import provenance, write_result
    made_by = provenance(["local", "pmm"])
    reference = published()
    lines = ["```"]

    def say(text):
        print(text, flush=True)
        lines.append(text)

    say(f"{'file':<22} {'method':<22} {'RMSE mm':>8} {'original':>9} {'ratio':>6} {'seconds':>8}")
    trials = {}  # stem: (damaged values, truth, removed), read once for both parts
    for stem in STEMS:
        damaged = DATA / f"{stem}_r50_m20_s0.c3d"
        with np.load(DATA / f"{stem}_r50_m20_s0.npz") as z:
            truth, removed = z["truth"], z["removed"]
        values = formats.read(damaged).values
        trials[stem] = values, truth, removed
        started = time.perf_counter()
        rmse = score(bridged(values, ~np.isnan(values)), truth, removed)
        original = reference[stem]["linear"]
        say(f"{stem:<22} {'linear':<22} {rmse:8.2f} {original:9.2f} {rmse / original:6.2f} "
            f"{time.perf_counter() - started:8.1f}")
        for label, method, params, column in ROWS:
            options = RepairOptions(method=method, params=params, plots=False, validate=label.endswith("--validate"))
            with tempfile.TemporaryDirectory() as tmp:
                started = time.perf_counter()
                repair_run([str(damaged)], Path(tmp), options)
                seconds = time.perf_counter() - started
                rmse = score(formats.read(Path(tmp) / damaged.name).values, truth, removed)
            original = reference[stem][column] if column else None
            against = f"{original:9.2f} {rmse / original:6.2f}" if original else f"{'':9} {'':6}"
            say(f"{stem:<22} {label:<22} {rmse:8.2f} {against} {seconds:8.1f}")
    say("")
    say("short trials: pmm / pmm distances=octave on 202-frame windows, one every 400 frames")
    for stem in STEMS[:2]:
        values, truth, removed = trials[stem]
        ratios = []
        for start in range(0, len(values) - 202, 400):
            window = slice(start, start + 202)
            if removed[window].any():
                rmse = [score(pmm_fill(values[window].reshape(202, -1), distances=d)[0], truth[window], removed[window])
                        for d in ("observed", "octave")]
                ratios.append(rmse[0] / rmse[1])
        say(f"{stem:<22} {len(ratios)} windows: median {np.nanmedian(ratios):.2f}, "
            f"range {np.nanmin(ratios):.2f}-{np.nanmax(ratios):.2f}")
    if args.out:
        write_result(args.out, "The peer masks: pmm and the default repair beside the original PredictMissingMarkers",
                     "peer_masks.py", sys.argv[1:], made_by, lines + ["```"])


if __name__ == "__main__":
    main()
