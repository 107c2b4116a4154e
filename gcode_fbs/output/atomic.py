"""A file written whole or not at all: through a temporary file beside it, renamed into place.

:class:`AtomicFile` is the mechanism (the streaming writers use it directly);
:func:`write_atomically` is the one-call form for outputs produced at once (step
tables, identified profiles, plots).  Nothing here imports the writers: they import it.
"""

from __future__ import annotations

import os
import pathlib
import tempfile
from collections.abc import Callable
from typing import BinaryIO

from ..errors import OutputError

__all__ = ["AtomicFile", "write_atomically"]


class AtomicFile:
    """A binary file written beside ``dst`` and renamed onto it when complete."""

    def __init__(self, dst: str | os.PathLike):
        self.dst = pathlib.Path(dst)
        folder = self.dst.parent if str(self.dst.parent) else pathlib.Path(".")
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{self.dst.name}.", suffix=".tmp", dir=folder)
        except OSError as exc:
            raise OutputError(f"cannot write in {folder}: {exc.strerror or exc}", path=str(self.dst)) from None
        self.tmp = pathlib.Path(tmp)
        # mkstemp creates the file 0600; give the output the mode a newly created file
        # gets (0666 less the umask); set_mode changes it (--in-place keeps the input's).
        try:
            os.fchmod(fd, _usual_mode())
        except OSError:
            pass
        self.fh: BinaryIO = os.fdopen(fd, "wb", buffering=1 << 20)

    def set_mode(self, mode: int) -> None:
        """Give the output file this mode (permission bits)."""
        try:
            os.chmod(self.tmp, mode)
        except OSError:
            pass

    def commit(self) -> None:
        try:
            self.fh.close()
            os.replace(self.tmp, self.dst)
        except OSError as exc:
            self.abort()
            raise OutputError(f"cannot write the output: {exc.strerror or exc}", path=str(self.dst)) from None

    def abort(self) -> None:
        try:
            self.fh.close()
        finally:
            try:
                self.tmp.unlink()
            except FileNotFoundError:
                pass


def _usual_mode() -> int:
    """0666 less the process umask (what ``open(..., 'w')`` would create)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def write_atomically(dst: str | os.PathLike, write: Callable[[BinaryIO], object]) -> None:
    """Call ``write(fh)`` on a temporary file beside ``dst``, sync it, and rename it onto ``dst``.

    On any failure the temporary file is removed and ``dst`` is left as it was; an
    ``OSError`` becomes an :class:`~gcode_fbs.errors.OutputError` naming ``dst``.
    """
    out = AtomicFile(dst)
    try:
        write(out.fh)
        out.fh.flush()
        os.fsync(out.fh.fileno())
    except BaseException as exc:
        out.abort()
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            raise OutputError(f"cannot write: {exc.strerror or exc}", path=str(dst)) from exc
        raise
    out.commit()
