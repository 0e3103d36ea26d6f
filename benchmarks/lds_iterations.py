"""How `lds`'s fills change with EM's iteration count, on development masks of the shared trials.

    python benchmarks/lds_iterations.py [--seed 5] [--iterations 100] [--cases 0.5:1.0,0.5:0.2,0.3:1.0,0.3:0.2]
                                        [--out DIR]

Each case R:F damages the three complete shared trials like `benchmarks/realistic_damage.py`
(`mocapfill mask --ratio R --units-frac F --segment-seconds 2 --seed SEED`; seeds 0-2 are the
masks of docs/results/lds-coverage, so they are refused here). One EM run per trial, as
`fill_trial` learns it (the trial in pieces, the body frame), is scored after each checkpoint:
its posterior's fill of the removed values, made to meet the data (`lds.meets_data`), against
the truth (RMSE in mm). Beside it, the fill of cells held out of the observed data (a tenth of
the observed marker cells of the damaged markers, in runs as long as the gaps, the factor models'
`heldout_mask`) by a second run that did not see them, and the fill of `fill_trial`'s fold
checks by their refits: whether either could choose the iteration count, as held-out cells do
for the VB factor models.
"""
import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from mocapfill import formats
from mocapfill.damage import MaskOptions
from mocapfill.damage import run as mask_run
from mocapfill.methods import lds
from mocapfill.methods.gpfactor import heldout_mask
from mocapfill.report import provenance, write_result

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
TRIALS = ["HDM_bd_05-01_01_120.c3d", "HDM_mm_01-02_03_120.c3d", "85_02.c3d"]
CHECKPOINTS = (0, 10, 20, 30, 50, 70, 100, 150, 200)


class _ScoredRun(lds._EMRun):
    """An EM run whose fill (made to meet its data) is scored by to_error after every iteration."""

    def __init__(self, Y, seen, chunks, to_error, state_dim=None):
        self.to_error, self.errors = to_error, []
        super().__init__(Y, seen, state_dim, 0.0, chunks)  # tol 0: never stops on the likelihood

    def took(self, post):
        super().took(post)
        T, D = self.Y.shape
        fill = (post.mean @ self.params.C.T + self.params.mu).swapaxes(0, 1).reshape(-1, D)[:T]
        self.errors.append(self.to_error(lds.meets_data(self.Y, self.seen, fill)))


def curves(data: np.ndarray, truth: np.ndarray, iterations: int):
    """Per iteration: the RMSE in mm of the removed values; the RMSE (normalised units) of held-out
    cells; that of fill_trial's fold checks (each fold refitted without it, scored on the
    coordinates that have gaps, as the sd is calibrated)."""
    trial = lds._Prepared(data, "body", 240)
    T, D = trial.seen.shape
    removed = np.isnan(data) & ~np.isnan(truth)

    def truth_error(fill):
        values, _ = trial.to_data(fill, np.zeros_like(fill))
        return float(np.sqrt(np.mean((values - truth)[removed] ** 2)))
    damaged = np.repeat((~trial.seen).reshape(T, -1, 3).any(axis=(0, 2)), 3)
    held = np.zeros((T, D), dtype=bool)
    held[:, damaged] = heldout_mask(np.where(trial.seen, trial.Z, np.nan)[:, damaged][None],
                                    np.random.default_rng(0), 3)[0]
    kept = trial.seen & ~held

    def held_error(fill):
        return float(np.sqrt(np.mean((fill - trial.Z)[held] ** 2)))
    fit = _ScoredRun(trial.Z, trial.seen, trial.chunks, truth_error)
    K = fit.params.A.shape[0]  # every run with the fit's state dimension, so that all run side by side (run_em)
    runs = [fit, _ScoredRun(np.where(kept, trial.Z, 0.0), kept, trial.chunks, held_error, K)]
    fold, _ = lds.check_folds(trial.seen)
    scored = [(fold == f) & trial.seen & (~trial.seen).any(axis=0) for f in range(lds.FOLDS)]
    for f in range(lds.FOLDS):
        refit_kept = trial.seen & (fold != f)
        runs.append(_ScoredRun(np.where(refit_kept, trial.Z, 0.0), refit_kept, trial.chunks,
                               lambda fill, m=scored[f]: float(((fill - trial.Z)[m] ** 2).sum()), K))
    lds.run_em(runs, [iterations] * len(runs))
    checks = np.sqrt(np.sum([r.errors for r in runs[2:]], axis=0) / sum(m.sum() for m in scored))
    return runs[0].errors, runs[1].errors, list(checks)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--cases", default="0.5:1.0,0.5:0.2,0.3:1.0,0.3:0.2")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    if args.seed in (0, 1, 2):
        sys.exit("--seed 0, 1 and 2 draw the masks of docs/results/lds-coverage; choose another (a development mask)")
    checkpoints = [c for c in CHECKPOINTS if c <= args.iterations]
    body = [f"Development masks (seed {args.seed}). Per case and trial: the RMSE (mm) of the removed values after "
            "each iteration count; below it the held-out cells' RMSE (normalised units) of a run without "
            "them, and the fold checks' RMSE of their refits. Bold: the best checkpoint of each row; the last "
            "column, the best count of all.", "",
            "| trial | R | F | row | " + " | ".join(str(c) for c in checkpoints) + " | best count |",
            "|---|---:|---:|---|" + "---:|" * (len(checkpoints) + 1)]
    for case in args.cases.split(","):
        ratio, frac = (float(x) for x in case.split(":"))
        for name in TRIALS:
            truth = formats.read(DATA / name).values
            with tempfile.TemporaryDirectory() as tmp:
                mask_run([str(DATA / name)], Path(tmp), MaskOptions(ratio=ratio, units_frac=frac, segment_seconds=2,
                                                                    seed=args.seed))
                data = formats.read(Path(tmp) / name).values
            real, held, checks = curves(data, truth, args.iterations)
            for label, errors, digits in (("removed, mm", real, 1), ("held-out cells", held, 3),
                                          ("fold checks", checks, 3)):
                shown = [errors[c] for c in checkpoints]
                cells = [f"**{e:.{digits}f}**" if e == min(shown) else f"{e:.{digits}f}" for e in shown]
                body.append(f"| {name.split('.')[0][:6]} | {ratio} | {frac} | {label} | " + " | ".join(cells) +
                            f" | {int(np.argmin(errors))} |")
            print(*body[-3:], sep="\n", flush=True)
    if args.out:
        write_result(args.out, "`lds`: fills against EM's iteration count (development masks)", "lds_iterations.py",
                     sys.argv[1:], provenance(["lds"]), body)
    else:
        print("\n".join(body))


if __name__ == "__main__":
    main()
