"""BVH: the HIERARCHY text is kept as it is; the MOTION channels (root positions and Euler
rotations, in the file's channel order) are the data. `nan` tokens in the motion are missing.

Rotation channels are unwrapped along time on read (so a fill never crosses a 360-degree jump)
and every filled angle is written back on the branch of the nearest observed angle of its channel,
so the file keeps its own angle convention. Observed tokens are written exactly as read.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..recording import Recording
from ._tokens import format_number, parse_cells

_CHANNEL = re.compile(r"^[XYZ](position|rotation)$", re.IGNORECASE)


def _parse_hierarchy(tokens: list[str], path: Path) -> tuple[list[str], list[str]]:
    """Channel names and the joint of each, checking the structure as it goes."""
    if not tokens or tokens[0].upper() != "HIERARCHY":
        raise InputError(path, "does not start with HIERARCHY")
    joints, channels, owners = [], [], []
    stack: list[dict] = []
    i, n = 1, len(tokens)
    pending = None
    roots = 0
    while i < n:
        tok = tokens[i]
        upper = tok.upper()
        if upper in ("ROOT", "JOINT"):
            if i + 1 >= n:
                raise InputError(path, f"{tok} without a name")
            if upper == "ROOT":
                roots += 1
                if stack:
                    raise InputError(path, "ROOT inside another joint")
            elif not stack:
                raise InputError(path, "JOINT outside any ROOT")
            pending = {"name": tokens[i + 1], "offset": False, "site": False}
            joints.append(pending["name"])
            i += 2
        elif upper == "END":
            if i + 1 >= n or tokens[i + 1].upper() != "SITE":
                raise InputError(path, "End without Site")
            pending = {"name": "End Site", "offset": False, "site": True}
            i += 2
        elif tok == "{":
            if pending is None:
                raise InputError(path, "unbalanced braces in HIERARCHY ('{' without a joint)")
            stack.append(pending)
            pending = None
            i += 1
        elif tok == "}":
            if not stack:
                raise InputError(path, "unbalanced braces in HIERARCHY (extra '}')")
            node = stack.pop()
            if not node["offset"]:
                raise InputError(path, f"joint {node['name']!r} has no OFFSET")
            i += 1
        elif upper == "OFFSET":
            if not stack:
                raise InputError(path, "OFFSET outside a joint")
            try:
                [float(v) for v in tokens[i + 1: i + 4]]
            except ValueError:
                raise InputError(path, f"OFFSET of {stack[-1]['name']!r} is not three numbers") from None
            if len(tokens[i + 1: i + 4]) < 3:
                raise InputError(path, f"OFFSET of {stack[-1]['name']!r} is not three numbers")
            stack[-1]["offset"] = True
            i += 4
        elif upper == "CHANNELS":
            if not stack or stack[-1]["site"]:
                raise InputError(path, "CHANNELS outside a joint")
            try:
                count = int(tokens[i + 1])
            except (ValueError, IndexError):
                raise InputError(path, f"CHANNELS count of {stack[-1]['name']!r} is not an integer") from None
            names = tokens[i + 2: i + 2 + count]
            if count < 0 or len(names) < count or not all(_CHANNEL.match(c) for c in names):
                raise InputError(path, f"CHANNELS of {stack[-1]['name']!r} declares {count} channels "
                                       f"but lists {' '.join(names[:8])!r}")
            channels += [f"{stack[-1]['name']}_{c}" for c in names]
            owners += [stack[-1]["name"]] * count
            i += 2 + count
        else:
            raise InputError(path, f"unexpected token {tok[:40]!r} in HIERARCHY")
    if stack or pending is not None:
        raise InputError(path, "unbalanced braces in HIERARCHY (a joint is not closed)")
    if roots == 0:
        raise InputError(path, "HIERARCHY has no ROOT")
    if not channels:
        raise InputError(path, "HIERARCHY declares no channels")
    if len(set(channels)) != len(channels):
        raise InputError(path, "two joints share a name, so their channels cannot be told apart")
    return channels, owners


def read(path: Path, rate=None) -> Recording:
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(path, f"is not UTF-8 text (byte {exc.start})") from None
    lines = text.splitlines(keepends=True)
    motion_at = next((i for i, line in enumerate(lines) if line.strip().upper() == "MOTION"), None)
    if motion_at is None:
        raise InputError(path, "has no MOTION section")
    channels, owners = _parse_hierarchy("".join(lines[:motion_at]).split(), path)
    rest = [i for i in range(motion_at + 1, len(lines)) if lines[i].strip()]
    if len(rest) < 2:
        raise InputError(path, "MOTION lacks the Frames and Frame Time lines")
    frames_line, time_line = lines[rest[0]].split(), lines[rest[1]].split()
    try:
        if frames_line[0].lower() != "frames:" or len(frames_line) != 2:
            raise ValueError
        declared = int(frames_line[1])
        if [t.lower() for t in time_line[:2]] != ["frame", "time:"] or len(time_line) != 3:
            raise ValueError
        frame_time = float(time_line[2])
    except (ValueError, IndexError):
        raise InputError(path, "MOTION must begin with 'Frames: N' and 'Frame Time: T'") from None
    if declared <= 0:
        raise InputError(path, f"declares {declared} frames")
    if not np.isfinite(frame_time) or frame_time <= 0:
        raise InputError(path, f"Frame Time {time_line[2]!r} is not a positive number")
    rows_at = rest[2:]
    if len(rows_at) != declared:
        raise InputError(path, f"declares {declared} frames but holds {len(rows_at)} motion rows")
    width = len(channels)
    tokens = []
    for i in rows_at:
        row = lines[i].split()
        if len(row) != width:
            raise InputError(path, f"line {i + 1} has {len(row)} values but the hierarchy declares {width} channels")
        tokens.append(row)
    values, bad = parse_cells(tokens)
    if bad is not None:
        r, c = bad
        raise InputError(path, f"line {rows_at[r] + 1}, value {c + 1}: {tokens[r][c][:40]!r} is not a number")
    rotation = np.array(["rotation" in c.lower() for c in channels])
    wrapped = values.copy()
    values[:, rotation] = unwrap_degrees(values[:, rotation])
    source = {"lines": lines, "rows_at": rows_at, "tokens": tokens, "wrapped": wrapped, "rotation": rotation}
    return Recording(values, channels, 1.0 / frame_time, "bvh", "channels", source=source,
                     joint_of_channel=owners)


def unwrap_degrees(angles: np.ndarray) -> np.ndarray:
    """np.unwrap (period 360) over the observed samples of each column; NaN stays NaN."""
    out = np.array(angles, dtype=np.float64)
    for c in range(out.shape[1]):
        seen = np.isfinite(out[:, c])
        if seen.sum() > 1:
            out[seen, c] = np.unwrap(out[seen, c], period=360.0)
    return out


def rewrap_like(filled: np.ndarray, wrapped: np.ndarray) -> np.ndarray:
    """Shift each value by a multiple of 360 so it lies within 180 degrees of the nearest earlier
    (else later) observed angle of its column in the file's own convention."""
    frames = np.arange(wrapped.shape[0])[:, None]
    seen = np.isfinite(wrapped)
    prev = np.maximum.accumulate(np.where(seen, frames, -1), axis=0)
    nxt = np.flip(np.minimum.accumulate(np.flip(np.where(seen, frames, wrapped.shape[0]), 0), axis=0), 0)
    ref_row = np.where(prev >= 0, prev, np.minimum(nxt, wrapped.shape[0] - 1))
    cols = np.broadcast_to(np.arange(wrapped.shape[1]), wrapped.shape)
    ref = wrapped[ref_row, cols]
    ref = np.where(np.isfinite(ref), ref, 0.0)
    return filled - 360.0 * np.round((filled - ref) / 360.0)


def encode(recording: Recording) -> bytes:
    """The file's bytes with only the changed motion tokens replaced."""
    src = recording.source
    if not isinstance(src, dict) or "tokens" not in src:
        raise InputError(recording.path, "a BVH file can only be written from a recording read from BVH")
    new, old = recording.values, recording.original
    changed = ~(np.isnan(new) & np.isnan(old)) & ~(new == old)
    out = new.copy()
    rot = src["rotation"]
    out[:, rot] = rewrap_like(new[:, rot], src["wrapped"][:, rot])
    lines = list(src["lines"])
    for r in np.unique(np.nonzero(changed)[0]):
        row = list(src["tokens"][r])
        for c in np.nonzero(changed[r])[0]:
            row[c] = "nan" if np.isnan(out[r, c]) else format_number(out[r, c])
        i = src["rows_at"][r]
        ending = lines[i][len(lines[i].rstrip("\r\n")):]
        lines[i] = " ".join(row) + ending
    return "".join(lines).encode("utf-8")
