"""The command line: a thin click layer over the package. Only this module writes to the terminal.

Exit status: 0 success; 1 some files failed (the others are done and the report says which and
why); 2 usage or input error, with one line on stderr and no traceback.
"""
from __future__ import annotations

import json
import logging
import os
import sys
import time
import warnings

import click

from . import __version__
from .errors import InternalError, MocapfillError, UsageError

EXIT_PARTIAL, EXIT_INPUT = 1, 2


def _fail(message: str, code: int = EXIT_INPUT):
    click.echo(f"mocapfill: {message}", err=True)
    sys.exit(code)


def expand_paths(files: tuple[str, ...]) -> list[str]:
    """FILE... where `-` stands for the paths listed on standard input, one per line."""
    paths = []
    for f in files:
        if f == "-":
            raw = sys.stdin.buffer.read()
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError:
                text = None
            if text is None or "\x00" in text:
                raise UsageError("standard input holds data, not a list of paths: '-' reads file names, one per "
                                 "line (give a recording by its path)")
            paths += [line.strip() for line in text.splitlines() if line.strip()]
        else:
            paths.append(f)
    if not paths:
        raise UsageError("no input files")
    return paths


class Progress:
    """A one-line progress bar with time left, on a terminal only (silent in pipes). Once a run
    has taken PROGRESS_AFTER seconds the line also tells the step within the current file or
    cell (progress.py: a fit's iterations, local's gaps), at most every REDRAW seconds."""

    PROGRESS_AFTER = float(os.environ.get("MOCAPFILL_PROGRESS_AFTER", "2"))  # s; the tests set 0
    REDRAW = float(os.environ.get("MOCAPFILL_PROGRESS_REDRAW", "0.2"))

    def __init__(self, what: str):
        self.what, self.start = what, time.time()
        self.enabled = sys.stderr.isatty() and not QUIET["on"]
        self.done, self.total, self.drawn = 0, 0, 0.0
        if self.enabled:
            from . import progress
            progress.listen(self.step)

    def __call__(self, done: int, total: int):
        if not self.enabled:
            return
        self.done, self.total = done, total
        elapsed = time.time() - self.start
        left = elapsed / done * (total - done) if done else 0.0
        self._draw(f"{done}/{total}  {elapsed:5.0f}s elapsed, {left:5.0f}s left", done / max(total, 1))
        if done == total:
            click.echo("", err=True)
            from . import progress
            progress.listen(None)

    def step(self, text: str, done: int, total: int | None):
        now = time.time()
        if now - self.start < self.PROGRESS_AFTER or now - self.drawn < self.REDRAW:
            return
        of = f"/{total}" if total else ""
        self._draw(f"{self.done}/{self.total or '?'}  {now - self.start:5.0f}s elapsed; {text} {done}{of}",
                   self.done / max(self.total, 1))

    def _draw(self, text: str, fraction: float):
        import shutil
        self.drawn = time.time()
        width = 30
        bar = "#" * int(width * fraction)
        line = f"{self.what} [{bar:<{width}}] {text}"
        columns = shutil.get_terminal_size((100, 20)).columns
        click.echo(f"\r{line[:columns - 1]}\x1b[K", err=True, nl=False)


def parse_params(pairs: tuple[str, ...]) -> list[tuple[str, str]]:
    out = []
    for pair in pairs:
        if "=" not in pair:
            raise UsageError(f"--param {pair!r}: expected KEY=VALUE")
        key, value = pair.split("=", 1)
        out.append((key.strip(), value.strip()))
    return out


def parse_length(text: str | None) -> tuple | None:
    """--max-gap: '120' (frames) or '1.5s' (seconds) as (length, unit)."""
    if text is None:
        return None
    body, unit = (text[:-1], "s") if text.strip().lower().endswith("s") else (text, "frames")
    try:
        length = float(body) if unit == "s" else int(body)
    except ValueError:
        raise UsageError(f"--max-gap {text!r}: expected frames (120) or seconds (1.5s)") from None
    if not length > 0:
        raise UsageError(f"--max-gap {text!r}: must be positive")
    return (length, unit)


class Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except MocapfillError as exc:
            _fail(str(exc))
        except InternalError as exc:
            _fail(f"{exc}; rerun with MOCAPFILL_DEBUG=1 for the traceback", EXIT_PARTIAL)
        except KeyboardInterrupt:
            _fail("interrupted", 130)
        except BrokenPipeError:  # the reader stopped early (| head): quietly, as other tools do
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            sys.exit(0)
        except (click.exceptions.Exit, click.exceptions.Abort, click.ClickException, SystemExit):
            raise
        except Exception as exc:  # a bug: still one line, the traceback only on request
            if os.environ.get("MOCAPFILL_DEBUG"):
                raise
            _fail(f"internal error ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
                  f"rerun with MOCAPFILL_DEBUG=1 for the traceback", EXIT_PARTIAL)


QUIET = {"on": False}  # -q: no progress bars and no per-file lines (errors and results still)


def _verbosity(ctx, param, value):
    if value and param.name == "verbose":
        _configure(True)
    elif value and param.name == "quiet":
        QUIET["on"] = True
    return value


def verbosity_options(f):
    """-v and -q, before or after the subcommand."""
    f = click.option("-q", "--quiet", is_flag=True, expose_value=False, callback=_verbosity, is_eager=True,
                     help="Print no progress and no per-file lines (errors still go to stderr).")(f)
    return click.option("-v", "--verbose", is_flag=True, expose_value=False, callback=_verbosity, is_eager=True,
                        help="Log what the methods do.")(f)


@click.group(cls=Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="mocapfill")
@click.option("-v", "--verbose", is_flag=True, help="Log what the methods do.")
@click.option("-q", "--quiet", is_flag=True, help="Print no progress and no per-file lines (errors still go to stderr).")
def main(verbose, quiet):
    """Find and fill the gaps in motion-capture recordings (C3D, CSV, BVH, TRC, Nexus, QTM, Motive, OpenSim,
    ASF/AMC, HDF5). FILE... may be `-`: the paths are then read from standard input, one per line."""
    QUIET["on"] = quiet
    _configure(verbose)


def _configure(verbose: bool) -> None:
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s",
                        force=True)
    # library warnings (numpy's RuntimeWarnings, a C3D package's notes) are no message for a user:
    # logged with -v, silent otherwise, here and in worker processes (which read PYTHONWARNINGS)
    logging.captureWarnings(True)
    logging.getLogger("py.warnings").setLevel(logging.INFO if verbose else logging.CRITICAL)
    if not verbose:
        warnings.simplefilter("ignore")
        os.environ["PYTHONWARNINGS"] = "ignore"
    else:  # -v after the subcommand undoes the group's quiet default
        warnings.simplefilter("default")
        os.environ.pop("PYTHONWARNINGS", None)


def _check_rate(ctx, param, value):
    from .formats import MAX_RATE, MIN_RATE
    if value is not None and not (MIN_RATE <= value <= MAX_RATE):
        raise UsageError(f"--rate {value:g}: outside {MIN_RATE:g}-{MAX_RATE:g} Hz")
    return value


def rate_option(f):
    """--rate and --units: what to take for files that do not say (a plain CSV)."""
    f = click.option("--units", type=click.Choice(["mm", "cm", "m"]), default=None,
                     help="Marker units for files that do not state them (a plain CSV; default mm). "
                          "A file that states its units is read in those.")(f)
    return click.option("--rate", type=float, default=None, callback=_check_rate,
                        help="Frame rate (Hz) for files that do not state one (CSV without a time column).")(f)


amc_option = click.option("--amc", type=click.Choice(["angles", "positions"]), default=None,
                          help="Read AMC files as their dof angles (default) or as their skeleton's joint "
                               "positions (forward kinematics, mm, Z up).")


