"""mocapfill's own HDF5 layout (h5py), for normalised and repaired data and `mask`'s ground truth.

    /values            float64 [frames, channels], NaN = missing
    /labels            UTF-8 strings: marker names (kind "markers", channels = 3 x markers)
                       or channel names (kind "channels")
    /joint_of_channel  UTF-8 strings, kind "channels" only: the joint of each channel
    /removed           bool [frames, channels], truth files only: entries `mask` removed
    attributes of /    layout = "mocapfill-recording", version = 1, rate (Hz, NaN if unknown),
                       units, kind, source (the file the values came from)

Reading refuses any object stored outside the file (external links, virtual datasets, external
raw storage): a recording is what its file holds, and nothing mocapfill writes can reach another
file through it. Writing always makes a new file from memory: the layout above, with the other
plain datasets and the attributes of the source carried over and /values replaced.
"""
from __future__ import annotations

import io
from pathlib import Path

import h5py
import numpy as np

from ..errors import InputError
from ..recording import Recording

LAYOUT = "mocapfill-recording"
VERSION = 1


BIG = 64 * 2**20


def _check_stored(path, dataset) -> None:
    """A dataset that declares far more data than the file stores (an unwritten chunked dataset
    of 2^31 rows, say) would be materialised in memory: refuse it."""
    stored = dataset.id.get_storage_size()
    if dataset.nbytes > BIG and dataset.nbytes > 32 * stored:
        raise InputError(path, f"/{dataset.name.lstrip('/')} declares {dataset.shape} but the file stores only "
                               f"{stored} bytes of it")


def _strings(dataset) -> list[str]:
    return [v.decode("utf-8", "replace") if isinstance(v, bytes) else str(v) for v in dataset[()]]


def refuse_outside_storage(path, handle) -> None:
    """Every object must live in this file: no external link, virtual dataset or external raw
    storage (reading through them reads, and a copy would write, a file the user never named)."""
    problems = []

    def visit(name, link):
        if isinstance(link, h5py.ExternalLink):
            problems.append(f"/{name} is an external link to {link.filename}:{link.path}")
            return
        if isinstance(link, h5py.SoftLink):
            return  # a path inside this file, checked where it points
        obj = handle.get(name)
        if isinstance(obj, h5py.Dataset):
            if obj.is_virtual:
                problems.append(f"/{name} is a virtual dataset (its data live in other files)")
            elif obj.external:
                problems.append(f"/{name} keeps its data in external files ({obj.external[0][0]!s})")

    handle.visititems_links(visit)
    if problems:
        raise InputError(path, f"{problems[0]}; mocapfill reads only data stored in the file itself")


def read(path: Path, rate=None) -> Recording:
    try:
        handle = h5py.File(path, "r")
    except OSError:
        raise InputError(path, "is not an HDF5 file") from None
    with handle:
        refuse_outside_storage(path, handle)
        for name in ("values", "labels"):
            if name not in handle or not isinstance(handle[name], h5py.Dataset):
                raise InputError(path, f"has no /{name} dataset (not a mocapfill HDF5 recording)")
        for name in ("values", "labels", "joint_of_channel"):
            if name in handle and isinstance(handle[name], h5py.Dataset):
                _check_stored(path, handle[name])
        shape = handle["values"].shape
        if len(shape) != 2 or handle["values"].dtype.kind != "f":
            raise InputError(path, f"/values must be a 2-D float array, not {handle['values'].dtype} {shape}")
        values = handle["values"][()].astype(np.float64)
        labels = _strings(handle["labels"])
        kind = str(handle.attrs.get("kind", "markers"))
        if kind not in ("markers", "channels"):
            raise InputError(path, f"kind {kind!r} is neither 'markers' nor 'channels'")
        expected = 3 * len(labels) if kind == "markers" else len(labels)
        if shape[1] != expected:
            raise InputError(path, f"/values has {shape[1]} columns for {len(labels)} labels of kind {kind}")
        file_rate = float(handle.attrs.get("rate", np.nan))
        units = str(handle.attrs["units"]) if "units" in handle.attrs else None
        joints = None
        if kind == "channels" and "joint_of_channel" in handle:
            joints = _strings(handle["joint_of_channel"])
            if len(joints) != shape[1]:
                raise InputError(path, f"/joint_of_channel names {len(joints)} joints for {shape[1]} channels")
        if np.isinf(file_rate):
            raise InputError(path, f"rate attribute {file_rate} is not a finite number")
        # the other top-level plain datasets and the attributes travel to a written copy
        extra = {name: handle[name][()] for name in handle
                 if name not in ("values", "labels", "joint_of_channel") and isinstance(handle[name], h5py.Dataset)
                 and handle[name].nbytes <= BIG}
        attrs = dict(handle.attrs)
    values[~np.isfinite(values)] = np.nan
    use_rate = file_rate if np.isfinite(file_rate) and file_rate > 0 else rate
    return Recording(values, labels, use_rate, units, kind, source={"hdf5": str(path), "extra": extra, "attrs": attrs},
                     joint_of_channel=joints)


def encode(recording: Recording) -> bytes:
    """A new file (built in memory) holding the recording; one read from HDF5 keeps its other
    datasets and attributes, with /values replaced."""
    src = recording.source if isinstance(recording.source, dict) else {}
    return to_bytes(recording.values, recording.labels, recording.rate, recording.units, recording.kind,
                    source=recording.path, joint_of_channel=recording.joint_of_channel,
                    extra=src.get("extra"), attrs=src.get("attrs"))


def to_bytes(*args, **kwargs) -> bytes:
    """save() into memory: the bytes of the file it would write."""
    buffer = io.BytesIO()
    save(buffer, *args, **kwargs)
    return buffer.getvalue()


def save(path, values, labels, rate, units, kind, source="", joint_of_channel=None, removed=None,
         extra: dict | None = None, attrs: dict | None = None) -> None:
    """Write the layout above to `path` or a binary file object (not atomic by itself: mocapfill
    writes through to_bytes and formats.write_bytes)."""
    text = h5py.string_dtype("utf-8")
    with h5py.File(path, "w") as handle:
        for key, value in (attrs or {}).items():
            handle.attrs[key] = value
        handle.attrs["layout"] = LAYOUT
        handle.attrs["version"] = VERSION
        handle.attrs["rate"] = float(rate) if rate else np.nan
        handle.attrs["units"] = units
        handle.attrs["kind"] = kind
        handle.attrs["source"] = str(source)
        handle.create_dataset("values", data=np.asarray(values, dtype=np.float64))
        handle.create_dataset("labels", data=np.array(labels, dtype=object), dtype=text)
        if joint_of_channel is not None:
            handle.create_dataset("joint_of_channel", data=np.array(joint_of_channel, dtype=object), dtype=text)
        if removed is not None:
            handle.create_dataset("removed", data=np.asarray(removed, dtype=bool))
        for name, array in (extra or {}).items():
            if name not in handle:
                handle.create_dataset(name, data=array)
