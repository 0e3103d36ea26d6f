"""Run independent tasks here, in N local processes, or on a Dask cluster; results in task order.

Every task runs with one BLAS thread, wherever it runs and however many tasks there are: a BLAS
library sums in another order with another thread count, so this is what makes the numbers, to
the last bit, independent of `--jobs`, `--scheduler` and of how many tasks a run has (a resumed
run that refits one file alone gets the bytes it got beside the others). Parallelism comes from
running tasks side by side.

A task that raises returns its error in its place: a MocapfillError as it is, anything else (a
bug) as an InternalError carrying one line, so one bad task never stops the others; a worker
process that dies fails the tasks it took with an InternalError.

`shared` (for example the recordings of a benchmark) is sent once to each worker process, or
scattered once to a Dask cluster, rather than with every task.
"""
from __future__ import annotations

import concurrent.futures
import contextlib
import multiprocessing
import os

from .errors import InternalError, MocapfillError, UsageError

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
_worker_shared: tuple = ()
_alone = False  # the running task is alone in its process (map_tasks in-process): task_has_cores


def task_has_cores() -> bool:
    """True inside a task that map_tasks runs in its own process with no other task beside it,
    on a machine that gives the process two cores or more: its batched steps may then split in
    two threads (spd.two_threads). They split only where each half computes exactly what the
    whole would, so the numbers do not depend on it; workers of --jobs never split, the cores
    being theirs to share."""
    return _alone and len(os.sched_getaffinity(0)) >= 2


def _call(func, args, shared: tuple = (), alone: bool = False):
    """func(*shared, *args) with one BLAS thread; `shared` is () or a 1-tuple (it crosses process
    boundaries intact). `alone`: no other task runs meanwhile (task_has_cores)."""
    from threadpoolctl import threadpool_limits
    global _alone
    outer, _alone = _alone, alone
    try:
        with threadpool_limits(limits=1):
            return func(*shared, *args)
    except MocapfillError as exc:
        return exc
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as exc:
        if os.environ.get("MOCAPFILL_DEBUG"):
            raise
        return InternalError.of(exc)
    finally:
        _alone = outer


def _init_worker(shared):
    global _worker_shared
    _worker_shared = shared


def _call_in_worker(func, args):
    return _call(func, args, _worker_shared)


@contextlib.contextmanager
def _single_threaded_children():
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update({k: "1" for k in _THREAD_VARS})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


_ABSENT = object()


def map_tasks(func, tasks: list[tuple], jobs: int = 1, progress=None, on_result=None, shared=_ABSENT,
              scheduler: str | None = None) -> list:
    """[func(*t) for t in tasks] (or func(shared, *t)), a MocapfillError raised by a task
    returned in its place. `on_result(index, outcome)` is called as each task finishes (so its
    output can be written at once), then `progress(done, total)`."""
    total = len(tasks)
    results = [None] * total

    def finished(index, done):
        if on_result:
            on_result(index, results[index])
        if progress:
            progress(done, total)

    if total == 0:
        return results
    if progress:
        progress(0, total)  # the bar from the start (a single long file would show nothing until it ends)
    shared = () if shared is _ABSENT else (shared,)
    if scheduler:
        return _on_dask(func, tasks, shared, scheduler, results, finished)
    if jobs <= 1 or total <= 1:
        with _reused_pair():  # the tasks' side_by_side calls share two worker processes
            for i, t in enumerate(tasks):
                results[i] = _call(func, t, shared, alone=True)
                finished(i, i + 1)
        return results
    context = multiprocessing.get_context("spawn")
    with _single_threaded_children(), concurrent.futures.ProcessPoolExecutor(
            min(jobs, total), mp_context=context, initializer=_init_worker, initargs=(shared,)) as pool:
        futures = {pool.submit(_call_in_worker, func, t): i for i, t in enumerate(tasks)}
        for done, future in enumerate(concurrent.futures.as_completed(futures), 1):
            try:
                results[futures[future]] = future.result()
            except concurrent.futures.process.BrokenProcessPool as exc:
                results[futures[future]] = InternalError(f"internal error (a worker process died: {exc})")
            finished(futures[future], done)
    return results


