"""Progress within one long step (a file's fit: its iterations, its passes over the gaps), told
to whoever listens: the command line draws it on a terminal, and nothing listens in a pipe, in
the library, or in a worker process (their progress is the count of files or cells).

    with progress.stage("walk.c3d"):      # what is being done (repair: the file; benchmark: the cell)
        ...
        progress.step("local pass 2: gap", k, n)  # inside a method's loop: cheap when no one listens
"""
from __future__ import annotations

import contextlib
from typing import Callable

_listener: Callable[[str, int, int | None], None] | None = None
_stage: list[str] = []


def listen(callback: Callable[[str, int, int | None], None] | None) -> None:
    """callback(text, done, total) for every step from now on (None: stop listening)."""
    global _listener
    _listener = callback


@contextlib.contextmanager
def stage(name: str):
    """Steps inside are told as 'name: what'."""
    _stage.append(name)
    try:
        yield
    finally:
        _stage.pop()


def step(what: str, done: int, total: int | None = None) -> None:
    """One step of a loop: `done` of `total` (None: the total is not known in advance)."""
    if _listener is not None:
        _listener(": ".join(_stage + [what]), done, total)
