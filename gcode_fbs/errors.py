"""Error types of gcode-fbs.

Every error derives from a builtin (``ValueError`` or ``OSError``) so callers that
do not know this package can still catch it.  Errors about the input carry the
file and the 1-based line number; ``cli.py`` is the one place that turns them
into a message and an exit code.
"""

from __future__ import annotations


class GcodeFbsError(Exception):
    """Base of every error this package raises on purpose.

    Parameters
    ----------
    message : str
        What is wrong, in words a user understands.
    path : str or None
        The file the problem is in, if any.
    line : int or None
        1-based line number in ``path``, if the problem belongs to a line.
    """

    def __init__(self, message: str, *, path: str | None = None, line: int | None = None):
        super().__init__(message)
        self.message = message
        self.path = path
        self.line = line

    def located(self, path: str | None = None, line: int | None = None) -> GcodeFbsError:
        """Fill in the location where it is not known yet, and return self."""
        if self.path is None and path is not None:
            self.path = path
        if self.line is None and line is not None:
            self.line = line
        return self

    def __str__(self) -> str:
        where = ""
        if self.path is not None and self.line is not None:
            where = f"{self.path}:{self.line}: "
        elif self.path is not None:
            where = f"{self.path}: "
        elif self.line is not None:
            where = f"line {self.line}: "
        return where + self.message


class GcodeError(GcodeFbsError, ValueError):
    """The G-code cannot be read or interpreted."""


class ProfileError(GcodeFbsError, ValueError):
    """A machine profile is invalid (unknown key, value out of range, unstable model)."""


class PlanningError(GcodeFbsError, ValueError):
    """The motion cannot be planned (e.g. a move outside the machine's reach)."""


class CompensationError(GcodeFbsError, ValueError):
    """Compensation cannot proceed safely (ill-conditioned window, correction too large)."""


class OutputError(GcodeFbsError, OSError):
    """The result cannot be written (read-only destination, full disk)."""
