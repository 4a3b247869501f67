"""Errors that the command line reports as one line (no traceback unless ``--debug``)."""

from __future__ import annotations


class MocapError(Exception):
    """A failure caused by the input or the environment, reported to the user as one line (exit code 1)."""


class FormatError(MocapError, ValueError):
    """A file that does not follow its format: names the file, the line (when known) and what was expected."""

    def __init__(self, path: str, message: str, line: int | None = None):
        self.path = path
        self.line = line
        self.message = message
        where = f"{path}:{line}" if line is not None else str(path)
        super().__init__(f"{where}: {message}")


class MocapWarning(UserWarning):
    """Something the user should know about a result that is still written (the command line prints it as
    one ``warning:`` line on stderr)."""


class UsageError(MocapError):
    """A bad command-line request (exit code 2)."""
