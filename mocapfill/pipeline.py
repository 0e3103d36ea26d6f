"""The shared path from recordings to a completion and back, used by `repair` and `benchmark`:
match markers across files, cut/resample/normalise (sequences.py), fit a method, map back."""
from __future__ import annotations

import dataclasses
import logging
import os

import numpy as np

from . import methods, sequences
from .errors import InputError, MethodError, UsageError
from .recording import Recording, gap_bridge

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Processing:
    """How recordings become sequences: `segment_seconds` cuts long trials (None: one file, one
    sequence), `overlap` is the fraction of a segment shared with the next, `length` the fixed T
    (None: the mean), `fps` an internal rate the pieces are resampled to before T is chosen."""

    segment_seconds: float | None = None
    overlap: float = 0.0
    length: int | None = None
    fps: float | None = None
    frame: str = "lab"  # "body": fit in a frame that moves with the body (bodyframe.py), map back

    def __post_init__(self):
        if self.segment_seconds is not None and not self.segment_seconds > 0:
            raise UsageError(f"--segment-seconds {self.segment_seconds}: must be positive")
        if not 0.0 <= self.overlap < 1.0:
            raise UsageError(f"--overlap {self.overlap}: must be in [0, 1)")
        if self.length is not None and self.length < 2:
            raise UsageError(f"--length {self.length}: must be at least 2")
        if self.fps is not None and not self.fps > 0:
            raise UsageError(f"--fps {self.fps}: must be positive")
        if self.frame not in ("lab", "body"):
            raise UsageError(f"--frame {self.frame!r}: give lab or body")

    def needs_rate(self) -> bool:
        return self.segment_seconds is not None or self.fps is not None


def require_rate(recording: Recording, why: str) -> float:
    if not recording.rate:
        raise InputError(recording.path, f"the frame rate is unknown and {why}; give --rate HZ")
    return float(recording.rate)


def require_unique_names(recording: Recording) -> None:
    """Marker names must stay distinct once the `Subject:` prefix is removed."""
    r = recording
    if r.kind == "markers" and len(set(r.names)) != len(r.names):
        dup = sorted({n for n in r.names if r.names.count(n) > 1})
        raise InputError(r.path, f"marker names repeat after removing the subject prefix: {', '.join(dup[:5])}")


def match_markers(recordings: list[Recording], common: bool = False) -> list[Recording]:
    """Put every recording in the first one's marker order (names matched without `Subject:`).
    Different marker sets are an error naming the markers that differ, unless `common`."""
    if not recordings:
        return recordings
    first = recordings[0]
    for r in recordings[1:]:
        if r.kind != first.kind:
            raise InputError(r.path, f"holds {r.kind} ({r.format.upper()}) while {first.path} holds {first.kind}: "
                                     f"marker and BVH channel recordings cannot be fitted together (use --per-file)")
    if first.kind == "channels":
        for r in recordings[1:]:
            if r.labels != first.labels:
                raise InputError(r.path, f"its BVH channels differ from those of {first.path}")
        return recordings
    for r in recordings:
        require_unique_names(r)
    names = first.names
    sets = [set(r.names) for r in recordings]
    shared = set.intersection(*sets)
    if all(s == sets[0] for s in sets):
        return [r if r.names == names else r.select_markers(names) for r in recordings]
    if not common:
        for r, s in zip(recordings, sets):
            extra, lacking = sorted(s - sets[0]), sorted(sets[0] - s)
            if extra or lacking:
                parts = []
                if lacking:
                    parts.append(f"lacks {', '.join(lacking[:8])}{' ...' if len(lacking) > 8 else ''}")
                if extra:
                    parts.append(f"has extra {', '.join(extra[:8])}{' ...' if len(extra) > 8 else ''}")
                raise InputError(r.path, f"its marker set differs from {first.path}: it {' and '.join(parts)} "
                                         f"(use --common-markers to keep only the shared ones)")
    if not shared:
        raise UsageError("the files share no marker")
    keep = [n for n in names if n in shared]
    return [r.select_markers(keep) for r in recordings]


def unobserved_markers(recording: Recording, values: np.ndarray | None = None) -> list[str]:
    values = recording.values if values is None else values
    groups = recording.unit_groups("marker")
    names = recording.unit_names
    return [names[i] for i, cols in enumerate(groups) if np.isnan(values[:, cols]).all()]


