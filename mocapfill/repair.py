"""`mocapfill repair`: read files, fill their gaps with a method, write each file back in its own
format (only the gaps change), and write report.json and report.md."""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import time
from pathlib import Path

import numpy as np

from . import __version__, cycles, formats, methods, parallel, pipeline, progress, scoring
from . import report as report_module
from .errors import InternalError, MocapfillError, UsageError
from .outputs import (first_blocked, output_folder, output_names, side_path, unique_inputs, write_json, write_text)
from .recording import Recording, runs_of_true

log = logging.getLogger(__name__)


@dataclasses.dataclass
class FileResult:
    input: str
    output: str | None = None
    status: str = "failed"
    error: str | None = None
    frames: int = 0
    markers: int = 0
    missing_before: int = 0
    filled: int = 0
    left_missing: int = 0
    note: str | None = None  # why the method left values unfilled, when it did
    unfilled: dict | None = None  # marker (or BVH joint) -> frames left missing
    withheld: int = 0  # fills left missing by --max-sd
    uncertainty: str | None = None  # DIR/<stem>.uncertainty.h5
    plot: str | None = None  # DIR/<stem>.png
    validation: dict | None = None  # RMSE on observed values hidden from the fit (--validate)
    group: int | None = None  # the files of one group (one marker set) are fitted jointly
    limited: dict | None = None  # values left missing by --max-gap and --ends leave
    bins: dict | None = None  # per gap-length bin: gaps, values missing, filled, mean sd, validation RMSE


# how `repair` cuts trials for the joint (multi-sequence) methods unless told otherwise: 2-s
# segments overlapping by half, resampled to 30 fps (the thesis's HDM05 rate), blended back
REPAIR_PROCESSING = pipeline.Processing(segment_seconds=2.0, overlap=0.5, fps=30.0)

# the default of `repair`: fills from each gap's surroundings at the native rate (methods/local.py);
# on the shared trials it beats PredictMissingMarkers (README, "Repair accuracy")
DEFAULT_METHOD = "local"


@dataclasses.dataclass(frozen=True)
class RepairOptions:
    method: str = DEFAULT_METHOD
    params: tuple = ()
    processing: pipeline.Processing = dataclasses.field(default_factory=lambda: REPAIR_PROCESSING)
    seed: int = 0
    rate: float | None = None
    units: str | None = None  # for files that do not state them (--units)
    common_markers: bool = False
    per_file: bool = False
    jobs: int = 1
    skip_existing: bool = False  # keep outputs a previous (interrupted) run finished
    scheduler: str | None = None  # a Dask scheduler address
    max_sd: float | None = None  # leave a fill missing when its posterior sd (data units) exceeds this
    plots: bool = True  # DIR/<stem>.png per file
    validate: bool = True  # hide a few percent of the observed values and report the error on them
    max_gap: tuple | None = None  # (length, "frames" | "s"): longer gaps are left missing
    ends: str = "fill"  # "leave": gaps that touch the first or last frame are left missing
    cycles: str | None = None  # --cycles SPEC: a joint method fits the trials' cycles (cycles.py)


# --validate hides about this fraction of the observed values, in gaps shaped like the file's own
VALIDATION_FRACTION = 0.03


