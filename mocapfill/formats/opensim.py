"""OpenSim motion and storage files (`.mot`, `.sto`): a header ending in `endheader` (the OpenSim
keys `nRows=`, `nColumns=`, `inDegrees=`, `version=`, or the old SIMM header's `datacolumns`,
`datarows`, `range`), then a tab-separated column-label line starting with `time` and one row per
time sample. Every column but time is a channel (joint coordinates in degrees or radians as
`inDegrees` says, translations, forces): the recording's kind is `channels`, and `local` fills each
with a PCHIP spline. Three consecutive columns `NAME_tx`, `NAME_ty`, `NAME_tz` are one point's
position, in metres (OpenSim's lengths are S.I.): a marker of an IK .mot, or the pelvis origin's
`pelvis_tx/ty/tz`, which is a point as much as a marker is. They are the recording's
`marker_columns`, fitted as markers, apart from the coordinates (pipeline.complete). Duplicate
column names get a suffix (`.2`); the counts are what the file holds (`info` notes an
`nColumns`/`nRows` that disagrees); the rate comes from the time column. Missing: an empty cell or
`NaN`.

Writing keeps every header line and observed cell byte for byte and replaces only the cells that
changed; a value `mask` removes becomes `NaN` (the token OpenSim itself reads as missing).
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..recording import Recording
from ._tokens import (delimited_table, encode_cells, header_count_notes, line_cells, text_lines, text_source, trimmed,
                      unique_labels)

MAX_COLUMNS = 100_000


def read(path: Path, rate=None) -> Recording:
    lines = text_lines(path, "an OpenSim .mot/.sto file")
    end = next((i for i, line in enumerate(lines[:1000]) if line.strip().lower() == "endheader"), None)
    if end is None:
        raise InputError(path, "is not an OpenSim .mot/.sto file: no 'endheader' line in its first 1000 lines")
    header = {}
    for line in lines[:end]:
        key, sep, value = line.strip().partition("=")
        if sep:
            header[key.strip()] = value.strip()
        else:
            parts = line.split()
            if len(parts) >= 2:
                header.setdefault(parts[0], parts[1])
    at = end + 1
    while at < len(lines) and not lines[at].strip():
        at += 1
    if at >= len(lines):
        raise InputError(path, "has a header but no column labels")
    columns = trimmed(line_cells(lines[at]))
    if len(columns) >= MAX_COLUMNS:
        raise InputError(path, f"has more than {MAX_COLUMNS} columns; no OpenSim file does")
    if not columns or columns[0].lower() != "time" or len(columns) < 2:
        raise InputError(path, f"line {at + 1} should be the column labels, starting with time")
    rows_at = [k for k in range(at + 1, len(lines)) if lines[k].strip()]
    if not rows_at:
        raise InputError(path, "has column labels but no rows")
    raw_cells, numbers = delimited_table(path, lines, rows_at, len(columns), "the column labels name",
                                         max_columns=MAX_COLUMNS)
    labels = unique_labels(columns[1:], first=2)
    notes = header_count_notes([(key, header.get(key), count) for key, count in (
        ("nColumns", len(columns)), ("datacolumns", len(columns)), ("nRows", len(rows_at)), ("datarows", len(rows_at)))])
    # the rate over the whole time column: its values are often printed to a few decimals (a
    # 60-Hz .mot steps 0.017, 0.016, ...: one step would say 58.8 Hz)
    time = numbers[:, 0][np.isfinite(numbers[:, 0])]
    span = time[-1] - time[0] if time.size > 1 else 0.0
    file_rate = float((time.size - 1) / span) if span > 0 and np.all(np.diff(time) > 0) else rate
    degrees = header.get("inDegrees", "yes").lower()
    units = "deg" if degrees == "yes" else "rad" if degrees == "no" else ""
    points = marker_triples(labels)
    joints = list(labels)
    for name, xyz in points.items():
        for c in xyz:
            joints[c] = name
    source = {"reader": "opensim", "lines": lines, "rows_at": rows_at, "raw_cells": raw_cells, "header_notes": notes}
    return Recording(numbers[:, 1:], labels, file_rate, units, "channels", source=source, joint_of_channel=joints,
                     marker_columns=points or None, marker_units="m")


_TRANSLATION = re.compile(r"^(.+)_t([xyz])$")


def marker_triples(labels: list[str]) -> dict[str, tuple[int, int, int]]:
    """Each point whose position is three consecutive columns NAME_tx, NAME_ty, NAME_tz, by name
    (a name seen twice keeps its first triple; the second stays three channels)."""
    out: dict[str, tuple[int, int, int]] = {}
    for c in range(len(labels) - 2):
        found = [_TRANSLATION.match(labels[c + k]) for k in range(3)]
        if all(found) and [f.group(2) for f in found] == ["x", "y", "z"] \
                and len({f.group(1) for f in found}) == 1 and found[0].group(1) not in out:
            out[found[0].group(1)] = (c, c + 1, c + 2)
    return out


def encode(recording: Recording) -> bytes:
    """The file's bytes with only the changed cells replaced."""
    text_source(recording, "opensim", "an OpenSim file")
    return encode_cells(recording, "\t", 1, "NaN")
