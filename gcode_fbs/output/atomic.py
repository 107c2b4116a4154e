"""A file written whole or not at all: through a temporary file beside it, renamed into place.

:class:`~gcode_fbs.output.writer.AtomicFile` is the mechanism (the streaming writers use it
directly); :func:`write_atomically` is the one-call form for outputs produced at once
(step tables, identified profiles, plots).
"""

from __future__ import annotations

import os
from typing import BinaryIO, Callable

from ..errors import OutputError
from .writer import AtomicFile

__all__ = ["write_atomically"]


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