def validation_mask(recording: Recording, rng: np.random.Generator, fraction: float = VALIDATION_FRACTION) -> np.ndarray:
    """Observed values to hide from the fit: gaps whose lengths are drawn from the file's own gaps
    (runs of frames a marker is missing), each at a random place (a quarter of the trial at most)
    on a random marker among those that have gaps (the markers that get occluded, and the ones
    whose fills the estimate is about; markers never missing stay whole, as methods that need
    intact markers expect), until `fraction` of the observed values are hidden. A file without
    gaps gets 0.2-second gaps on any marker."""
    missing = np.isnan(recording.values)
    frames = len(missing)
    groups = recording.unit_groups("marker")
    lengths = []
    for cols in groups:
        lengths += [e - s for s, e in runs_of_true(missing[:, cols].any(axis=1))]
    gapped = [cols for cols in groups if missing[:, cols].any() and not missing[:, cols].all()]
    groups = gapped or groups
    longest = max(1, frames // 4)
    # every length fits the trial (a 5-frame clip without gaps gets 1-frame gaps, not 20-frame ones)
    lengths = np.minimum(lengths if lengths else [max(1, round(0.2 * (recording.rate or 100)))], longest)
    hidden = np.zeros(missing.shape, dtype=bool)
    target = fraction * (~missing).sum()
    for _ in range(200 + 20 * len(groups)):
        if hidden.sum() >= target or frames < 2:
            break
        cols = groups[int(rng.integers(len(groups)))]
        length = int(rng.choice(lengths))
        start = int(rng.integers(0, frames - length + 1))
        hidden[start:start + length, cols] = True
    return hidden & ~missing


@dataclasses.dataclass(frozen=True)
class Scan:
    """What grouping needs to know about a file, without its values."""
    key: tuple           # (kind, the marker set or BVH channel list)
    units: tuple         # marker (or BVH joint) names
    unobserved: tuple    # those never observed in the file
    digest: str = ""     # sha256 of the file's bytes
    empty: bool = False  # nothing at all is observed

    @classmethod
    def of(cls, r: Recording, digest: str = "") -> Scan:
        pipeline.require_unique_names(r)
        key = (r.kind, frozenset(r.names)) if r.kind == "markers" else (r.kind, tuple(r.labels))
        return cls(key, tuple(r.unit_names), tuple(pipeline.unobserved_markers(r)), digest,
                   bool(np.isnan(r.values).all()))


def repair_group(results: list[FileResult], targets: dict, keep: set, options: RepairOptions, seed: int,
                 donors: dict | None = None, stamps: dict | None = None, spans: dict | None = None,
                 movements: dict | None = None) -> list[FileResult]:
    """Read, fit and write one group of files (run in a worker): each output is written as soon
    as the group is fitted, so a crash loses only the groups that were running. `donors` names,
    per file, the other files of its marker set that observe a marker it never does; `stamps`
    the fingerprint of each file's output (inputs and options), recorded beside it; `spans` each
    file's cycles (--cycles) and `movements` the class of each file's cycles (a cut table's)."""
    paths = [r.input for r in results]
    recordings = [formats.read(p, rate=options.rate, units=options.units) for p in paths]
    # a single-trial method with --cycles groups files by their labelled markers (cycle_groups):
    # the group is fitted on the markers all its files have, and each file's extra points after
    extras_after = spans is not None and not options.common_markers and methods.get(options.method).single_trial
    if len(recordings) > 1 or options.common_markers:
        matched = pipeline.match_markers(recordings, common=options.common_markers or extras_after)
        # a file whose markers were put in the group's order (or cut to the shared ones) is
        # still written whole, in its own order
        recordings = [sub if sub is full else _restricted(full, sub) for full, sub in zip(recordings, matched)]
    cycle_spans = [spans[p] for p in paths] if spans is not None else None
    classes = [movements.get(p) for p in paths] if movements else None
    found = None
    if (cycle_spans is not None and len(recordings) > 1 and options.method == "local"
            and recordings[0].kind == "markers" and not any(classes or [])):
        # no cut table names the movements: the files' cycles grouped by their likeness, each
        # movement's LDS continued from the model of all (local.shared_dynamics)
        from .methods import repetitions
        classes = repetitions.movement_classes([r.values for r in recordings], cycle_spans,
                                               [r.rate for r in recordings])
        found = len(set(classes) - {None})
    name = Path(paths[0]).name + (f" and {len(paths) - 1} more" if len(paths) > 1 else "")
    with progress.stage(name):
        filled_values, sds, note, checks, absent = _fit_observed(recordings, options, seed, cycle_spans, classes)
    if extras_after:
        for k, r in enumerate(recordings):
            if r.subset_of is not None and len(r.subset_of.names) > len(r.names):
                recordings[k], filled_values[k], sd = _fill_extras(r, filled_values[k], None if sds is None else sds[k],
                                                                   options, seed)
                if sds is not None:
                    sds[k] = sd
    out = []
    for k, (p, r, values) in enumerate(zip(paths, recordings, filled_values)):
        result = dataclasses.replace(results[k], validation=checks[k])
        sd = sds[k] if sds is not None else None
        if absent:
            values, sd, said = _from_donors(r, values, sd, absent, (donors or {}).get(p, {}), options)
            result.note = said
        limited = _limited(r, options)
        if limited:
            values = np.where(limited["mask"], np.nan, values)
            sd = None if sd is None else np.where(limited["mask"], np.nan, sd)
            result.limited = {k: v for k, v in limited.items() if k != "mask"}
            result.note = "; ".join(x for x in (result.note, _limited_text(result.limited, options)) if x)
        if sd is not None and options.max_sd is not None:
            withhold = np.isnan(r.values) & (sd > options.max_sd)
            values = np.where(withhold, np.nan, values)
            sd = np.where(withhold, np.nan, sd)
            result.withheld = int(withhold.sum())
        if found:
            movement = f"{classes[k]} of {found}" if classes[k] else "no movement"
            result.note = "; ".join(x for x in (result.note, f"{movement} found by the files' likeness (--cycles)") if x)
        _count(r, values, result)
        result.bins = _bins(r, values, sd, result.validation)
        if result.left_missing and note:
            result.note = "; ".join(x for x in (result.note, note) if x)
        if result.withheld:
            result.note = ((result.note + "; ") if result.note else "") + \
                f"{result.withheld} values with a posterior sd above --max-sd {options.max_sd:g} left missing"
        sides = {}
        if sd is not None:
            sides["uncertainty.h5"] = lambda path, r=r, sd=sd: _save_uncertainty(r, sd, path)
        if options.plots:
            sides["png"] = lambda path, r=r, v=values, sd=sd: report_module.plot_repair(r, v, sd, path)
        if p not in keep:
            _deliver(r, values, targets[p], sides, result, (stamps or {}).get(p))
        out.append(result)
    return out


def _fill_extras(subset: Recording, values: np.ndarray, sd, options: "RepairOptions", seed: int):
    """The file whole (its recording, values and sd) after a group fit of only the markers the
    group's files share (`subset`, _restricted): its other points (an unlabelled trajectory of
    one trial, say) filled by the method on the file alone, which sees the group's fills as data."""
    full, merged = _whole(subset, values)
    method = methods.get(options.method).from_params(dict(options.params))
    alone = pipeline.complete([full], [merged], method, np.random.default_rng(seed), pipeline.Processing())
    cols = _subset_columns(full, subset)
    out = alone.values[0]
    out[:, cols] = merged[:, cols]  # the group's fills stay as they are
    if sd is None or alone.sd is None:
        return full, out, None
    whole_sd = np.array(alone.sd[0], dtype=float)
    whole_sd[:, cols] = sd
    return full, out, whole_sd


def _deliver(recording: Recording, values: np.ndarray, target: Path, sides: dict, result: FileResult,
             fingerprint: str | None) -> None:
    """Write one file's side files, its repaired file and its stamp; on any failure remove what
    was written for it (no partial output) and record the file as failed."""
    written = []
    try:
        for side, writer in sides.items():
            path = side_path(target, side)
            writer(path)
            written.append(path)
            setattr(result, SIDE_FIELDS[side], str(path))
        recording, values = _whole(recording, values)
        written += formats.write_companions(recording, target)
        formats.write(recording.with_values(values), target)
        written.append(target)
        result.status, result.output = "ok", str(target)
        if fingerprint:
            _write_stamp(target, fingerprint, written, result)
    except MocapfillError as exc:
        for path in written:
            path.unlink(missing_ok=True)
        result.status, result.output, result.error = "failed", None, str(exc)
        result.uncertainty = result.plot = None


def _fit_observed(recordings: list[Recording], options: RepairOptions, seed: int, spans: list | None = None,
                  movements: list | None = None):
    """_fit_group without the markers no file of the group observes (they come back as NaN, and
    their names are returned: `repair_group` fills them from donors or reports them)."""
    if recordings[0].kind != "markers":
        return (*_fit_group(recordings, options, seed, spans, movements), [])
    seen = set()
    for r in recordings:
        seen |= set(r.names) - set(pipeline.unobserved_markers(r))
    names = recordings[0].names
    absent = [n for n in names if n not in seen]
    if not absent:
        return (*_fit_group(recordings, options, seed, spans, movements), [])
    present = [n for n in names if n in seen]
    cols = np.concatenate([np.arange(3 * i, 3 * i + 3) for i, n in enumerate(names) if n in seen])
    values, sds, note, checks = _fit_group([r.select_markers(present) for r in recordings], options, seed, spans,
                                           movements)

    def expand(arrays):
        out = []
        for r, a in zip(recordings, arrays):
            full = np.full(r.values.shape, np.nan)
            full[:, cols] = a
            out.append(full)
        return out
    return expand(values), (None if sds is None else expand(sds)), note, checks, absent


def _from_donors(r: Recording, values, sd, absent: list[str], donors: dict, options: "RepairOptions"):
    """Fill the markers `r` never observes from other trials of its marker set (a rigid template
    on their most rigid neighbours, methods/local.template_fill). Returns values, sd, and a note."""
    from .methods.local import template_fill
    read: dict[str, np.ndarray] = {}  # a donor giving several markers is read once

    def donor(path):
        if path not in read:
            d = formats.read(path, rate=options.rate, units=options.units).select_markers(r.names)
            scale = formats.UNITS_TO_MM.get(d.units, 1.0) / formats.UNITS_TO_MM.get(r.units, 1.0)
            read[path] = d.values * scale  # in r's units
        return read[path]

    filled, missing = [], []
    for name in absent:
        i = r.names.index(name)
        placed = None
        if donors.get(name):
            placed = template_fill(values, i, [donor(d) for d in donors[name]])
        if placed is None:
            missing.append(name)
            continue
        values = values.copy()
        values[:, 3 * i:3 * i + 3] = placed[0]
        if sd is not None:
            sd = sd.copy()
            sd[:, 3 * i:3 * i + 3] = placed[1]
        filled.append(name)
    said = []
    if filled:
        said.append(f"never observed here, placed from other trials of this marker set: {', '.join(filled)}")
    if missing:
        said.append(f"never observed here nor by the other trials of this marker set, left missing: {', '.join(missing)}")
    return values, sd, "; ".join(said)


# donors read for one never-observed marker: enough to average its place over many poses
MAX_DONORS = 3


def _donors(sets: list[list[str]], scans: dict) -> dict:
    """Per file, per marker it never observes: up to MAX_DONORS files of its marker set that do."""
    out = {}
    for group in sets:
        for p in group:
            for name in scans[p].unobserved:
                found = [q for q in group if q != p and name not in scans[q].unobserved][:MAX_DONORS]
                out.setdefault(p, {})[name] = found
    return out


def _fit_group(recordings: list[Recording], options: RepairOptions, seed: int, spans: list | None = None,
               movements: list | None = None):
    """Fill a group's gaps from every observed value (what is written) and, with --validate, fit
    it again with about 3 % of the observed values hidden, only to measure the error on those:
    the estimate never changes the written fills. `spans` (--cycles) are each file's cycles: a
    joint method fits the cycles of the group's files together; a file with none (auto found no
    repetition) is fitted by windows on its own terms."""
    method = methods.get(options.method).from_params(dict(options.params))
    pipeline.check_memory(recordings, method)
    if spans is not None and not method.single_trial and not all(spans):
        with_cycles = [k for k, s in enumerate(spans) if s]
        without = [k for k, s in enumerate(spans) if not s]
        parts = {}
        if with_cycles:
            parts["c"] = _fit_group([recordings[k] for k in with_cycles], options, seed, [spans[k] for k in with_cycles])
        parts["w"] = _fit_group([recordings[k] for k in without], options, seed)
        order = [("c", with_cycles.index(k)) if spans[k] else ("w", without.index(k)) for k in range(len(spans))]
        values = [parts[g][0][i] for g, i in order]
        sds = None if any(p[1] is None for p in parts.values()) else [parts[g][1][i] for g, i in order]
        note = "; ".join(dict.fromkeys(p[2] for p in parts.values() if p[2])) or None
        return values, sds, note, [parts[g][3][i] for g, i in order]
    fit_spans = None if method.single_trial else spans  # a joint method fits the cycles
    across = spans is not None and options.method == "local" and recordings[0].kind == "markers"
    # a single-trial method (pmm, kalman, spline) sees each file whole, at its native rate
    processing = pipeline.Processing() if method.single_trial else options.processing

    def fill(values, method=method):
        if across:
            return _fill_local_across(recordings, [values], method, spans, movements)[0]
        return _fill(recordings, values, method, seed, processing, fit_spans)

    checks = [None] * len(recordings)
    if options.validate:
        hidden = [validation_mask(r, np.random.default_rng([seed, 7, k])) for k, r in enumerate(recordings)]
        held_out = [np.where(h, np.nan, r.values) for r, h in zip(recordings, hidden)]
    if across and options.validate:
        # the fill and the validation fit side by side: each file's two LDS fits (under heavy
        # damage) share their E steps (lds.fill_trials), with the numbers of one after the other
        with progress.stage("fill and validation fit"):
            filled, check = _fill_local_across(recordings, [[r.values for r in recordings], held_out], method, spans,
                                               movements)
    elif options.validate and _side_by_side(recordings, method):
        # the fill and the validation fit in two processes, with the numbers of one after the other
        with progress.stage("fill and validation fit"):
            filled, check = parallel.side_by_side(_fill, [
                (recordings, [r.values for r in recordings], method, seed, processing, fit_spans),
                (recordings, held_out, method.for_validation(), seed, processing, fit_spans)])
    else:
        with progress.stage("fill"):
            filled = fill([r.values for r in recordings])
        if options.validate:
            with progress.stage("validation fit"):
                check = fill(held_out, method.for_validation())
    if options.validate:
        checks = [_validation(r, f, h) for r, f, h in zip(recordings, check.values, hidden)]
    return list(filled.values), (None if filled.sd is None else list(filled.sd)), pipeline.left_unfilled(filled), checks


def _fill(recordings, values, method, seed, processing, spans=None) -> pipeline.Filled:
    """One fit of a group's values (the data, or its copy with values held out), at module level
    so that a process can run it. With `spans` (--cycles) a joint method fits the cycles. A joint
    method's fill, fitted at the internal rate, is made to meet the data at both ends of each
    gap; the single-trial methods are written as published."""
    if spans is not None:
        return _fill_cycles(recordings, values, method, seed, processing, spans)
    return pipeline.complete(recordings, values, method, np.random.default_rng(seed), processing,
                             meet_data=not method.single_trial)


# a costly fit of at least this many values runs beside its validation fit (_side_by_side)
SIDE_BY_SIDE_VALUES = 200_000


def _side_by_side(recordings: list[Recording], method) -> bool:
    """Whether the fill and the validation fit should run in two processes: the task has the
    machine's cores (parallel.task_has_cores), the fit is long (Method.costly: a light-damage
    `local` repair of a 5000-frame trial took 6.8 s so against 6.3 one after the other), the
    group large enough to gain, and two fits fit in the memory available at once
    (Method.fit_memory, twice: the heavy-damage repair of a 5000-frame trial peaked at 1.35 GB)."""
    values = [r.values for r in recordings]
    return (sum(v.size for v in values) >= SIDE_BY_SIDE_VALUES and parallel.task_has_cores()
            and 2 * method.fit_memory(values) <= pipeline.available_memory() and method.costly(values))


def _fill_local_across(recordings, value_sets, method, spans, movements=None) -> list[pipeline.Filled]:
    """`local` with a third predictor: every cycle of the group's files predicted from the other
    cycles (methods/repetitions.py), weighted against the rigid and PCA fills by the same
    pretend-gap errors. Frames outside every cycle get the two usual predictors. Fitted in mm,
    like every method (pipeline.complete). One Filled per set of values (each the group's files:
    the data, and with --validate its copy with values held out), fitted each on its own."""
    from .methods import Completion
    to_mm = pipeline.to_mm(recordings)
    mm = [[v * to_mm for v in values] for values in value_sets]
    # each set's repetitions predicted and, under heavy damage, an LDS learned from all the files
    # of a movement (a file alone keeps its own LDS: local.shared_dynamics), in two processes
    rates = [r.rate for r in recordings]
    predicted, dynamics = zip(*parallel.side_by_side(method.repetition_predictors, [
        (files, spans, rates, movements) for files in mm]))
    # the files are filled one by one once the repetitions are predicted: in two processes when
    # this task has the machine (the 12 gait trials: 136 s one after another), each file's sets
    # together (local.fill_trials), or a file alone its sets each in its own process
    units = ([(k, list(range(len(mm)))) for k in range(len(recordings))] if len(recordings) > 1
             else [(0, [s]) for s in range(len(mm))])
    tasks = [([mm[s][k] for s in sets], [(predicted[s][0][k], predicted[s][1][k]) for s in sets],
              [dynamics[s][k] for s in sets]) for k, sets in units]
    per_file = [[None] * len(mm) for _ in recordings]
    for (k, sets), fills in zip(units, parallel.side_by_side(method.fill_trials, tasks)):
        for s, fill in zip(sets, fills):
            per_file[k][s] = fill
    out = []
    for s, values in enumerate(value_sets):
        done = [fills[s] for fills in per_file]
        gaps, covered = sum(d.gaps for d in done), sum(d.covered for d in done)
        info = {"gaps": gaps, "covered": covered}
        if covered < gaps:
            info["unfilled"] = f"local filled {covered} of {gaps} gaps"
        filled = [np.where(np.isnan(v), d.values / to_mm, v) for v, d in zip(values, done)]
        sd = [np.where(np.isnan(v), d.sd / to_mm, 0.0) for v, d in zip(values, done)]
        out.append(pipeline.Filled(filled, sd, Completion(mean=np.empty(0), info=info), None))
    return out


def _fill_cycles(recordings, values, method, seed, processing, spans) -> pipeline.Filled:
    """The cycles of every file fitted jointly by `method` (each cycle one sequence, resampled to
    the median cycle length), then every frame outside the cycles by the single-trial default,
    which sees the cycles' fills as data. The sd is the joint model's inside the cycles and the
    default's outside."""
    cycle_processing = dataclasses.replace(processing, segment_seconds=None, overlap=0.0, fps=None)
    joint = pipeline.complete(recordings, values, method, np.random.default_rng(seed), cycle_processing,
                              meet_data=True, spans=spans)
    # each file on its own: the single-trial default sees a trial whole, at its native rate
    rest = [pipeline.complete([r], [v], methods.get(DEFAULT_METHOD)(), np.random.default_rng(seed),
                              pipeline.Processing()) for r, v in zip(recordings, joint.values)]
    sd = None
    if joint.sd is not None:
        sd = [np.where(np.isnan(j), r.sd[0], j_sd) for j, j_sd, r in zip(joint.values, joint.sd, rest)]
    return pipeline.Filled([r.values[0] for r in rest], sd, joint.completion, joint.sequences, joint.body_frames)


def max_gap_frames(max_gap: tuple | None, recording: Recording) -> int | None:
    """--max-gap in frames for this recording (seconds need its rate)."""
    if max_gap is None:
        return None
    length, unit = max_gap
    if unit == "frames":
        return int(length)
    return int(round(length * pipeline.require_rate(recording, "--max-gap is in seconds")))


def _limited(recording: Recording, options: RepairOptions) -> dict | None:
    """The missing values that --max-gap (gaps longer than it) and --ends leave (gaps touching the
    first or last frame) keep missing, and how many of each."""
    longest = max_gap_frames(options.max_gap, recording)
    if longest is None and options.ends == "fill":
        return None
    missing = np.isnan(recording.values)
    mask = np.zeros(missing.shape, dtype=bool)
    counts = {"max_gap": 0, "ends": 0, "gaps": 0}
    for cols in recording.unit_groups("marker"):
        for start, stop in runs_of_true(missing[:, cols].any(axis=1)):
            at_end = start == 0 or stop == recording.frames
            reason = ("ends" if options.ends == "leave" and at_end else
                      "max_gap" if longest is not None and stop - start > longest else None)
            if reason:
                block = missing[start:stop, cols]
                mask[start:stop, cols] |= block
                counts[reason] += int(block.sum())
                counts["gaps"] += 1
    return {**counts, "mask": mask} if mask.any() else None


def _limited_text(limited: dict, options: RepairOptions) -> str:
    said = []
    if limited["max_gap"]:
        length, unit = options.max_gap
        said.append(f"{limited['max_gap']} values in gaps longer than --max-gap {length:g}{'s' if unit == 's' else ''} "
                    f"left missing")
    if limited["ends"]:
        said.append(f"{limited['ends']} values in gaps at the trial's ends left missing (--ends leave)")
    return "; ".join(said)


def _bins(recording: Recording, values: np.ndarray, sd: np.ndarray | None, validation: dict | None) -> dict:
    """Per gap-length bin of the file's own gaps: how many gaps and missing values, how many were
    filled, their mean sd, and the --validate RMSE of hidden values in gaps of that length."""
    groups = recording.unit_groups("marker")
    missing = np.isnan(recording.values)
    lengths = scoring.gap_lengths(missing, groups)
    gaps = scoring.count_gaps(missing, groups)
    checked = (validation or {}).get("bins", {})
    quantities = recording.quantities()
    out = {}
    for label, mask in scoring.bin_of(lengths):
        filled = mask & np.isfinite(values)

        def mean_sd(cols):
            within = filled[:, cols]
            return round(float(np.mean(sd[:, cols][within])), 6) if sd is not None and within.any() else None
        out[label] = {"gaps": gaps[label], "missing": int(mask.sum()), "filled": int(filled.sum()),
                      "mean_sd": mean_sd(quantities[0][1]) if len(quantities) == 1 else None,
                      "validation_rmse": checked.get(label)}
        if len(quantities) > 1:  # no mean of mm and degrees together (_validation)
            out[label]["mean_sd_by_units"] = {units: mean_sd(cols) for units, cols in quantities}
    return out


def _validation(recording: Recording, filled: np.ndarray, hidden: np.ndarray) -> dict:
    """RMSE of the fills of the hidden observed values, in data units, per file, per marker and
    per gap-length bin (the length of the gap the hidden value lay in, real gaps beside it
    included: that is the gap the fit saw)."""
    diff = filled - recording.values
    errors = diff[hidden]
    done = errors[~np.isnan(errors)]
    groups = recording.unit_groups("marker")
    per_marker = {name: r for name, cols in zip(recording.unit_names, groups)
                  if (r := _rms(diff[:, cols][hidden[:, cols]])) is not None}
    lengths = scoring.gap_lengths(hidden | np.isnan(recording.values), groups)

    def rms_and_bins(cols):
        within = np.zeros(hidden.shape, dtype=bool)
        within[:, cols] = hidden[:, cols]
        return _rms(diff[within]), {label: r for label, mask in scoring.bin_of(lengths)
                                    if (r := _rms(diff[mask & within])) is not None}
    quantities = recording.quantities()
    out = {"values": int(hidden.sum()), "filled": int(done.size), "per_marker": per_marker}
    if len(quantities) == 1:  # one unit: one RMSE
        rmse, bins = rms_and_bins(quantities[0][1])
        return {"rmse": rmse, "units": quantities[0][0], **out, "bins": bins}
    # a file of several units (an OpenSim .mot's markers in m among coordinates in degrees; BVH
    # positions and rotations): an RMSE per unit, never one number adding the two
    by_units = {units: dict(zip(("rmse", "bins"), rms_and_bins(cols))) for units, cols in quantities}
    return {"rmse": None, "units": None, **out, "bins": {}, "by_units": by_units}


def _rms(errors: np.ndarray) -> float | None:
    """Root mean square of the errors that are numbers (NaN: left unfilled), rounded; None if none."""
    errors = errors[~np.isnan(errors)]
    return round(float(np.sqrt(np.mean(errors ** 2))), 6) if errors.size else None


def run(paths: list[str], out_dir, options: RepairOptions, progress=None) -> dict:
    """Repair `paths` into `out_dir`. Returns the report (also written as report.json/.md).

    Whatever goes wrong with one file (unreadable, unwritable, a bug in a method) becomes that
    file's `failed` entry; the others are done and the report is written. Only problems of the
    whole run (bad options, an output directory that cannot be used or is in use) raise."""
    out_dir = Path(out_dir)
    methods.get(options.method).from_params(dict(options.params))  # bad options fail before any work
    if options.max_sd is not None and not methods.get(options.method).has_variance:
        raise UsageError(f"--max-sd needs a method with posterior variances; {options.method} has none "
                         f"(for example: {', '.join(n for n in methods.names() if methods.get(n).has_variance)})")
    paths = unique_inputs(paths)
    spec = cycles.parse(options.cycles)
    if spec is not None and methods.get(options.method).single_trial and options.method != "local":
        raise UsageError(f"--cycles needs local (the default, which then predicts from the other repetitions too) "
                         f"or a joint method fitted across the cycles (for example mgpds); {options.method} "
                         f"fits each trial on its own")
    table = cycles.read_table(spec.table) if spec is not None and spec.kind == "table" else None
    if table is not None:
        cycles.check_table_files(table, paths)
    targets = output_names(paths, out_dir, sides=SIDE_FILES)
    results = {p: FileResult(input=p) for p in paths}
    started = time.time()
    with output_folder(out_dir, reserved=REPORT_FILES):
        for p in paths:  # a directory where an output or side file goes: that file fails, now
            reason = first_blocked(_family_of(targets[p]))
            if reason:
                results[p].error = f"{p}: {reason}"
        # one pass over the files learns each one's marker set and the markers it never observes; the
        # values are dropped again and each group reads its own files when it is fitted, so memory
        # holds the groups being fitted, never the whole archive
        scans: dict[str, Scan] = {}
        spans: dict[str, list] = {}  # --cycles: each file's cycles, found now so a bad file fails alone
        movements: dict[str, str | None] = {}  # and the class of its cycles (a cut table's)
        for p in [p for p in paths if results[p].error is None]:
            try:
                recording = formats.read(p, rate=options.rate, units=options.units)
                scans[p] = Scan.of(recording, formats.file_digest(p))
                if spec is not None:
                    found = cycles.find(recording, spec, table)
                    spans[p] = found.spans
                    movements[p] = found.movement
                    results[p].note = found.note
            except MocapfillError as exc:
                results[p].error = str(exc)
            except Exception as exc:  # a bug on one file must not stop the batch
                results[p].error = f"{p}: {InternalError.of(exc)}"
        for p in [p for p in scans if scans[p].empty]:  # nothing observed: nothing to fill from
            _write_unchanged(p, targets[p], results[p], options)
        readable = [p for p in scans if not scans[p].empty]
        single = methods.get(options.method).single_trial
        if options.per_file or (single and spec is None):
            groups = [[p] for p in readable]
        elif single:  # local with --cycles: the repetitions of a marker set are used together
            groups = cycle_groups([p for p in readable if scans[p].key[0] == "markers"], scans) + \
                     [[p] for p in readable if scans[p].key[0] != "markers"]
        elif options.common_markers:  # one joint fit on the markers every file has
            groups = [readable] if readable else []
        else:  # one joint fit per marker set: files with other markers are fitted on their own
            groups = marker_set_groups(readable, scans)
        for g in groups:  # BVH channels never observed fail; markers are handled in the fit
            _check_observed([p for p in g if scans[p].key[0] != "markers"], scans, results)
        # a marker a file never observes is filled from the files of its marker set that do
        donors = _donors(marker_set_groups(readable, scans), scans)
        groups = [[p for p in g if results[p].error is None] for g in groups]
        groups = [g for g in groups if g]
        for i, g in enumerate(groups):
            for p in g:
                results[p].group = i
        # a group's fingerprint covers its inputs' bytes and the options: it seeds the fit (so a
        # file's repair does not depend on its place in the command) and stamps each output
        extra = [formats.file_digest(spec.table)] if table is not None else []  # the cuts are input too
        prints = {tuple(g): fill_fingerprint([scans[p].digest for p in g] + extra, options) for g in groups}
        stamps = {p: output_fingerprint(prints[tuple(g)], k, options) for g in groups for k, p in enumerate(g)}
        done_before = set()
        if options.skip_existing:
            for p in stamps:
                kept = _kept_result(targets[p], stamps[p])
                if kept is not None:
                    results[p] = dataclasses.replace(kept, group=results[p].group)
                    done_before.add(p)
                elif targets[p].exists():
                    results[p].note = RECOMPUTED
        # a file fitted on its own whose output is kept needs no fit; in a joint fit every file still
        # takes part (so the others get exactly the fill of an uninterrupted run), only the write is skipped
        groups = [g for g in groups if not set(g) <= done_before]
        tasks = [([results[p] for p in g], {p: targets[p] for p in g}, {p for p in g if p in done_before},
                  options, int(prints[tuple(g)][:15], 16), {p: donors.get(p, {}) for p in g},
                  {p: stamps[p] for p in g}, {p: spans[p] for p in g} if spec is not None else None,
                  {p: movements[p] for p in g} if spec is not None else None)
                 for g in groups]

        def collect(index, outcome):
            for k, p in enumerate(groups[index]):
                if isinstance(outcome, (MocapfillError, InternalError)):
                    text = str(outcome)
                    results[p].error = text if p in text else f"{p}: {text}"
                elif p not in done_before:
                    results[p] = outcome[k]

        parallel.map_tasks(repair_group, tasks, options.jobs, progress, on_result=collect, scheduler=options.scheduler)

        report = {
            "command": "repair",
            "version": __version__,
            "method": options.method,
            "method_version": methods.get(options.method).version,
            "params": dict(options.params),
            "seed": options.seed,
            "processing": dataclasses.asdict(options.processing),
            "cycles": options.cycles,
            "max_sd": options.max_sd,
            "max_gap": None if options.max_gap is None else {"length": options.max_gap[0], "unit": options.max_gap[1]},
            "ends": options.ends,
            "validate": options.validate,
            "seconds": round(time.time() - started, 3),
            "files": [{**dataclasses.asdict(results[p]),
                       "digest": {"input": scans[p].digest if p in scans else None, "fingerprint": stamps.get(p)}}
                      for p in paths],
            "succeeded": sum(results[p].status == "ok" for p in paths),
            "failed": sum(results[p].status != "ok" for p in paths),
        }
        if report["succeeded"]:  # when every file failed nothing at all is written
            write_json(out_dir / "report.json", report)
            write_text(out_dir / "report.md", report_module.render_markdown(report))
    return report


# side files beside each output, and the FileResult field naming each
SIDE_FILES = ("uncertainty.h5", "png")
SIDE_FIELDS = {"uncertainty.h5": "uncertainty", "png": "plot"}
REPORT_FILES = ("report.json", "report.md")
# DIR/.mocapfill/<output name>.json: which inputs and options made the output (--skip-existing)
STAMP_DIR = ".mocapfill"
RECOMPUTED = "the existing output came from other input or options and was recomputed"


def _family_of(target: Path) -> list[Path]:
    return [target] + [side_path(target, side) for side in SIDE_FILES] + [_stamp_path(target)]


def fill_fingerprint(digests: list[str], options: RepairOptions) -> str:
    """sha256 of what a group's fills depend on: its inputs' bytes (in order) and the options of
    the fit. It seeds the fit, so a file's fill does not depend on its place in the command, on
    --jobs, --scheduler or --skip-existing, nor on --max-sd or --no-plots (applied after the fit)."""
    cls = methods.get(options.method)
    what = {"mocapfill": __version__, "method": options.method, "method_version": cls.version,
            "params": sorted(options.params), "seed": options.seed, "rate": options.rate,
            **({"units": options.units} if options.units else {}),
            "processing": None if cls.single_trial else dataclasses.asdict(options.processing),
            "common_markers": options.common_markers, "per_file": options.per_file,
            "validate": options.validate, "inputs": digests}
    if options.cycles:  # (only when given, so repairs without cycles keep their seeds)
        what["cycles"] = options.cycles
    return _sha(what)


def output_fingerprint(fill: str, index: int, options: RepairOptions) -> str:
    """What one file's outputs depend on: its group's fill, its place there, and the options that
    act after the fit (--max-sd, plots)."""
    return _sha({"fill": fill, "index": index, "max_sd": options.max_sd, "plots": options.plots,
                 "max_gap": options.max_gap, "ends": options.ends})


def _sha(what) -> str:
    return hashlib.sha256(json.dumps(what, sort_keys=True, default=str).encode()).hexdigest()


def _stamp_path(target: Path) -> Path:
    return target.parent / STAMP_DIR / f"{target.name}.json"


def _write_stamp(target: Path, fingerprint: str, written: list[Path], result: FileResult) -> None:
    note = "; ".join(x for x in (result.note or "").split("; ") if x and x != RECOMPUTED) or None
    stamp = {"fingerprint": fingerprint, "files": {p.name: formats.file_digest(p) for p in written},
             "result": dataclasses.asdict(dataclasses.replace(result, note=note))}
    write_json(_stamp_path(target), stamp)


def _kept_result(target: Path, fingerprint: str) -> FileResult | None:
    """--skip-existing: the result an earlier run recorded for `target`, if that run had the same
    inputs and options and every file it wrote is still there with the same bytes; else None."""
    try:
        stamp = json.loads(_stamp_path(target).read_text(encoding="utf-8"))
        if stamp.get("fingerprint") != fingerprint or target.name not in stamp["files"]:
            return None
        for name, digest in stamp["files"].items():
            if formats.file_digest(target.parent / name) != digest:
                return None
        result = FileResult(**stamp["result"])
    except (OSError, ValueError, TypeError, KeyError):
        return None
    result.note = "; ".join(x for x in (result.note, "kept from an earlier run (--skip-existing)") if x)
    return result


def marker_set_groups(paths: list[str], scans: dict[str, Scan]) -> list[list[str]]:
    """Files that share a marker set (names without a `Subject:` prefix, in any order; for BVH the
    channel list), in order of first appearance: each group is fitted jointly and on its own."""
    keys: dict = {}
    for p in paths:
        keys.setdefault(scans[p].key, []).append(p)
    return list(keys.values())


def cycle_groups(paths: list[str], scans: dict[str, Scan]) -> list[list[str]]:
    """marker_set_groups for the repetitions of `repair --cycles`: files whose labelled markers
    are the same, whatever unlabelled trajectories (Vicon's `*N` points) some of them also hold.
    Without this, one gait trial with two unlabelled points was fitted alone, without the other
    eleven trials' repetitions for any of its markers (docs/repetitions.md)."""
    keys: dict = {}
    for p in paths:
        labelled = frozenset(n for n in scans[p].key[1] if not n.startswith("*"))
        keys.setdefault(labelled or scans[p].key, []).append(p)
    return list(keys.values())


def _restricted(full: Recording, subset: Recording) -> Recording:
    """The fit sees the file's markers in the group's order (with --common-markers, the shared
    ones only); the file is written whole, in its own order (_whole)."""
    subset.subset_of = full
    return subset


def _check_observed(group, scans, results):
    """A marker no file of the group ever observes cannot be filled: those files fail."""
    seen_anywhere = set()
    for p in group:
        seen_anywhere |= set(scans[p].units) - set(scans[p].unobserved)
    for p in group:
        never = [m for m in scans[p].unobserved if m not in seen_anywhere]
        if never:
            results[p].error = (f"{p}: marker{'s' if len(never) > 1 else ''} {', '.join(never[:6])} "
                                f"{'are' if len(never) > 1 else 'is'} never observed, so there is nothing to fill "
                                f"{'them' if len(never) > 1 else 'it'} from")


def _whole(recording: Recording, values: np.ndarray) -> tuple[Recording, np.ndarray]:
    """The file whole, in its own marker order, from a fit of `_restricted` markers."""
    if recording.subset_of is not None:
        full = recording.subset_of
        merged = full.values.copy()
        merged[:, _subset_columns(full, recording)] = values
        return full, merged
    return recording, values


def _subset_columns(full: Recording, subset: Recording) -> np.ndarray:
    """The XYZ columns of `full` that hold `subset`'s markers, in `subset`'s order."""
    index = {n: i for i, n in enumerate(full.names)}
    return np.concatenate([np.arange(3 * index[n], 3 * index[n] + 3) for n in subset.names])


def _count(recording: Recording, values: np.ndarray, result: FileResult) -> None:
    """The report's counts for one file: frames, values missing before, filled, left missing."""
    recording, values = _whole(recording, values)
    result.frames, result.markers = recording.frames, len(recording.labels)
    result.missing_before = int(np.isnan(recording.original).sum())
    result.left_missing = int(np.isnan(values).sum())
    result.filled = result.missing_before - result.left_missing
    if result.left_missing:
        names = recording.unit_names
        result.unfilled = {names[i]: int(np.isnan(values[:, cols]).any(axis=1).sum())
                           for i, cols in enumerate(recording.unit_groups("marker"))
                           if np.isnan(values[:, cols]).any()}


def _write_unchanged(path: str, target: Path, result: FileResult, options: "RepairOptions") -> None:
    """A file in which nothing is observed has nothing to fill from: written as it is, reported."""
    try:
        recording = formats.read(path, rate=options.rate, units=options.units)
        _count(recording, recording.values, result)
        result.note = "nothing is observed in this file, so there is nothing to fill from; written unchanged"
        formats.write(recording, target)
        result.status, result.output = "ok", str(target)
    except MocapfillError as exc:
        result.error = str(exc)


def _save_uncertainty(recording: Recording, sd: np.ndarray, path: Path) -> None:
    """The posterior sd of every filled value in data units (0 where observed, NaN where left
    missing), as a mocapfill HDF5 recording with the input's labels and rate."""
    from .formats import hdf5
    formats.write_bytes(path, hdf5.to_bytes(sd, recording.labels, recording.rate, recording.units, recording.kind,
                                            source=recording.path, joint_of_channel=recording.joint_of_channel))
