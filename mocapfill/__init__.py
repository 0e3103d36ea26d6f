"""mocapfill: find and fill the gaps in motion-capture recordings.

The pipeline, one module or folder per stage::

    formats/ -> Recording -> masking -> sequences.SequenceSet -> methods/ -> Completion
             -> sequences (back to frames) -> formats/ + report

The Python API (docs/api.md)::

    import mocapfill
    trial = mocapfill.read("walk.c3d")
    done = mocapfill.fill(trial)                # the default repair (`local`)
    mocapfill.write(done.recording, "out.c3d")  # only the gaps change; done.sd, done.report
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .errors import MocapfillError, InputError, UsageError, MethodError
from .recording import Recording

__version__ = "0.1.0"
__all__ = ["MocapfillError", "InputError", "UsageError", "MethodError", "Recording", "Repair", "read", "fill",
           "write", "run_benchmark", "__version__"]


# (`fill` and `run_benchmark`, not `repair` and `benchmark`: those names are the modules behind the
# two commands, mocapfill.repair and mocapfill.benchmark)
def read(path, rate: float | None = None, units: str | None = None, amc: str | None = None) -> Recording:
    """A recording from any format mocapfill reads (formats.read; `rate` and `units` for files that
    do not state them, `amc="positions"` for an AMC's joint positions)."""
    from . import formats
    return formats.read(path, rate=rate, units=units, amc=amc)


@dataclasses.dataclass
class Repair:
    """What `fill` returns: the recording with its gaps filled, the posterior sd of every value
    (0 where observed; None for a method without one) and a short report."""
    recording: Recording
    sd: "np.ndarray | None"
    report: dict


def fill(recording: Recording, method: str = "local", seed: int = 0, **params) -> Repair:
    """`recording` repaired by `method` with its hyper-parameters `params` (`mocapfill methods`
    lists both), fitted as `mocapfill repair` fits one file: a single-trial method on the whole
    trial at its rate, a joint method on 2-s segments at 30 fps made to meet the data at both
    ends of each gap. Observed values are returned exactly as read."""
    from . import methods, pipeline
    from .repair import REPAIR_PROCESSING
    cls = methods.get(method)
    fitted = cls.from_params({k: str(v) for k, v in params.items()})
    processing = pipeline.Processing() if cls.single_trial else REPAIR_PROCESSING
    done = pipeline.complete([recording], [recording.values], fitted, np.random.default_rng(seed), processing,
                             meet_data=not cls.single_trial)
    values = done.values[0]
    missing = np.isnan(recording.values)
    report = {"method": method, "method_version": cls.version, "params": fitted.get_params(), "seed": seed,
              "missing_before": int(missing.sum()), "filled": int((missing & ~np.isnan(values)).sum()),
              "left_missing": int(np.isnan(values).sum()), "unfilled_reason": pipeline.left_unfilled(done)}
    return Repair(recording.with_values(values), None if done.sd is None else done.sd[0], report)


def run_benchmark(paths, out_dir, methods=("interp", "svt", "fpc"), ratios=(0.5, 0.6, 0.7, 0.8), repetitions: int = 10,
              **options):
    """`mocapfill benchmark` on the files `paths`, writing results.csv, summary.md, summary.json
    and the plot into `out_dir`; returns the summary (a dict). Further `options` are the fields
    of benchmark.BenchmarkOptions (mask=MaskOptions(...), processing=Processing(...), seed, jobs,
    classes, cycles, ...)."""
    from .benchmark import BenchmarkOptions, run
    settings = BenchmarkOptions(methods=tuple(methods), ratios=tuple(ratios), repetitions=repetitions, **options)
    return run([str(p) for p in paths], out_dir, settings)[1]


def write(recording: Recording, path) -> None:
    """`recording` in its own format (only the values that changed are rewritten), atomically."""
    from . import formats
    formats.write(recording, path)
