"""Repetitions in long trials: where each movement cycle starts and stops (`--cycles SPEC`).

Three sources of cuts, each giving a trial's cycles as [start, stop) frame ranges:
- `events:LABEL[:CONTEXT]`: the trial's C3D events, each cycle from one event to the next of the
  same label (and context, when given): `events:Foot Strike:Left`;
- `table:FILE.csv`: the user's own cuts, rows `path,start,stop[,class]`; start and stop are frame
  indices in the file (0 = its first frame, stop excluded) or seconds from the first frame when
  written with an `s` (`1.25s`);
- `auto`: repetitions found in the trial's own motion (`find_repetitions`);
- `files`: every file is one repetition (cut clips, such as HDM05's).

A cycle must hold at least MIN_CYCLE frames. Frames outside every cycle are not part of the joint
fit: `repair` fills them with the single-trial default, `benchmark` leaves them out.
"""
from __future__ import annotations

import dataclasses
import re

import numpy as np

from . import bodyframe, formats
from .errors import InputError, UsageError
from .recording import Recording, runs_of_true
from .sequences import Resampler

MIN_CYCLE = 4          # frames: a shorter cycle cannot be resampled meaningfully
FINDER_RATE = 30.0     # Hz: the finder works on the motion subsampled to about this rate
FINDER_COMPONENTS = 12  # principal components of the body-frame motion the finder compares
SHORTEST_PERIOD = 0.2  # s
LONGEST_PERIOD = 5.0    # s
# a window is periodic with lag L when the squared difference between the window and the window
# L later is below this fraction of twice the window's variance (0: identical, 1: unrelated)
PERIODIC = 0.3
MATCH = 0.35           # a found cycle must be this close (same measure) to the median cycle
MIN_REPETITIONS = 3    # fewer repetitions than this in a stretch are not a repetition


@dataclasses.dataclass(frozen=True)
class CycleSpec:
    kind: str           # "events", "table", "auto" or "files"
    label: str = ""
    context: str = ""
    table: str = ""


@dataclasses.dataclass
class Cycles:
    """One trial's cycles, the class of each (table rows may name one), and what was found."""
    spans: list[tuple[int, int]]
    classes: list[str | None]
    note: str = ""

    @property
    def found(self) -> bool:
        return bool(self.spans)

    @property
    def movement(self) -> str | None:
        """The class of most of the trial's cycle frames, or None when its cycles name none: the
        trials of one movement share one dynamics model under heavy damage (local.shared_dynamics)."""
        frames: dict = {}
        for (a, b), c in zip(self.spans, self.classes):
            if c is not None:
                frames[c] = frames.get(c, 0) + b - a
        return max(frames, key=frames.get) if frames else None


def parse(text: str | None) -> CycleSpec | None:
    if text is None or text == "":
        return None
    if text in ("auto", "files"):
        return CycleSpec(text)
    if text.startswith("events:"):
        parts = text[len("events:"):].split(":")
        if not parts[0].strip() or len(parts) > 2:
            raise UsageError(f"--cycles {text!r}: give events:LABEL or events:LABEL:CONTEXT")
        return CycleSpec("events", label=parts[0].strip(), context=parts[1].strip() if len(parts) == 2 else "")
    if text.startswith("table:"):
        path = text[len("table:"):]
        if not path:
            raise UsageError("--cycles table: give table:FILE.csv")
        return CycleSpec("table", table=path)
    raise UsageError(f"--cycles {text!r}: give auto, files, events:LABEL[:CONTEXT] or table:FILE.csv")


def find(recording: Recording, spec: CycleSpec, table: dict | None = None) -> Cycles:
    """The cycles of one trial; a problem with this trial is an InputError naming it."""
    if spec.kind == "events":
        return from_events(recording, spec.label, spec.context)
    if spec.kind == "files":
        if recording.frames < MIN_CYCLE:
            raise InputError(recording.path, f"is {recording.frames} frames long; a repetition needs at least {MIN_CYCLE}")
        return Cycles([(0, recording.frames)], [None], note="the whole file is one repetition")
    if spec.kind == "table":
        rows = (table or {}).get(formats.lookup_key(recording.path, table or {}))
        if not rows:
            raise InputError(recording.path, f"the cut table {spec.table} has no row for this file")
        return _checked(recording, [(a, b) for a, b, _ in rows], [c for _, _, c in rows], "table")
    return find_repetitions(recording)


