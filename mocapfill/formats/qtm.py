"""Qualisys Track Manager TSV export of 3D data:

    NO_OF_FRAMES	5520
    NO_OF_CAMERAS	8
    NO_OF_MARKERS	62
    FREQUENCY	120
    ...
    MARKER_NAMES	Head_FL	Head_FR ...
    TRAJECTORY_TYPES	Measured	Measured ...      (newer versions)
    Frame	Time	Head_FL X	Head_FL Y	Head_FL Z ...   (newer versions: a column header)
    1	0.00000	-208.930	-798.771	1467.979 ...

Keyword lines (an upper-case keyword, then tab-separated values) until the first data row or the
column header; MARKER_NAMES names the markers, FREQUENCY gives the rate, positions are in mm.
Data rows hold 3 cells per marker, after `Frame` and `Time` when the column header says so (or,
without one, when the rows are two cells wider than the markers need). Missing: an empty cell,
`NaN`, or a marker at exactly (0, 0, 0) (QTM's writing of an unseen marker). The frames are the
rows there are, whatever NO_OF_FRAMES says (`info` notes it); so are the markers, named by
MARKER_NAMES, whatever NO_OF_MARKERS says.

Writing keeps every byte of the header and of the observed cells and replaces only the cells
that changed (the gaps); a value `mask` removes becomes an empty cell.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..recording import Recording
from ._tokens import (delimited_table, encode_cells, header_count_notes, line_cells, starts_with, text_lines,
                      text_source, unique_labels)

SIGNATURE = "NO_OF_FRAMES"
MAX_COLUMNS = 100_000
_KEYWORD = re.compile(r"^[A-Z][A-Z0-9_]*$")


def looks_like(path: Path) -> bool:
    """Whether the file's first line is a QTM TSV's NO_OF_FRAMES line."""
    return starts_with(path, SIGNATURE)


def read(path: Path, rate=None) -> Recording:
    lines = text_lines(path, "a QTM TSV export")
    header, i = {}, 0
    while i < len(lines):
        cells = line_cells(lines[i])
        if not lines[i].strip():
            i += 1
            continue
        if not _KEYWORD.match(cells[0].strip()):
            break
        if len(cells) >= MAX_COLUMNS:
            raise InputError(path, f"line {i + 1} has more than {MAX_COLUMNS} cells; no QTM export does")
        header[cells[0].strip()] = [c.strip() for c in cells[1:]]
        i += 1
    if SIGNATURE not in header:
        raise InputError(path, "is not a QTM TSV export: it needs the NO_OF_FRAMES keyword line")
    names = [n for n in header.get("MARKER_NAMES", []) if n != ""]
    if not names:
        raise InputError(path, "looks like a QTM TSV export but has no MARKER_NAMES line: no 3D data to read")
    leading = 0
    if i < len(lines) and line_cells(lines[i])[0].strip().lower() == "frame":
        column_header = [c.strip() for c in line_cells(lines[i])]
        leading = 2 if len(column_header) > 1 and column_header[1].lower() == "time" else 1
        i += 1
    rows_at = [k for k in range(i, len(lines)) if lines[k].strip()]
    if not rows_at:
        raise InputError(path, "has a header but no data rows")
    n = len(names)
    if leading == 0 and len(line_cells(lines[rows_at[0]])) >= 3 * n + 2:
        # two cells more than the markers need: Frame and Time without their header, unless they
        # are empty in every row (a line ending in delimiters)
        if any(c.strip() for k in rows_at for c in line_cells(lines[k])[3 * n:3 * n + 2]):
            leading = 2
    width = leading + 3 * n
    raw_cells, numbers = delimited_table(path, lines, rows_at, width, "MARKER_NAMES and the columns before them make",
                                         max_columns=MAX_COLUMNS)
    data = numbers[:, leading:]
    xyz = data.reshape(len(data), n, 3)
    xyz[np.all(xyz == 0.0, axis=2)] = np.nan  # QTM writes an unseen marker as 0, 0, 0
    data = xyz.reshape(len(data), 3 * n)
    notes = header_count_notes([(key, header[key][0] if header.get(key) else None, count)
                                for key, count in (("NO_OF_FRAMES", len(rows_at)), ("NO_OF_MARKERS", n))])
    file_rate = rate
    try:
        stated_rate = float(header.get("FREQUENCY", ["nan"])[0])
        if np.isfinite(stated_rate) and stated_rate > 0:
            file_rate = stated_rate
    except (ValueError, IndexError):
        pass
    source = {"reader": "qtm", "lines": lines, "rows_at": rows_at, "raw_cells": raw_cells, "leading": leading,
              "header_notes": notes}
    return Recording(data, unique_labels(names), file_rate, "mm", "markers", source=source)


def encode(recording: Recording) -> bytes:
    """The file's bytes with only the changed cells replaced."""
    src = text_source(recording, "qtm", "a QTM TSV file")
    return encode_cells(recording, "\t", src["leading"], "")