def build_sequences(recordings: list[Recording], values: list[np.ndarray], processing: Processing,
                    spans: list[list[tuple[int, int]]] | None = None) -> sequences.SequenceSet:
    """`spans`, when given, are each recording's cycles (cycles.py): the pieces, instead of
    fixed-time segments (each resampled to --length, else the median cycle length); frames
    outside them are not in the set."""
    if spans is not None:
        length = processing.length or max(2, int(np.median([b - a for s in spans for a, b in s])))
        return sequences.build(values, length=length, spans=spans)
    segment_frames, overlap, factors = [], [], []
    for r in recordings:
        if processing.needs_rate():
            rate = require_rate(r, "--segment-seconds and --fps are in seconds")
        if processing.segment_seconds is not None:
            seg = max(2, int(round(processing.segment_seconds * rate)))
            segment_frames.append(seg)
            overlap.append(min(seg - 1, int(round(processing.overlap * seg))))
        else:
            segment_frames.append(None)
            overlap.append(0)
        factors.append(processing.fps / rate if processing.fps else 1.0)
    return sequences.build(values, length=processing.length, segment_frames=segment_frames,
                           overlap=overlap, fps_factor=factors)


@dataclasses.dataclass
class Filled:
    values: list[np.ndarray]            # per recording, data units; NaN only where the method said it could not fill
    sd: list[np.ndarray] | None         # posterior standard deviation, data units (None: no model variance)
    completion: methods.Completion
    sequences: sequences.SequenceSet
    body_frames: list | None = None     # with Processing(frame="body"): each recording's frame


def body_frames(recordings: list[Recording], values: list[np.ndarray], processing: Processing) -> list | None:
    """Each marker recording's body frame, estimated from its observed values (BVH channels
    keep their own frame: their root channels already carry the body's place and heading)."""
    if processing.frame != "body" or recordings[0].kind != "markers":
        return None
    from . import bodyframe
    smooth = [int(round(BODY_FRAME_SMOOTHING * r.rate)) if r.rate else 0 for r in recordings]
    return [bodyframe.estimate(v, smooth=k) for v, k in zip(values, smooth)]


# the body frame is averaged over a quarter second: estimated per frame from damaged data it
# jitters, and every fill moves with it (HDM_bd, cycles, 60 % removed: interp 50.4 mm unsmoothed,
# 40.0 smoothed, 40.3 in the lab frame)
BODY_FRAME_SMOOTHING = 0.25  # s


def complete(recordings: list[Recording], values: list[np.ndarray], method: methods.Method,
             rng: np.random.Generator, processing: Processing, meet_data: bool = False,
             spans: list[list[tuple[int, int]]] | None = None) -> Filled:
    """Fill the NaN of `values` with `method` (complete_kind). Recordings that hold two kinds (an
    OpenSim .mot's markers among its coordinates: Recording.parts) are fitted one kind at a time,
    the markers as markers, and put back together; the parts' sequences are not kept."""
    if not recordings[0].marker_columns:
        return complete_kind(recordings, values, method, rng, processing, meet_data, spans)
    split = [r.parts() for r in recordings]  # one group shares its layout (match_markers)
    out = [np.array(v, dtype=np.float64) for v in values]
    sd: list[np.ndarray] | None = [np.zeros(v.shape) for v in values]
    info: dict = {}
    for k, (_, cols) in enumerate(split[0]):
        part = complete_kind([s[k][0] for s in split], [v[:, cols] for v in values], method, rng, processing,
                             meet_data, spans)
        for o, p in zip(out, part.values):
            o[:, cols] = p
        if part.sd is None:
            sd = None
        elif sd is not None:
            for o, p in zip(sd, part.sd):
                o[:, cols] = p
        if part.completion.info.get("unfilled"):
            info["unfilled"] = "; ".join(filter(None, [info.get("unfilled"), part.completion.info["unfilled"]]))
    return Filled(out, sd, methods.Completion(mean=np.empty(0), info=info), None)