# ---------------------------------------------------------------- events

def from_events(recording: Recording, label: str, context: str = "") -> Cycles:
    events = recording.events or []
    if not events:
        raise InputError(recording.path, "has no events (C3D EVENT group); --cycles events: needs them")
    chosen = [e for e in events if e[0].lower() == label.lower() and (not context or e[1].lower() == context.lower())]
    if not chosen:
        have = sorted({f"{e[0]}:{e[1]}" if e[1] else e[0] for e in events})
        raise InputError(recording.path, f"has no event {label!r}{f' with context {context!r}' if context else ''} "
                                         f"(it has {', '.join(have[:6])})")
    rate = recording.rate or 1.0
    spans, classes = [], []
    for ctx in sorted({e[1] for e in chosen}):
        frames = sorted(e[2] for e in chosen if e[1] == ctx)
        for f in frames:
            if not 0 <= f < recording.frames:
                raise InputError(recording.path, f"event {label!r} {ctx} at {f / rate:.3f} s (frame {f}) is outside "
                                                 f"the trial's {recording.frames} frames")
        spans += list(zip(frames[:-1], frames[1:]))
        classes += [f"{label}:{ctx}" if ctx else label] * (len(frames) - 1)
    if not spans:  # the label is there but once: no cycle, and the trial is fitted as if without cycles
        return Cycles([], [], note=f"one {label!r} event{f' ({context})' if context else ''} only: no cycle")
    if not context and len({c for c in classes}) > 1:
        # both sides' cycles overlap in time; the joint fit needs them apart, so keep one context
        first = classes[0]
        keep = [i for i, c in enumerate(classes) if c == first]
        spans, classes = [spans[i] for i in keep], [classes[i] for i in keep]
    return _checked(recording, spans, classes, "events")


# ---------------------------------------------------------------- table

def read_table(path: str) -> dict:
    """`path,start,stop[,class]` rows -> {key: [(start, stop, class), ...]} with keys for the path
    as written, resolved against the table's folder, and by file name. Start and stop stay as
    written (frames, or seconds with an `s`) until the recording's rate is known."""
    rows = formats.read_manifest(path, ("path", "start", "stop"), "cut table")
    table: dict = {"__file__": path, "__names__": []}
    for line, row in enumerate(rows, start=2):
        try:
            start, stop = _time(row["start"]), _time(row["stop"])
        except ValueError:
            raise InputError(path, f"line {line}: start {row['start']!r} and stop {row['stop']!r} must be frames "
                                   f"or seconds ending in s") from None
        entry = (start, stop, (row.get("class") or "").strip() or None)
        name = (row["path"] or "").strip()
        table["__names__"].append(name)
        for key in dict.fromkeys(formats.path_keys(path, name)):
            table.setdefault(key, []).append(entry)
    return table


def _time(text: str):
    text = (text or "").strip()
    if re.fullmatch(r"[+-]?\d+", text):
        return int(text)
    if text.endswith("s") and re.fullmatch(r"[+-]?(\d+\.?\d*|\.\d+)", text[:-1]):
        return ("s", float(text[:-1]))
    raise ValueError(text)


def check_table_files(table: dict, paths: list[str]) -> None:
    """A table row naming a file that is not among the inputs is an error."""
    given = {k for p in paths for k in formats.input_keys(p)}
    missing = [n for n in dict.fromkeys(table["__names__"])
               if not any(k in given for k in formats.path_keys(table["__file__"], n))]
    if missing:
        raise InputError(table["__file__"], f"names {', '.join(missing[:4])}, not among the files given")


