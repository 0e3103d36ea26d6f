"""ASF/AMC, the Acclaim skeleton format of the CMU and HDM05 databases.

The `.asf` holds the skeleton (`:units`, `:root` with its `order` and `axis`, `:bonedata` with each
bone's direction, length, `axis` and `dof`, `:hierarchy`); an `.amc` holds the motion: after its
`:FULLY-SPECIFIED` / `:DEGREES` lines, per frame its number, then one line per bone with its
dof values (the root: TX TY TZ RX RY RZ in its `order`).

Reading an `.amc` needs its skeleton: the `.asf` beside it whose name is the longest prefix of
the AMC's (`HDM_bd.asf` for `HDM_bd_squat1Reps_001_120.amc`, `11.asf` for `11_01.amc`), or the
only `.asf` there. Two ways to read it:
- **angles** (the default): every dof value is a channel (`lfemur.rx`, `root.tx`, ...; degrees or
  radians as the ASF's `angle` says), kind `channels`; written back with only the changed tokens
  replaced, every other byte kept. Missing: a `nan` token.
- **positions** (`--amc positions`): the skeleton's joint positions by forward kinematics, the
  31 "markers" of the HDM05 cut clips: each bone's end, from its parent's by the bone's rotation
  C M C^-1 (C from its `axis` angles, M from its dof values, both composed in the `axis` order,
  first axis first) and its length along its direction; the root at its translation. In mm (an
  ASF length unit of `length L` is 25.4 / L mm: CMU's inches over 0.45) and turned from the
  ASF's Y up to Z up, (x, y, z) = (X, -Z, Y), as the HDM05 C3D files are; kind `markers`, bones
  in breadth-first order. Read only: positions are benchmarked, not written back into an AMC.
The AMC stores no rate: `--rate`, else a trailing `_<rate>` in the name (HDM05's `_120`), else
120 Hz (CMU's rate), noted by `info`.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import InputError, OutputError
from ..recording import Recording
from ._tokens import format_number, text_lines, text_lines_encoded, text_source

MODES = ("angles", "positions")
DEFAULT_RATE = 120.0  # CMU's and HDM05's capture rate
_RATE_IN_NAME = re.compile(r"_(\d{2,4})$")
NAMED_RATES = {60, 100, 120, 180, 240, 250, 300, 360, 480, 500, 1000}  # a trial number is no rate (11_01)
_SPLIT = re.compile(r"(\s+)")


def read(path: Path, rate=None, mode: str = "angles") -> Recording:
    if mode not in MODES:
        raise InputError(path, f"unknown AMC reading {mode!r}; expected one of {', '.join(MODES)}")
    skeleton_path = find_skeleton(path)
    try:
        skeleton = read_skeleton(skeleton_path)
    except InputError as exc:  # named by the file asked for, the skeleton's problem said
        raise InputError(path, f"its skeleton {skeleton_path.name}: {exc.problem}") from None
    lines, encoding = text_lines_encoded(path, "an AMC motion file", latin1=True)  # HDM05's comments: Latin-1
    frames, where = _motion(path, lines, skeleton)
    notes = []
    if rate is None:
        named = _RATE_IN_NAME.search(path.stem)
        named = named if named and int(named.group(1)) in NAMED_RATES and named.group(1)[0] != "0" else None
        rate = float(named.group(1)) if named else DEFAULT_RATE
        notes.append(f"the AMC stores no rate: {rate:g} Hz ({'from its name' if named else 'the CMU rate'}; "
                     f"say otherwise with --rate)")
    angle_units = "rad" if skeleton["radians"] else "deg"
    source = {"reader": "amc", "lines": lines, "where": where, "encoding": encoding, "skeleton": str(skeleton_path),
              "header_notes": notes}
    if mode == "angles":
        return Recording(frames, skeleton["channels"], rate, angle_units, "channels", source=source)
    if np.isnan(frames).any():
        raise InputError(path, "has missing dof values: joint positions need every angle (read its angles instead)")
    positions = forward_kinematics(skeleton, frames)
    source = {"reader": "amc-positions", "skeleton": str(skeleton_path), "header_notes": notes}
    return Recording(positions.reshape(len(frames), -1), list(skeleton["order"]), rate, "mm", "markers",
                     source=source)


def find_skeleton(path: Path) -> Path:
    """The `.asf` beside an `.amc`: the one whose stem is the longest prefix of the AMC's stem,
    or the only one there."""
    candidates = sorted(p for p in path.parent.iterdir() if p.suffix.lower() == ".asf")
    prefixed = [p for p in candidates if path.stem.startswith(p.stem)]
    if prefixed:
        return max(prefixed, key=lambda p: len(p.stem))
    if len(candidates) == 1:
        return candidates[0]
    raise InputError(path, "needs its ASF skeleton beside it: no .asf in its folder"
                           + (f" is named as a prefix of it (found {', '.join(p.name for p in candidates[:4])})"
                              if candidates else ""))


def read_skeleton(path: Path) -> dict:
    """The ASF's root, bones (direction, length, axis, dof), hierarchy and units; the channels
    of an AMC made with it and the bones in breadth-first order."""
    lines = text_lines(path, "an ASF skeleton file", latin1=True)
    section, bone, bones, children = None, None, {}, {}
    units = {"length": "1.0", "angle": "deg"}
    root = {"order": ["TX", "TY", "TZ", "RX", "RY", "RZ"], "axis": "XYZ", "position": [0.0] * 3,
            "orientation": [0.0] * 3}
    for k, raw in enumerate(lines):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        words = line.split()
        try:
            if line.startswith(":"):
                section = words[0][1:].lower()
                continue
            if section == "units" and len(words) >= 2:
                units[words[0].lower()] = words[1]
            elif section == "root":
                if words[0] == "order":
                    root["order"] = [w.upper() for w in words[1:]]
                elif words[0] == "axis":
                    root["axis"] = words[1].upper()
                elif words[0] in ("position", "orientation"):
                    root[words[0]] = [float(w) for w in words[1:4]]
            elif section == "bonedata":
                if words[0] == "begin":
                    bone = {"dof": [], "axis": [0.0] * 3, "axis_order": "XYZ"}
                elif words[0] == "end":
                    if bone is None or "name" not in bone or "direction" not in bone or "length" not in bone:
                        raise ValueError("a bone without name, direction and length")
                    bones[bone["name"]] = bone
                    bone = None
                elif bone is not None and words[0] == "name":
                    bone["name"] = words[1]
                elif bone is not None and words[0] == "direction":
                    bone["direction"] = np.array([float(w) for w in words[1:4]])
                elif bone is not None and words[0] == "length":
                    bone["length"] = float(words[1])
                elif bone is not None and words[0] == "axis":
                    bone["axis"] = [float(w) for w in words[1:4]]
                    bone["axis_order"] = words[4].upper() if len(words) > 4 else "XYZ"
                elif bone is not None and words[0] == "dof":
                    bone["dof"] = [w.upper() for w in words[1:]]
            elif section == "hierarchy" and words[0] not in ("begin", "end"):
                children.setdefault(words[0], []).extend(words[1:])
        except (ValueError, IndexError) as exc:
            raise InputError(path, f"line {k + 1}: not a valid ASF line ({exc})") from None
    for name, bone in bones.items():
        if len(bone["direction"]) != 3 or len(bone["axis"]) != 3 or sorted(bone["axis_order"]) != ["X", "Y", "Z"]:
            raise InputError(path, f"bone {name}: its direction and axis need three numbers and an order of X, Y, Z")
        if not set(bone["dof"]) <= {"RX", "RY", "RZ", "TX", "TY", "TZ", "L"} or "L" in bone["dof"]:
            raise InputError(path, f"bone {name}: dof {' '.join(bone['dof'])} (only rotations and translations "
                                   f"are read)")
    if not bones:
        raise InputError(path, "is not an ASF skeleton: it has no :bonedata bones")
    if sorted(root["order"]) != ["RX", "RY", "RZ", "TX", "TY", "TZ"] or sorted(root["axis"]) != ["X", "Y", "Z"]:
        raise InputError(path, "its :root needs an order of TX TY TZ RX RY RZ and an axis of X, Y, Z")
    order, queue, seen = [], ["root"], {"root"}
    while queue:  # breadth first, as the HDM05 C3D files list them
        name = queue.pop(0)
        order.append(name)
        for child in children.get(name, []):
            if child not in bones or child in seen:
                raise InputError(path, f":hierarchy names {child!r}, which is no bone or comes twice")
            seen.add(child)
            queue.append(child)
    dofs = {"root": root["order"], **{name: bones[name]["dof"] for name in order[1:]}}
    parent = {child: name for name, kids in children.items() for child in kids}
    channels = [f"{name}.{d.lower()}" for name in order for d in dofs[name]]
    try:
        length = float(units["length"])
        if not length > 0:
            raise ValueError
    except ValueError:
        raise InputError(path, f"its :units length {units['length']!r} is not a positive number") from None
    return {"root": root, "bones": bones, "parent": parent, "order": order, "dofs": dofs, "channels": channels,
            "mm_per_unit": 25.4 / length, "radians": units.get("angle", "deg").lower().startswith("rad")}


def _motion(path: Path, lines: list[str], skeleton: dict):
    """[frames, channels] dof values (NaN for a `nan` token) and where each value's token is:
    [frames, channels] line index and token index."""
    dofs, offset = skeleton["dofs"], {}
    at = 0
    for name in skeleton["order"]:
        offset[name] = at
        at += len(dofs[name])
    rows = []
    current = None
    for k, raw in enumerate(lines):
        line = raw.strip()
        if not line or line.startswith(("#", ":")):
            continue
        words = line.split()
        if len(words) == 1 and words[0].isdigit():
            if current is not None:
                _complete(path, current, len(rows))
            current = np.full(at, np.nan), np.full(at, -1), np.full(at, -1)
            rows.append(current)
            continue
        if current is None:
            raise InputError(path, f"line {k + 1}: a bone's values before the first frame number")
        name = words[0]
        if name not in dofs:
            raise InputError(path, f"line {k + 1}: {name[:30]!r} is no bone of the skeleton {skeleton['order'][0]}...")
        if len(words) - 1 != len(dofs[name]):
            raise InputError(path, f"line {k + 1}: {name} has {len(words) - 1} values where its dof "
                                   f"{' '.join(dofs[name]) or '(none)'} needs {len(dofs[name])}")
        for j, token in enumerate(words[1:]):
            try:
                value = float(token)
            except ValueError:
                raise InputError(path, f"line {k + 1}: {token[:30]!r} is not a number") from None
            current[0][offset[name] + j] = value if np.isfinite(value) else np.nan
            current[1][offset[name] + j] = k
            current[2][offset[name] + j] = j + 1
    if current is None:
        raise InputError(path, "holds no frames (no frame numbers)")
    _complete(path, current, len(rows))
    values = np.stack([r[0] for r in rows])
    where = np.stack([np.stack([r[1], r[2]]) for r in rows])  # [frames, 2, channels]
    return values, where


def _complete(path: Path, frame, number: int) -> None:
    if (frame[1] < 0).any():
        raise InputError(path, f"frame {number} lacks some bones' values (every frame must list every bone)")


def _rotation(angles_deg, order: str) -> np.ndarray:
    """[..., 3, 3]: rotations about the axes of `order` by `angles_deg` [..., 3] (X, Y, Z), the
    first axis applied first (R = R_last ... R_first)."""
    angles = np.radians(np.asarray(angles_deg, dtype=float))
    out = np.broadcast_to(np.eye(3), angles.shape[:-1] + (3, 3)).copy()
    for axis in order:
        a = angles[..., "XYZ".index(axis)]
        c, s = np.cos(a), np.sin(a)
        R = np.zeros(a.shape + (3, 3))
        i, j = [(1, 2), (2, 0), (0, 1)]["XYZ".index(axis)]
        R[..., "XYZ".index(axis), "XYZ".index(axis)] = 1.0
        R[..., i, i], R[..., i, j], R[..., j, i], R[..., j, j] = c, -s, s, c
        out = R @ out
    return out


def forward_kinematics(skeleton: dict, values: np.ndarray) -> np.ndarray:
    """[frames, bones, 3] joint positions (mm, Z up) from [frames, channels] dof values."""
    F = len(values)
    scale = skeleton["mm_per_unit"]
    to_deg = 180.0 / np.pi if skeleton["radians"] else 1.0
    column = {c: k for k, c in enumerate(skeleton["channels"])}

    def dof(name, d):
        k = column.get(f"{name}.{d.lower()}")
        return values[:, k] if k is not None else np.zeros(F)

    root = skeleton["root"]
    angles = np.stack([dof("root", a) for a in ("RX", "RY", "RZ")], axis=1) * to_deg
    C = _rotation(np.asarray(root["orientation"]) * to_deg, root["axis"])
    frame = {"root": C @ _rotation(angles, root["axis"]) @ C.T}
    position = {"root": (np.stack([dof("root", a) for a in ("TX", "TY", "TZ")], axis=1)
                         + np.asarray(root["position"])) * scale}
    for name in skeleton["order"][1:]:
        parent = skeleton["parent"][name]
        bone = skeleton["bones"][name]
        C = _rotation(np.asarray(bone["axis"]) * to_deg, bone["axis_order"])
        M = _rotation(np.stack([dof(name, a) for a in ("RX", "RY", "RZ")], axis=1) * to_deg, bone["axis_order"])
        frame[name] = frame[parent] @ C @ M @ C.T
        offset = np.stack([dof(name, a) for a in ("TX", "TY", "TZ")], axis=1) * scale
        position[name] = (position[parent] + offset
                          + scale * bone["length"] * (frame[name] @ bone["direction"]))
    P = np.stack([position[n] for n in skeleton["order"]], axis=1)
    return np.stack([P[..., 0], -P[..., 2], P[..., 1]], axis=-1)  # Y up to Z up, as the HDM05 C3D files


def skeleton_beside(recording: Recording, target: Path) -> list[Path]:
    """An AMC is read with the ASF beside it: a written one gets its skeleton in the target's
    folder too (once; the same bytes found there are left alone). Returns what it wrote."""
    from . import write_bytes
    source = recording.source if isinstance(recording.source, dict) else {}
    if "skeleton" not in source:
        return []
    skeleton = Path(source["skeleton"])
    dest = target.parent / skeleton.name
    data = skeleton.read_bytes()
    if dest.exists():
        if dest.is_file() and dest.read_bytes() == data:
            return []
        raise OutputError(dest, f"holds another skeleton than {skeleton}, which {target.name} needs beside it")
    write_bytes(dest, data)
    return [dest]


def encode(recording: Recording) -> bytes:
    """The AMC's bytes with only the changed dof tokens replaced (a value `mask` removes: `nan`)."""
    if isinstance(recording.source, dict) and recording.source.get("reader") == "amc-positions":
        raise InputError(recording.path, "joint positions computed from an AMC cannot be written back into it "
                                         "(repair its angles: read it without --amc positions)")
    src = text_source(recording, "amc", "an AMC file")
    new, old = recording.values, recording.original
    changed = ~(np.isnan(new) & np.isnan(old)) & ~(new == old)
    lines = list(src["lines"])
    edits: dict[int, dict[int, str]] = {}
    for r, c in zip(*np.nonzero(changed)):
        line, token = src["where"][r, :, c]
        edits.setdefault(int(line), {})[int(token)] = "nan" if np.isnan(new[r, c]) else format_number(new[r, c])
    for i, tokens in edits.items():
        body = lines[i].rstrip("\r\n")
        ending = lines[i][len(body):]
        parts = _SPLIT.split(body)  # words at even places, the whitespace between them kept
        first = 0 if parts[0] else 2  # a line that starts with spaces
        for token, text in tokens.items():
            parts[first + 2 * token] = text
        lines[i] = "".join(parts) + ending
    return "".join(lines).encode(src["encoding"])