def complete_kind(recordings: list[Recording], values: list[np.ndarray], method: methods.Method,
                  rng: np.random.Generator, processing: Processing, meet_data: bool = False,
                  spans: list[list[tuple[int, int]]] | None = None) -> Filled:
    """Fill the NaN of `values` (one array per recording, same channels) with `method`. With
    `meet_data`, each gap's fill is shifted by the model's residual (observed - fitted) at the
    frames before and after the gap, interpolated linearly across it, so the fill meets the
    data at both ends (a model fitted at 30 fps and mapped back otherwise steps into a gap).
    With `spans` (cycles), frames outside every cycle come back NaN.

    Methods see marker data in mm (FitContext), whatever the file's units: their physical
    defaults are stated in mm (the same trial in m and in mm got fills up to 24 mm apart)."""
    frames = body_frames(recordings, values, processing)
    lab_values = values
    if frames is not None:
        values = [f.to_body(v) for f, v in zip(frames, values)]
    seqs = build_sequences(recordings, values, processing, spans)
    log.info("%s on %d sequences x %d frames x %d dims, %.1f%% missing", method.name, *seqs.Y.shape,
             100 * np.isnan(seqs.Y).mean())
    factor = to_mm(recordings)
    context = methods.FitContext(units_per_value=seqs.scale * factor, offset=seqs.mean * factor,
                                 kind=recordings[0].kind,
                                 sequence_frames=np.array([p.length for p in seqs.pieces], dtype=float),
                                 sequence_rates=_sequence_rates(recordings, seqs))
    completion = method.fit(seqs.Y, rng, context)
    back, variance = seqs.to_frames(completion.mean, completion.variance)
    if frames is not None:  # back to the lab: the same centre and heading, so exactly inverse
        back = [f.to_lab(b) for f, b in zip(frames, back)]
        variance = None if variance is None else [f.variance_to_lab(v) for f, v in zip(frames, variance)]
        values = lab_values
    if meet_data:
        back = [b + gap_bridge(v - b) for v, b in zip(values, back)]
    filled = [np.where(np.isnan(v), b, v) for v, b in zip(values, back)]
    sd = None
    if variance is not None:
        sd = [np.where(np.isnan(v), np.sqrt(np.maximum(var, 0.0)), 0.0) for v, var in zip(values, variance)]
    return Filled(filled, sd, completion, seqs, frames)


def _sequence_rates(recordings: list[Recording], seqs) -> np.ndarray | None:
    """Frames per second of each sequence as the method sees it: its recording's rate times
    the sequence's length over the frames it stands for (None when a rate is unknown)."""
    T = seqs.Y.shape[1]
    rates = [recordings[p.recording].rate for p in seqs.pieces]
    if any(not r for r in rates):
        return None
    return np.array([r * T / p.length for r, p in zip(rates, seqs.pieces)], dtype=float)


def to_mm(recordings: list[Recording]) -> float:
    """The factor from the recordings' units to mm (1 for channels and units not in UNITS_TO_MM);
    one joint fit cannot mix units."""
    from .formats import UNITS_TO_MM
    first = recordings[0]
    for r in recordings[1:]:
        if r.kind == "markers" and r.units != first.units:
            raise InputError(r.path, f"its units ({r.units}) differ from those of {first.path} ({first.units}): "
                                     f"they cannot be fitted together (repair them apart, or give --units)")
    return UNITS_TO_MM.get(first.units, 1.0) if first.kind == "markers" else 1.0


def left_unfilled(filled: Filled) -> str | None:
    """The method's reason for the values it could not fill, if it left any."""
    return filled.completion.info.get("unfilled")


def available_memory() -> int:
    """Bytes of memory this process can still take (MemAvailable; the physical size elsewhere)."""
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_memory(recordings: list[Recording], method) -> None:
    """Refuse a fit whose working memory (method.fit_memory) would not fit in the memory
    available now, before anything large is allocated."""
    need = method.fit_memory([r.values for r in recordings])
    have = available_memory()
    if need > have:
        names = ", ".join(r.path for r in recordings[:3]) + (" ..." if len(recordings) > 3 else "")
        raise MethodError(f"{names}: {method.name} needs about {need / 2**30:.1f} GiB for "
                          f"{sum(r.values.size for r in recordings)} values, more than the {have / 2**30:.1f} GiB "
                          f"available; cut the trial or fit the files one at a time (--per-file)")
