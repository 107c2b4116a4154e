"""The first line of the header gcode-fbs writes on timed G-code, and the check for it.

Light on purpose (no numpy): the OctoPrint plugin checks files with it before it
imports the pipeline.
"""

from __future__ import annotations

import os

__all__ = ["HEADER_MARK", "HEADER_WHAT", "already_processed", "first_header_line"]

#: First bytes of a file gcode-fbs wrote (its header's first line, as a comment).
HEADER_MARK = b"; gcode-fbs "
#: ... and what that line then says.
HEADER_WHAT = b"timed G-code"


def first_header_line(version: str, sample_rate_hz: float) -> str:
    """The header's first line (without the comment's ``; ``)."""
    return f"gcode-fbs {version}: {HEADER_WHAT.decode()}, planned at {sample_rate_hz:.0f} Hz"


def already_processed(path: str | os.PathLike) -> bool:
    """True when ``path`` starts with the header gcode-fbs writes on timed G-code."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(512)
    except OSError:
        return False
    first = head.split(b"\n", 1)[0]
    return first.startswith(HEADER_MARK) and HEADER_WHAT in first
