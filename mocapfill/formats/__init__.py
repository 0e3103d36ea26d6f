"""Readers and writers, one module per format, chosen by the file's suffix.

`read(path) -> Recording` and `write(recording, path)`; a writer changes only the entries whose
value differs from what was read (the filled gaps, or the removed points of `mask`) and keeps every
other byte, token, parameter and header line of the source file.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
import warnings
from pathlib import Path

from ..errors import InputError, OutputError, UsageError
from ..recording import Recording

SUFFIXES = {".c3d": "c3d", ".csv": "csv", ".txt": "csv", ".tsv": "csv", ".bvh": "bvh",
            ".h5": "hdf5", ".hdf5": "hdf5", ".trc": "trc", ".mot": "opensim", ".sto": "opensim", ".amc": "amc"}


READS = ("C3D (.c3d), BVH (.bvh), ASF/AMC (.amc), TRC (.trc), OpenSim (.mot, .sto), CSV tables and Vicon Nexus, "
         "Qualisys QTM "
         "and OptiTrack Motive exports (.csv, .tsv, .txt), and its own HDF5 (.h5)")
# file types users meet in motion-capture archives that mocapfill does not read: named, not "unknown"
OTHER_TYPES = {".fbx": "Autodesk FBX", ".mat": "MATLAB", ".xlsx": "Excel", ".xls": "Excel",
               ".x2d": "Vicon raw camera (X2D)", ".qtm": "Qualisys project (QTM)",
               ".tak": "OptiTrack take (TAK)", ".npy": "NumPy", ".npz": "NumPy", ".json": "JSON",
               ".osim": "OpenSim model"}


def format_of(path) -> str:
    """The format of `path`: by its suffix, and for text suffixes by its content too (a `.txt` or
    `.csv` that starts with a TRC's PathFileType line is a TRC, one that starts with NO_OF_FRAMES
    a Qualisys QTM TSV export, one whose first line names a Vicon Nexus block a Nexus CSV export,
    one that starts with `Format Version,` an OptiTrack Motive CSV export)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".asf":
        raise InputError(path, "is an ASF skeleton, which holds no motion: give its .amc files (each is read "
                               "with the .asf beside it)")
    if suffix not in SUFFIXES:
        what = OTHER_TYPES.get(suffix)
        start = (f"{what} files ({suffix}) are not read by mocapfill" if what else
                 f"unknown file type {suffix or '(no suffix)'!r}")
        raise InputError(path, f"{start}; it reads {READS} (export the recording in one of these)")
    if SUFFIXES[suffix] == "csv":
        for fmt in CONTENT_FORMATS:
            if _module(fmt).looks_like(Path(path)):
                return fmt
    return SUFFIXES[suffix]


# formats told apart from a plain CSV by their content, in the order they are tried: each
# module's looks_like(path) says whether a file is one
CONTENT_FORMATS = ("trc", "qtm", "nexus", "motive")


def _module(fmt: str):
    from . import amc, bvh, c3d, csv, hdf5, motive, nexus, opensim, qtm, trc
    return {"amc": amc, "c3d": c3d, "csv": csv, "bvh": bvh, "hdf5": hdf5, "trc": trc, "qtm": qtm, "nexus": nexus,
            "motive": motive, "opensim": opensim}[fmt]


def read_manifest(path, required: tuple, what: str) -> list[dict]:
    """The rows of a CSV file of paths (a class manifest, a cut table), checked to have the
    `required` columns; any problem is one InputError naming the file."""
    import csv
    check_readable(path)
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            rows = list(csv.DictReader(handle))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise InputError(path, f"is not a CSV {what} ({exc})") from None
    if not rows or not set(required) <= set(rows[0]):
        raise InputError(path, f"needs the columns {','.join(required)}")
    return rows


def path_keys(manifest, name: str) -> list[str]:
    """The keys a manifest's path is matched by: as written, resolved against the manifest's
    folder, and the bare file name."""
    base = Path(manifest).resolve().parent
    return [name, str((base / name).resolve()), Path(name).name]


def input_keys(path: str) -> list[str]:
    """The keys an input path is looked up by in such a manifest: as given, resolved, bare name."""
    return [path, str(Path(path).resolve()), Path(path).name]


def lookup_key(path: str, table: dict) -> str | None:
    """The key of `table` (built with path_keys) that names the input `path`, if any."""
    return next((k for k in input_keys(path) if k in table), None)


