"""`mocapfill benchmark`: the thesis's protocol (6.3.1) on complete recordings.

For every ratio and repetition, the recordings are damaged once (Algorithm 1 or 2, seeded by the
cell) and every method gets the same damaged data and the same seed. A cell is one
(method, ratio, repetition); cells are independent, so they run in any order, process or machine
and give the same numbers. RMSE is over exactly the removed entries: `rmse_units` in the data's
units, `rmse` in the normalised units the methods see (divided by the normalisation's total
standard deviation), as in the thesis tables.

Tasks (action classes) come with the files. With classes, a cell also reports the RMSE per class
of the joint (multi-task, MTL) fit, and with `stl` the same classes fitted one at a time (STL,
Table 6.6); both per-class figures are divided by the joint set's standard deviation so the two
are on one scale. For methods that expose loadings (`info["loadings"]`, one row per sequence)
the cell records the factor-sharing distances of eq. 6.46 between classes; with `classify`, the
excess leave-one-out 3-NN misclassification of the reconstructed sequences over that of the
complete ones (Appendix A.2.1).

Resumable: every finished cell is stored at once as DIR/cells/<method>-<ratio>-<repetition>-<key>.json
(written atomically). `key` digests everything the cell's numbers depend on (the files' bytes,
classes, the method, its version and hyper-parameters, the damage and processing options, the
seed), so running the same command again reuses finished cells, a run killed at any moment loses
only the cells that were running, and a changed option or method version recomputes rather than
mixes.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import re
import time
from pathlib import Path

import numpy as np

from . import cycles, formats, methods, parallel, pipeline, progress
from .damage import MaskOptions, damage
from .errors import InputError, InternalError, MocapfillError, UsageError
from .outputs import output_folder, remove_stale_parts, write_json, write_text
from .recording import Recording
from .report import KNN

log = logging.getLogger(__name__)
COLUMNS = ["method", "ratio", "repetition", "seed", "rmse", "rmse_units", "seconds", "removed_fraction", "unfilled"]
ITERATION_COLUMNS = ["iterations", "converged"]  # iterative methods only (empty for the others)


@dataclasses.dataclass(frozen=True)
class BenchmarkOptions:
    methods: tuple = ("interp", "svt", "fpc")
    ratios: tuple = (0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8)
    repetitions: int = 30
    mask: MaskOptions = MaskOptions(ratio=0.5)
    processing: pipeline.Processing = pipeline.Processing()
    params: tuple = ()  # (method, key, value) triples
    seed: int = 0
    rate: float | None = None
    units: str | None = None  # for files that do not state them (--units)
    amc: str | None = None  # AMC files as angles or joint positions (--amc)
    common_markers: bool = False
    jobs: int = 1
    scheduler: str | None = None
    classes: tuple | None = None  # one class name per file, or None
    stl: bool = False
    classify: bool = False
    cycles: str | None = None  # --cycles SPEC: each cycle of each trial is one recording


def cell_seed(seed: int, ratio_index: int, repetition: int) -> int:
    """One 32-bit seed per (ratio, repetition), shared by every method of that cell."""
    return int(np.random.SeedSequence([seed, ratio_index, repetition]).generate_state(1)[0])


def _rmse(errors: np.ndarray) -> float:
    done = errors[~np.isnan(errors)]
    return float(np.sqrt(np.mean(done ** 2))) if done.size else float("nan")


def _class_rmse(errors: np.ndarray) -> float:
    """Per-class RMSE, or NaN when the method left most of the class unfilled (an RMSE over gap
    edges alone would flatter it)."""
    return _rmse(errors) if errors.size and np.isnan(errors).mean() <= 0.5 else float("nan")


def damage_cell(recordings: list[Recording], mask_options: MaskOptions, seed: int):
    """The masks a cell of `seed` removes (Algorithm 1 or 2 per recording) and the damaged values."""
    removed = [damage(r, mask_options, np.random.default_rng([seed, 0, j])) for j, r in enumerate(recordings)]
    return removed, [np.where(m, np.nan, r.values) for r, m in zip(recordings, removed)]


def run_cell(recordings: list[Recording], method_name: str, params: dict, ratio: float, seed: int,
             options: BenchmarkOptions) -> dict:
    removed, damaged = damage_cell(recordings, dataclasses.replace(options.mask, ratio=ratio), seed)
    method = methods.get(method_name).from_params(params)
    started = time.perf_counter()
    filled = pipeline.complete(recordings, damaged, method, np.random.default_rng([seed, 1]), options.processing)
    seconds = time.perf_counter() - started
    errors = [(f - r.values)[m] for f, r, m in zip(filled.values, recordings, removed)]
    flat = np.concatenate(errors)
    observed = sum(int((~np.isnan(r.values)).sum()) for r in recordings)
    rmse_units = _rmse(flat)
    scale = filled.sequences.scale
    row = {"method": method_name, "ratio": ratio, "seed": seed, "rmse": rmse_units / scale,
           "rmse_units": rmse_units, "seconds": round(seconds, 4),
           "removed_fraction": float(sum(int(m.sum()) for m in removed) / max(observed, 1)),
           "unfilled": float(np.isnan(flat).mean()) if flat.size else 0.0}
    info = filled.completion.info  # iterative methods say whether they stopped at their cap
    if "iterations" in info:
        row["iterations"] = int(info["iterations"])
    if "converged" in info:
        row["converged"] = bool(info["converged"])
    if options.classes:
        names = sorted(set(options.classes))
        members = {c: [j for j, k in enumerate(options.classes) if k == c] for c in names}
        row["mtl"] = {c: _class_rmse(np.concatenate([errors[j] for j in members[c]])) / scale for c in names}
        if options.stl and method.independent_sequences:
            row["stl"] = dict(row["mtl"])  # a class fitted alone is the same per-sequence fits
        elif options.stl:
            row["stl"] = {}
            for i, c in enumerate(names):
                idx = members[c]
                alone = pipeline.complete([recordings[j] for j in idx], [damaged[j] for j in idx],
                                          methods.get(method_name).from_params(params),
                                          np.random.default_rng([seed, 2, i]), options.processing)
                err = np.concatenate([(f - recordings[j].values)[removed[j]] for f, j in zip(alone.values, idx)])
                row["stl"][c] = _class_rmse(err) / scale
        seq_class = [options.classes[p.recording] for p in filled.sequences.pieces]
        loadings = filled.completion.info.get("loadings")
        if loadings is not None:
            row["sharing"] = sharing_distances(np.asarray(loadings), seq_class, names).tolist()
        if options.classify and not np.isnan(filled.completion.mean).any():  # no k-NN on unfilled sequences
            truth = truth_sequences(recordings, filled, options.processing)
            row["knn_excess"] = knn_error(filled.completion.mean, truth, seq_class) - knn_error(truth, truth, seq_class)
    return row


def sharing_distances(loadings: np.ndarray, seq_class: list[str], names: list[str]) -> np.ndarray:
    """Eq. 6.46: d_ij = mean over n in class i, n' in class j of || |w_n| - |w_n'| ||."""
    W = np.abs(loadings)
    labels = np.array(seq_class)
    d = np.zeros((len(names), len(names)))
    for a, ca in enumerate(names):
        for b, cb in enumerate(names):
            A, B = W[labels == ca], W[labels == cb]
            d[a, b] = np.linalg.norm(A[:, None, :] - B[None, :, :], axis=2).mean() if len(A) and len(B) else np.nan
    return d


def truth_sequences(recordings, filled, processing) -> np.ndarray:
    """The complete recordings cut, resampled (and put in the same body frames) like the damaged
    set, in its normalised units."""
    values = [r.values for r in recordings]
    if filled.body_frames is not None:
        values = [f.to_body(v) for f, v in zip(filled.body_frames, values)]
    complete = pipeline.build_sequences(recordings, values, processing)
    return filled.sequences.normalise(complete.denormalise(complete.Y))


def knn_error(queries: np.ndarray, reference: np.ndarray, labels: list[str], k: int = KNN) -> float:
    """Leave-one-out k-NN misclassification: each query sequence is classified by the k nearest
    complete sequences other than its own (Euclidean distance over all T x D values)."""
    Q = queries.reshape(len(queries), -1)
    R = reference.reshape(len(reference), -1)
    d = (Q ** 2).sum(1)[:, None] - 2 * Q @ R.T + (R ** 2).sum(1)[None, :]
    np.fill_diagonal(d, np.inf)
    labels = np.array(labels)
    wrong = 0
    for i, row in enumerate(d):
        near = labels[np.argsort(row, kind="stable")[:k]]
        values, counts = np.unique(near, return_counts=True)
        wrong += values[np.argmax(counts)] != labels[i]
    return float(wrong / len(labels))


def _task(recordings, method_name, params, ratio, seed, repetition, options, cell_path):
    with progress.stage(f"{method_name} at ratio {ratio:g}, repetition {repetition + 1}"):
        row = run_cell(recordings, method_name, params, ratio, seed, options)
    row["repetition"] = repetition
    write_json(cell_path, row)  # stored the moment it is done (in the worker, so a killed parent loses nothing)
    return row


def cell_key(digests: list[str], method_name: str, params: dict, ratio: float, repetition: int, seed: int,
             options: BenchmarkOptions) -> str:
    method = methods.get(method_name).from_params(params)
    material = {"store": 2, "files": digests, "method": method_name, "version": method.version,
                "params": method.get_params(), "ratio": ratio, "repetition": repetition, "seed": seed,
                "mask": dataclasses.asdict(dataclasses.replace(options.mask, ratio=ratio)),
                "processing": dataclasses.asdict(options.processing), "rate": options.rate,
                "common_markers": options.common_markers, "classes": options.classes,
                "stl": options.stl, "classify": options.classify, "cycles": options.cycles}
    if material["mask"].get("units") is None:  # (options added later: only when given, so stored cells keep their keys)
        material["mask"].pop("units", None)
    material.update({k: v for k, v in (("units", options.units), ("amc", options.amc)) if v is not None})
    return hashlib.sha256(json.dumps(material, sort_keys=True, default=str).encode()).hexdigest()[:20]


def _load_cell(path: Path) -> dict | None:
    try:
        row = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return row if isinstance(row, dict) and set(COLUMNS) <= set(row) else None


def load(paths: list[str], options: BenchmarkOptions) -> list[Recording]:
    recordings = [formats.read(p, rate=options.rate, units=options.units, amc=options.amc) for p in paths]
    # a file of two kinds (an OpenSim .mot's markers among its coordinates) is scored on its
    # markers: one benchmark compares methods on one kind of data
    recordings = [r.parts()[0][0] if r.marker_columns else r for r in recordings]
    recordings = pipeline.match_markers(recordings, common=options.common_markers)
    for r in recordings:
        never = pipeline.unobserved_markers(r)
        if never:
            raise InputError(r.path, f"{', '.join(never[:6])} never observed; a benchmark needs complete recordings")
        r.source = None  # workers need the values only
    return recordings


def cut_cycles(recordings: list[Recording], spec: str, classes: tuple | None):
    """--cycles: every cycle of every trial becomes a recording of its own (so Algorithm 1 or 2
    damages each cycle on its own, the thesis's setting); frames outside the cycles are left out.
    A trial in which `auto` finds no repetition stays whole (its windows), and is reported.
    Returns the recordings, their classes (the file's, else the cut table's, else None) and a
    line per trial saying what was found."""
    parsed = cycles.parse(spec)
    table = cycles.read_table(parsed.table) if parsed.kind == "table" else None
    if table is not None:
        cycles.check_table_files(table, [r.path for r in recordings])
    out, out_classes, found = [], [], []
    for i, r in enumerate(recordings):
        c = cycles.find(r, parsed, table)
        found.append({"file": r.path, "cycles": len(c.spans), "note": c.note})
        if not c.found:
            out.append(r)
            out_classes.append(classes[i] if classes else None)
            continue
        for k, (a, b) in enumerate(c.spans):
            out.append(dataclasses.replace(r, values=r.values[a:b], original=r.values[a:b].copy(),
                                           path=f"{r.path}[{a}:{b}]", events=None))
            out_classes.append(classes[i] if classes else c.classes[k])
    if all(c is None for c in out_classes):
        return out, None, found
    if any(c is None for c in out_classes):
        raise UsageError("--cycles: some cycles have a class and some do not; give --classes for every file")
    return out, tuple(out_classes), found


def classes_for(paths: list[str], manifest: str | None = None, pattern: str | None = None) -> tuple | None:
    """One class per file, from a `path,class` manifest (paths matched as given, resolved, or by
    file name) or from a regular expression on the file name (its first group, else the match)."""
    if manifest and pattern:
        raise UsageError("give --classes or --class-pattern, not both")
    if pattern:
        try:
            regex = re.compile(pattern)
        except re.error as exc:
            raise UsageError(f"--class-pattern {pattern!r}: {exc}") from None
        out = []
        for p in paths:
            m = regex.search(Path(p).name)
            if not m:
                raise UsageError(f"--class-pattern {pattern!r} does not match {Path(p).name}")
            out.append(m.group(1) if m.groups() else m.group(0))
        return tuple(out)
    if manifest:
        rows = formats.read_manifest(manifest, ("path", "class"), "manifest")
        table = {}
        for row in rows:
            keys = formats.path_keys(manifest, row["path"])
            table[keys[0]] = table[keys[1]] = row["class"]
            table.setdefault(keys[2], row["class"])
        out = []
        for p in paths:
            key = formats.lookup_key(p, table)
            if key is None:
                raise InputError(manifest, f"gives no class for {p}")
            out.append(table[key])
        return tuple(out)
    return None


def run(paths: list[str], out_dir, options: BenchmarkOptions, progress=None):
    if options.repetitions < 1:
        raise UsageError("--repetitions must be at least 1")
    for r in options.ratios:
        if not 0 < r < 1:
            raise UsageError(f"--ratios: {r} is not in (0, 1)")
    spec = cycles.parse(options.cycles)
    table_classes = spec is not None and spec.kind == "table"  # the cut table may give them
    if (options.stl or options.classify) and not options.classes and not table_classes:
        raise UsageError("--stl and --classify need classes: give --classes MANIFEST.csv or --class-pattern REGEX")
    if options.classes and len(set(options.classes)) < 2 and options.classify:
        raise UsageError("--classify needs at least two classes")
    per_method = method_params(options)
    for m in options.methods:
        methods.get(m).from_params(per_method[m])  # validate before any work
    # one run per output folder (a lock), and report files that are directories stop it first
    with output_folder(out_dir, reserved=("results.csv", "summary.md", "summary.json")):
        return _run_grid(paths, Path(out_dir), options, per_method, progress)


def method_params(options: BenchmarkOptions) -> dict:
    """Each method's parameters from options.params. With --cycles, `local` fills each cycle
    also from the other cycles (repetitions=True), as `repair --cycles` does, unless told
    otherwise: the benchmark then scores the repair a user of --cycles gets."""
    per_method = {m: {} for m in options.methods}
    for m, key, value in options.params:
        if m not in per_method:
            raise UsageError(f"--param {m}.{key}: {m} is not among --methods")
        per_method[m][key] = value
    if options.cycles and "local" in per_method:
        per_method["local"].setdefault("repetitions", "True")
    return per_method


def _run_grid(paths: list[str], out_dir: Path, options: BenchmarkOptions, per_method: dict, progress):
    """The grid of `run` in an output folder that is this run's."""
    recordings = load(paths, options)
    digests = [formats.file_digest(p) for p in paths]
    found = None
    if options.cycles:
        recordings, classes, found = cut_cycles(recordings, options.cycles, options.classes)
        spec = cycles.parse(options.cycles)
        if spec.kind == "table":
            digests.append(formats.file_digest(spec.table))
        for line in found:
            log.info("%s: %s", line["file"], line["note"])
        options = dataclasses.replace(options, classes=classes)
        if options.processing.length is None:  # every cycle resampled to the median cycle length
            median = int(np.median([r.frames for r in recordings]))
            options = dataclasses.replace(options, processing=dataclasses.replace(options.processing,
                                                                                  length=max(2, median)))
    cells_dir = out_dir / "cells"
    remove_stale_parts(cells_dir)
    tasks, outcomes = [], []
    for i, ratio in enumerate(options.ratios):
        for k in range(options.repetitions):
            seed = cell_seed(options.seed, i, k)
            for m in options.methods:
                key = cell_key(digests, m, per_method[m], ratio, k, seed, options)
                cell_path = cells_dir / f"{m}-{i}-{k}-{key}.json"
                stored = _load_cell(cell_path)
                if stored is not None:
                    outcomes.append(stored)
                else:
                    tasks.append((m, per_method[m], ratio, seed, k, options, cell_path))
    if outcomes:
        log.info("%d finished cells reused from %s", len(outcomes), cells_dir)
    started = time.time()
    fresh = parallel.map_tasks(_task, tasks, options.jobs, progress, shared=recordings, scheduler=options.scheduler)
    for outcome in fresh:
        if isinstance(outcome, (MocapfillError, InternalError)):
            raise outcome
    outcomes += fresh
    rows = sorted(outcomes, key=lambda r: (options.ratios.index(r["ratio"]), r["repetition"],
                                           options.methods.index(r["method"])))
    import pandas as pd
    from . import report

    table = pd.DataFrame(rows, columns=COLUMNS + ITERATION_COLUMNS)
    write_text(out_dir / "results.csv", table.to_csv(index=False, float_format="%.17g"))
    summary = report.summarise(table, list(options.methods), list(options.ratios))
    if options.classes:
        summary["classes"] = report.summarise_classes(rows, list(options.methods), list(options.ratios),
                                                      sorted(set(options.classes)))
    summary["files"] = list(paths)
    if found is not None:
        summary["cycles"] = found
    summary["seconds"] = round(time.time() - started, 2)
    summary["cells_reused"] = len(outcomes) - len(fresh)
    summary["options"] = {"algorithm": options.mask.algorithm, "lam": options.mask.lam, "unit": options.mask.unit,
                          "units_frac": options.mask.units_frac, "repetitions": options.repetitions,
                          "seed": options.seed, "stl": options.stl, "classify": options.classify,
                          "cycles": options.cycles,
                          "params": {m: dict(v) for m, v in per_method.items() if v},
                          **dataclasses.asdict(options.processing)}
    summary["made_by"] = report.provenance(list(options.methods))  # what produced these figures
    report.write_benchmark(out_dir, table, summary)
    return table, summary
