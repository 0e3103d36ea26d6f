"""Output paths, the output folder's lock and atomic writes: an output never leaves its
directory, never replaces an input, never shares a name with another output or side file, and
never exists half-written; two runs never write into one folder at once."""
from __future__ import annotations

import contextlib
import io
import json
import os
from pathlib import Path

from .errors import UsageError
from .formats import write_bytes

LOCK_NAME = ".mocapfill.lock"


def unique_inputs(paths: list[str]) -> list[str]:
    """The inputs with repeats removed (the same file named twice, by any path, is one input)."""
    seen, out = set(), []
    for p in paths:
        key = os.path.realpath(p)
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out


def output_names(paths: list[str], out_dir: Path, suffix_of=lambda p: Path(p).suffix,
                 sides: tuple[str, ...] = ()) -> dict[str, Path]:
    """DIR/<stem><same suffix> for each input, the stem made unique (stem-2, stem-3, ...) when two
    inputs share one, whatever their suffixes, so that the side files DIR/<stem>.<side> (`sides`,
    e.g. "truth.h5", "png") of one input never meet another's output or side file. Only the final
    path component of an input is used, so no name can leave DIR."""
    out_dir = Path(out_dir)
    taken: set[str] = set()
    names = {}
    inputs = {os.path.realpath(p) for p in paths}
    for p in paths:
        base = Path(p).name
        stem, suffix = Path(base).stem, suffix_of(p)
        stem = stem.lstrip(".") or "recording"
        candidate, k = stem, 1
        while any(n.lower() in taken for n in _family(candidate, suffix, sides)):
            k += 1
            candidate = f"{stem}-{k}"
        taken |= {n.lower() for n in _family(candidate, suffix, sides)}
        target = out_dir / f"{candidate}{suffix}"
        if os.path.realpath(target) in inputs:
            raise UsageError(f"{p}: the output {target} would overwrite an input; choose another -o DIR")
        names[p] = target
    return names


def _family(stem: str, suffix: str, sides: tuple[str, ...]) -> list[str]:
    return [f"{stem}{suffix}"] + [f"{stem}.{side}" for side in sides]


def side_path(target: Path, side: str) -> Path:
    """DIR/<stem>.<side> beside the output DIR/<stem>.<ext>."""
    return target.with_name(f"{target.stem}.{side}")


def blocked(path: Path) -> str | None:
    """Why `path` cannot be written as a file (it is a directory or another non-file), or None."""
    if path.is_symlink() or not path.exists():
        return None
    if path.is_dir():
        return f"{path} exists and is a directory"
    if not path.is_file():
        return f"{path} exists and is not a regular file"
    return None


def first_blocked(paths) -> str | None:
    """blocked() of the first of `paths` that cannot be written, or None."""
    return next(filter(None, map(blocked, paths)), None)


@contextlib.contextmanager
def output_folder(out_dir, reserved: tuple[str, ...] = ()):
    """Create `out_dir`, take its lock (a second run into the same folder is refused while this
    one runs; the lock dies with the process, even under SIGKILL), check that the files in
    `reserved` (report.json, ...) can be written, then remove the temporary files an interrupted
    run left. Everything here happens before any output is written. On the way out the lock file
    goes, and so does the folder if this run created it and wrote nothing into it."""
    out_dir = Path(out_dir)
    created = not out_dir.exists()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise UsageError(f"{out_dir}: exists and is not a directory") from None
    except OSError as exc:
        raise UsageError(f"{out_dir}: cannot create the output directory ({exc.strerror})") from None
    lock = _lock(out_dir)
    try:
        for name in reserved:
            reason = blocked(out_dir / name)
            if reason:
                raise UsageError(f"{reason}; remove it or choose another -o DIR")
        remove_stale_parts(out_dir)
        yield out_dir
    finally:
        with contextlib.suppress(OSError):
            (out_dir / LOCK_NAME).unlink()  # while still holding it: see _lock
        lock.close()
        if created:
            with contextlib.suppress(OSError):
                out_dir.rmdir()  # only succeeds when empty


def _lock(out_dir: Path):
    """An exclusive flock on DIR/.mocapfill.lock. The holder deletes the file before releasing it,
    so a run that opened the old file checks, once it has the lock, that the path is still that
    file (else it retries on the new one)."""
    import fcntl
    path = out_dir / LOCK_NAME
    for _ in range(20):
        try:
            handle = open(path, "a+")
        except OSError as exc:
            raise UsageError(f"{out_dir}: cannot write in the output directory ({exc.strerror})") from None
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.seek(0)
            owner = handle.read().strip() or "another process"
            handle.close()
            raise UsageError(f"{out_dir}: another mocapfill run ({owner}) is writing into this directory; "
                             f"wait for it to finish or choose another -o DIR") from None
        try:
            same = os.fstat(handle.fileno()).st_ino == os.stat(path).st_ino
        except OSError:
            same = False
        if not same:
            handle.close()
            continue
        try:
            handle.seek(0)
            handle.truncate()
            handle.write(f"pid {os.getpid()}\n")
            handle.flush()
        except OSError as exc:
            handle.close()
            raise UsageError(f"{out_dir}: cannot write in the output directory ({exc.strerror})") from None
        return handle
    raise UsageError(f"{out_dir}: the lock file {path} keeps changing; is another run starting there?")


def remove_stale_parts(out_dir: Path) -> int:
    """Delete the temporary files an interrupted run left in `out_dir` (our `.<name>.*.part`)."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        return 0
    count = 0
    for stale in out_dir.glob(".*.part"):
        try:
            stale.unlink()
            count += 1
        except OSError:
            pass
    return count


def write_text(path: Path, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def write_json(path: Path, data) -> None:
    write_text(path, json.dumps(data, indent=2, sort_keys=False, default=_jsonable) + "\n")


def write_png(fig, path: Path) -> None:
    """A matplotlib figure as PNG, rendered in memory first (no half-written file, and a full disk
    is an OSError of Python's write), without the software tag, so equal figures give equal bytes."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", metadata={"Software": None})
    write_bytes(path, buffer.getvalue())


def _jsonable(value):
    import numpy as np
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
