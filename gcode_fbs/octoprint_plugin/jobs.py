"""What the plugin's queue holds and how its files are named (no OctoPrint, no numpy).

A result is ``<stem>_fbs<ext>`` beside its source and carries the ``gcode_fbs``
metadata key (:func:`metadata_for`).
"""

from __future__ import annotations

import pathlib
import time
from dataclasses import dataclass, field
from typing import Any

from ..gcode.header import already_processed

TAG_SUFFIX = "_fbs"
METADATA_KEY = "gcode_fbs"
GCODE_EXTENSIONS = (".gcode", ".gco", ".g")


def result_name(name: str) -> str:
    """``part.gcode`` -> ``part_fbs.gcode``."""
    p = pathlib.PurePosixPath(name)
    return f"{p.stem}{TAG_SUFFIX}{p.suffix or '.gcode'}"


def result_path(path: str) -> str:
    """The storage path of a file's result (beside it)."""
    p = pathlib.PurePosixPath(path)
    return str(p.with_name(result_name(p.name)))


def is_tagged_name(name: str) -> bool:
    """True for a name this plugin produced (``*_fbs.gcode``)."""
    return pathlib.PurePosixPath(name).stem.endswith(TAG_SUFFIX)


def is_gcode_name(name: str) -> bool:
    return pathlib.PurePosixPath(name).suffix.lower() in GCODE_EXTENSIONS


#: True when the file starts with a gcode-fbs header (it is already converted).
has_fbs_header = already_processed


class Cancelled(Exception):
    """Raised by a convert function that was stopped; the job stays queued."""


@dataclass
class Job:
    """One queued conversion: a file in one of OctoPrint's storages."""

    location: str
    path: str
    queued_at_s: float = field(default_factory=time.time)

    @property
    def key(self) -> tuple[str, str]:
        return (self.location, self.path)


@dataclass
class JobResult:
    """What happened to a job: ``done``, ``failed``, ``refused``, ``skipped`` or ``interrupted``."""

    job: Job
    status: str
    message: str = ""
    output_path: str | None = None
    summary: dict = field(default_factory=dict)
    wall_s: float = 0.0
    at_s: float = field(default_factory=time.time)

    def as_dict(self) -> dict:
        d = {"path": self.job.path, "location": self.job.location, "status": self.status, "message": self.message,
             "at": round(self.at_s, 3), "wall_s": round(self.wall_s, 3)}
        if self.output_path:
            d["output"] = self.output_path
        for k in ("compensation", "duration_s", "segments", "input_bytes", "output_bytes", "size_ratio"):
            if k in self.summary:
                d[k] = self.summary[k]
        return d


def done_message(stored: str, summary: dict) -> str:
    bits = [f"converted to {stored}"]
    if "compensation" in summary:
        bits.append(f"compensation {summary['compensation']}")
    if summary.get("output_bytes") is not None:
        bits.append(f"{summary['output_bytes'] / 1e6:.1f} MB, {summary.get('size_ratio')}x the input's size")
    return "; ".join(bits)


def metadata_for(job: Job, summary: dict, *, profile: str, compensation: str, version: str) -> dict[str, Any]:
    """The metadata stored under :data:`METADATA_KEY` on a converted file."""
    keep = ("compensation", "duration_s", "samples", "segments", "max_deviation_mm", "warnings", "wall_s",
            "input_bytes", "output_bytes", "size_ratio")
    return {
        "source": job.path,
        "profile": profile,
        "requested_compensation": compensation,
        "version": version,
        **{k: summary[k] for k in keep if k in summary},
    }
