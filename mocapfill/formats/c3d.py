"""C3D through the `c3d` package: parameters and header from `c3d.Reader`, point words decoded and
patched in place with numpy over the data section whose layout the package reports.

Writing copies the source file byte for byte and rewrites only the point words that changed, so
every parameter, the header, events, analog samples and the frame range round-trip exactly.
A filled point gets residual 0 and camera mask 0, the C3D convention for a modelled
(interpolated) point: non-negative, so every reader takes it as valid. A removed point
(`mocapfill mask`) gets coordinates (0, 0, 0) and residual -1.
"""
from __future__ import annotations

import logging
import os
import warnings
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..recording import Recording
from ._points import is_virtual

log = logging.getLogger(__name__)
INT16_MAX = 32767


# POINT parameters listing a clinical model's outputs (Plug-in Gait and other Vicon models): stored
# as points, but angles, forces, moments and powers, never filled from neighbouring markers
MODEL_OUTPUT_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")


def point_kinds(reader, labels: list[str]) -> list[str]:
    """Each point's kind: "model output" (listed in POINT:ANGLES, FORCES, MOMENTS, POWERS, SCALARS
    or REACTIONS), "virtual" (computed from the markers: listed in another POINT:TYPE_GROUPS group
    such as MODELED_MARKERS, or so named: _points.is_virtual) or "marker". A model's other
    computed points (the Oxford foot model's LHE1, ...) are not told apart by their names and
    count as markers; its scalars stored in points are found from the data (is_scalar_point)."""
    def listed(name):
        try:
            param = reader.get(f"POINT:{name}")
            return {_text(x) for x in param.string_array.ravel()} if param is not None else set()
        except Exception:  # not a string parameter
            return set()

    outputs = set().union(*(listed(g) for g in MODEL_OUTPUT_GROUPS))
    groups = set()
    try:
        types = reader.get("POINT:TYPE_GROUPS")
        if types is not None:
            groups = {_text(x) for x in types.string_array.ravel()} - set(MODEL_OUTPUT_GROUPS)
    except Exception:
        pass
    virtual = set().union(*(listed(g) for g in groups if g)) - {""}
    bare = [label.split(":")[-1] for label in labels]
    present = set(bare)
    kinds = []
    for label, name in zip(labels, bare):
        if label in outputs or name in outputs:
            kinds.append("model output")
        elif label in virtual or name in virtual or is_virtual(name, present):
            kinds.append("virtual")
        else:
            kinds.append("marker")
    return kinds


def is_scalar_point(xyz: np.ndarray) -> bool:
    """A point [frames, 3] whose observed frames (two or more) all have two of the coordinates
    exactly 0: a model's scalar stored in a point (the Oxford foot model's LArchHeight and
    RArchHeight, a height in Z, in the 12 shared overground gait trials), not a position. No
    marker sits exactly on two lab axes; filled from the markers it was 126 mm off a 17 mm value."""
    seen = ~np.isnan(xyz).any(axis=1)
    if seen.sum() < 2:
        return False
    return int((xyz[seen] == 0.0).all(axis=0).sum()) >= 2


def _point_labels(reader) -> list[str]:
    """POINT:LABELS, then LABELS2, LABELS3, ... (a file of more than 255 points continues them
    there: the 12 overground gait trials list 290)."""
    labels = [_text(label) for label in reader.point_labels]
    for k in range(2, 100):
        try:
            more = reader.get(f"POINT:LABELS{k}")
            if more is None:
                break
            labels += [_text(x) for x in more.string_array.ravel()]
        except Exception:  # not a string parameter: the labels end here
            break
    return labels


