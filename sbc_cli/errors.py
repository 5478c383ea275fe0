"""One exception hierarchy for the whole library.

Library code raises these; only the CLI (``sbc_cli.cli``) turns them into a one-line message
and an exit code. Library messages name the Python parameter (``translation_m``), never a
command-line flag: an error about a parameter passes ``parameter=`` and the CLI, which alone
knows its flags, shows the flag in its place.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "SbcError",
    "InputError",
    "MeshError",
    "MapFormatError",
    "BoundsError",
    "LogError",
    "OutputExistsError",
    "UncheckedError",
]


class SbcError(Exception):
    """Base class of every error ``sbc`` reports to a user."""

    exit_code = 1

    def __init__(self, message: str, path: str | Path | None = None, *, parameter: str | None = None):
        self.path = None if path is None else Path(path)
        self.detail = message
        #: the library parameter the message is about (named in it), if any
        self.parameter = parameter
        super().__init__(f"{self.path}: {message}" if self.path is not None else message)

    def __reduce__(self):
        # pickled whole (path, parameter), as worker processes hand errors back
        return _restore, (type(self), self.args, self.__dict__.copy())


def _restore(cls, args, state):
    err = Exception.__new__(cls)
    Exception.__init__(err, *args)
    err.__dict__.update(state)
    return err


class InputError(SbcError):
    """A parameter value (a command-line option or argument, for the CLI) is not acceptable."""

    exit_code = 2


class MeshError(SbcError):
    """A mesh or URDF file cannot be used as an obstacle."""


class MapFormatError(SbcError):
    """A file is not a valid, self-contained ``sbc-esdf`` map this version can read."""


class BoundsError(InputError):
    """Pose-error bounds (inflation) are negative, not finite or out of range."""


class LogError(SbcError):
    """A flight log cannot be read or written."""


class OutputExistsError(SbcError):
    """The output file exists and ``--force`` was not given."""

    def __init__(self, path: str | Path):
        super().__init__("already exists (pass --force to overwrite)", path)


class UncheckedError(LogError):
    """A replay checked no command against any gate (a safety check that checked nothing is no all-clear).

    ``reports`` holds the replay reports when several logs were replayed (each says whether it was checked).
    """

    exit_code = 3

    def __init__(self, message: str, path: str | Path | None = None, *, parameter: str | None = None, reports=()):
        super().__init__(message, path, parameter=parameter)
        self.reports = list(reports)