def _checked(recording: Recording, spans, classes, source: str) -> Cycles:
    rate = recording.rate
    out = []
    for start, stop in spans:
        start, stop = (_frame(x, rate, recording) for x in (start, stop))
        if not 0 <= start < stop <= recording.frames:
            raise InputError(recording.path, f"{source} cycle {start}..{stop} is outside the trial's "
                                             f"{recording.frames} frames")
        if stop - start < MIN_CYCLE:
            raise InputError(recording.path, f"{source} cycle {start}..{stop} is {stop - start} frames long; "
                                             f"a cycle needs at least {MIN_CYCLE}")
        out.append((start, stop))
    order = np.argsort([s for s, _ in out], kind="stable")
    out, classes = [out[i] for i in order], [classes[i] for i in order]
    for (a0, b0), (a1, _) in zip(out, out[1:]):
        if a1 < b0:
            raise InputError(recording.path, f"{source} cycles {a0}..{b0} and {a1}.. overlap")
    return Cycles(out, list(classes), note=f"{len(out)} cycles from {source}")


def _frame(x, rate, recording) -> int:
    if isinstance(x, tuple):
        if not rate:
            raise InputError(recording.path, "cut times in seconds need the frame rate; give --rate HZ")
        return int(round(x[1] * rate))
    return int(x)


# ---------------------------------------------------------------- auto

