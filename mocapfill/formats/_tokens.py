"""Text-table machinery shared by the CSV, TRC, QTM, Nexus, OpenSim and BVH readers and writers: cells to numbers
without numpy string arrays (whose fixed width would turn one long garbage cell into a huge
allocation), the file's lines, and the write-back that replaces only the changed cells."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError

MISSING_TOKENS = frozenset({"", "nan"})


def parse_cells(rows: list[list[str]]) -> tuple[np.ndarray, tuple[int, int] | None]:
    """[rows, cols] float64 with NaN for missing tokens (empty, nan in any case) and for inf;
    the (row, col) of the first cell that is not a number, or None."""
    n_rows = len(rows)
    n_cols = len(rows[0]) if rows else 0
    out = np.empty((n_rows, n_cols))
    for r, row in enumerate(rows):
        try:
            out[r] = [float(c) if c.lower() not in MISSING_TOKENS else np.nan for c in row]
        except ValueError:
            for c, cell in enumerate(row):
                if cell.lower() in MISSING_TOKENS:
                    continue
                try:
                    float(cell)
                except ValueError:
                    return out, (r, c)
    out[~np.isfinite(out)] = np.nan
    return out, None


def line_cells(line: str, delimiter: str = "\t") -> list[str]:
    """A delimited line's cells as written (its line ending dropped)."""
    return line.rstrip("\r\n").split(delimiter)


def trimmed(cells: list[str]) -> list[str]:
    """Cells stripped of spaces, without the empty ones a line's padding leaves at its end."""
    out = [c.strip() for c in cells]
    while out and out[-1] == "":
        out.pop()
    return out


def unique_labels(labels: list[str], first: int = 1) -> list[str]:
    """Labels with each repeat renamed `label.N` (N: its position plus `first`), so that no two
    columns or markers share a name."""
    out, seen = list(labels), set()
    for k, label in enumerate(labels):
        if label in seen:
            out[k] = f"{label}.{k + first}"
        seen.add(label)
    return out


def header_count_notes(stated: list[tuple[str, str | None, int]]) -> list[str]:
    """Notes for the header counts (key, value as written or None, count the file holds) that
    disagree with the file, or are not numbers: the file is read as it is, the header is noted."""
    notes = []
    for key, value, count in stated:
        if not value:
            continue
        try:
            if int(float(value)) != count:
                notes.append(f"the header says {key} {value}; the file holds {count}")
        except ValueError:
            notes.append(f"the header's {key} {value!r} is not a number")
    return notes


def text_source(recording, reader: str, what: str) -> dict:
    """The source of a recording read by the text reader `reader`; one InputError otherwise (a
    file can only be written back from the tokens it was read from)."""
    src = recording.source
    if not isinstance(src, dict) or src.get("reader") != reader:
        raise InputError(recording.path, f"{what} can only be written from a recording read from one")
    return src


def delimited_table(path: Path, lines: list[str], rows_at: list[int], width: int, expected: str,
                    delimiter: str = "\t", max_columns: int = 100_000):
    """The data rows at `rows_at`: their cells as written, and [rows, width] numbers (NaN where
    missing). A row with fewer cells than `width`, or anything but padding past it, is refused,
    as is a cell that is not a number: a file cut in the middle of a row must not read as
    markers gone missing. `expected` says where the width comes from, for the message."""
    raw_cells, cells = [], []
    for i in rows_at:
        row = line_cells(lines[i], delimiter)
        if len(row) > max_columns:
            raise InputError(path, f"line {i + 1} has more than {max_columns} cells")
        if len(row) < width or any(c.strip() for c in row[width:]):
            raise InputError(path, f"line {i + 1} has {len(row)} cells where {expected} {width}")
        raw_cells.append(row)
        cells.append([c.strip() for c in row[:width]])
    numbers, bad = parse_cells(cells)
    if bad is not None:
        r, c = bad
        raise InputError(path, f"line {rows_at[r] + 1}, column {c + 1}: {cells[r][c][:40]!r} is not a number")
    return raw_cells, numbers


def starts_with(path: Path, signature: str) -> bool:
    """Whether the file's first bytes (after a UTF-8 BOM) are `signature`."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(len(signature) + 3)
    except OSError:
        return False
    return head.lstrip(b"\xef\xbb\xbf").startswith(signature.encode())


def text_lines(path: Path, what: str, latin1: bool = False) -> list[str]:
    """The file's lines with their endings, as UTF-8 text (with `latin1`, Latin-1 where it is not
    UTF-8: byte for byte, so encode("latin-1") gives the file back); one InputError otherwise."""
    return text_lines_encoded(path, what, latin1)[0]


def text_lines_encoded(path: Path, what: str, latin1: bool = False) -> tuple[list[str], str]:
    """`text_lines` and the encoding that writes the lines back as the file's bytes."""
    raw = path.read_bytes()
    encoding = "utf-8-sig" if raw.startswith(b"\xef\xbb\xbf") else "utf-8"
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        if not latin1:
            raise InputError(path, f"is not UTF-8 text (byte {exc.start})") from None
        text, encoding = raw.decode("latin-1"), "latin-1"
    if "\x00" in text:
        raise InputError(path, f"contains NUL bytes: a binary file, not {what}")
    return text.splitlines(keepends=True), encoding


def format_number(value: float) -> str:
    """Six decimals, trailing zeros trimmed: below any capture system's resolution."""
    text = f"{value:.6f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def encode_cells(recording, delimiter: str, leading, removed: str) -> bytes:
    """The source's lines with only the changed cells of `recording` replaced (filled values with
    six decimals, values made missing by `removed`); the source must hold `lines`, `rows_at` and
    `raw_cells` (each data row's cells as read), data starting `leading` cells in, or at the cells
    `leading` lists (one per column of the recording)."""
    at = (lambda c: leading + c) if isinstance(leading, int) else (lambda c: int(leading[c]))
    src = recording.source
    new, old = recording.values, recording.original
    changed = ~(np.isnan(new) & np.isnan(old)) & ~(new == old)
    rows = {}
    for r, c in zip(*np.nonzero(changed)):
        row = rows.setdefault(r, list(src["raw_cells"][r]))
        row[at(c)] = removed if np.isnan(new[r, c]) else format_number(new[r, c])
    lines = list(src["lines"])
    for r, row in rows.items():
        i = src["rows_at"][r]
        ending = lines[i][len(lines[i].rstrip("\r\n")):]
        lines[i] = delimiter.join(row) + ending
    return "".join(lines).encode("utf-8")
