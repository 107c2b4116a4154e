"""``process_file``: reader -> planner -> compensator -> writer, streaming (the Python API).

The CLI's ``gcode-fbs process`` and any host integration (e.g. an OctoPrint
plugin) call :func:`process_file`.  Memory stays bounded however long the print:
events are read lazily, the planner emits chunks of samples, the compensator
streams, and the writer writes as it goes.

Before a chunk is written, :func:`gcode_fbs.safety.guard_chunk` checks it (the
planned path inside the travel / a delta's reach, the correction within
``safety.max_correction_mm``, the command inside the travel), and with timed
G-code the written segments are checked against the firmware limits the inserted
lines set; every failure names the source line.

Timed G-code gets the limit lines of :mod:`gcode_fbs.gcode.firmware_lines`, whatever
the compensation mode (with ``none`` too, each G1's F carries the planned jerk-limited
timing, which the firmware's own acceleration and minimum-segment-time rules would
otherwise re-plan): raised before every stretch of timed G1s, the normal limits
before every line where the firmware moves by itself and after the last move.
``options={"firmware_lines": 0}`` (``--no-firmware-lines``) leaves them out.
"""

from __future__ import annotations

import collections
import os
import pathlib
import time
from typing import Any, Callable

import numpy as np

from . import __version__
from . import compensation as comp_table
from .compensation import Identity
from .errors import CompensationError, GcodeError, GcodeFbsError, OutputError, PlanningError
from .gcode.header import already_processed, first_header_line
from .gcode.model import FeedOverride, ModalState, Move, ObjectMark, Passthrough, StateChange, Stop
from .planning import LIMITS_MODES, POLICIES, Chunk, Planner, Reposition
from .safety import FIRMWARE_LIMIT_REL_TOL

FORMATS = ("gcode", "samples", "steps")
#: Rest added before the first and after the last move, s, unless the compensator
#: asks for more (attribute ``pad_s``): room to pre-actuate and to settle.
DEFAULT_PAD_S = 0.25
CHUNK_SAMPLES = 65536


def _peak_accel(lim: Any) -> float:
    vals = [lim.accel_mm_s2] + [v for v in (lim.travel_accel_mm_s2, lim.retract_accel_mm_s2) if v < float("inf")]
    return max(vals)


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


class _Realigner:
    """Pairs the compensator's delayed output with the chunks it belongs to."""

    def __init__(self, compensator: Any, rebuild: Callable[[], Any] | None = None):
        self.c = compensator
        #: with ``rebuild``, a fresh compensator takes over at every Reposition (a G28 in the
        #: middle of the file): the machine homes there, so no correction may stream across
        #: the jump of the planned position (the old one finishes first).
        self.rebuild = rebuild
        self.n_in_c = 0  # samples pushed into the current compensator
        self.pending: collections.deque[Chunk] = collections.deque()
        self.buf: list[np.ndarray] = []
        self.nbuf = 0
        self.n_in = 0
        self.n_out = 0
        self.c_start = 0  # absolute index of the current compensator's first sample
        self._old_failures: list[tuple[int, str, Any]] = []

    def effort_failures(self) -> list[tuple[int, str, Any]]:
        """``(absolute sample, axis, EffortFailure)`` of the windows whose command could not meet the
        actuator bounds (issue 16), from every compensator so far."""
        cur = getattr(self.c, "effort_failures", None)
        now = [(self.c_start + f.sample, axis, f) for axis, f in cur()] if cur else []
        return self._old_failures + now

    def _take(self, out: np.ndarray) -> list[Chunk]:
        out = np.asarray(out, dtype=float).reshape(-1, 3)
        if out.shape[0]:
            self.buf.append(out)
            self.nbuf += out.shape[0]
        ready = []
        while self.pending and self.nbuf >= len(self.pending[0]):
            ch = self.pending.popleft()
            cat = np.concatenate(self.buf) if len(self.buf) > 1 else self.buf[0]
            cmd = cat[: len(ch)]
            if cmd is not ch.xyz_mm:
                ch.planned_xyz_mm = ch.xyz_mm
                ch.xyz_mm = cmd
            rest = cat[len(ch) :]
            self.buf = [rest] if rest.shape[0] else []
            self.nbuf = rest.shape[0]
            ready.append(ch)
        return ready

    def push(self, ch: Chunk) -> list[Chunk]:
        if isinstance(self.c, Identity):  # --compensation none: the plan is the command, nothing to pair
            self.n_in += len(ch)
            self.n_out += len(ch)
            return [ch]
        self.pending.append(ch)
        self.n_in += len(ch)
        n = len(ch)
        cuts: list[int] = []
        if self.rebuild is not None and ch.markers:
            cuts = sorted({mk.index - ch.start_index for mk in ch.markers
                           if isinstance(mk.event, Reposition) and 0 <= mk.index - ch.start_index < n})
        if not cuts:
            out = self.c.push(ch.xyz_mm)
            self.n_out += len(out)
            self.n_in_c += n
            return self._take(out)
        ready: list[Chunk] = []
        lo = 0
        for k in [*cuts, n]:
            if k > lo:
                out = self.c.push(ch.xyz_mm[lo:k])
                self.n_out += len(out)
                self.n_in_c += k - lo
                ready += self._take(out)
            if k < n and self.n_in_c:
                out = self.c.finish()  # the sample at k is the first at the new position
                self.n_out += len(out)
                ready += self._take(out)
                self._old_failures = self.effort_failures()
                self.c = self.rebuild()
                self.c_start = self.n_in - n + k
                self.n_in_c = 0
            lo = k
        return ready

    def finish(self) -> list[Chunk]:
        if isinstance(self.c, Identity):
            return []
        out = self.c.finish()
        self.n_out += len(out)
        ready = self._take(out)
        if self.n_out != self.n_in:
            raise CompensationError(f"the compensator returned {self.n_out} samples for {self.n_in}; they must match")
        return ready


def _check_written_rates(writer: Any, chunk: Chunk, limits: tuple[float, float], ts: float, mode: str) -> None:
    """Raise when the G1s written so far need more speed or acceleration than the inserted firmware lines allow.

    The line named is the source line being executed at the planned instant of the
    offending segment (``Chunk.line``).
    """
    v_max, a_max = limits
    for value, bound, t, what, unit in (
        (writer.peak_speed_mm_s, v_max, writer.peak_speed_t_s, "a speed", "mm/s"),
        (writer.peak_accel_mm_s2, a_max, writer.peak_accel_t_s, "an acceleration (per axis)", "mm/s^2"),
    ):
        if value > bound * (1.0 + FIRMWARE_LIMIT_REL_TOL):
            k = int(round(t / ts)) - chunk.start_index
            line = int(chunk.line[min(max(k, 0), len(chunk) - 1)]) or None
            err = CompensationError if mode != "none" else PlanningError
            raise err(
                f"the timed G-code needs a {what} of {value:.0f} {unit} here, above the {bound:g} {unit} the inserted "
                "firmware lines allow: lower the speed or acceleration, or check the model",
                line=line,
            )


def _xyz_offset_changes(prev: Any, ev: Any) -> bool:
    return isinstance(ev, StateChange) and tuple(ev.state.offset_mm[:3]) != tuple(prev.offset_mm[:3])


def file_extruder(src: pathlib.Path, default: Any) -> Any:
    """The nozzle and filament the slicer wrote in the file's config block, else ``default`` (the profile's)."""
    import dataclasses  # noqa: PLC0415

    from .gcode.reader import slicer_config  # noqa: PLC0415

    try:
        cfg = slicer_config(src)
    except (OSError, GcodeFbsError):
        return default
    vals = {}
    for key, field in (("nozzle_diameter", "nozzle_diameter_mm"), ("filament_diameter", "filament_diameter_mm")):
        try:
            v = float(cfg[key].split(",")[0])
        except (KeyError, ValueError, IndexError):
            continue
        if 0.05 <= v <= 5.0:
            vals[field] = v
    return dataclasses.replace(default, **vals) if vals else default


def firmware_travel_s(distance_mm: float, feed_mm_s: float, normal: Any) -> float:
    """How long the firmware takes for a travel it plans itself: a trapezoid at its normal limits, from rest to rest."""
    v = min(feed_mm_s, normal.velocity_mm_s) if feed_mm_s > 0 else normal.velocity_mm_s
    a = normal.travel_accel_mm_s2
    if distance_mm <= 0 or v <= 0 or a <= 0:
        return 0.0
    if distance_mm >= v * v / a:
        return distance_mm / v + v / a
    return 2.0 * (distance_mm / a) ** 0.5


def _at_boundaries(events: Any, settle_s: float, normal: Any):
    """Settle the command on the path wherever the firmware may move by itself, and time its own travels.

    With compensation the command leads and lags the planned path; where the firmware
    takes over (a line with ``Passthrough.firmware_moves``: homing, parking, pauses,
    macros, the travel after an object's end), stops the motion itself (a dwell ``G4``,
    ``M400``, a heating wait: any line with a ``Stop``; Klipper flushes its look-ahead
    there) or may skip what follows (an object's start and end), the command must be at
    rest on the path, so a ``Stop`` of ``settle_s`` goes before that line when XYZ moved
    since the last such rest.  A G92
    that changes X, Y or Z is bracketed by rests (the firmware sets the new position
    where its *commanded* position is).  A travel the firmware plans (``Stop('travel')``)
    gets its duration at the normal limits as its dwell (``normal`` is None: leave it).
    """
    state = ModalState()
    held: Any = None
    moved = False  # XYZ motion since the last rest on the path
    for ev in events:
        t = type(ev)
        if t is Move:
            s, e = ev.start, ev.end
            if not moved and (s[0] != e[0] or s[1] != e[1] or s[2] != e[2]):
                moved = True
        elif t is Stop and ev.reason == "travel" and normal is not None:
            ev = Stop(ev.line, firmware_travel_s(ev.travel_mm, ev.feed_mm_s, normal), "travel", ev.travel_mm,
                      ev.feed_mm_s)
        if held is not None:
            if held.firmware_moves or (ev.line == held.line and (t is Stop and ev.reason != "travel"
                                                                 or t is ObjectMark and ev.kind in ("start", "end"))):
                if moved and settle_s > 0:
                    yield Stop(held.line, settle_s, "sync")
                moved = False
                yield held
                yield ev
                held = None
                continue
            if _xyz_offset_changes(state, ev) and ev.line == held.line and settle_s > 0:
                yield Stop(held.line, settle_s, "sync")
                yield held
                yield ev
                yield Stop(held.line, settle_s, "sync")
                state = ev.state
                held = None
                moved = False
                continue
            yield held
            held = None
        if t is Passthrough:
            held = ev
            continue
        if t is StateChange:
            state = ev.state
        yield ev
    if held is not None:
        yield held


def _refuse_feed_override(events: Any, path: str):
    for ev in events:
        if type(ev) is FeedOverride and ev.percent != 100:
            raise GcodeError(f"M220 S{ev.percent:g} scales every feed rate by {ev.percent:g} %, which would change the "
                             "timing the compensation depends on: remove the line (the output sets M220 S100)",
                             path=path, line=ev.line)
        yield ev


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
        or the motors' step table (:mod:`gcode_fbs.steps`; ``.npz`` is appended if missing).
    limits_mode : {'profile', 'gcode', 'min'}
    junction : {'deviation', 'square-corner', 'exact-stop'} or None
        None: the profile's policy.
    progress : callable(done_lines, total_lines), optional
    options : dict, optional
        Passed to the compensator's builder; the pipeline itself reads
        ``pad_s`` (rest before and after the motion), ``tolerance_mm`` and
        ``max_segments_per_s`` (override the profile's writer settings),
        ``arc_tolerance_mm``, ``firmware_lines`` (0: insert no limit lines, see
        :mod:`gcode_fbs.gcode.firmware_lines`) and ``step_rules`` (0: write segments
        without the firmware's per-move rules of :mod:`gcode_fbs.gcode.step_rules`).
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
        Summary: input, output, profile, compensation, format, limits, junction,
        samples, duration_s, moves, stops, segments, moving_time_s (time the G1s take),
        passthrough_lines, inserted_lines, clamped_samples,
        max_deviation_mm, warnings (count), warning_messages (first 20), wall_s.

    Raises
    ------
    GcodeFbsError
        Every user-facing failure (the output is then not written; the input is never touched).
    """
    from .gcode.reader import read_events  # noqa: PLC0415  (keeps `import gcode_fbs.pipeline` light)
    from .gcode.firmware_lines import LimitSwitcher, normal_lines  # noqa: PLC0415
    from .gcode.step_rules import StepRules  # noqa: PLC0415
    from .gcode.writer import RATE_WINDOW, SamplesWriter, TimedGcodeWriter, firmware_notes  # noqa: PLC0415
    from .safety import guard_chunk  # noqa: PLC0415

    t_wall = time.perf_counter()
    src_p = pathlib.Path(src)
    if in_place:
        dst = src if dst is None else dst
    if dst is None:
        raise OutputError("no output given", path=str(src_p))
    dst_p = pathlib.Path(dst)
    if fmt not in FORMATS:
        raise GcodeFbsError(f"unknown format {fmt!r}; choose from: {', '.join(FORMATS)}")
    if limits_mode not in LIMITS_MODES:
        raise GcodeFbsError(f"unknown limits mode {limits_mode!r}; choose from: {', '.join(LIMITS_MODES)}")
    if junction is not None and junction not in POLICIES:
        raise GcodeFbsError(f"unknown junction policy {junction!r}; choose from: {', '.join(POLICIES)}")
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
    mode = comp_table.resolve(compensation, profile.kind)
    comp_options = dict(options)
    compensator = comp_table.build(mode, profile, dict(comp_options))
    pad_s = max(pad_s, float(getattr(compensator, "pad_s", 0.0) or 0.0))
    policy = junction or profile.junction
    normal = profile.firmware.resolved(profile.limits)

    total_lines = _count_lines(src_p) if progress else 0
    planner = Planner(
        profile.limits,
        junction=policy,
        limits_mode=limits_mode,
        sample_period_s=profile.sample_period_s,
        chunk_samples=CHUNK_SAMPLES,
        pad_start_s=pad_s,
        pad_end_s=pad_s,
        initial_position_mm=(*profile.home_mm, 0.0),
        reposition_rest_s=0.0 if mode == "none" else pad_s,
    )
    lim = profile.limits
    out_path = dst_p
    if fmt == "gcode":
        fw = profile.writer.firmware
        header = [
            first_header_line(__version__, 1.0 / profile.sample_period_s),
            f"profile: {profile.name} ({profile.kind}); compensation: {mode}; limits: {limits_mode}; junction: {policy}",
            f"sample period: {profile.sample_period_s * 1e3:g} ms; decimation tolerance: {tol_mm:g} mm; "
            f"at most {seg_rate:g} segments/s over any {RATE_WINDOW} consecutive; each G1's F sets its planned duration",
            f"planned limits (profile): {lim.velocity_mm_s:g} mm/s, {lim.accel_mm_s2:g} mm/s^2, jerk {lim.jerk_mm_s3:g} mm/s^3",
        ] + list(notes or []) + [
            "must hold: " + s for s in firmware_notes(fw, _peak_accel(lim), lim.velocity_mm_s, inserted=insert_fw)
        ]
        header.append("normal limits (restored wherever the firmware moves by itself, and at the end): "
                      + "; ".join(normal_lines(fw, normal)) + ", then the file's own last limit lines")
        if mode != "none":
            header.append("a G92 that changes X, Y or Z, a G28, every line where the firmware moves by itself and "
                          "every object's start and end are executed at rest on the path (the compensation settles "
                          "before them and restarts after a G28 or a firmware travel)")
        mode_bits = None
        if in_place:
            try:
                mode_bits = src_p.stat().st_mode & 0o7777
            except OSError:
                mode_bits = None
        writer = TimedGcodeWriter(
            dst_p, sample_period_s=profile.sample_period_s, tolerance_mm=tol_mm, max_segments_per_s=seg_rate, header=header,
            limits=LimitSwitcher(fw, normal) if insert_fw else None, summary_slot=True, mode=mode_bits,
            rules=StepRules.from_profile(profile, file_extruder(src_p, profile.extruder)) if step_rules else None,
        )
    elif fmt == "steps":
        from .steps import StepTableChunkWriter  # noqa: PLC0415

        writer = StepTableChunkWriter(dst_p, profile, extra={"compensation": mode, "source": src_p.name})
        out_path = writer.path if writer.path.suffix.lower() == ".npz" else writer.path.with_name(writer.path.name + ".npz")
    else:
        writer = SamplesWriter(dst_p)
    # With the firmware lines inserted, the written segments must not ask for more than they allow.
    fw_limits = None
    if fmt == "gcode" and insert_fw:
        from .gcode.writer import INSERTED_ACCEL_MM_S2, INSERTED_VELOCITY_MM_S  # noqa: PLC0415

        fw_limits = (INSERTED_VELOCITY_MM_S, INSERTED_ACCEL_MM_S2)
    align = _Realigner(compensator, None if mode == "none" else (lambda: comp_table.build(mode, profile, dict(comp_options))))
    n_samples = 0
    duration = 0.0
    last_line = 0
    clamped = 0

    effort_notes: list[str] = []
    effort_seen: set[int] = set()

    def note_effort(ready: Chunk) -> None:
        # windows whose command could not meet the [actuators] bounds (issue 16): their line and time
        for i, axis, f in sorted(align.effort_failures(), key=lambda t: t[0]):
            if id(f) in effort_seen or i >= ready.start_index + len(ready):
                continue
            effort_seen.add(id(f))
            k = min(max(i - ready.start_index, 0), len(ready) - 1)
            effort_notes.append(f"line {int(ready.line[k])}: t = {float(ready.t_s[k]):.3f} s: {axis} command "
                                f"{f.quantity} {f.value:.0f} over the actuator bound {f.limit:.0f} "
                                f"(the window's most bounded command written)")

    def emit(ready: Chunk) -> None:
        nonlocal n_samples, duration, clamped
        note_effort(ready)
        try:
            clamped += guard_chunk(ready, profile)
        except GcodeFbsError as exc:
            raise exc.located(str(src_p)) from None
        try:
            writer.write_chunk(ready)
        except OSError as exc:
            if isinstance(exc, GcodeFbsError):
                raise
            raise OutputError(f"cannot write the output: {exc.strerror or exc}", path=str(dst_p)) from None
        if fw_limits is not None:
            try:
                _check_written_rates(writer, ready, fw_limits, profile.sample_period_s, mode)
            except GcodeFbsError as exc:
                raise exc.located(str(src_p)) from None
        n_samples += len(ready)
        duration = float(ready.t_s[-1])

    events = read_events(src_p, path=str(src_p), home_mm=tuple(profile.home_mm), arc_tolerance_mm=arc_tol,
                         firmware_travel=fmt == "gcode")
    events = _at_boundaries(_refuse_feed_override(events, str(src_p)), 0.0 if mode == "none" else pad_s, normal)
    try:
        for ev in events:
            try:
                chunks = planner.feed(ev)
            except GcodeFbsError as exc:
                raise exc.located(str(src_p), getattr(ev, "line", None)) from None
            for ch in chunks:
                for ready in align.push(ch):
                    emit(ready)
                if progress:
                    ln = int(ch.line[-1])
                    if ln > last_line:
                        last_line = ln
                        progress(last_line, total_lines)
        for ch in planner.finish():
            for ready in align.push(ch):
                emit(ready)
        for ready in align.finish():
            emit(ready)
        if progress:
            progress(total_lines, total_lines)
        trailer = []
        if fmt == "gcode":
            trailer = [
                f"gcode-fbs result: {writer.segments} G1 segments, {writer.moving_time_s:.3f} s of motion, "
                f"{duration:.3f} s planned, max deviation {writer.max_deviation_mm:.4f} mm",
                f"highest planned acceleration limit: {max(_peak_accel(x) for x in planner._limit_objs):g} mm/s^2",
                f"written segments peak at {writer.peak_speed_mm_s:.0f} mm/s and {writer.peak_accel_mm_s2:.0f} mm/s^2 per axis",
            ]
            if clamped:
                trailer.append(f"{clamped} command samples clamped onto the travel")
            if getattr(writer, "over_extrusion", 0):
                trailer.append(f"{writer.over_extrusion} segments over Klipper's max_extrude_cross_section "
                               f"(first at {writer.over_extrusion_t_s:.3f} s)")
        try:
            res = writer.close(trailer)
        except OSError as exc:
            if isinstance(exc, GcodeFbsError):
                raise
            raise OutputError(f"cannot write the output: {exc.strerror or exc}", path=str(dst_p)) from None
        if fmt == "steps" and res is not None:
            out_path = pathlib.Path(res)
    except BaseException:
        writer.abort()
        raise
    warnings = planner.warnings
    return {
        "input": str(src_p),
        "output": str(out_path),
        "profile": profile.name,
        "compensation": mode,
        "format": fmt,
        "limits": limits_mode,
        "junction": policy,
        "samples": n_samples,
        "duration_s": duration,
        "moves": planner.segments,
        "stops": planner.stops,
        "segments": getattr(writer, "segments", None),
        "moving_time_s": getattr(writer, "moving_time_s", None),
        "passthrough_lines": getattr(writer, "passthrough_lines", None),
        "inserted_lines": getattr(writer, "inserted_lines", None),
        "clamped_samples": clamped,
        "max_deviation_mm": getattr(writer, "max_deviation_mm", None),
        "peak_speed_mm_s": getattr(writer, "peak_speed_mm_s", None),
        "peak_accel_mm_s2": getattr(writer, "peak_accel_mm_s2", None),
        "tolerance_mm": tol_mm,
        "over_extrusion_segments": getattr(writer, "over_extrusion", None),
        "merged_points": getattr(writer, "merged_points", None),
        "warnings": len(warnings),
        "warning_messages": [f"line {w.line}: {w.message}" for w in warnings[:20]],
        "effort_failures": len(effort_notes),
        "effort_messages": effort_notes[:20],
        "wall_s": time.perf_counter() - t_wall,
    }