def processing_options(f):
    f = click.option("--cycles", default=None, metavar="SPEC",
                     help="Fit movement cycles instead of fixed windows: auto (found in the motion), files (each file one clip), "
                          "events:LABEL[:CONTEXT] (C3D events, e.g. 'events:Foot Strike:Left') or "
                          "table:FILE.csv (rows path,start,stop[,class]; frames, or seconds as 1.5s).")(f)
    f = click.option("--frame", type=click.Choice(["lab", "body"]), default="lab", show_default=True,
                     help="Fit joint methods in the lab's coordinates or in a frame that moves with the body "
                          "(centre and heading removed, estimated from the observed markers).")(f)
    f = click.option("--fps", type=float, default=None, help="Internal rate the segments are resampled to first.")(f)
    f = click.option("--length", type=int, default=None, help="Fixed sequence length T (default: the mean).")(f)
    f = click.option("--overlap", type=float, default=None,
                     help="Fraction of a segment shared with the next one, blended on the way back (benchmark "
                          "default 0; repair default with a joint method 0.5).")(f)
    f = click.option("--segment-seconds", type=float, default=None,
                     help="Cut long trials into segments of this many seconds (benchmark default: one file, one "
                          "sequence; repair default with a joint method: 2 s segments, overlap 0.5, 30 fps).")(f)
    return f


@main.command()
@verbosity_options
@click.argument("files", nargs=-1, required=True)
@click.option("--json", "as_json", is_flag=True, help="One JSON document instead of a table.")
@rate_option
@amc_option
def info(files, as_json, rate, units, amc):
    """Describe recordings: format, frames, rate, markers, and their gaps."""
    from . import formats
    paths = expand_paths(files)
    entries, failed = [], 0
    for p in paths:
        try:
            r = formats.read(p, rate=rate, units=units, amc=amc)
            entry = {"path": p, "format": r.format, "kind": r.kind, "frames": r.frames, "rate": r.rate,
                     "units": r.units, "markers" if r.kind == "markers" else "channels": len(r.labels),
                     **r.gap_summary()}
            if r.marker_columns:  # an OpenSim .mot's marker positions among its channels
                entry["markers"], entry["channels"] = len(r.marker_columns), len(r.labels) - 3 * len(r.marker_columns)
                entry["marker_units"] = r.marker_units
            source = r.source if isinstance(r.source, dict) else {}
            if "model_outputs" in source:  # a C3D's other points, kept as they are
                entry["model_outputs"], entry["virtual_points"] = source["model_outputs"], source["virtual_points"]
            if source.get("header_notes"):
                entry["notes"] = source["header_notes"]
        except MocapfillError as exc:
            entry, failed = {"path": p, "error": str(exc)}, failed + 1
        entries.append(entry)
    if as_json:
        click.echo(json.dumps(entries, indent=2))
    else:
        for e in entries:
            if "error" in e:
                continue
            counts = [f"{e[noun]} {noun}" for noun in ("markers", "channels") if noun in e]
            rate_text = f"{e['rate']:g} Hz" if e["rate"] else "rate unknown"
            others = ""
            if e.get("model_outputs") or e.get("virtual_points"):
                others = (f" (and {e['model_outputs']} model outputs, {e['virtual_points']} virtual points, "
                          f"never filled)")
            click.echo(f"{e['path']}: {e['format']}, {e['frames']} frames, {rate_text}, {' and '.join(counts)}{others}, "
                       f"{100 * e['missing_fraction']:.1f}% missing in {e['gaps']} gaps "
                       f"(longest {e['longest_gap_frames']} frames)")
            for note in e.get("notes", []):
                click.echo(f"  note: {note}")
    for e in entries:
        if "error" in e:
            click.echo(f"mocapfill: {e['error']}", err=True)
    if failed:
        sys.exit(EXIT_INPUT if failed == len(paths) else EXIT_PARTIAL)


@main.command()
@verbosity_options
@click.argument("files", nargs=-1, required=True)
@click.option("-o", "--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output directory.")
@click.option("--ratio", type=float, required=True, help="Fraction of each damaged unit's frames to remove.")
@click.option("--algorithm", type=click.Choice(["1", "2"]), default="1", show_default=True,
              help="The thesis's damage: 1, gaps splitting the ratio in uniform shares, one per box; 2, Poisson(lam) "
                   "gaps of about equal length placed at random.")
@click.option("--lam", type=float, default=2.0, show_default=True, help="Poisson intensity of the number of gaps.")
@click.option("--unit", type=click.Choice(["marker", "channel", "frame"]), default="marker", show_default=True)
@click.option("--segment-seconds", type=float, default=None, help="Apply the algorithm within consecutive segments.")
@click.option("--units-frac", type=float, default=1.0, show_default=True, help="Fraction of the units to damage.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the damage and the fits (repairs are also seeded from each file's bytes).")
@rate_option
def mask(files, out_dir, ratio, algorithm, lam, unit, segment_seconds, units_frac, seed, rate, units):
    """Damage complete recordings (thesis Algorithm 1 or 2) and keep the truth in <stem>.truth.h5."""
    from .damage import MaskOptions, run
    options = MaskOptions(ratio=ratio, algorithm=int(algorithm), lam=lam, unit=unit,
                          segment_seconds=segment_seconds, units_frac=units_frac, seed=seed, rate=rate, units=units)
    results = run(expand_paths(files), out_dir, options)
    failed = [r for r in results if r["status"] != "ok"]
    for r in results:
        if r["status"] == "ok" and QUIET["on"]:
            continue
        if r["status"] == "ok":
            click.echo(f"{r['input']} -> {r['output']}: removed {r['removed']} values "
                       f"({100 * r['removed_fraction']:.1f}% of the observed), truth in {r['truth']}")
        else:
            click.echo(f"mocapfill: {r['error']}", err=True)
    if failed:
        sys.exit(EXIT_INPUT if len(failed) == len(results) else EXIT_PARTIAL)


