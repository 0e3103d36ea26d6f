"""One trial: the values with NaN where missing, plus what is needed to write it back unchanged."""
from __future__ import annotations

import dataclasses
import re
from typing import Any

import numpy as np

_PREFIX = re.compile(r"^[^:]*:")
AXES = ("X", "Y", "Z")


def strip_label(label: str) -> str:
    """Marker name without a `Subject:` prefix and padding, so the same marker matches across files."""
    return _PREFIX.sub("", label.strip()).strip()


@dataclasses.dataclass
class Recording:
    """`values[frames, channels]` float64 with NaN where missing.

    kind "markers": channels are marker x XYZ and `labels` are marker names (len = channels / 3).
    kind "channels": BVH channels; `labels` are channel names and `groups` gives each joint's channels.
    A channels recording may also hold marker positions (`marker_columns`: an OpenSim .mot's
    `*_tx/ty/tz`): `parts()` gives the two kinds apart, and pipeline.complete fits them apart.
    `source` holds the format's own data needed to write the file back (tokens, bytes, parameters);
    `original` is the values as read, so a writer knows exactly which entries changed.
    """

    values: np.ndarray
    labels: list[str]
    rate: float | None
    units: str
    kind: str
    path: str = ""
    format: str = ""
    source: Any = None
    original: np.ndarray | None = None
    joint_of_channel: list[str] | None = None  # BVH: the joint each channel belongs to
    events: list[tuple[str, str, int]] | None = None  # C3D events: (label, context, frame index)
    marker_columns: dict[str, tuple[int, int, int]] | None = None  # kind channels: marker -> its X, Y, Z columns
    marker_units: str = ""  # the units of those marker columns
    subset_of: "Recording | None" = None  # repair: the whole file this marker subset was cut from (repair._whole)

    def __post_init__(self):
        self.values = np.asarray(self.values, dtype=np.float64)
        if self.values.ndim != 2:
            raise ValueError("values must be frames x channels")
        if self.kind not in ("markers", "channels"):
            raise ValueError(f"unknown kind {self.kind!r}")
        expected = 3 * len(self.labels) if self.kind == "markers" else len(self.labels)
        if self.values.shape[1] != expected:
            raise ValueError(f"{self.values.shape[1]} channels for {len(self.labels)} labels")
        if self.original is None:
            self.original = self.values.copy()

    @property
    def frames(self) -> int:
        return self.values.shape[0]

    @property
    def channels(self) -> int:
        return self.values.shape[1]

    @property
    def names(self) -> list[str]:
        """Labels without subject prefix (used to match markers across files)."""
        return [strip_label(label) for label in self.labels]

    @property
    def unit_names(self) -> list[str]:
        """A name per unit_groups("marker") group: the marker names, or each BVH joint (or channel) once."""
        return self.names if self.kind == "markers" else list(dict.fromkeys(self.joint_of_channel or self.labels))

    @property
    def channel_labels(self) -> list[str]:
        if self.kind == "markers":
            return [f"{name}_{axis}" for name in self.names for axis in AXES]
        return list(self.labels)

    def unit_groups(self, unit: str) -> list[np.ndarray]:
        """Channel indices that go missing together: a marker's XYZ (or a BVH joint's channels),
        a single channel, or a whole frame."""
        if unit == "channel":
            return [np.array([c]) for c in range(self.channels)]
        if unit == "frame":
            return [np.arange(self.channels)]
        if unit != "marker":
            raise ValueError(f"unknown unit {unit!r}")
        if self.kind == "markers":
            return [np.arange(3 * m, 3 * m + 3) for m in range(len(self.labels))]
        joints = self.joint_of_channel or list(self.labels)
        channels_of: dict[str, list[int]] = {}  # in order of first appearance, one pass
        for c, j in enumerate(joints):
            channels_of.setdefault(j, []).append(c)
        return [np.array(cols) for cols in channels_of.values()]

    @property
    def missing(self) -> np.ndarray:
        return np.isnan(self.values)

    def with_values(self, values: np.ndarray) -> "Recording":
        """Same recording (same source and original) with other values."""
        return dataclasses.replace(self, values=np.array(values, dtype=np.float64))

    def parts(self) -> list[tuple["Recording", np.ndarray]]:
        """Views of one kind each, with their columns: the markers and the other channels of a
        recording with `marker_columns`; any other recording is one part, itself."""
        if not self.marker_columns:
            return [(self, np.arange(self.channels))]
        points = np.array([c for xyz in self.marker_columns.values() for c in xyz])
        rest = np.setdiff1d(np.arange(self.channels), points)
        out = [(Recording(self.values[:, points], list(self.marker_columns), self.rate, self.marker_units, "markers",
                          self.path, self.format, None, self.original[:, points], events=self.events), points)]
        if rest.size:
            joints = self.joint_of_channel or self.labels
            out.append((Recording(self.values[:, rest], [self.labels[c] for c in rest], self.rate, self.units,
                                  "channels", self.path, self.format, None, self.original[:, rest],
                                  joint_of_channel=[joints[c] for c in rest], events=self.events), rest))
        return out

    def quantities(self) -> list[tuple[str, np.ndarray]]:
        """Columns that share a unit, with that unit, so that no report adds degrees to mm: a
        recording with `marker_columns` has its markers and its other channels; BVH, its
        positions and its rotations (degrees); any other recording, one."""
        if self.marker_columns:
            return [(part.units, cols) for part, cols in self.parts()]
        if self.format == "bvh":
            rotation = np.array([label.lower().endswith("rotation") for label in self.labels])
            split = [(self.units, np.flatnonzero(~rotation)), ("deg", np.flatnonzero(rotation))]
            return [(units, cols) for units, cols in split if cols.size]
        return [(self.units, np.arange(self.channels))]

    def select_markers(self, names: list[str]) -> "Recording":
        """A view restricted to the named markers (by stripped name), in that order."""
        if self.kind != "markers":
            raise ValueError("only marker recordings can be restricted to a marker subset")
        index = {n: i for i, n in enumerate(self.names)}
        cols = np.concatenate([np.arange(3 * index[n], 3 * index[n] + 3) for n in names])
        return Recording(self.values[:, cols], [self.labels[index[n]] for n in names], self.rate,
                         self.units, self.kind, self.path, self.format, None, self.original[:, cols],
                         events=self.events)

    def gap_summary(self) -> dict:
        """Counts a user wants from `info`: missing fraction, number of gaps, longest gap (frames)."""
        groups = self.unit_groups("marker")
        gaps, longest = 0, 0
        for cols in groups:
            miss = np.any(self.missing[:, cols], axis=1)
            runs = runs_of_true(miss)
            gaps += len(runs)
            longest = max([longest] + [b - a for a, b in runs])
        return {
            "missing_fraction": float(self.missing.mean()) if self.values.size else 0.0,
            "gaps": int(gaps),
            "longest_gap_frames": int(longest),
        }


