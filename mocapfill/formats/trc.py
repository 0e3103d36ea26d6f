"""TRC, OpenSim's marker format (also written by Mokka, Motive, Pose2Sim, Vicon):

    PathFileType  4  (X/Y/Z)  name
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    100.0  100.0  238  41  mm  100.0  1  238
    Frame#  Time  NAME1      NAME2 ...
                  X1  Y1  Z1  X2  Y2  Z2 ...
    (an optional empty line)
    1  0.000  x  y  z  x  y  z ...

Tab-separated; the key and value lines are matched by position after dropping empty cells (some
writers right-align the values with extra tabs). Missing: an empty cell or `NaN` in any case; a
row with fewer cells than the header names, or numbers past them, is refused. The marker count is what the name and X1/Y1/Z1 lines hold,
never the header's NumMarkers, and the frames are the rows there are, whatever NumFrames says
(`info` notes a header that disagrees). The rate is DataRate, the units Units.

Writing keeps every byte of the header and of the observed cells and replaces only the cells that
changed (the gaps).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..recording import Recording
from ._tokens import parse_cells
from .csv import format_number

MAX_COLUMNS = 100_000
SIGNATURE = "PathFileType"


def looks_like_trc(path: Path) -> bool:
    """Whether the file's first line is a TRC's PathFileType line."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(64)
    except OSError:
        return False
    return head.lstrip(b"\xef\xbb\xbf").startswith(SIGNATURE.encode())


def _cells(line: str) -> list[str]:
    return line.rstrip("\r\n").split("\t")


def read(path: Path, rate=None) -> Recording:
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(path, f"is not UTF-8 text (byte {exc.start})") from None
    if "\x00" in text:
        raise InputError(path, "contains NUL bytes: a binary file, not TRC")
    lines = text.splitlines(keepends=True)
    if len(lines) < 5 or not lines[0].startswith(SIGNATURE):
        raise InputError(path, "is not a TRC file: it needs the PathFileType line, the header keys and values, "
                               "the marker names and the X1/Y1/Z1 line")
    keys = [c.strip() for c in lines[1].split() if c.strip()]
    values = [c.strip() for c in lines[2].split() if c.strip()]
    header = dict(zip(keys, values))
    names_row, axes_row = _cells(lines[3]), _cells(lines[4])
    if len(names_row) >= MAX_COLUMNS or len(axes_row) >= MAX_COLUMNS:
        raise InputError(path, f"has more than {MAX_COLUMNS} columns; no motion-capture export does")
    if [c.strip().lower() for c in names_row[:2]] != ["frame#", "time"]:
        raise InputError(path, f"line 4 should start with Frame# and Time, not {names_row[:2]!r}")
    axes = [c.strip() for c in axes_row[2:]]
    while axes and axes[-1] == "":
        axes.pop()
    if len(axes) % 3 or not axes:
        raise InputError(path, f"line 5 names {len(axes)} coordinate columns, not a whole number of markers")
    n = len(axes) // 3
    expected = [f"{a}{m + 1}" for m in range(n) for a in "XYZ"]
    if [a.upper() for a in axes] != expected:
        bad = next(k for k, (a, b) in enumerate(zip(axes, expected)) if a.upper() != b)
        raise InputError(path, f"line 5, column {bad + 3}: {axes[bad]!r} where {expected[bad]!r} belongs")
    labels = []
    for m in range(n):
        cell = 2 + 3 * m
        name = names_row[cell].strip() if cell < len(names_row) else ""
        labels.append(name or f"M{m + 1:03d}")
    seen = {}
    for m, label in enumerate(labels):
        if label in seen:
            labels[m] = f"{label}.{m + 1}"
        seen[label] = m
    first = 5
    while first < len(lines) and not lines[first].strip():
        first += 1
    rows_at = [i for i in range(first, len(lines)) if lines[i].strip()]
    if not rows_at:
        raise InputError(path, "has a header but no data rows")
    width = 2 + 3 * n
    raw_cells, cells = [], []
    for i in rows_at:
        row = _cells(lines[i])
        # a row that stops early is refused like one with numbers too many: a file cut in the
        # middle of a row must not read as markers gone missing (padding past the width is fine)
        if len(row) < width or any(c.strip() for c in row[width:]):
            raise InputError(path, f"line {i + 1} has {len(row)} cells where the header names {width}")
        raw_cells.append(row)
        cells.append([c.strip() for c in row[:width]])
    numbers, bad = parse_cells(cells)
    if bad is not None:
        r, c = bad
        raise InputError(path, f"line {rows_at[r] + 1}, column {c + 1}: {cells[r][c][:40]!r} is not a number")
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
    units = header.get("Units", "mm") or "mm"
    source = {"lines": lines, "rows_at": rows_at, "raw_cells": raw_cells, "header_notes": notes}
    return Recording(data, labels, file_rate, units, "markers", source=source)


def encode(recording: Recording) -> bytes:
    """The file's bytes with only the changed cells replaced."""
    src = recording.source
    if not isinstance(src, dict) or "raw_cells" not in src or "header_notes" not in src:
        raise InputError(recording.path, "a TRC file can only be written from a recording read from TRC")
    new, old = recording.values, recording.original
    changed = ~(np.isnan(new) & np.isnan(old)) & ~(new == old)
    rows = {}
    for r, c in zip(*np.nonzero(changed)):
        row = rows.setdefault(r, list(src["raw_cells"][r]))
        row[2 + c] = "" if np.isnan(new[r, c]) else format_number(new[r, c])
    lines = list(src["lines"])
    for r, row in rows.items():
        i = src["rows_at"][r]
        ending = lines[i][len(lines[i].rstrip("\r\n")):]
        lines[i] = "\t".join(row) + ending
    return "".join(lines).encode("utf-8")
