"""mocapfill: find and fill the gaps in motion-capture recordings.

The pipeline, one module or folder per stage::

    formats/ -> Recording -> masking -> sequences.SequenceSet -> methods/ -> Completion
             -> sequences (back to frames) -> formats/ + report

The Python API in three calls (docs/api.md)::

    import mocapfill
    trial = mocapfill.read("walk.c3d")
    repaired, sd = mocapfill.fill(trial)            # the default repair (`local`); sd per fill
    mocapfill.write(repaired, "walk-repaired.c3d")  # only the gaps change
"""
from __future__ import annotations

from .errors import MocapfillError, InputError, UsageError, MethodError
from .recording import Recording

__version__ = "0.1.0"
__all__ = ["MocapfillError", "InputError", "UsageError", "MethodError", "Recording", "read", "fill", "write",
           "__version__"]


def read(path, rate: float | None = None, units: str | None = None, amc: str | None = None) -> Recording:
    """A recording from any format mocapfill reads (formats.read; `rate` and `units` for files that
    do not state them, `amc="positions"` for an AMC's joint positions)."""
    from . import formats
    return formats.read(path, rate=rate, units=units, amc=amc)


def fill(recording: Recording, method: str = "local", seed: int = 0, **params):
    """(the recording with every gap it can fill filled, the sd of each value or None): `method`
    with its hyper-parameters `params` (`mocapfill methods` lists both), fitted as `mocapfill
    repair` fits one file: a single-trial method on the whole trial at its rate, a joint method on
    2-s segments at 30 fps made to meet the data at both ends of each gap."""
    import numpy as np

    from . import methods, pipeline
    from .repair import REPAIR_PROCESSING
    cls = methods.get(method)
    fitted = cls.from_params({k: str(v) for k, v in params.items()})
    processing = pipeline.Processing() if cls.single_trial else REPAIR_PROCESSING
    done = pipeline.complete([recording], [recording.values], fitted, np.random.default_rng(seed), processing,
                             meet_data=not cls.single_trial)
    return recording.with_values(done.values[0]), (None if done.sd is None else done.sd[0])


def write(recording: Recording, path) -> None:
    """`recording` in its own format (only the values that changed are rewritten), atomically."""
    from . import formats
    formats.write(recording, path)
