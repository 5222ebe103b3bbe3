"""The factory's errors: one base, four kinds, and the exit code the `factory` command ends with for each.

Every error the factory raises on purpose derives from :class:`FactoryError` and from one kind below, and keeps the
built-in flavour its callers rely on (a spec error is still a ``ValueError``, an output error a ``RuntimeError``).
The command-line interface maps the kind to an exit code in one place (``factory.cli``); a message always names the
thing and the reason.

=========  =================================================================  =========
exit code  kind                                                               class
=========  =================================================================  =========
1          refused: the request conflicts with what exists (another job's    Refused,
           output, a folder in use, a dataset that would be overwritten),    AlreadyExists
           or work that failed
2          usage: a wrong option or argument (click's own)
3          bad input: a spec, file or data that is invalid or damaged        BadInput,
                                                                              CorruptDataError
4          not found: a named file, folder, preset or object that is absent  NotFound
5          unavailable: a service (a Ray cluster) that cannot be reached,    Unavailable,
           or a filesystem that cannot take a write (full, read-only)        StorageError
130        interrupted (Ctrl-C)                                               Interrupted
=========  =================================================================  =========
"""

from __future__ import annotations

EXIT_REFUSED = 1
EXIT_USAGE = 2
EXIT_BAD_INPUT = 3
EXIT_NOT_FOUND = 4
EXIT_UNAVAILABLE = 5
EXIT_INTERRUPTED = 130


class FactoryError(Exception):
    """Base of every error the factory raises on purpose; :func:`exit_code` says how `factory` ends on it."""


class Refused(FactoryError):
    """The request conflicts with what exists, or the work it asked for failed."""


class BadInput(FactoryError):
    """A spec, a file or data that is invalid."""


class CorruptDataError(BadInput):
    """Stored data that cannot be decoded or does not match what recorded it (checksum, manifest, schema)."""


class NotFound(FactoryError):
    """A named file, folder, preset or object that does not exist."""


class Unavailable(FactoryError):
    """A service the command needs (a Ray cluster) cannot be started or reached."""


class StorageError(Unavailable, OSError):
    """A filesystem that cannot take a write: no space left, over quota, read-only, permission denied."""

    def __init__(self, where: str, reason: str) -> None:
        super().__init__(f"{where}: {reason}")
        self.where, self.reason = where, reason


class Interrupted(FactoryError):
    """Stopped by Ctrl-C, with what was committed kept."""


class AlreadyExists(Refused):
    """A folder or file that the request would overwrite; datasets, exports and runs never are."""


# Keyed by `type`, not `type[FactoryError]`: `exit_code` looks up every class of an error's MRO, `object` included.
_CODES: dict[type, int] = {
    Refused: EXIT_REFUSED,
    BadInput: EXIT_BAD_INPUT,
    NotFound: EXIT_NOT_FOUND,
    Unavailable: EXIT_UNAVAILABLE,
    Interrupted: EXIT_INTERRUPTED,
}


def exit_code(error: FactoryError) -> int:
    """The `factory` command's exit code for ``error`` (module docstring): that of the first kind in its class's
    method resolution order, so an error of two kinds takes the one its class names first."""
    return next((_CODES[kind] for kind in type(error).__mro__ if kind in _CODES), EXIT_REFUSED)
