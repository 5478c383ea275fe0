"""Ctrl-C and SIGTERM that stop a command promptly, also while compiled kernels run.

Python runs a signal handler only between bytecodes of the main thread, so a handler alone
cannot stop a kernel: long work is done in bounded pieces (each well under a second) and
:func:`check` is called between them. The handler both raises :class:`Interrupted` and
records the signal, so an interrupt that Python had to drop (one raised inside a weakref
callback or a ``__del__``, which prints "Exception ignored in ...") is raised again at the
next :func:`check`. Worker threads poll :func:`requested` to stop early.

Without :func:`install` (a library user's own process), SIGINT keeps Python's default
handler: :func:`check` still sees nothing and costs one global read.
"""

from __future__ import annotations

import os
import signal
import threading

__all__ = ["Interrupted", "install", "check", "requested", "deferred", "resend_later", "call_in_child", "EXIT_CODES"]

#: exit code of a command stopped by each signal (128 + its number, as shells report it)
EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}

_signal_received: int | None = None
#: True once :func:`install` set the handlers (the CLI); a library user's process is left alone
_installed = False
#: how many times Interrupted was raised: a re-sent signal is dropped if one was raised meanwhile
_raised = 0
#: > 0 inside :func:`deferred`: the handler records the signal and :func:`check` raises it later
_deferred = 0


class Interrupted(KeyboardInterrupt):
    """The run was stopped by SIGINT or SIGTERM (``signum``); a KeyboardInterrupt, so cleanups run."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(signum)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.signum, 128 + int(self.signum))


def _importing(frame) -> bool:
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


def _raise(signum: int):
    global _raised
    _raised += 1
    raise Interrupted(signum)


def _handler(signum, frame):
    global _signal_received
    _signal_received = signum
    if _deferred:
        return  # raised by the check() after the deferred block
    if _importing(frame):
        # libraries guard optional imports with ``except BaseException`` (trimesh does): raised
        # inside an import, the interrupt would be swallowed, so it is sent again once it is over
        resend_later(signum)
        return
    _raise(signum)


def resend_later(signum: int, delay_s: float = 0.02) -> None:
    """Send ``signum`` to this process again after ``delay_s``, unless Interrupted is raised meanwhile.

    For an interrupt that could not be raised (during an import) or that Python dropped (raised
    in a ``__del__``): once :func:`check` has raised it, a second one would only cut the cleanup
    short. From a daemon thread, so it never holds up the exit.
    """
    seen = _raised

    def resend():
        if _raised == seen:
            os.kill(os.getpid(), signum)

    timer = threading.Timer(delay_s, resend)
    timer.daemon = True
    timer.start()


def install() -> None:
    """Handle SIGINT and SIGTERM (from the main thread only, as Python requires); clears an earlier request."""
    global _signal_received, _installed
    _signal_received = None
    if threading.current_thread() is not threading.main_thread():
        return
    _installed = True
    for sig in EXIT_CODES:
        signal.signal(sig, _handler)


def requested() -> bool:
    """True once SIGINT or SIGTERM arrived (for worker threads, which cannot receive them)."""
    return _signal_received is not None


class deferred:
    """A block in which a signal is only recorded, for code that waits on locks (thread pools, futures).

    An exception raised by the handler inside ``threading.Condition.wait`` or a ``with lock:``
    can leave the lock held by the main thread, and a worker that then needs it never finishes:
    the stop becomes a hang. Inside the block the waiting code polls :func:`requested`; the
    :func:`check` after it raises. Nestable; main thread only (handlers run there).
    """

    def __enter__(self):
        global _deferred
        _deferred += 1
        return self

    def __exit__(self, *exc):
        global _deferred
        _deferred -= 1
        return False


def check() -> None:
    """Raise :class:`Interrupted` if a signal arrived; call it between the pieces of long work."""
    if _signal_received is not None:
        _raise(_signal_received)


def call_in_child(fn, /, *args):
    """``fn(*args)`` in a child process, so that SIGINT and SIGTERM stop it at once.

    For long calls into compiled libraries that neither release the GIL nor return between
    pieces (manifold3d's unions and Minkowski sums): the parent only waits, calling
    :func:`check`, and kills the child when it raises. ``fn``, its arguments, its result and
    its exceptions must pickle. The child ignores SIGINT (a terminal sends it to the whole
    process group; the parent decides). Forked on Linux when this process has one thread
    (cheap: nothing is imported again), spawned otherwise (fork is not safe with threads).
    Without :func:`install` (a library user's process, which keeps Python's own Ctrl-C) it is
    a plain call: no child is started behind the caller's back.
    """
    import multiprocessing as mp
    import sys

    if not _installed:
        return fn(*args)

    fork = sys.platform.startswith("linux") and threading.active_count() == 1
    ctx = mp.get_context("fork" if fork else "spawn")
    receive, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_child_main, args=(send, fn, args), daemon=True)
    child.start()
    send.close()
    try:
        while not receive.poll(0.05):
            check()
        try:
            ok, value = receive.recv()
        except EOFError:  # the child died (killed, out of memory) before it could answer
            from .errors import SbcError

            child.join()
            raise SbcError(f"the worker process ended without a result (exit code {child.exitcode})") from None
    except BaseException:
        child.kill()
        child.join()
        raise
    finally:
        receive.close()
    child.join()
    if ok:
        return value
    raise value


def _child_main(send, fn, args) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        result = (True, fn(*args))
    except BaseException as exc:  # noqa: BLE001 - handed to the parent, which raises it
        result = (False, exc)
    try:
        send.send(result)
    except Exception as exc:  # noqa: BLE001 - an unpicklable result or exception
        send.send((False, RuntimeError(f"{type(result[1]).__name__}: {result[1]}")) if not result[0] else (False, exc))
    send.close()