def check_readable(path) -> Path:
    path = Path(path)
    if path.is_dir():
        raise InputError(path, "is a directory, not a recording")
    if not path.exists():
        raise InputError(path, "no such file")
    try:
        size = path.stat().st_size
        with open(path, "rb"):
            pass
    except OSError as exc:
        raise InputError(path, f"cannot be opened ({exc.strerror})") from None
    if size == 0:
        raise InputError(path, "is empty")
    return path


# frame rates a capture can have: below a frame every 1000 s or above a MHz a rate is a misread
# (a time column of 5e-324 s steps, a C3D rate word of 1e-30) and would overflow downstream sizes
MIN_RATE, MAX_RATE = 1e-3, 1e6


def check_rate(path, rate) -> None:
    if rate is not None and not (MIN_RATE <= rate <= MAX_RATE):
        raise InputError(path, f"frame rate {rate:g} Hz is outside {MIN_RATE:g}-{MAX_RATE:g} Hz: "
                               f"a misread time column or rate field")


# marker units a user can state with --units, and the factor to mm (what every method's physical
# defaults are in: PredictMissingMarkers' 200-mm weight scale, local's PCA weights)
UNITS_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


def read(path, rate: float | None = None, units: str | None = None, amc: str | None = None) -> Recording:
    """Read a recording. `rate` is used when the file does not say (CSV without a time column),
    and so are `units` (a plain CSV, a TRC without Units, a C3D without POINT:UNITS; else mm): a
    file that states its units is read in those. `amc`: an AMC's angles (the default) or its
    skeleton's joint positions ("positions", amc.py)."""
    path = check_readable(path)  # a directory or a missing file is said so, whatever its suffix
    fmt = format_of(path)
    try:
        with warnings.catch_warnings():  # a numpy warning on a hostile file is no message for a user
            warnings.simplefilter("ignore", RuntimeWarning)
            recording = (_module(fmt).read(path, rate=rate, mode=amc or "angles") if fmt == "amc"
                         else _module(fmt).read(path, rate=rate))
    except InputError:
        raise
    except MemoryError:
        raise InputError(path, "too large to read into memory") from None
    except Exception as exc:  # a reader bug on a hostile file must still be one line, not a traceback
        raise InputError(path, f"not a readable {fmt.upper()} file ({type(exc).__name__}: {exc})") from None
    if recording.frames == 0:
        raise InputError(path, "holds no frames")
    check_rate(path, recording.rate)
    if recording.units is None:
        recording.units = units or "mm"
        if units is None and recording.kind == "markers" and isinstance(recording.source, dict):
            recording.source.setdefault("header_notes", []).append(
                "the file does not state its units: read as mm (say otherwise with --units)")
    recording.path = str(path)
    recording.format = fmt
    return recording


def file_digest(path) -> str:
    """sha256 of a file's bytes, read in 1 MiB blocks."""
    import hashlib
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write(recording: Recording, path) -> None:
    """Write `recording` in its own format to `path`, atomically (a temporary name, then rename).
    Every writer builds the file's bytes in memory first: only Python's own write touches the
    disk, so a full disk is an OSError (caught by the caller), never a crash inside a C library."""
    fmt = SUFFIXES.get(Path(path).suffix.lower())
    if fmt is None:
        format_of(path)  # the unknown-suffix error
    text_formats = {"csv", *CONTENT_FORMATS}  # one suffix family: a TRC may be named .txt
    if recording.format and fmt != recording.format and not {fmt, recording.format} <= text_formats:
        raise UsageError(f"{path}: cannot write a {recording.format} recording as {fmt}")
    write_bytes(path, _module(recording.format or fmt).encode(recording))


def write_companions(recording: Recording, target) -> list[Path]:
    """The files a written recording needs beside it to be read again (an AMC its ASF skeleton,
    amc.skeleton_beside); returns those it wrote."""
    if recording.format == "amc":
        from . import amc
        return amc.skeleton_beside(recording, Path(target))
    return []


def write_bytes(path, data: bytes) -> None:
    """`data` to `path` atomically: written and synced under a temporary name beside it, then
    renamed, so a crash never leaves a partial file under the final name. An OSError (a full disk,
    a read-only folder, a directory in the way) becomes an OutputError naming `path`, and the
    temporary file is removed."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
        with os.fdopen(fd, "wb") as handle:
            umask = os.umask(0)
            os.umask(umask)
            os.fchmod(handle.fileno(), 0o666 & ~umask)  # mkstemp's 0600 would make outputs private
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        if isinstance(exc, OSError):
            raise OutputError(path, exc.strerror or type(exc).__name__) from None
        raise