def _tolerant_reader(handle):
    """A c3d.Reader whose header/parameter consistency check lets the parameters win where the C3D
    documentation makes them authoritative (scale and rate: ezc3d always writes -1.0 in the
    header's scale word for float data), noting the mismatch in `header_notes` instead of
    refusing the file."""
    import c3d

    class Reader(c3d.Reader):
        def _check_metadata(self):
            header = self._header
            self.header_notes = []
            for field, value, name in (("scale_factor", self.point_scale, "POINT:SCALE"),
                                       ("frame_rate", self.point_rate, "POINT:RATE")):
                if getattr(header, field) != value:
                    self.header_notes.append(f"the header's {field.replace('_', ' ')} ({getattr(header, field):g}) "
                                             f"differs from {name} ({value:g}): the parameter is used")
                    setattr(header, field, value)  # in memory only: the file is never rewritten here
            super()._check_metadata()

    return Reader(handle)


def _layout(reader, path: Path) -> dict:
    proc = reader.proc_type
    scale = float(reader.point_scale)
    if not np.isfinite(scale) or scale == 0:
        raise InputError(path, f"POINT:SCALE is {scale}, not a usable scale")
    is_float = scale < 0
    points = int(reader.point_used)
    analog_words = int(reader.analog_used) * int(reader.analog_per_frame) if reader.analog_used else 0
    first, last = int(reader.first_frame), int(reader.last_frame)
    frames = last - first + 1
    if points <= 0:
        raise InputError(path, "holds no point (marker) data")
    if frames <= 0:
        raise InputError(path, f"frame range {first}..{last} is empty")
    word = 4 if is_float else 2
    frame_bytes = (4 * points + analog_words) * word
    start = (int(reader.header.data_block) - 1) * 512
    size = path.stat().st_size
    if start < 512:
        raise InputError(path, f"data block {reader.header.data_block} points into the header")
    # a data section that starts inside the parameters would make a write rewrite parameter bytes
    # as point words (the block count in the parameter header is unreliable in real files: HDM05's
    # says 9 blocks and holds 5, so the records themselves are walked)
    param_end = _parameter_end(path, int(reader.header.parameter_block))
    if start < param_end:
        raise InputError(path, f"the data section (block {reader.header.data_block}) overlaps the parameter "
                               f"section (which ends in block {(param_end - 1) // 512 + 1})")
    if start + frames * frame_bytes > size:
        held = max(0, (size - start) // frame_bytes)
        raise InputError(path, f"truncated: the header declares {frames} frames but the file holds {held}")
    endian = ">" if proc == "MIPS" else "<"
    return {"proc": proc, "scale": scale, "is_float": is_float, "points": points,
            "frame_words": 4 * points + analog_words, "frames": frames, "first_frame": first,
            "start": start, "dtype": np.dtype(f"{endian}{'f4' if is_float else 'i2'}"),
            "size": size, "mtime": os.stat(path).st_mtime_ns}


def _parameter_end(path: Path, first_block: int) -> int:
    """The byte offset just past the last parameter record (groups and parameters form a chain,
    each record giving the offset of the next; the last gives 0 and is measured from its fields)."""
    with open(path, "rb") as handle:
        handle.seek(max(first_block - 1, 0) * 512)
        data = handle.read(256 * 512)  # the parameter section is at most 255 blocks
    pos = 4

    def byte(i):
        if i >= len(data):
            raise InputError(path, "the parameter section runs past the end of the file")
        return data[i]

    while True:
        count = abs(int(np.int8(np.uint8(byte(pos)))))
        if count == 0:  # a terminating record
            return (first_block - 1) * 512 + pos
        ident = int(np.int8(np.uint8(byte(pos + 1))))
        field = pos + 2 + count
        step = int(np.frombuffer(bytes([byte(field), byte(field + 1)]), "<i2")[0])
        if step == 0:  # the last record: its own length
            q = field + 2
            if ident > 0:  # a parameter: type, dimensions, data, then the description
                size, dims = abs(int(np.int8(np.uint8(byte(q))))), byte(q + 1)
                shape = [byte(q + 2 + d) for d in range(dims)]
                q += 2 + dims + size * int(np.prod(shape))
            q += 1 + byte(q)
            return (first_block - 1) * 512 + q
        if step < 0:
            raise InputError(path, "a parameter record points backwards: the parameter section is corrupt")
        pos = field + step


def _text(value) -> str:
    """A C3D string parameter: padded with spaces by the standard, with NULs by some writers."""
    return str(value).replace("\x00", " ").strip()


def _point_words(raw: bytes, lay: dict) -> np.ndarray:
    """[frames, points, 4] float64 of the stored point words (coordinates, residual word)."""
    from c3d.c3d import DEC_to_IEEE_BYTES

    count = lay["frames"] * lay["frame_words"]
    if lay["is_float"] and lay["proc"] == "DEC":
        words = DEC_to_IEEE_BYTES(raw[: count * 4]).astype(np.float64)
    else:
        words = np.frombuffer(raw, dtype=lay["dtype"], count=count).astype(np.float64)
    words = words.reshape(lay["frames"], lay["frame_words"])[:, : 4 * lay["points"]]
    return words.reshape(lay["frames"], lay["points"], 4)


def read(path: Path, rate=None) -> Recording:
    with open(path, "rb") as handle, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            reader = _tolerant_reader(handle)
        except Exception as exc:
            raise InputError(path, f"not a valid C3D file ({exc})") from None
        lay = _layout(reader, path)
        labels = _point_labels(reader)
        if len(labels) < lay["points"]:
            labels += [f"M{i + 1:03d}" for i in range(len(labels), lay["points"])]
        labels = [label or f"M{i + 1:03d}" for i, label in enumerate(labels[: lay["points"]])]
        kinds = point_kinds(reader, labels)
        lay["header_notes"] = reader.header_notes
        point_rate = float(reader.point_rate)
        units = None  # not stated: formats.read takes --units, else mm
        try:
            units = _text(reader.get("POINT:UNITS").string_value) or None
        except Exception:
            pass
        events = _events(reader, point_rate, lay["first_frame"])
        handle.seek(lay["start"])
        raw = handle.read(lay["frames"] * lay["frame_words"] * lay["dtype"].itemsize)
    if not np.isfinite(point_rate) or point_rate <= 0:
        raise InputError(path, f"point rate {point_rate} is not a positive number")
    words = _point_words(raw, lay)
    xyz = words[..., :3] * (1.0 if lay["is_float"] else abs(lay["scale"]))
    invalid = words[..., 3] < 0  # the residual word's sign bit marks an invalid point
    invalid |= np.all(xyz == 0.0, axis=2)  # (0, 0, 0) is the other common convention
    invalid |= ~np.all(np.isfinite(xyz), axis=2)
    xyz[invalid] = np.nan
    kinds = [("model output" if k == "marker" and is_scalar_point(xyz[:, i]) else k) for i, k in enumerate(kinds)]
    lay["markers"] = np.array([i for i, k in enumerate(kinds) if k == "marker"], dtype=np.int64)
    lay["model_outputs"] = kinds.count("model output")
    lay["virtual_points"] = kinds.count("virtual")
    if lay["markers"].size == 0:
        raise InputError(path, f"holds no marker data: its {lay['points']} points are "
                               f"{lay['model_outputs']} model outputs and {lay['virtual_points']} virtual points")
    # only the markers are the recording: model outputs and virtual points stay in the file as
    # they are (a write copies the source and patches marker words only)
    markers = lay["markers"]
    values = xyz[:, markers].reshape(lay["frames"], 3 * markers.size)
    lay["labels_raw"] = labels
    return Recording(values, [labels[i] for i in markers], point_rate, units, "markers", source=lay, events=events)


def _events(reader, rate: float, first_frame: int) -> list[tuple[str, str, int]]:
    """The EVENT group as (label, context, frame index in the file): TIMES are (minutes,
    seconds) from the capture's frame 1, so index = round(t * rate) + 1 - first frame. Only the
    USED first events count. A file without a readable EVENT group has none."""
    try:
        times = reader.get("EVENT:TIMES")
        if times is None or not np.isfinite(rate) or rate <= 0:
            return []
        t = np.asarray(times.float_array, dtype=float).reshape(-1, 2)
        labels = [_text(x) for x in reader.get("EVENT:LABELS").string_array]
        contexts_param = reader.get("EVENT:CONTEXTS")
        contexts = [_text(x) for x in contexts_param.string_array] if contexts_param is not None else []
        used_param = reader.get("EVENT:USED")
        used = int(used_param.int16_value) if used_param is not None else len(t)
    except Exception:  # a malformed EVENT group must not make the points unreadable
        return []
    count = max(0, min(used, len(t), len(labels)))
    seconds = t[:count, 0] * 60.0 + t[:count, 1]
    return [(labels[i], contexts[i] if i < len(contexts) else "", int(round(seconds[i] * rate)) + 1 - first_frame)
            for i in range(count) if np.isfinite(seconds[i])]


def _ieee_to_dec_bytes(values: np.ndarray) -> np.ndarray:
    """Inverse of c3d's DEC_to_IEEE_BYTES: DEC F-floats are IEEE with the exponent 2 higher and
    the two 16-bit halves swapped (zero stays all-zero bytes)."""
    ieee = np.ascontiguousarray(values, dtype="<f4").view(np.uint8).reshape(-1, 4)
    dec = np.empty_like(ieee)
    dec[:, 2], dec[:, 3], dec[:, 0] = ieee[:, 0], ieee[:, 1], ieee[:, 2]
    dec[:, 1] = ieee[:, 3] + 1
    dec[np.ravel(values) == 0] = 0
    return dec.reshape(-1)


def encode(recording: Recording) -> bytes:
    """The source file's bytes with only the point words of filled (or removed) points replaced."""
    lay = recording.source
    src = Path(recording.path)
    if not isinstance(lay, dict) or "start" not in lay:
        raise InputError(recording.path, "a C3D file can only be written from a recording read from a C3D file")
    stat = os.stat(src)
    if stat.st_size != lay["size"] or stat.st_mtime_ns != lay["mtime"]:
        raise InputError(src, "changed on disk while it was being repaired")
    data = bytearray(src.read_bytes())
    markers = lay["markers"]
    new = recording.values.reshape(lay["frames"], markers.size, 3)
    old = recording.original.reshape(lay["frames"], markers.size, 3)
    new_missing = np.any(np.isnan(new), axis=2)
    old_missing = np.any(np.isnan(old), axis=2)
    filled = ~new_missing & (old_missing | np.any(new != old, axis=2))
    removed = new_missing & ~old_missing
    if not lay["is_float"]:
        scaled = np.rint(new / abs(lay["scale"]))
        overflow = filled & np.any(np.abs(np.nan_to_num(scaled)) > INT16_MAX, axis=2)
        if overflow.any():
            log.warning("%s: %d filled points exceed the int16 range of this file's scale and stay missing",
                        src, int(overflow.sum()))
            filled &= ~overflow
    frames, points = np.nonzero(filled | removed)
    if frames.size == 0:
        return bytes(data)
    words = np.zeros((frames.size, 4))
    is_filled = filled[frames, points]
    words[is_filled, :3] = new[frames[is_filled], points[is_filled]]
    words[~is_filled, 3] = -1.0  # residual word < 0: invalid; coordinates 0
    if not lay["is_float"]:
        words[:, :3] = np.rint(words[:, :3] / abs(lay["scale"]))
    item = lay["dtype"].itemsize
    offsets = lay["start"] + (frames * lay["frame_words"] + 4 * markers[points]) * item
    if lay["is_float"] and lay["proc"] == "DEC":
        encoded = _ieee_to_dec_bytes(words.astype(np.float32)).reshape(frames.size, 4 * item)
    else:
        encoded = words.astype(lay["dtype"]).view(np.uint8).reshape(frames.size, 4 * item)
    buffer = np.frombuffer(data, dtype=np.uint8)
    index = offsets[:, None] + np.arange(4 * item)[None, :]
    buffer[index] = encoded
    return bytes(data)
