"""TRC, OpenSim's marker format (also written by Mokka, Motive, Pose2Sim, Vicon):

    PathFileType  4  (X/Y/Z)  name
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    100.0  100.0  238  41  mm  100.0  1  238
    Frame#  Time  NAME1      NAME2 ...
                  X1  Y1  Z1  X2  Y2  Z2 ...
    (an optional empty line)
    1  0.000  x  y  z  x  y  z ...

Tab-separated; the key and value lines are matched by position after dropping empty cells (some
writers right-align the values with extra tabs). Missing: an empty cell or `NaN` in any case; a row
with fewer cells than the header names, or numbers past them, is refused. The marker count is what
the name and X1/Y1/Z1 lines hold, never the header's NumMarkers, and the frames are the rows there
are, whatever NumFrames says (`info` notes a header that disagrees). The rate is DataRate, the units
Units.

Writing keeps every byte of the header and of the observed cells and replaces only the cells that
changed (the gaps).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..recording import Recording
from ._tokens import delimited_table, encode_cells, line_cells, starts_with, text_lines, text_source, trimmed, unique_labels

MAX_COLUMNS = 100_000
SIGNATURE = "PathFileType"


def looks_like(path: Path) -> bool:
    """Whether the file's first line is a TRC's PathFileType line."""
    return starts_with(path, SIGNATURE)


def read(path: Path, rate=None) -> Recording:
    lines = text_lines(path, "TRC")
    if len(lines) < 5 or not lines[0].startswith(SIGNATURE):
        raise InputError(path, "is not a TRC file: it needs the PathFileType line, the header keys and values, "
                               "the marker names and the X1/Y1/Z1 line")
    keys = [c.strip() for c in lines[1].split() if c.strip()]
    values = [c.strip() for c in lines[2].split() if c.strip()]
    header = dict(zip(keys, values))
    names_row, axes_row = line_cells(lines[3]), line_cells(lines[4])
    if len(names_row) >= MAX_COLUMNS or len(axes_row) >= MAX_COLUMNS:
        raise InputError(path, f"has more than {MAX_COLUMNS} columns; no motion-capture export does")
    if [c.strip().lower() for c in names_row[:2]] != ["frame#", "time"]:
        raise InputError(path, f"line 4 should start with Frame# and Time, not {names_row[:2]!r}")
    axes = trimmed(axes_row[2:])
    if len(axes) % 3 or not axes:
        raise InputError(path, f"line 5 names {len(axes)} coordinate columns, not a whole number of markers")
    n = len(axes) // 3
    expected = [f"{a}{m + 1}" for m in range(n) for a in "XYZ"]
    if [a.upper() for a in axes] != expected:
        bad = next(k for k, (a, b) in enumerate(zip(axes, expected)) if a.upper() != b)
        raise InputError(path, f"line 5, column {bad + 3}: {axes[bad]!r} where {expected[bad]!r} belongs")
    labels = unique_labels([(names_row[2 + 3 * m].strip() if 2 + 3 * m < len(names_row) else "") or f"M{m + 1:03d}"
                            for m in range(n)])
    first = 5
    while first < len(lines) and not lines[first].strip():
        first += 1
    rows_at = [i for i in range(first, len(lines)) if lines[i].strip()]
    if not rows_at:
        raise InputError(path, "has a header but no data rows")
    width = 2 + 3 * n
    raw_cells, numbers = delimited_table(path, lines, rows_at, width, "the header names")
    data = numbers[:, 2:]
    notes = []
    try:
        if "NumFrames" in header and int(float(header["NumFrames"])) != len(rows_at):
            notes.append(f"the header says NumFrames {header['NumFrames']}; the file holds {len(rows_at)} rows")
        if "NumMarkers" in header and int(float(header["NumMarkers"])) != n:
            notes.append(f"the header says NumMarkers {header['NumMarkers']}; the file names {n}")
    except ValueError:
        notes.append("the header's NumFrames or NumMarkers is not a number")
    file_rate = None
    try:
        file_rate = float(header.get("DataRate", "nan"))
    except ValueError:
        pass
    if file_rate is None or not np.isfinite(file_rate) or file_rate <= 0:
        time = numbers[:, 1]
        steps = np.diff(time[np.isfinite(time)])
        file_rate = float(1.0 / np.median(steps)) if steps.size and np.median(steps) > 0 else rate
    units = header.get("Units") or None  # not stated: formats.read takes --units, else mm
    source = {"reader": "trc", "lines": lines, "rows_at": rows_at, "raw_cells": raw_cells, "header_notes": notes}
    return Recording(data, labels, file_rate, units, "markers", source=source)


def encode(recording: Recording) -> bytes:
    """The file's bytes with only the changed cells replaced."""
    text_source(recording, "trc", "a TRC file")
    return encode_cells(recording, "\t", 2, "")