def side_by_side(func, tasks: list[tuple]) -> list:
    """[func(*t) for t in tasks] inside a task (for example the files of one --cycles group,
    which are fitted together but filled one by one): in two processes when the running task
    has the cores to itself (task_has_cores) and there are two or more, else one after another.
    The numbers are the same either way: each worker runs as a task of --jobs does (one BLAS
    thread, nothing split in threads), and what splits computes what it would whole. A task
    that raises raises here."""
    if len(tasks) < 2 or not task_has_cores():
        return [func(*t) for t in tasks]
    with _single_threaded_children():  # the workers start when the tasks are submitted
        if _pair["open"]:
            return list(_reused_pool().map(_apply, [func] * len(tasks), tasks))
        with _new_pair() as pool:
            return list(pool.map(_apply, [func] * len(tasks), tasks))


def _new_pair() -> concurrent.futures.ProcessPoolExecutor:
    return concurrent.futures.ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn"))


# Within map_tasks' in-process run, side_by_side reuses one pair of worker processes: starting
# a pair took 0.4 s on this VM for a trivial task and 3.6 s for a group's shared LDS call that
# had nothing to fit (spawn, imports, the data sent), and a --cycles repair makes two calls a
# group. The workers keep no state between calls but their memory's high-water mark; they end
# with the run.
_pair = {"open": False, "pool": None}


@contextlib.contextmanager
def _reused_pair():
    outer = _pair["open"]
    _pair["open"] = True
    try:
        yield
    finally:
        _pair["open"] = outer
        if not outer and _pair["pool"] is not None:
            _pair["pool"].shutdown()
            _pair["pool"] = None


def _reused_pool() -> concurrent.futures.ProcessPoolExecutor:
    pool = _pair["pool"]
    if pool is None or getattr(pool, "_broken", False):  # a worker that died breaks the pool: a new pair
        if pool is not None:
            pool.shutdown(wait=False)
        _pair["pool"] = pool = _new_pair()
    return pool


def _apply(func, args):
    from threadpoolctl import threadpool_limits
    with threadpool_limits(limits=1):
        return func(*args)


def _refuse_closed_port(scheduler: str) -> None:
    """A tcp:// address whose port refuses the connection fails at once: Dask's client retries
    until its 20-s timeout before it says so."""
    import socket
    import urllib.parse
    if "://" in scheduler and not scheduler.startswith("tcp://"):
        return  # tls://, ucx://, inproc://: left to Dask
    url = urllib.parse.urlsplit(scheduler if "://" in scheduler else "tcp://" + scheduler)
    try:
        host, port = url.hostname, url.port
    except ValueError:
        return  # a malformed port: Dask's own message says what is wrong
    if not host or port is None:
        return
    try:
        socket.create_connection((host, port), timeout=5).close()
    except ConnectionRefusedError:
        raise UsageError(f"--scheduler {scheduler}: cannot connect (nothing listens on port {port} of {host})") from None
    except OSError:
        return  # unreachable for now, or a name not resolved yet: Dask retries and says why


def _on_dask(func, tasks, shared, scheduler, results, finished):
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise UsageError("--scheduler needs Dask: pip install 'mocapfill[dask]'") from None
    _refuse_closed_port(scheduler)
    try:
        client = Client(scheduler, timeout=20, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UsageError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    with client:
        remote = (client.scatter(shared[0], broadcast=True),) if shared else ()
        futures = [client.submit(_call, func, t, remote, pure=False) for t in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        for done, future in enumerate(as_completed(futures, loop=client.loop), 1):
            i = index[future.key]
            results[i] = future.result()
            finished(i, done)
    return results
