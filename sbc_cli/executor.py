"""Running independent tasks serially, in local processes, or on a Dask cluster.

``sbc experiment`` and ``sbc replay`` share this: ``run_tasks(fn, items, context)``
calls ``fn(item, context)`` for every item and returns the results in the order of the
items, whichever executor ran them, so a run's results do not depend on it. The
``context`` (e.g. the distance maps) is sent to each worker once: to each local process
by its initializer, to a Dask cluster by ``scatter(broadcast=True)``.

Stopping: local worker processes ignore SIGINT (a terminal sends Ctrl-C to the whole process
group; only the parent decides). When the parent stops, for an interrupt or an error, it cancels
the tasks not started and sends SIGTERM to its workers, which abandon their task (its ``with`` and
``finally`` cleanups run) and exit; one still running after :data:`STOP_WAIT_S` is killed.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable, Sequence

from .errors import InputError

__all__ = ["STOP_WAIT_S", "run_tasks"]

#: how long a stopping parent waits for a killed worker to be reaped (a loaded machine took over 1 s)
KILL_WAIT_S = 10.0
#: how long a stopping parent waits for its workers to exit before it kills them
STOP_WAIT_S = 0.5

_CONTEXT: dict = {}
_in_call = False


def _stop_worker(signum, frame):
    # in a task: unwind it (its temporary files are removed), then exit in _call; idle: exit now
    _CONTEXT["stopping"] = signum
    if _in_call:
        raise SystemExit(128 + signum)
    os._exit(128 + signum)


def _init(fn, context):
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _stop_worker)
    _CONTEXT["fn"], _CONTEXT["context"] = fn, context


def _call(item):
    global _in_call
    _in_call = True
    try:
        return _CONTEXT["fn"](item, _CONTEXT["context"])
    finally:
        _in_call = False
        if "stopping" in _CONTEXT:  # the pool would go on to the next queued task: do not
            os._exit(128 + _CONTEXT["stopping"])


def _stop_pool(pool) -> None:
    """Cancel what has not started, SIGTERM the workers, kill those still alive after STOP_WAIT_S."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        if proc.is_alive():
            proc.terminate()
    deadline = time.monotonic() + STOP_WAIT_S
    for proc in processes:
        proc.join(max(0.0, deadline - time.monotonic()))
    for proc in processes:
        if proc.is_alive():
            proc.kill()
    for proc in processes:
        # SIGKILL cannot be caught: the wait is for the kernel to reap it, long only on a loaded machine
        proc.join(KILL_WAIT_S)


def run_tasks(
    fn: Callable,
    items: Sequence,
    context=None,
    jobs: int = 1,
    dask_address: str | None = None,
    progress: Callable[[], None] | None = None,
    on_result: Callable[[int, object], object] | None = None,
) -> list:
    """``[fn(item, context) for item in items]``, serially (``jobs == 1``), in ``jobs`` processes, or on Dask.

    ``fn`` must be a module-level function (it is pickled). As each task finishes, in the
    parent, ``on_result(index, result)`` is called (what it returns is kept in place of the
    result: e.g. the result once written, without its bulk) and then ``progress()``. An
    exception or an interrupt stops the other tasks (see the module docstring) and is raised.
    A Dask scheduler address (``tcp://host:port``) needs the
    ``distributed`` package (the ``dask`` extra); the workers must be able to import
    ``sbc_cli`` and to reach any file paths in the items.
    """
    if jobs < 1:
        raise InputError(f"jobs must be >= 1, got {jobs}", parameter="jobs")
    results = [None] * len(items)

    def done(i, result):
        results[i] = on_result(i, result) if on_result is not None else result
        if progress:
            progress()

    if dask_address:
        try:
            from distributed import Client, as_completed
        except ImportError:
            raise InputError(
                "dask_address needs the 'dask' extra: pip install 'sbc-cli[dask]'", parameter="dask_address"
            ) from None
        try:
            client = Client(dask_address, timeout="10s")
        except Exception as exc:
            raise InputError(f"cannot connect to the Dask scheduler at {dask_address}: {exc}") from None
        with client:
            shared = client.scatter(context, broadcast=True) if context is not None else None
            futures = {client.submit(fn, item, shared, pure=False): i for i, item in enumerate(items)}
            try:
                for fut in as_completed(futures):
                    done(futures[fut], fut.result())
            except BaseException:
                client.cancel(list(futures))
                raise
        return results
    if jobs == 1 or len(items) <= 1:
        for i, item in enumerate(items):
            done(i, fn(item, context))
        return results
    from concurrent.futures import ProcessPoolExecutor, as_completed

    pool = ProcessPoolExecutor(max_workers=jobs, initializer=_init, initargs=(fn, context))
    try:
        futures = {pool.submit(_call, item): i for i, item in enumerate(items)}
        for fut in as_completed(futures):
            done(futures[fut], fut.result())
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)
    return results
