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
Units from the units row (mm, m, ...).

The legacy Vicon ASCII export (Workstation, early Nexus) holds one block:

    TRAJECTORIES                       (after a few header lines: Title, Date:, ...)
    100,Hz
    ,LFHD,,,RFHD,,,...,LHipAngles,,,   (names, without subject prefix)
    Field #,X,Y,Z,X,Y,Z,...
    1,174.57,324.51,1728.94,...

and mixes markers, virtual points (a segment's origin and axis points, joint centres) and model
outputs (angles, moments, powers, forces) in it; only the markers are filled, told apart by name
(_points.py). No units row: mm.

Writing keeps every byte of every other block and of the observed cells and replaces only the
trajectory cells that changed (the gaps); a value `mask` removes becomes an empty cell.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..recording import Recording
from ._points import is_model_output, is_virtual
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
        return _read_legacy(path, lines, firsts.index("TRAJECTORIES"), rate)
    blocks = [name for name in firsts if name in BLOCKS]
    if "Trajectories" not in firsts:
        raise InputError(path, "looks like a Vicon Nexus CSV export, but has no Trajectories block: it holds "
                               f"{' and '.join(dict.fromkeys(blocks))} only, nothing that is a marker")
    at = firsts.index("Trajectories")
    block_rate, labels = _block_header(path, lines, at, "Trajectories", ["Frame", "Sub Frame"])
    n = len(labels)
    width = 2 + 3 * n
    labels = unique_labels(labels)
    first = at + 4
    units = None  # without a units row: formats.read takes --units, else mm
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


def _block_header(path: Path, lines: list[str], at: int, block: str, leading: list[str]):
    """The rate and point names of the block whose name line is `at` (rate line, names on the
    first of each point's three columns, then `leading` columns and X, Y, Z per point)."""
    if at + 4 >= len(lines):
        raise InputError(path, f"the {block} block ends before its rate, names, X/Y/Z and first data rows")
    stated_rate = line_cells(lines[at + 1], ",")[0].strip()
    try:
        block_rate = float(stated_rate)
    except ValueError:
        raise InputError(path, f"line {at + 2}: the {block} block's rate {stated_rate[:20]!r} "
                               f"is not a number") from None
    names_row, axes_row = line_cells(lines[at + 2], ","), line_cells(lines[at + 3], ",")
    if max(len(names_row), len(axes_row)) >= MAX_COLUMNS:
        raise InputError(path, f"has more than {MAX_COLUMNS} columns; no Vicon export does")
    axes = trimmed(axes_row)
    lead = len(leading)
    if [a.lower() for a in axes[:lead]] != [a.lower() for a in leading]:
        raise InputError(path, f"line {at + 4} should start with {' and '.join(leading)}, not {axes[:lead]!r}")
    coordinates = axes[lead:]
    if not coordinates or len(coordinates) % 3 or any(coordinates[k:k + 3] != ["X", "Y", "Z"]
                                                      for k in range(0, len(coordinates), 3)):
        raise InputError(path, f"line {at + 4}: the {block} columns are not X, Y, Z for each point")
    names = []
    for m in range(len(coordinates) // 3):
        cell = lead + 3 * m
        names.append((names_row[cell].strip() if cell < len(names_row) else "") or f"M{m + 1:03d}")
        if any(c.strip() for c in names_row[cell + 1:cell + 3]):
            raise InputError(path, f"line {at + 3}, column {cell + 2}: a name where only the first of a point's "
                                   f"X, Y, Z columns holds one")
    return block_rate, names


def _read_legacy(path: Path, lines: list[str], at: int, rate) -> Recording:
    """The legacy Vicon ASCII export's TRAJECTORIES block (see the module's docstring)."""
    block_rate, names = _block_header(path, lines, at, "TRAJECTORIES", ["Field #"])
    n = len(names)
    present = set(names)
    kinds = ["model output" if is_model_output(x) else "virtual" if is_virtual(x, present) else "marker"
             for x in names]
    markers = [m for m, k in enumerate(kinds) if k == "marker"]
    if not markers:
        raise InputError(path, "looks like a legacy Vicon ASCII export, but its TRAJECTORIES block holds model "
                               "outputs and virtual points only, nothing that is a marker")
    rows_at = []
    for k in range(at + 4, len(lines)):
        if not lines[k].strip().strip(",").strip():
            break  # an empty line ends the block
        rows_at.append(k)
    if not rows_at:
        raise InputError(path, "the TRAJECTORIES block has no data rows")
    width = 1 + 3 * n
    raw_cells, numbers = delimited_table(path, lines, rows_at, width, "the TRAJECTORIES block names", ",",
                                         MAX_COLUMNS)
    columns = np.array([1 + 3 * m + a for m in markers for a in range(3)])
    source = {"reader": "nexus", "lines": lines, "rows_at": rows_at, "raw_cells": raw_cells, "columns": columns,
              "other_blocks": [], "model_outputs": kinds.count("model output"),
              "virtual_points": kinds.count("virtual")}
    file_rate = block_rate if np.isfinite(block_rate) and block_rate > 0 else rate
    return Recording(numbers[:, columns], unique_labels([names[m] for m in markers]), file_rate, "mm", "markers",
                     source=source)


def _number(cell: str) -> bool:
    try:
        float(cell)
        return True
    except ValueError:
        return False


def encode(recording: Recording) -> bytes:
    """The file's bytes with only the changed trajectory cells replaced."""
    src = text_source(recording, "nexus", "a Nexus CSV file")
    return encode_cells(recording, ",", src.get("columns", 2), "")
