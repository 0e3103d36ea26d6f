"""CSV: one row per frame, three columns (X, Y, Z) per marker, with or without a header.

- Header: `LABEL_X, LABEL_Y, LABEL_Z, ...` (also `LABEL X`, `LABEL:X`, `LABEL.X`); without a header
  markers are numbered M001, M002, ...
- Missing: an empty cell, `NaN` or `nan` (any case). Anything else that is not a number is an error.
- An optional leading time or frame column (named time/frame/t/sample in a header, or, without a
  header, a first column that is strictly increasing when the other columns come in threes) is
  recognised and kept; a time column in seconds gives the rate.
- Delimiter: comma, semicolon or tab, whichever the first line uses.

Writing keeps every line, header and token as read and replaces only the cells that changed, so
observed values stay byte-identical.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..recording import Recording
from ._tokens import MISSING_TOKENS, encode_cells, parse_cells, text_lines, text_source, unique_labels

_AXIS = re.compile(r"^(.*?)[\s_:.\-]*([XYZxyz])$")
_LEADING = re.compile(r"^\s*(#?\s*frames?#?|time|t|sample|samples|sub\s*frame|timestamp|seconds?|time\s*\(s\))\s*$",
                      re.IGNORECASE)
_MISSING = MISSING_TOKENS
MAX_COLUMNS = 100_000  # 33,333 markers


def _is_number(token: str) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return token.strip().lower() in _MISSING


def _split(line: str, delimiter: str) -> list[str]:
    body = line.rstrip("\r\n")
    return [cell.strip() for cell in body.split(delimiter)]


def read(path: Path, rate=None) -> Recording:
    lines = text_lines(path, "CSV")
    content = [i for i, line in enumerate(lines) if line.strip()]
    if not content:
        raise InputError(path, "holds no rows")
    first = lines[content[0]]
    delimiter = max([",", ";", "\t"], key=first.count)
    if first.count(delimiter) == 0:
        delimiter = ","
    if first.count(delimiter) >= MAX_COLUMNS:
        raise InputError(path, f"has {first.count(delimiter) + 1} columns; more than {MAX_COLUMNS} "
                               f"is no motion-capture export")
    header_tokens = None
    rows_at = content
    if not all(_is_number(tok) for tok in _split(first, delimiter)):
        header_tokens = _split(first, delimiter)
        rows_at = content[1:]
    if not rows_at:
        raise InputError(path, "has a header but no data rows")
    width = len(_split(lines[rows_at[0]], delimiter))
    cells, raw_cells = [], []
    for i in rows_at:
        raw_cells.append(lines[i].rstrip("\r\n").split(delimiter))
        row = [cell.strip() for cell in raw_cells[-1]]
        if len(row) != width:
            raise InputError(path, f"line {i + 1} has {len(row)} cells where the first data row has {width}")
        cells.append(row)
    if header_tokens is not None and len(header_tokens) != width:
        raise InputError(path, f"the header has {len(header_tokens)} columns but the rows have {width}")
    if _trailing_delimiter(header_tokens, cells):
        # every line ends with the delimiter: an empty last column, not data (the writer keeps it)
        width -= 1
        cells = [row[:-1] for row in cells]
        header_tokens = header_tokens[:-1] if header_tokens is not None else None

    leading = 0
    if header_tokens is not None:
        while leading < min(2, width) and _LEADING.match(header_tokens[leading]):
            leading += 1
    numbers, bad = parse_cells(cells)
    if bad is not None:
        r, c = bad
        raise InputError(path, f"line {rows_at[r] + 1}, column {c + 1}: {cells[r][c][:40]!r} is not a number")
    if header_tokens is None and width % 3 == 1 and numbers.shape[0] > 1:
        col = numbers[:, 0]
        if np.all(np.isfinite(col)) and np.all(np.diff(col) > 0):
            leading = 1
    if (width - leading) % 3 != 0 or width - leading == 0:
        raise InputError(path, f"{width - leading} data columns is not a whole number of markers (X, Y, Z each)")
    data = numbers[:, leading:]
    n_markers = data.shape[1] // 3
    labels = _labels(header_tokens[leading:] if header_tokens else None, n_markers, path, leading + 1)

    file_rate = None
    if leading:
        lead = numbers[:, :leading]
        names = [t.lower() for t in header_tokens[:leading]] if header_tokens else ["?"]
        for j, name in enumerate(names):
            col = lead[:, j]
            steps = np.diff(col[np.isfinite(col)])
            is_time = "time" in name or name in ("t", "seconds", "second", "timestamp") or (
                name == "?" and steps.size and not np.allclose(col, np.round(col)))
            if is_time and steps.size and np.median(steps) > 0:
                file_rate = float(1.0 / np.median(steps))
    use_rate = file_rate if file_rate is not None else rate
    source = {"reader": "csv", "lines": lines, "rows_at": rows_at, "delimiter": delimiter, "raw_cells": raw_cells,
              "leading": leading, "has_header": header_tokens is not None}
    return Recording(data, labels, use_rate, None, "markers", source=source)  # units: formats.read


def _trailing_delimiter(header: list[str] | None, cells: list[list[str]]) -> bool:
    """Whether every line ends with one delimiter too many. With a header, its last cell is empty;
    without one, the rows end in empty columns whose count is 1 more than a multiple of 3 (three
    empty columns are a marker never seen, one more is the trailing delimiter)."""
    if len(cells[0]) < 2:
        return False
    if header is not None:
        return header[-1] == "" and all(row[-1] == "" for row in cells)
    empty = 0
    while empty < len(cells[0]) and all(row[-1 - empty] == "" for row in cells):
        empty += 1
    return empty % 3 == 1


_AXIS_FIRST = re.compile(r"^([XYZxyz])[\s_:.\-]*(.+)$")


def _triplet_name(triplet: list[str]) -> str | None:
    """The marker named by three header cells, or None when they are not one marker's X, Y, Z:
    `NAME_X NAME_Y NAME_Z` (also `NAME X`, `NAME:X`, `NAME.X`, `NAMEX`), `X_NAME Y_NAME Z_NAME`,
    `NAME` followed by two empty cells, or `NAME` three times."""
    if triplet[0] and triplet[1:] == ["", ""] or triplet[0] and triplet.count(triplet[0]) == 3:
        return triplet[0]
    for pattern, stem_group, axis_group in ((_AXIS, 1, 2), (_AXIS_FIRST, 2, 1)):
        found = [pattern.match(tok) for tok in triplet]
        if all(found):
            stems = {f.group(stem_group).strip() for f in found}
            axes = "".join(f.group(axis_group).upper() for f in found)
            if len(stems) == 1 and axes == "XYZ" and stems != {""}:
                return stems.pop()
    return None


def _labels(header: list[str] | None, n_markers: int, path=None, first_column: int = 1) -> list[str]:
    if header is None:
        return [f"M{m + 1:03d}" for m in range(n_markers)]
    labels = []
    for m in range(n_markers):
        triplet = header[3 * m: 3 * m + 3]
        name = _triplet_name(triplet)
        if name is None:  # guessing which columns belong together would misread the data
            a = first_column + 3 * m
            raise InputError(path, f"header columns {a}-{a + 2} ({', '.join(repr(t) for t in triplet)}) are not "
                                   f"one marker's X, Y and Z")
        labels.append(name)
    return unique_labels(labels)  # duplicate names would make markers indistinguishable


def encode(recording: Recording) -> bytes:
    """The file's bytes with only the changed cells replaced."""
    src = text_source(recording, "csv", "a CSV file")
    return encode_cells(recording, src["delimiter"], src["leading"], "NaN")
