"""`mocapfill mask`: damage complete recordings with Algorithm 1 or 2 and keep the ground truth.

Writes DIR/<stem>.<suffix> (the damaged copy, same format) and DIR/<stem>.truth.h5 (the values as
read and the boolean /removed mask; layout in formats/hdf5.py)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from . import formats, masking
from .errors import MocapfillError
from .formats import hdf5
from .outputs import first_blocked, output_folder, output_names, side_path, unique_inputs
from .pipeline import require_rate
from .recording import Recording


@dataclasses.dataclass(frozen=True)
class MaskOptions:
    ratio: float
    algorithm: int = 1
    lam: float = 2.0
    unit: str = "marker"
    segment_seconds: float | None = None
    units_frac: float = 1.0
    seed: int = 0
    rate: float | None = None
    units: str | None = None  # for files that do not state them (--units)


def damage(recording: Recording, options: MaskOptions, rng: np.random.Generator) -> np.ndarray:
    """The removal mask for one recording (see masking.removal_mask)."""
    segment = None
    if options.segment_seconds is not None:
        segment = max(1, int(round(options.segment_seconds * require_rate(recording, "--segment-seconds is in seconds"))))
    return masking.removal_mask(recording.values, recording.unit_groups(options.unit), options.ratio, rng,
                                algorithm=options.algorithm, lam=options.lam, segment_frames=segment,
                                units_frac=options.units_frac)


def file_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng([seed, index])


def run(paths: list[str], out_dir, options: MaskOptions) -> list[dict]:
    masking.validate(options.ratio, options.lam, options.algorithm, options.units_frac)
    paths = unique_inputs(paths)
    targets = output_names(paths, Path(out_dir), sides=("truth.h5",))
    results = []
    with output_folder(out_dir):
        for i, p in enumerate(paths):
            entry = {"input": p, "status": "failed"}
            target = targets[p]
            truth = side_path(target, "truth.h5")
            try:
                reason = first_blocked((target, truth))
                if reason:
                    raise MocapfillError(f"{p}: {reason}")
                recording = formats.read(p, rate=options.rate, units=options.units)
                removed = damage(recording, options, file_rng(options.seed, i))
                damaged = recording.values.copy()
                damaged[removed] = np.nan
                formats.write_bytes(truth, hdf5.to_bytes(recording.values, recording.labels, recording.rate,
                                                         recording.units, recording.kind, source=p,
                                                         joint_of_channel=recording.joint_of_channel, removed=removed))
                try:
                    formats.write_companions(recording, target)
                    formats.write(recording.with_values(damaged), target)
                except BaseException:
                    truth.unlink(missing_ok=True)  # a truth without its damaged copy is a partial output
                    raise
                observed = int((~np.isnan(recording.values)).sum())
                entry.update(status="ok", output=str(target), truth=str(truth), removed=int(removed.sum()),
                             removed_fraction=float(removed.sum() / max(observed, 1)))
            except MocapfillError as exc:
                entry["error"] = str(exc)
            results.append(entry)
    return results


def read_truth(path) -> tuple[np.ndarray, np.ndarray]:
    """(values, removed) from a truth file written by `mask`."""
    import h5py
    from .errors import InputError
    formats.check_readable(path)
    try:
        with h5py.File(path, "r") as handle:
            hdf5.refuse_outside_storage(path, handle)
            values, removed = handle["values"][()], handle["removed"][()].astype(bool)
    except (OSError, KeyError, TypeError, ValueError):
        raise InputError(path, "is not a mocapfill truth file (/values and /removed)") from None
    if values.ndim != 2 or values.shape != removed.shape:
        raise InputError(path, f"/values {values.shape} and /removed {removed.shape} do not match")
    return values, removed
