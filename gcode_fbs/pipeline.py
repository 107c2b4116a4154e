"""``process_file``: reader -> planner -> compensator -> writer, streaming (the Python API).

The CLI's ``gcode-fbs process`` and any host integration (e.g. an OctoPrint
plugin) call :func:`process_file`.  Memory stays bounded however long the print:
events are read lazily, the planner emits chunks of samples, the compensator
streams, and the writer writes as it goes.

:func:`process_file` is four named stages: :func:`validate_job` (the arguments checked
and resolved into a :class:`Job`), :func:`build_stages` (reader, the event conditioning
of :mod:`gcode_fbs.pipeline_stages`, planner, compensator, and a writer of
:class:`gcode_fbs.output.chunk_writer.ChunkWriter`), :func:`run_stages` (stream, check,
write, commit) and :func:`summarise` (a :class:`ProcessSummary`, returned as its
``as_dict()``).

Before a chunk is written, :func:`gcode_fbs.safety.guard_chunk` checks it (the
planned path inside the travel / a delta's reach, the correction within
``safety.max_correction_mm``, the command inside the travel), and with timed
G-code the written segments are checked against the firmware limits the inserted
lines set; every failure names the source line.

Timed G-code gets the limit lines of :mod:`gcode_fbs.output.firmware_lines`, whatever
the compensation mode (with ``none`` too, each G1's F carries the planned jerk-limited
timing, which the firmware's own acceleration and minimum-segment-time rules would
otherwise re-plan): raised before every stretch of timed G1s, the normal limits
before every line where the firmware moves by itself and after the last move.
``options={"firmware_lines": 0}`` (``--no-firmware-lines``) leaves them out.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import pathlib
import time
from collections.abc import Callable, Iterator
from typing import Any

from . import compensation as comp_table, safety
from .errors import GcodeError, GcodeFbsError, OutputError
from .gcode.header import already_processed
from .output.chunk_writer import ChunkWriter, RunTotals, WriterStats
from .pipeline_stages import Realigner, aligned, at_boundaries, firmware_travel_s, refuse_feed_override  # noqa: F401
from .planning import LIMITS_MODES, POLICIES, Chunk, Planner, Reposition

FORMATS = ("gcode", "samples", "steps")
#: Rest added before the first and after the last move, s, unless the compensator
#: asks for more (attribute ``pad_s``): room to pre-actuate and to settle.
DEFAULT_PAD_S = 0.25
CHUNK_SAMPLES = 65536


def _count_lines(path: pathlib.Path) -> int:
    n = 0
    last = b"\n"
    with open(path, "rb") as fh:
        while True:
            buf = fh.read(1 << 22)
            if not buf:
                break
            n += buf.count(b"\n")
            last = buf[-1:]
    return n + (last != b"\n")


def file_extruder(src: pathlib.Path, default: Any, *, strict: bool = False) -> Any:
    """The nozzle and filament the slicer wrote in the file's header, else ``default`` (the profile's);
    see :func:`gcode_fbs.gcode.filament.file_extruder`."""
    from .gcode.filament import file_extruder as header_extruder  # noqa: PLC0415

    return header_extruder(src, default, strict=strict)



# ---------------------------------------------------------------------------- the job
@dataclasses.dataclass(frozen=True)
class Job:
    """A validated request of :func:`process_file`: the paths, and every setting resolved."""

    src: pathlib.Path
    dst: pathlib.Path
    profile: Any
    #: the compensation's resolved name (never 'auto'), and its builder's options
    mode: str
    comp_options: dict
    fmt: str
    limits_mode: str
    #: the junction policy (the profile's unless given)
    junction: str
    #: rest before the first and after the last move, s (at least the compensator's ``pad_s``)
    pad_s: float
    tolerance_mm: float
    max_segments_per_s: float
    arc_tolerance_mm: float
    firmware_lines: bool
    step_rules: bool
    in_place: bool
    notes: tuple[str, ...]
    #: the firmware's normal limits (restored wherever it moves by itself)
    normal: Any


def _check_paths(src: Any, dst: Any, *, fmt: str, in_place: bool) -> tuple[pathlib.Path, pathlib.Path]:
    """The input and output paths (the output is the input with ``in_place``), and the format checked."""
    src_p = pathlib.Path(src)
    if in_place:
        dst = src if dst is None else dst
    if dst is None:
        raise OutputError("no output given", path=str(src_p))
    dst_p = pathlib.Path(dst)
    if fmt not in FORMATS:
        raise GcodeFbsError(f"unknown format {fmt!r}; choose from: {', '.join(FORMATS)}")
    return src_p, dst_p


def _check_target(src_p: pathlib.Path, dst_p: pathlib.Path, *, fmt: str, in_place: bool, force: bool) -> None:
    """Refuse a missing input, an output that would replace it (unless ``in_place``), and a file already processed."""
    if not src_p.is_file():
        raise OutputError("no such input file", path=str(src_p))
    try:
        same = dst_p.exists() and os.path.samefile(src_p, dst_p)
    except OSError:
        same = False
    same = same or src_p.resolve() == dst_p.resolve()
    if in_place:
        if not same:
            raise OutputError("--in-place writes over the input; do not give another output", path=str(dst_p))
        if fmt != "gcode":
            raise OutputError(f"--in-place writes G-code; --format {fmt} needs an output file", path=str(src_p))
    elif same:
        raise OutputError("the output would overwrite the input; choose another OUTPUT", path=str(dst_p))
    if not force and already_processed(src_p):
        raise GcodeError("this file was already written by gcode-fbs (its header says so); compensating it twice "
                         "would be wrong: process the original, or pass --force", path=str(src_p), line=1)


def validate_job(
    src: Any, dst: Any, *, profile: Any, compensation: str = "auto", fmt: str = "gcode", limits_mode: str = "min",
    junction: str | None = None, options: dict | None = None, in_place: bool = False, force: bool = False,
    notes: list[str] | None = None,
) -> tuple[Job, Any]:
    """Check the arguments of :func:`process_file` and resolve them: the :class:`Job` and its first compensator.

    The compensator is built here because its builder validates its options and its
    ``pad_s`` sets the job's.
    """
    src_p, dst_p = _check_paths(src, dst, fmt=fmt, in_place=in_place)
    if limits_mode not in LIMITS_MODES:
        raise GcodeFbsError(f"unknown limits mode {limits_mode!r}; choose from: {', '.join(LIMITS_MODES)}")
    if junction is not None and junction not in POLICIES:
        raise GcodeFbsError(f"unknown junction policy {junction!r}; choose from: {', '.join(POLICIES)}")
    _check_target(src_p, dst_p, fmt=fmt, in_place=in_place, force=force)
    if isinstance(profile, (str, os.PathLike)):
        from .profiles import load_profile  # noqa: PLC0415

        profile = load_profile(profile)
    options = dict(options or {})
    pad_s = float(options.pop("pad_s", DEFAULT_PAD_S))
    tol_mm = float(options.pop("tolerance_mm", profile.writer.tolerance_mm))
    seg_rate = float(options.pop("max_segments_per_s", profile.writer.max_segments_per_s))
    arc_tol = float(options.pop("arc_tolerance_mm", 0.01))
    insert_fw = bool(options.pop("firmware_lines", True))
    step_rules = bool(options.pop("step_rules", True))
    mode = comp_table.resolve(compensation, profile.kind, profile)
    compensator = comp_table.build(mode, profile, dict(options))
    pad_s = max(pad_s, float(getattr(compensator, "pad_s", 0.0) or 0.0))
    job = Job(
        src=src_p, dst=dst_p, profile=profile, mode=mode, comp_options=dict(options), fmt=fmt, limits_mode=limits_mode,
        junction=junction or profile.junction, pad_s=pad_s, tolerance_mm=tol_mm, max_segments_per_s=seg_rate,
        arc_tolerance_mm=arc_tol, firmware_lines=insert_fw, step_rules=step_rules, in_place=in_place,
        notes=tuple(notes or ()), normal=profile.firmware.resolved(profile.limits),
    )
    return job, compensator


# ---------------------------------------------------------------------------- the stages
@dataclasses.dataclass
class Stages:
    """The parts of one run, built and connected: events -> planner -> realigner (compensator) -> writer."""

    events: Iterator[Any]
    planner: Planner
    align: Realigner
    writer: ChunkWriter
    #: the input's line count (for progress; 0 without a progress callback)
    total_lines: int


def _build_writer(job: Job) -> ChunkWriter:
    """The writer of the job's format (it creates its temporary output file)."""
    profile = job.profile
    if job.fmt == "gcode":
        from .output.step_rules import StepRules  # noqa: PLC0415
        from .output.writer import TimedGcodeWriter  # noqa: PLC0415

        mode_bits = None
        if job.in_place:
            try:
                mode_bits = job.src.stat().st_mode & 0o7777
            except OSError:
                mode_bits = None
        rules = StepRules.from_profile(profile, file_extruder(job.src, profile.extruder)) if job.step_rules else None
        return TimedGcodeWriter.for_profile(
            job.dst, profile, compensation=job.mode, limits_mode=job.limits_mode, junction=job.junction,
            tolerance_mm=job.tolerance_mm, max_segments_per_s=job.max_segments_per_s, normal=job.normal,
            notes=job.notes, firmware_lines=job.firmware_lines, rules=rules, mode=mode_bits,
        )
    if job.fmt == "steps":
        from .output.steps import StepTableChunkWriter  # noqa: PLC0415

        return StepTableChunkWriter(job.dst, profile, extra={"compensation": job.mode, "source": job.src.name})
    from .output.samples_writer import SamplesWriter  # noqa: PLC0415

    return SamplesWriter(job.dst)


def build_stages(job: Job, compensator: Any, *, count_lines: bool = False) -> Stages:
    """Connect the reader, the planner, the compensator and the writer for ``job``."""
    from .gcode.reader import read_events  # noqa: PLC0415  (keeps `import gcode_fbs.pipeline` light)

    profile = job.profile
    total_lines = _count_lines(job.src) if count_lines else 0
    planner = Planner(
        profile.limits,
        junction=job.junction,
        limits_mode=job.limits_mode,
        sample_period_s=profile.sample_period_s,
        chunk_samples=CHUNK_SAMPLES,
        pad_start_s=job.pad_s,
        pad_end_s=job.pad_s,
        initial_position_mm=(*profile.home_mm, 0.0),
        reposition_rest_s=0.0 if job.mode == "none" else job.pad_s,
    )
    writer = _build_writer(job)
    rebuild = None if job.mode == "none" else (lambda: comp_table.build(job.mode, profile, dict(job.comp_options)))
    deposit = None
    if getattr(compensator, "takes_payload", False):  # a bed-slinger's schedule: the mass deposited from E
        from .planning.deposition import DepositedMass  # noqa: PLC0415

        ext = file_extruder(job.src, profile.extruder, strict=True)
        deposit = DepositedMass(ext.filament_diameter_mm, ext.filament_density_g_cm3)
    align = Realigner(compensator, rebuild, deposit)
    events = read_events(job.src, path=str(job.src), home_mm=tuple(profile.home_mm),
                         arc_tolerance_mm=job.arc_tolerance_mm, firmware_travel=job.fmt == "gcode")
    events = at_boundaries(refuse_feed_override(events, str(job.src)), 0.0 if job.mode == "none" else job.pad_s,
                           job.normal)
    if job.fmt == "gcode" and profile.writer.firmware == "klipper":  # Z moves and G4s at rest (firmware/stages.py)
        from .firmware.stages import z_moves_apart  # noqa: PLC0415

        events = z_moves_apart(events, 0.0 if job.mode == "none" else job.pad_s)
    return Stages(events, planner, align, writer, total_lines)


# ---------------------------------------------------------------------------- the run
@contextlib.contextmanager
def _located(src: pathlib.Path) -> Iterator[None]:
    """A failure of the core gets the input's path (its line it carries already)."""
    try:
        yield
    except GcodeFbsError as exc:
        raise exc.located(str(src)) from None


@contextlib.contextmanager
def _writing(dst: pathlib.Path) -> Iterator[None]:
    """An ``OSError`` while writing becomes an OutputError naming the output."""
    try:
        yield
    except OSError as exc:
        if isinstance(exc, GcodeFbsError):
            raise
        raise OutputError(f"cannot write the output: {exc.strerror or exc}", path=str(dst)) from None


class _Sink:
    """Checks every chunk, writes it, checks what was written; counts what went out."""

    def __init__(self, job: Job, writer: ChunkWriter):
        from .metrics import EffortMeter  # noqa: PLC0415

        self.job = job
        self.writer = writer
        self.effort = EffortMeter(job.profile, job.profile.sample_period_s)  # the command's peak actuator velocity / accel
        self.samples = 0
        self.duration_s = 0.0
        self.clamped = 0
        self.align: Any = None  # set by run_stages: the source of the effort failures
        self.effort_notes: list[str] = []
        self._noted: set[int] = set()

    def note_effort(self, ready: Chunk) -> None:
        """Windows whose command could not meet the [actuators] bounds (issue 16): their line and time."""
        fails = self.align.effort_failures() if self.align is not None else []
        for i, axis, f in sorted(fails, key=lambda t: t[0]):
            if id(f) in self._noted or i >= ready.start_index + len(ready):
                continue
            self._noted.add(id(f))
            k = min(max(i - ready.start_index, 0), len(ready) - 1)
            self.effort_notes.append(f"line {int(ready.line[k])}: t = {float(ready.t_s[k]):.3f} s: {axis} command "
                                     f"{f.quantity} {f.value:.0f} over the actuator bound {f.limit:.0f} "
                                     f"(the window's most bounded command written)")

    def emit(self, ready: Chunk) -> None:
        job = self.job
        self.note_effort(ready)
        with _located(job.src):
            self.clamped += safety.guard_chunk(ready, job.profile)
        # after the guard: its errors first, and the clamped command is what is written
        self.effort.push(ready.xyz_mm, [mk.index - ready.start_index for mk in ready.markers
                                        if isinstance(mk.event, Reposition)])
        with _writing(job.dst):
            self.writer.write_chunk(ready)
        rates = self.writer.written_rates()  # with the firmware lines inserted: what they allow
        if rates is not None:
            with _located(job.src):
                safety.check_written_rates(rates, ready, sample_period_s=job.profile.sample_period_s,
                                           compensated=job.mode != "none")
        self.samples += len(ready)
        self.duration_s = float(ready.t_s[-1])


def _stream(st: Stages, sink: _Sink, progress: Callable[[int, int], None] | None) -> None:
    """Every event through the planner and the compensator into the sink, in order."""
    src = str(sink.job.src)
    last_line = 0
    for ev in st.events:
        try:
            chunks = st.planner.feed(ev)
        except GcodeFbsError as exc:
            raise exc.located(src, getattr(ev, "line", None)) from None
        for ch in chunks:
            for ready in aligned(st.align, ch, src):
                sink.emit(ready)
            if progress:
                ln = int(ch.line[-1])
                if ln > last_line:
                    last_line = ln
                    progress(last_line, st.total_lines)
    for ch in st.planner.finish():
        for ready in aligned(st.align, ch, src):
            sink.emit(ready)
    for ready in st.align.finish():
        sink.emit(ready)
    if progress:
        progress(st.total_lines, st.total_lines)


def run_stages(job: Job, st: Stages, progress: Callable[[int, int], None] | None = None) -> tuple[_Sink, pathlib.Path]:
    """Stream the job, then let the writer write its trailer and commit; on any failure it leaves no file."""
    sink = _Sink(job, st.writer)
    sink.align = st.align
    try:
        _stream(st, sink, progress)
        with _writing(job.dst):
            out_path = st.writer.finish(RunTotals(sink.duration_s, sink.clamped, st.planner.limits_used))
    except BaseException:
        st.writer.abort()
        raise
    return sink, out_path


# ---------------------------------------------------------------------------- the summary
@dataclasses.dataclass(frozen=True)
class ProcessSummary:
    """What :func:`process_file` did; :meth:`as_dict` is the summary it returns."""

    input: str
    output: str
    profile: str
    compensation: str
    format: str
    limits: str
    junction: str
    samples: int
    duration_s: float
    moves: int
    stops: int
    writer: WriterStats
    clamped_samples: int
    #: the command's peak actuator velocity and acceleration (:class:`gcode_fbs.metrics.PeakEffort`)
    effort: Any
    tolerance_mm: float
    warning_messages: list[str]
    #: the number of warnings (``warning_messages`` holds the first 20)
    warnings: int
    wall_s: float
    #: windows whose command could not meet the [actuators] bounds (issue 16): line, time, axis, value
    effort_messages: tuple[str, ...] = ()

    def as_dict(self) -> dict:
        """The summary's keys in their documented order (the CLI, batch and the OctoPrint plugin read them)."""
        w = self.writer
        return {
            "input": self.input,
            "output": self.output,
            "profile": self.profile,
            "compensation": self.compensation,
            "format": self.format,
            "limits": self.limits,
            "junction": self.junction,
            "samples": self.samples,
            "duration_s": self.duration_s,
            "moves": self.moves,
            "stops": self.stops,
            "segments": w.segments,
            "moving_time_s": w.moving_time_s,
            "passthrough_lines": w.passthrough_lines,
            "inserted_lines": w.inserted_lines,
            "clamped_samples": self.clamped_samples,
            "max_deviation_mm": w.max_deviation_mm,
            "peak_speed_mm_s": w.peak_speed_mm_s,
            "peak_accel_mm_s2": w.peak_accel_mm_s2,
            "command_peak_velocity_mm_s": self.effort.max_velocity_mm_s,  # over the actuators (metrics.EffortMeter)
            "command_peak_accel_mm_s2": self.effort.max_accel_mm_s2,
            "command_effort": self.effort.as_dict(),
            "tolerance_mm": self.tolerance_mm,
            "over_extrusion_segments": w.over_extrusion_segments,
            "merged_points": w.merged_points,
            "warnings": self.warnings,
            "warning_messages": self.warning_messages,
            "wall_s": self.wall_s,
            "effort_failures": len(self.effort_messages),
            "effort_messages": list(self.effort_messages[:20]),
        }


