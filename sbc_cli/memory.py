"""Process memory settings for whole-array work on large logs."""

from __future__ import annotations

import ctypes
import sys

__all__ = ["keep_freed_memory"]

# glibc mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4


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
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    return bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))