def find_repetitions(recording: Recording) -> Cycles:
    """Cycles found in the trial's own motion (markers in the body frame, subsampled to about
    FINDER_RATE, reduced to their main principal components):
    1. for every frame t and lag L, how well the window [t, t+L) repeats L frames later (its mean
       squared difference over twice its variance); a window that repeats at some L is periodic,
       and its period is the smallest L nearly as good as the best (not a multiple of it);
    2. stretches of periodic windows with a steady period are cut at matching phase: from an
       anchor frame, each next cut is the frame about one period on that best matches the anchor;
    3. each cycle, resampled, must match the stretch's median cycle; stretches with fewer than
       MIN_REPETITIONS matching cycles are dropped.
    A trial with none says so (Cycles.found is False) and is left to fixed windows."""
    rate = recording.rate or FINDER_RATE
    frames = recording.frames
    stride = max(1, int(round(rate / FINDER_RATE)))
    shortest = max(MIN_CYCLE, int(np.ceil(SHORTEST_PERIOD * rate / stride)))
    n = len(range(0, frames, stride))
    if n < 2 * MIN_REPETITIONS * shortest:
        raise InputError(recording.path, f"is {frames} frames long, too short to find repetitions in (--cycles auto "
                                         f"needs at least {2 * MIN_REPETITIONS * shortest * stride})")
    z = _finder_signal(recording, stride)
    longest = min(int(LONGEST_PERIOD * rate / stride), n // MIN_REPETITIONS)
    if longest < shortest:
        return Cycles([], [], note="too short for repetitions of 0.2 s or more")
    lags = np.arange(shortest, longest + 1)
    ratio = _repeat_ratio(z, lags)  # [lags, n] (inf where the window runs past the end)
    best = ratio.min(axis=0)
    periodic = best < PERIODIC
    # the fundamental: the smallest lag nearly as good as the best one
    near = ratio <= np.maximum(1.5 * best, best + 0.05)[None, :]
    period = lags[np.argmax(near, axis=0)]
    spans = []
    for lo, hi in runs_of_true(periodic):
        p = int(np.median(period[lo:hi]))
        stretch = (lo, min(n, hi + 2 * p))
        for a, b in _cut_stretch(z, stretch, p):  # a stretch may reach into the next one's cycles
            if all(b <= a0 or a >= b0 for a0, b0 in spans):
                spans.append((a, b))
    spans.sort()
    if not spans:
        return Cycles([], [], note="no repetitions found")
    native = [(min(frames, a * stride), min(frames, b * stride)) for a, b in spans]  # back to native frames
    native = [(a, b) for a, b in native if b - a >= MIN_CYCLE]
    lengths = [b - a for a, b in native]
    covered = sum(lengths) / frames
    return Cycles(native, [None] * len(native),
                  note=f"{len(native)} repetitions found (median {np.median(lengths) / rate:.2f} s, "
                       f"{100 * covered:.0f} % of the frames)")


def _finder_signal(recording: Recording, stride: int) -> np.ndarray:
    values = recording.values
    if recording.kind == "markers":
        values = bodyframe.estimate(values).to_body(values)
    values = values[::stride]
    keep = np.isnan(values).mean(axis=0) <= 0.5
    values = values[:, keep]
    t = np.arange(len(values))
    for c in np.flatnonzero(np.isnan(values).any(axis=0)):
        ok = ~np.isnan(values[:, c])
        values[~ok, c] = np.interp(t[~ok], t[ok], values[ok, c])
    values = values - values.mean(axis=0)
    if values.shape[1] > FINDER_COMPONENTS:
        _, _, vt = np.linalg.svd(values, full_matrices=False)
        values = values @ vt[:FINDER_COMPONENTS].T
    return values


def _repeat_ratio(z: np.ndarray, lags: np.ndarray) -> np.ndarray:
    """ratio[i, t] = mean_{s in [t, t+L)} |z_s - z_{s+L}|^2 / (2 var of z over [t, t+2L)), L = lags[i]."""
    n = len(z)
    sq = (z ** 2).sum(axis=1)
    c1 = np.vstack([np.zeros((1, z.shape[1])), np.cumsum(z, axis=0)])
    c2 = np.concatenate([[0.0], np.cumsum(sq)])
    out = np.full((len(lags), n), np.inf)
    for i, L in enumerate(lags):
        m = n - 2 * L + 1  # windows [t, t+2L) inside the trial
        if m <= 0:
            continue
        diff = ((z[:-L] - z[L:]) ** 2).sum(axis=1)
        cd = np.concatenate([[0.0], np.cumsum(diff)])
        t = np.arange(m)
        err = (cd[t + L] - cd[t]) / L
        mean = (c1[t + 2 * L] - c1[t]) / (2 * L)
        var = (c2[t + 2 * L] - c2[t]) / (2 * L) - (mean ** 2).sum(axis=1)
        out[i, :m] = err / np.maximum(2 * var, 1e-12)
    return out


def _cut_stretch(z: np.ndarray, stretch: tuple[int, int], p: int) -> list[tuple[int, int]]:
    lo, hi = stretch
    if hi - lo < MIN_REPETITIONS * p:
        return []
    segment = z[lo:hi]
    # anchor: the frame of the first period where the stretch's main component peaks (a sharp
    # phase to align on)
    centred = segment - segment.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    pc = centred @ vt[0]
    anchor = lo + int(np.argmax(pc[:p]))
    cuts = [anchor]

    def best_match(a, b, previous, clipped_at):
        cand = np.arange(a, b)
        d = ((z[cand] - z[anchor]) ** 2).sum(axis=1) + ((z[cand] - z[previous]) ** 2).sum(axis=1)
        best = int(cand[np.argmin(d)])
        # a best match on the edge of a window clipped by the stretch lies beyond it: no cycle
        return None if clipped_at is not None and abs(best - clipped_at) <= 2 else best

    while True:
        a, b = cuts[-1] + int(0.6 * p), cuts[-1] + int(np.ceil(1.5 * p)) + 1
        clipped = b > hi
        b = min(hi, b)
        if a >= b:
            break
        cut = best_match(a, b, cuts[-1], b - 1 if clipped else None)
        if cut is None:
            break
        cuts.append(cut)
    while True:
        a, b = cuts[0] - int(np.ceil(1.5 * p)), cuts[0] - int(0.6 * p) + 1
        clipped = a < lo
        a = max(lo, a)
        if a >= b:
            break
        cut = best_match(a, b, cuts[0], a if clipped else None)
        if cut is None:
            break
        cuts.insert(0, cut)
    # a repetition lasts about one period (human tempo varies, but not by a third within a stretch)
    spans = [(a, b) for a, b in zip(cuts[:-1], cuts[1:]) if 0.75 * p <= b - a <= 1.33 * p]
    if len(spans) < MIN_REPETITIONS:
        return []
    # keep the cycles that match the stretch's median cycle
    shaped = np.stack([Resampler(b - a, p).forward(z[a:b]) for a, b in spans])
    template = np.median(shaped, axis=0)
    spread = 2 * ((template - template.mean(axis=0)) ** 2).sum(axis=1).mean()
    score = ((shaped - template) ** 2).sum(axis=2).mean(axis=1) / max(spread, 1e-12)
    kept = [s for s, ok in zip(spans, score < MATCH) if ok]
    return kept if len(kept) >= MIN_REPETITIONS else []
