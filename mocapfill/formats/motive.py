"""OptiTrack Motive CSV exports (format versions 1.2x):

    Format Version,1.24,Take Name,...,Export Frame Rate,120.000000,...,Length Units,Millimeters,...
    (an empty line)
    ,Type,Rigid Body,...,Marker,Marker,Marker,...      (1.21: no Type/Name/ID labels in column 2)
    ,Name,Glider,...,Glider:Marker 001,...
    ,ID,9373EB...,...,"B5F458...",...
    ,,Rotation,...,Position,Position,Position,...,Marker Quality,...
    Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,...
    0,0.000000,0.000000,...

Markers are the `Position` X, Y, Z columns of every `Marker` (labelled and `Unlabeled:...`) and
`Rigid Body Marker`; they are filled. Rigid-body and bone poses (`Rigid Body`, `Bone`, `Bone
Marker`: Motive's solved positions) and the quality columns (`Error Per Marker`, `Marker
Quality`, `Mean Marker Error`) are kept byte for byte and never filled. Missing: an empty cell or
`NaN`. An untracked rigid body is written as the identity quaternion at 0, 0, 0: that is no pose,
and `info` notes in how many frames each one is untracked. Units from `Length Units`; the rate from
`Export Frame Rate` (else `Capture Frame Rate`).

Writing keeps every byte of the header, of the kept columns and of the observed cells and
replaces only the marker cells that changed (the gaps); a value `mask` removes becomes an empty
cell.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..recording import Recording
from ._tokens import (delimited_table, encode_cells, header_count_notes, line_cells, starts_with, text_lines,
                      text_source, unique_labels)

SIGNATURE = "Format Version,"
MAX_COLUMNS = 100_000
MARKER_TYPES = ("Marker", "Rigid Body Marker")
LENGTH_UNITS = {"millimeters": "mm", "centimeters": "cm", "meters": "m"}


def looks_like(path: Path) -> bool:
    """Whether the file's first line is a Motive CSV's `Format Version,...` line."""
    return starts_with(path, SIGNATURE)


def read(path: Path, rate=None) -> Recording:
    lines = text_lines(path, "a Motive CSV export")
    first = line_cells(lines[0], ",")
    if len(first) >= MAX_COLUMNS:
        raise InputError(path, f"line 1 has more than {MAX_COLUMNS} cells; no Motive export does")
    header = {first[k].strip(): first[k + 1].strip() for k in range(0, len(first) - 1, 2)}
    axes_at = next((k for k, line in enumerate(lines[:12]) if line_cells(line, ",")[0].strip() == "Frame"), None)
    if axes_at is None or axes_at < 4:
        raise InputError(path, "looks like a Motive CSV export, but has no Type, Name, ID and Frame rows "
                               "before its data")
    axes_row = line_cells(lines[axes_at], ",")
    if len(axes_row) >= MAX_COLUMNS:
        raise InputError(path, f"line {axes_at + 1} has more than {MAX_COLUMNS} cells; no Motive export does")
    width = len(axes_row)
    while width > 2 and not axes_row[width - 1].strip():  # a line ending in delimiters
        width -= 1
    types, names, kinds = (_row(lines[axes_at - k], width) for k in (4, 3, 1))
    axes = [c.strip() for c in axes_row[:width]]
    columns, labels = [], []
    c = 2
    while c < width:
        if types[c] in MARKER_TYPES and kinds[c] == "Position" and axes[c:c + 3] == ["X", "Y", "Z"]:
            if types[c + 1:c + 3] != [types[c]] * 2 or names[c + 1:c + 3] != [names[c]] * 2:
                raise InputError(path, f"line {axes_at + 1}, column {c + 1}: a marker's X, Y, Z columns "
                                       f"do not share one name and type")
            columns += [c, c + 1, c + 2]
            labels.append(names[c] or f"M{len(labels) + 1:03d}")
            c += 3
        else:
            c += 1
    if not columns:
        found = sorted({t for t in types[2:] if t})
        raise InputError(path, "looks like a Motive CSV export, but has no marker positions"
                               + (f": it holds {', '.join(found)} only" if found else ""))
    rows_at = [k for k in range(axes_at + 1, len(lines)) if lines[k].strip().strip(",").strip()]
    if not rows_at:
        raise InputError(path, "has a header but no data rows")
    raw_cells, numbers = delimited_table(path, lines, rows_at, width, "the Frame row names",
                                         delimiter=",", max_columns=MAX_COLUMNS)
    notes = header_count_notes([("Total Exported Frames", header.get("Total Exported Frames"), len(rows_at))])
    notes += _untracked_rigid_bodies(numbers, types, names, kinds, axes)
    units = LENGTH_UNITS.get(header.get("Length Units", "").lower())
    if units is None:
        raise InputError(path, f"its Length Units {header.get('Length Units', '(none)')!r} is not Millimeters, "
                               f"Centimeters or Meters")
    file_rate = rate
    for key in ("Export Frame Rate", "Capture Frame Rate"):
        try:
            stated = float(header.get(key, "nan"))
        except ValueError:
            continue
        if np.isfinite(stated) and stated > 0:
            file_rate = stated
            break
    kept = width - 2 - len(columns)
    if kept:
        notes.append(f"{kept} rigid-body, bone and quality columns are kept as they are, never filled")
    source = {"reader": "motive", "lines": lines, "rows_at": rows_at, "raw_cells": raw_cells,
              "columns": np.array(columns), "header_notes": notes}
    return Recording(numbers[:, columns], unique_labels(labels), file_rate, units, "markers", source=source)


def _row(line: str, width: int) -> list[str]:
    cells = [c.strip().strip('"') for c in line_cells(line, ",")[:width]]
    return cells + [""] * (width - len(cells))


def _untracked_rigid_bodies(numbers, types, names, kinds, axes) -> list[str]:
    """A note per rigid body with frames at the identity quaternion and the origin (Motive's
    writing of an untracked body: missing, not a pose)."""
    notes = []
    for name in dict.fromkeys(n for t, n in zip(types, names) if t == "Rigid Body"):
        cols = [c for c in range(len(types)) if types[c] == "Rigid Body" and names[c] == name]
        rot = [c for c in cols if kinds[c] == "Rotation"]
        pos = [c for c in cols if kinds[c] == "Position"]
        if len(rot) != 4 or len(pos) != 3 or [axes[c] for c in rot] != ["X", "Y", "Z", "W"]:
            continue
        untracked = (np.all(numbers[:, rot[:3] + pos] == 0.0, axis=1) & (np.abs(numbers[:, rot[3]]) == 1.0))
        if untracked.any():
            notes.append(f"rigid body {name} is untracked (identity at the origin) in {int(untracked.sum())} "
                         f"of {len(numbers)} frames; rigid-body poses are kept as they are")
    return notes


def encode(recording: Recording) -> bytes:
    """The file's bytes with only the changed marker cells replaced."""
    src = text_source(recording, "motive", "a Motive CSV file")
    return encode_cells(recording, ",", src["columns"], "")