def runs_of_true(flags: np.ndarray) -> list[tuple[int, int]]:
    """Half-open [start, end) index ranges of consecutive True values."""
    flags = np.asarray(flags, dtype=bool)
    if not flags.any():
        return []
    padded = np.concatenate([[False], flags, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist()))


def gap_bridge(residual: np.ndarray) -> np.ndarray:
    """Per column of residual [frames, D] (NaN in the gaps): 0 where known, and in each gap the
    line between the known values on either side (held at a trial end); 0 throughout a column
    with no known value (a marker the trial never observes keeps the model's fill)."""
    out = np.zeros(residual.shape)
    frames = np.arange(len(residual))
    for c in np.flatnonzero(np.isnan(residual).any(axis=0)):
        known = ~np.isnan(residual[:, c])
        if known.any():
            out[~known, c] = np.interp(frames[~known], frames[known], residual[known, c])
    return out


def largest_steps(P: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Per marker, the largest distance it moves between two consecutive frames where it is seen
    (0 for a marker never seen twice in a row); P [frames, markers, 3], seen [frames, markers]."""
    both = seen[1:] & seen[:-1]
    steps = np.linalg.norm(np.nan_to_num(P[1:] - P[:-1]), axis=2)
    return np.where(both, steps, 0.0).max(axis=0, initial=0.0)
