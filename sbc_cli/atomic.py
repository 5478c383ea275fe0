"""Atomic output: write to a temporary file beside the target, then rename it into place.

An interrupted or failed run (exception, Ctrl-C, kill) never leaves a half-written file
at the target path; at worst a ``.<name>.*.tmp`` file in the same folder, which a kill
-9 cannot clean up but which is never mistaken for output.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from .errors import OutputExistsError, SbcError

__all__ = ["atomic_path", "check_writable"]


def check_writable(path: str | Path, force: bool = False) -> Path:
    """Return ``path`` as a Path; raise if it exists and ``force`` is false, or its folder is missing."""
    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError(path)
    if path.exists() and path.is_dir():
        raise SbcError("is a directory, expected a file path", path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise SbcError("output folder does not exist", parent)
    return path


@contextlib.contextmanager
def atomic_path(path: str | Path, force: bool = False) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; on success rename it to ``path``.

    On any exception (including KeyboardInterrupt) the temporary file is removed and the
    target is left as it was.
    """
    path = check_writable(path, force)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp creates 0600; outputs get the usual permissions of a new file
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise
