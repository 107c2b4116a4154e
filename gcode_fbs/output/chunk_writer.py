"""The interface shared by the writers ``process_file`` streams a trajectory into.

Three writers implement :class:`ChunkWriter`: the timed G-code writer
(:class:`gcode_fbs.output.writer.TimedGcodeWriter`), the samples writer
(:class:`gcode_fbs.output.samples_writer.SamplesWriter`) and the step-table writer
(:class:`gcode_fbs.output.steps.StepTableChunkWriter`).  The pipeline hands each one the
chunks in order, then :class:`RunTotals` at the end; the writer owns its header and
trailer text and reports :class:`WriterStats` for the run's summary.

Light on purpose (no numpy): the dataclasses only carry numbers between the parts.
"""

from __future__ import annotations

import pathlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

__all__ = ["ChunkWriter", "RunTotals", "WriterStats", "WrittenRates"]


@dataclass(frozen=True)
class RunTotals:
    """What the pipeline knows once every chunk is written (a writer's trailer may report it)."""

    #: planned duration, s (the instant of the last sample written)
    duration_s: float
    #: command samples :func:`gcode_fbs.safety.guard_chunk` clamped onto the travel
    clamped_samples: int
    #: every set of motion limits the planner used (the profile's, and those the file's M201/M204.. set)
    limits_used: Sequence[Any] = ()


@dataclass(frozen=True)
class WriterStats:
    """The writer's share of the run summary; None where a writer has no such figure."""

    segments: int | None = None
    moving_time_s: float | None = None
    passthrough_lines: int | None = None
    inserted_lines: int | None = None
    max_deviation_mm: float | None = None
    peak_speed_mm_s: float | None = None
    peak_accel_mm_s2: float | None = None
    over_extrusion_segments: int | None = None
    merged_points: int | None = None


@dataclass(frozen=True)
class WrittenRates:
    """The peak speed and per-axis acceleration of the segments written so far, and the limits they must keep.

    The limits are those the writer's inserted firmware lines set
    (:func:`gcode_fbs.safety.check_written_rates` compares them).
    """

    peak_speed_mm_s: float
    peak_speed_t_s: float
    peak_accel_mm_s2: float
    peak_accel_t_s: float
    velocity_limit_mm_s: float
    accel_limit_mm_s2: float


class ChunkWriter(Protocol):
    """A streaming, atomic writer of planned (or compensated) chunks."""

    def write_chunk(self, chunk: Any) -> None:
        """Write one :class:`gcode_fbs.planning.Chunk` (chunks come in order)."""

    def finish(self, totals: RunTotals) -> pathlib.Path:
        """Write the trailer, commit the output (rename it into place) and return its path."""

    def abort(self) -> None:
        """Drop everything written; leave no file."""

    def stats(self) -> WriterStats:
        """The figures of the run summary this writer knows."""

    def written_rates(self) -> WrittenRates | None:
        """The written segments' peak rates against the firmware limits they must keep; None: nothing to check."""
