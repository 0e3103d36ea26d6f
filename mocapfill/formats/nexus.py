"""Vicon Nexus CSV exports: one or more blocks, each

    Trajectories                       (the block: Devices, Joints, Model Outputs, Segments, ...)
    100                                (its rate, Hz)
    ,,Subject:LASI,,,Subject:RASI,,,   (names, on the first of each marker's three columns)
    Frame,Sub Frame,X,Y,Z,X,Y,Z,...
    ,,mm,mm,mm,mm,mm,mm,...            (units)
    1,0,44.16,-276.86,675.70,...
    (an empty line ends the block)

Only the Trajectories block holds markers; the other blocks (model outputs, devices, joints,
segments) are kept byte for byte and never filled. Missing: an empty cell or `NaN`. Lines may be
padded with delimiters to the widest block's width (padding past a row's cells is ignored).
Units from the units row (mm, m, ...). The legacy Vicon ASCII layout (`TRAJECTORIES`, `100,Hz`,
`Field #`) is not read yet: it is refused with a message saying so.

Writing keeps every byte of every other block and of the observed cells and replaces only the
trajectory cells that changed (the gaps); a value `mask` removes becomes an empty cell.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..recording import Recording
from ._tokens import delimited_table, encode_cells, line_cells, text_lines, text_source, trimmed, unique_labels

BLOCKS = ("Trajectories", "Devices", "Joints", "Model Outputs", "Segments")
MAX_COLUMNS = 100_000


def looks_like(path: Path) -> bool:
    """Whether the file's first line names a Nexus CSV block (Trajectories, Devices, ...), or one
    of its first lines is the legacy Vicon ASCII export's TRAJECTORIES."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(4096).lstrip(b"\xef\xbb\xbf").decode("utf-8", "replace")
    except OSError:
        return False
    firsts = [line.split(",")[0].strip() for line in head.splitlines()[:12]]
    return bool(firsts) and (firsts[0] in BLOCKS or "TRAJECTORIES" in firsts)


def read(path: Path, rate=None) -> Recording:
    lines = text_lines(path, "a Vicon Nexus CSV export")
    firsts = [line_cells(line, ",")[0].strip() for line in lines]
    if "TRAJECTORIES" in firsts[:12] and "Trajectories" not in firsts:
        raise InputError(path, "looks like a legacy Vicon ASCII export (TRAJECTORIES, Field #): this layout is "
                               "not read yet; export CSV from Nexus, or C3D")
    blocks = [name for name in firsts if name in BLOCKS]
    if "Trajectories" not in firsts:
        raise InputError(path, "looks like a Vicon Nexus CSV export, but has no Trajectories block: it holds "
                               f"{' and '.join(dict.fromkeys(blocks))} only, nothing that is a marker")
    at = firsts.index("Trajectories")
    if at + 4 >= len(lines):
        raise InputError(path, "the Trajectories block ends before its rate, names, X/Y/Z and first data rows")
    stated_rate = line_cells(lines[at + 1], ",")[0]
    try:
        block_rate = float(stated_rate)
    except ValueError:
        raise InputError(path, f"line {at + 2}: the Trajectories block's rate {stated_rate[:20]!r} "
                               f"is not a number") from None
    names_row, axes_row = line_cells(lines[at + 2], ","), line_cells(lines[at + 3], ",")
    if max(len(names_row), len(axes_row)) >= MAX_COLUMNS:
        raise InputError(path, f"has more than {MAX_COLUMNS} columns; no Nexus export does")
    axes = trimmed(axes_row)
    if [a.lower() for a in axes[:2]] != ["frame", "sub frame"]:
        raise InputError(path, f"line {at + 4} should start with Frame and Sub Frame, not {axes[:2]!r}")
    coordinates = axes[2:]
    if not coordinates or len(coordinates) % 3 or any(coordinates[k:k + 3] != ["X", "Y", "Z"]
                                                      for k in range(0, len(coordinates), 3)):
        raise InputError(path, f"line {at + 4}: the Trajectories columns are not X, Y, Z for each marker")
    n = len(coordinates) // 3
    width = 2 + 3 * n
    labels = []
    for m in range(n):
        cell = 2 + 3 * m
        labels.append((names_row[cell].strip() if cell < len(names_row) else "") or f"M{m + 1:03d}")
        if any(c.strip() for c in names_row[cell + 1:cell + 3]):
            raise InputError(path, f"line {at + 3}, column {cell + 2}: a name where only the first of a marker's "
                                   f"X, Y, Z columns holds one")
    labels = unique_labels(labels)
    first = at + 4
    units = "mm"
    unit_cells = [c.strip() for c in line_cells(lines[first], ",")]
    if first < len(lines) and not unit_cells[0] and any(unit_cells[2:width]) and \
            not any(_number(c) for c in unit_cells[2:width]):
        found = {c for c in unit_cells[2:width] if c}
        if len(found) > 1:
            raise InputError(path, f"line {first + 1}: the trajectories mix units ({', '.join(sorted(found))})")
        units = found.pop()
        first += 1
    rows_at = []
    for k in range(first, len(lines)):
        if not lines[k].strip().strip(",").strip() or line_cells(lines[k], ",")[0].strip() in BLOCKS:
            break  # an empty line (or the next block) ends the block
        rows_at.append(k)
    if not rows_at:
        raise InputError(path, "the Trajectories block has no data rows")
    raw_cells, numbers = delimited_table(path, lines, rows_at, width, "the Trajectories block names", ",",
                                         MAX_COLUMNS)
    others = [name for name in dict.fromkeys(blocks) if name != "Trajectories"]
    source = {"reader": "nexus", "lines": lines, "rows_at": rows_at, "raw_cells": raw_cells, "other_blocks": others}
    file_rate = block_rate if np.isfinite(block_rate) and block_rate > 0 else rate
    return Recording(numbers[:, 2:], labels, file_rate, units, "markers", source=source)


def _number(cell: str) -> bool:
    try:
        float(cell)
        return True
    except ValueError:
        return False


def encode(recording: Recording) -> bytes:
    """The file's bytes with only the changed trajectory cells replaced."""
    text_source(recording, "nexus", "a Nexus CSV file")
    return encode_cells(recording, ",", 2, "")
