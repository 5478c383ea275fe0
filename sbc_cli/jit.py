"""numba, set up to work on every machine: a compile cache that never fails a command, and a first-run notice.

Kernels are compiled on their first call and cached on disk. The cache folder is, in order:
``NUMBA_CACHE_DIR`` if set, else the user cache folder (``$XDG_CACHE_HOME/sbc/numba``,
``~/.cache/sbc/numba``; ``~/Library/Caches/sbc/numba`` on macOS, ``%LOCALAPPDATA%\\sbc\\numba``
on Windows), else a private folder in the temporary directory (``sbc-<uid>/numba``, mode 0700,
owned by the user: a cache others could write to would let them plant compiled code). The
first usable one is taken. With none (a read-only install run by a user without a writable
home or temporary folder) the kernels run uncached, compiled in every process, with one warning.
"""

from __future__ import annotations

import functools
import getpass
import os
import stat
import sys
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

__all__ = ["njit", "cache_dir", "compile_counter", "on_first_compile"]


class CacheWarning(UserWarning):
    """The compile cache cannot be used: kernels are compiled in every run."""


def _user_cache_root() -> Path | None:
    if sys.platform == "win32":
        base = os.environ.get("LOCALAPPDATA")
        return Path(base) if base else None
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches"
    base = os.environ.get("XDG_CACHE_HOME")
    if base and os.path.isabs(base):
        return Path(base)
    home = os.environ.get("HOME") or os.path.expanduser("~")
    return Path(home) / ".cache" if home and home != "~" else None


def _candidates() -> list[tuple[Path, bool]]:
    """(folder, private) in order of preference; private folders must be the user's own, 0700."""
    out = []
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        out.append((Path(env), False))
    root = _user_cache_root()
    if root is not None:
        out.append((root / "sbc" / "numba", False))
    uid = os.getuid() if hasattr(os, "getuid") else getpass.getuser()
    out.append((Path(tempfile.gettempdir()) / f"sbc-{uid}" / "numba", True))
    return out


def _usable(folder: Path, private: bool) -> bool:
    try:
        if private:
            folder.parent.mkdir(mode=0o700, exist_ok=True)
            st = folder.parent.lstat()
            # someone else's folder, a link, or one others may write to: not ours to trust
            if not stat.S_ISDIR(st.st_mode) or st.st_mode & 0o022:
                return False
            if hasattr(os, "getuid") and st.st_uid != os.getuid():
                return False
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=folder, prefix=".probe-", delete=True)
        probe.close()
        return True
    except OSError:
        return False


@functools.cache
def cache_dir() -> Path | None:
    """The compile cache folder this process uses (see the module docstring), or None if there is none."""
    for folder, private in _candidates():
        if _usable(folder, private):
            return folder
    return None


def njit(*args, **kwargs):
    """``numba.njit`` with ``cache=True`` sent to :func:`cache_dir` (uncached, with one warning, if none)."""
    import numba

    if kwargs.get("cache"):
        folder = cache_dir()
        if folder is None:
            kwargs["cache"] = False
            _warn_uncached()
        else:
            numba.config.CACHE_DIR = str(folder)
    return numba.njit(*args, **kwargs)


@functools.cache
def _warn_uncached() -> None:
    warnings.warn(
        "no writable folder for the compile cache (set NUMBA_CACHE_DIR): kernels are compiled in every run",
        CacheWarning,
        stacklevel=3,
    )


def on_first_compile(callback: Callable[[], None]) -> None:
    """Call ``callback()`` once, when a kernel is first compiled rather than loaded from the cache."""
    from numba.core import event

    class _Once(event.Listener):
        fired = False

        def on_start(self, ev):
            if not self.fired:
                self.fired = True
                callback()

        def on_end(self, ev):
            pass

    event.register("numba:compile", _Once())


class _Counter:
    """Kernels compiled (not loaded from the cache) since it was made: ``count``."""

    def __init__(self):
        from numba.core import event

        self.count = 0
        counter = self

        class _Count(event.Listener):
            def on_start(self, ev):
                counter.count += 1

            def on_end(self, ev):
                pass

        self._listener = _Count()
        event.register("numba:compile", self._listener)

    def close(self) -> None:
        from numba.core import event

        event.unregister("numba:compile", self._listener)


def compile_counter() -> _Counter:
    """A counter of the kernel compilations from now on (``.count``; ``.close()`` to stop counting).

    Each compiled specialisation counts once (loaded from the cache: not at all), with the
    numba-internal functions it compiles on the way.
    """
    return _Counter()
