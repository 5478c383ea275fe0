"""Process memory settings for whole-array work on large logs."""

from __future__ import annotations

import ctypes
import mmap
import sys
import threading

__all__ = ["keep_freed_memory", "prefault_heap"]

# glibc mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_MADV_POPULATE_WRITE = 23  # Linux >= 5.14: map pages writable without writing to them
_PAGE = mmap.PAGESIZE  # madvise wants page-aligned ranges
_STEP = 16 << 20  # bytes populated per madvise call (the thread can stop between them)

_keeping = False  # keep_freed_memory() is in effect


def _libc():
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL("libc.so.6", use_errno=True)
    except OSError:
        return None


def keep_freed_memory() -> bool:
    """Serve large arrays from malloc's heap and keep freed memory there for reuse (glibc).

    By default glibc gives every allocation over a few MiB its own ``mmap`` and unmaps it
    when freed, so the next array of that size is page-faulted (and zeroed by the kernel)
    afresh. Replaying a long log allocates whole-log temporaries by the hundred; those
    first-touch faults took about a third of a 1 M-step replay. With ``mmap`` off and no
    trimming, freed blocks are reused instead; the process keeps its peak heap until it
    exits, which is what a command-line run does anyway. Called by the CLI, not on import.

    Returns False (and changes nothing) where the C library is not glibc.
    """
    global _keeping
    libc = _libc()
    if libc is None or not hasattr(libc, "mallopt"):
        return False
    mallopt = libc.mallopt
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    _keeping = bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))
    return _keeping


class _MallInfo2(ctypes.Structure):  # glibc >= 2.33, malloc.h
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                 "keepcost")]  # fmt: skip


def _free_heap_bytes(libc) -> int:
    """Bytes free in malloc's main heap (freed by the process earlier, so already mapped); 0 if unknown."""
    try:
        mallinfo2 = libc.mallinfo2
    except AttributeError:
        return 0
    mallinfo2.restype = _MallInfo2
    return int(mallinfo2().fordblks)


def prefault_heap(nbytes: int) -> threading.Thread | None:
    """Have ``nbytes`` of heap mapped, populated from a background thread, so that the large
    arrays allocated next find their pages already mapped.

    Where a page's first touch is slow (on virtual machines whose memory the host backs
    lazily, several seconds per GiB), a replay's first pass over fresh memory costs as much
    as its arithmetic; this moves that cost to the other core, which is mostly idle while
    a log is read and aligned. Only with :func:`keep_freed_memory` in effect (large arrays
    come from the heap, which is never trimmed): a block of ``nbytes`` is allocated and
    freed at once, so it becomes the free top of the heap that the next arrays are cut
    from, and a daemon thread populates it with ``madvise(MADV_POPULATE_WRITE)``. That
    maps pages without writing to them, so arrays placed there meanwhile keep their
    contents, and it stops at the first refusal (kernels before 5.14). Memory the process
    freed before counts towards ``nbytes`` (it is mapped already), so the process grows by
    at most ``nbytes``, which it would reach anyway if the estimate is right.

    Returns the thread, or None when nothing is done.
    """
    libc = _libc() if _keeping else None
    if libc is None:
        return None
    nbytes = int(nbytes) - _free_heap_bytes(libc)
    if nbytes < _STEP:
        return None
    libc.malloc.restype = ctypes.c_void_p
    libc.malloc.argtypes = (ctypes.c_size_t,)
    libc.free.argtypes = (ctypes.c_void_p,)
    libc.madvise.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
    address = libc.malloc(int(nbytes))
    if not address:
        return None
    libc.free(address)  # the block is now free heap, still mapped (no trimming)
    start = (address + _PAGE - 1) // _PAGE * _PAGE
    end = (address + int(nbytes)) // _PAGE * _PAGE

    def populate() -> None:
        for a in range(start, end, _STEP):
            if libc.madvise(a, min(_STEP, end - a), _MADV_POPULATE_WRITE) != 0:
                return  # not supported, or not mapped: the arrays fault their pages themselves

    thread = threading.Thread(target=populate, name="sbc-prefault", daemon=True)
    thread.start()
    return thread