@main.command()
@verbosity_options
@click.argument("files", nargs=-1, required=True)
@click.option("-o", "--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output directory.")
@click.option("--method", default=None, help="A name from `mocapfill methods` (default: local).")
@click.option("--param", "params", multiple=True, metavar="KEY=VALUE", help="A hyper-parameter of the method.")
@processing_options
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the damage and the fits (repairs are also seeded from each file's bytes).")
@click.option("--jobs", type=int, default=1, show_default=True,
              help="Local processes fitting groups (marker sets, or files with --per-file or a single-trial method).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Fit the groups on this Dask distributed scheduler (pip install 'mocapfill[dask]').")
@click.option("--common-markers", is_flag=True, help="Keep only the markers every file has.")
@click.option("--per-file", is_flag=True, help="Fit each file on its own instead of all files jointly.")
@click.option("--skip-existing", is_flag=True, help="Keep outputs an earlier (interrupted) run completed.")
@click.option("--max-sd", type=float, default=None, metavar="X",
              help="Leave a value missing rather than write a fill whose posterior sd (data units) exceeds X.")
@click.option("--no-plots", is_flag=True, help="Do not draw DIR/<stem>.png per file.")
@click.option("--validate/--no-validate", default=True, show_default=True,
              help="Refit with ~3% of the observed values hidden in gap-shaped segments and report the error on them.")
@click.option("--max-gap", default=None, metavar="LENGTH",
              help="Leave gaps longer than LENGTH missing: frames, or seconds with an s suffix (1.5s).")
@click.option("--ends", type=click.Choice(["fill", "leave"]), default="fill", show_default=True,
              help="Fill the gaps that touch the first or last frame (from the other markers), or leave them.")
@rate_option
def repair(files, out_dir, method, params, segment_seconds, overlap, length, fps, frame, cycles, seed, jobs,
           scheduler, common_markers, per_file, skip_existing, max_sd, no_plots, validate, max_gap, ends, rate, units):
    """Fill every gap and write DIR/<stem>.<suffix> plus report.json and report.md."""
    from .repair import DEFAULT_METHOD, REPAIR_PROCESSING, RepairOptions, run
    from .report import estimate_text
    if jobs < 1:
        raise UsageError("--jobs must be at least 1")
    import dataclasses
    from . import cycles as cycles_module
    cycles_module.parse(cycles)  # a malformed spec stops here, before any file is read
    # an option given replaces only its own default (giving --fps alone once reset the segments too)
    given = {k: v for k, v in (("segment_seconds", segment_seconds), ("overlap", overlap), ("length", length),
                               ("fps", fps)) if v is not None}
    if given.get("segment_seconds") == 0:  # --segment-seconds 0: each file one sequence
        given["segment_seconds"] = None
        given.setdefault("fps", None)
    processing = dataclasses.replace(REPAIR_PROCESSING, **given)
    options = RepairOptions(method=method or DEFAULT_METHOD, params=tuple(parse_params(params)),
                            processing=dataclasses.replace(processing, frame=frame), cycles=cycles,
                            seed=seed, rate=rate, units=units, common_markers=common_markers, per_file=per_file,
                            jobs=jobs,
                            skip_existing=skip_existing, scheduler=scheduler, max_sd=max_sd, plots=not no_plots,
                            validate=validate, max_gap=parse_length(max_gap), ends=ends)
    if max_sd is not None and not max_sd > 0:
        raise UsageError("--max-sd must be positive")
    report = run(expand_paths(files), out_dir, options, progress=Progress("repair"))
    if not report["succeeded"]:  # nothing was written, not even the report
        for f in report["files"]:
            click.echo(f"mocapfill: {f['error']}", err=True)
        sys.exit(EXIT_INPUT)
    for f in report["files"]:
        if f["status"] == "ok" and QUIET["on"]:
            continue
        if f["status"] == "ok":
            estimate = f", estimated RMSE {estimate_text(f)}" if estimate_text(f) else ""
            click.echo(f"{f['input']} -> {f['output']}: filled {f['filled']} values, {f['left_missing']} left missing"
                       + estimate + (f" ({f['note']})" if f.get("note") else ""))
        else:
            click.echo(f"mocapfill: {f['error']}", err=True)
    if report["failed"]:
        sys.exit(EXIT_PARTIAL)


@main.command()
@verbosity_options
@click.argument("files", nargs=-1, required=True)
@click.option("-o", "--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output directory.")
@click.option("--methods", "method_list", default="interp,svt,fpc", show_default=True, help="Comma-separated, or 'all'.")
@click.option("--ratios", default="0.5,0.55,0.6,0.65,0.7,0.75,0.8", show_default=True,
              help="Missing-data ratios, comma-separated: the fraction of each damaged unit's frames removed.")
@click.option("--repetitions", type=int, default=30, show_default=True)
@click.option("--algorithm", type=click.Choice(["1", "2"]), default="1", show_default=True,
              help="The thesis's damage: 1, gaps splitting the ratio in uniform shares, one per box; 2, Poisson(lam) "
                   "gaps of about equal length placed at random.")
@click.option("--lam", type=float, default=2.0, show_default=True, help="Poisson intensity of the number of gaps.")
@click.option("--unit", type=click.Choice(["marker", "channel", "frame"]), default="marker", show_default=True)
@click.option("--units-frac", type=float, default=1.0, show_default=True)
@processing_options
@click.option("--param", "params", multiple=True, metavar="[METHOD.]KEY=VALUE",
              help="A hyper-parameter; without METHOD. it applies to every method that has KEY.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the damage and the fits (repairs are also seeded from each file's bytes).")
@click.option("--jobs", type=int, default=1, show_default=True, help="Local processes running cells.")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Run the cells on this Dask distributed scheduler (pip install 'mocapfill[dask]').")
@click.option("--common-markers", is_flag=True, help="Keep only the markers every file has.")
@click.option("--classes", "manifest", default=None, metavar="MANIFEST.csv", help="Action class per file (columns path,class).")
@click.option("--class-pattern", default=None, metavar="REGEX", help="Action class from the file name (first group).")
@click.option("--stl", is_flag=True, help="Also fit every class alone and compare (STL against MTL, Table 6.6).")
@click.option("--classify", is_flag=True, help="Excess 3-NN misclassification of the reconstructions (A.2.1).")
@rate_option
@amc_option
def benchmark(files, out_dir, method_list, ratios, repetitions, algorithm, lam, unit, units_frac, segment_seconds,
              overlap, length, fps, frame, cycles, params, seed, jobs, scheduler, common_markers, manifest, class_pattern, stl,
              classify, rate, units, amc):
    """Damage complete recordings, fill them with each method, and tabulate the RMSE."""
    from . import methods as registry
    from . import pipeline
    from .benchmark import BenchmarkOptions, classes_for, run
    from .damage import MaskOptions
    if jobs < 1:
        raise UsageError("--jobs must be at least 1")
    names = registry.names() if method_list.strip() == "all" else [m.strip() for m in method_list.split(",") if m.strip()]
    for n in names:
        registry.get(n)
    try:
        ratio_values = tuple(float(r) for r in ratios.split(",") if r.strip())
    except ValueError:
        raise UsageError(f"--ratios {ratios!r}: expected numbers separated by commas") from None
    triples = []
    for key, value in parse_params(params):
        if "." in key:
            m, k = key.split(".", 1)
            triples.append((m, k, value))
        else:
            owners = [n for n in names if key in registry.get(n).params()]
            if not owners:
                raise UsageError(f"--param {key}: none of {', '.join(names)} has this parameter")
            triples += [(n, key, value) for n in owners]
    mask_options = MaskOptions(ratio=ratio_values[0] if ratio_values else 0.5, algorithm=int(algorithm), lam=lam,
                               unit=unit, segment_seconds=segment_seconds, units_frac=units_frac, rate=rate, units=units)
    paths = expand_paths(files)
    options = BenchmarkOptions(methods=tuple(names), ratios=ratio_values, repetitions=repetitions, mask=mask_options,
                               processing=pipeline.Processing(segment_seconds, overlap or 0.0, length, fps, frame),
                               cycles=cycles, params=tuple(triples), seed=seed, rate=rate, units=units, amc=amc,
                               common_markers=common_markers, jobs=jobs,
                               scheduler=scheduler, classes=classes_for(paths, manifest, class_pattern),
                               stl=stl, classify=classify)
    table, summary = run(paths, out_dir, options, progress=Progress("benchmark"))
    from .report import render_summary
    click.echo(render_summary(summary), nl=False)
    click.echo(f"results in {out_dir}/results.csv, summary.md, summary.json, rmse_vs_ratio.png")


@main.command()
@verbosity_options
@click.argument("truth")
@click.argument("repaired", nargs=-1, required=True)
@click.option("--json", "as_json", is_flag=True, help="One JSON document instead of text.")
@rate_option
def score(truth, repaired, as_json, rate, units):
    """RMSE of repaired files over the values `mask` removed (TRUTH.h5), per gap-length bin."""
    from . import formats
    from .damage import read_truth
    from .scoring import score as score_of
    values, removed = read_truth(truth)
    entries, failed = [], 0
    for p in expand_paths(repaired):
        try:
            r = formats.read(p, rate=rate, units=units)
            if r.values.shape != values.shape:
                raise UsageError(f"{p}: {r.values.shape[0]} frames x {r.values.shape[1]} channels, but {truth} "
                                 f"holds {values.shape[0]} x {values.shape[1]}: not a repair of that recording")
            entries.append({"path": p, "units": r.units, **score_of(values, removed, r.values, r.unit_groups("marker"))})
        except MocapfillError as exc:
            entries.append({"path": p, "error": str(exc)})
            failed += 1
    if as_json:
        click.echo(json.dumps({"truth": truth, "files": entries}, indent=2))
    else:
        for e in entries:
            if "error" in e:
                continue
            def text(part, units=e["units"]):
                rmse = "n/a" if part["rmse"] is None else f"{part['rmse']:.4g} {units}"
                return rmse + (f" ({part['unfilled']} unfilled)" if part["unfilled"] else "")
            bins = "; ".join(f"gaps of {label} frames {text(b)} over {b['values']} values in {b['gaps']} gaps"
                             for label, b in e["bins"].items() if b["values"])
            click.echo(f"{e['path']}: RMSE {text(e)} over {e['values']} removed values; {bins}")
    for e in entries:
        if "error" in e:
            click.echo(f"mocapfill: {e['error']}", err=True)
    if failed:
        sys.exit(EXIT_INPUT if failed == len(entries) else EXIT_PARTIAL)


@main.command("methods")
@verbosity_options
@click.option("--json", "as_json", is_flag=True, help="One JSON document instead of a table.")
def list_methods(as_json):
    """List the registered methods and their hyper-parameters."""
    from . import methods as registry
    entries = []
    for name in registry.names():
        cls = registry.get(name)
        entries.append({"name": name, "summary": cls.summary, "reference": cls.reference,
                        "version": cls.version, "params": cls.params(), "has_variance": cls.has_variance,
                        "single_trial": cls.single_trial})
    if as_json:
        click.echo(json.dumps(entries, indent=2))
        return
    for e in entries:
        params = ", ".join(f"{k}={v}" for k, v in e["params"].items()) or "no parameters"
        click.echo(f"{e['name']:<8} {e['summary']}\n         {params}")


if __name__ == "__main__":  # pragma: no cover
    main()