def summarise(job: Job, st: Stages, sink: _Sink, out_path: pathlib.Path, t_wall: float) -> ProcessSummary:
    """The run's summary (``t_wall``: ``time.perf_counter()`` at the start)."""
    warnings = st.planner.warnings
    return ProcessSummary(
        input=str(job.src), output=str(out_path), profile=job.profile.name, compensation=job.mode, format=job.fmt,
        limits=job.limits_mode, junction=job.junction, samples=sink.samples, duration_s=sink.duration_s,
        moves=st.planner.segments, stops=st.planner.stops, writer=st.writer.stats(), clamped_samples=sink.clamped,
        effort=sink.effort.result(),
        tolerance_mm=job.tolerance_mm, warnings=len(warnings),
        warning_messages=[f"line {w.line}: {w.message}" for w in warnings[:20]], wall_s=time.perf_counter() - t_wall,
        effort_messages=tuple(sink.effort_notes),
    )


def process_file(
    src: str | os.PathLike,
    dst: str | os.PathLike | None,
    *,
    profile: Any,
    compensation: str = "auto",
    fmt: str = "gcode",
    limits_mode: str = "min",
    junction: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    options: dict | None = None,
    in_place: bool = False,
    force: bool = False,
    notes: list[str] | None = None,
) -> dict:
    """Plan (and compensate) a G-code file and write the result.

    Parameters
    ----------
    src, dst : path
        Input G-code and output file (``dst`` is written atomically and must not be
        ``src``, unless ``in_place``).
    profile : Profile or str
        A loaded :class:`gcode_fbs.profiles.Profile`, or a name / path for ``load_profile``.
    compensation : str
        ``'auto'`` or a name from :func:`gcode_fbs.compensation.names`.
    fmt : {'gcode', 'samples', 'steps'}
        Timed G-code; the sampled trajectory (CSV, or NPZ when ``dst`` ends in ``.npz``);
        or the motors' step table (:mod:`gcode_fbs.output.steps`; ``.npz`` is appended if missing).
    limits_mode : {'profile', 'gcode', 'min'}
    junction : {'deviation', 'square-corner', 'exact-stop'} or None
        None: the profile's policy.
    progress : callable(done_lines, total_lines), optional
    options : dict, optional
        Passed to the compensator's builder; the pipeline itself reads
        ``pad_s`` (rest before and after the motion), ``tolerance_mm`` and
        ``max_segments_per_s`` (override the profile's writer settings),
        ``arc_tolerance_mm``, ``firmware_lines`` (0: insert no limit lines, see
        :mod:`gcode_fbs.output.firmware_lines`) and ``step_rules`` (0: write segments
        without the firmware's per-move rules of :mod:`gcode_fbs.output.step_rules`).
    in_place : bool
        Replace ``src`` with the result (``dst`` must be None or ``src``; G-code only):
        written beside it and renamed over it only when complete, keeping its mode.
    force : bool
        Process a file gcode-fbs already wrote (refused otherwise: never compensate twice).
    notes : list of str, optional
        More header comment lines (e.g. the slicer's final output name).

    Returns
    -------
    dict
        Summary (:meth:`ProcessSummary.as_dict`): input, output, profile, compensation,
        format, limits, junction, samples, duration_s, moves, stops, segments,
        moving_time_s (time the G1s take), passthrough_lines, inserted_lines,
        clamped_samples, max_deviation_mm, peak_speed_mm_s, peak_accel_mm_s2,
        command_peak_velocity_mm_s, command_peak_accel_mm_s2 and command_effort (the
        command's peak actuator velocity / acceleration, per actuator in the last),
        tolerance_mm, over_extrusion_segments, merged_points, warnings (count),
        warning_messages (first 20), wall_s; the writer's figures are None for the
        samples and step formats.

    Raises
    ------
    GcodeFbsError
        Every user-facing failure (the output is then not written; the input is never touched).
    """
    t_wall = time.perf_counter()
    job, compensator = validate_job(src, dst, profile=profile, compensation=compensation, fmt=fmt,
                                    limits_mode=limits_mode, junction=junction, options=options, in_place=in_place,
                                    force=force, notes=notes)
    stages = build_stages(job, compensator, count_lines=bool(progress))
    sink, out_path = run_stages(job, stages, progress)
    return summarise(job, stages, sink, out_path, t_wall).as_dict()
