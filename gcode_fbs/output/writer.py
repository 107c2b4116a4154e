"""The timed G-code writer of the planned (or compensated) trajectory.

``TimedGcodeWriter`` re-emits the trajectory as G1 segments: the samples are
decimated (:func:`gcode_fbs.output.decimate.decimate`) and each kept interval
becomes one G1 whose F makes it, traversed at constant speed, last exactly its
scheduled time (F is computed from the coordinates as written, after rounding).
Every non-motion line of the input is written verbatim at the sample where it
occurred; coordinates are written in the file's modal terms at that point
(G90/G91, M82/M83, G92 offsets, G20).  Intervals in which nothing moves are not
written (the firmware's own dwell or wait lines, kept verbatim, take that time).
For Marlin, a G1 it would drop (under ``MIN_STEPS_PER_SEGMENT`` steps on every motor,
no E step: the creep of a settling command) is written as ``G4 P<ms>`` of its time
instead, and its motion joins the next G1 (:meth:`TimedGcodeWriter._marlin_drops`).

The writer owns its header (:func:`timed_header`: the settings, what the firmware
must hold) and its trailer (:meth:`TimedGcodeWriter.trailer`: the run's figures);
:meth:`TimedGcodeWriter.for_profile` builds both from a profile.  It implements
:class:`gcode_fbs.output.chunk_writer.ChunkWriter`, as the samples writer
(:mod:`gcode_fbs.output.samples_writer`, ``SamplesWriter`` is importable from here
too) and the step-table writer do.

The timed writer can insert lines after its header (:func:`firmware_lines`: the
firmware limits and input-shaping settings the timing needs) and repeats them
after every source line that sets such a limit (:func:`is_limit_line`), which
itself stays verbatim; each inserted line ends with :data:`INSERTED_TAG`.  Its
run summary goes into a line reserved in the header, so the source's last line
stays the file's last (slicers read their configuration block from the end).

All writers write to a temporary file in the destination folder
(:class:`gcode_fbs.output.atomic.AtomicFile`) and rename it into place on :meth:`close`;
:meth:`abort` removes it.
"""
from __future__ import annotations

import pathlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from .. import __version__
from ..gcode.header import first_header_line
from ..gcode.model import ModalState, Passthrough, StateChange
from ..planning import Chunk, ETurn, Reposition
from ._g1format import G1Block
from .atomic import AtomicFile
from .chunk_writer import RunTotals, WriterStats, WrittenRates
from .decimate import decimate_rate_capped, max_deviation, second_difference
from .firmware_lines import (
    CORNER_RAISE_LINE,
    CORNER_STOP_LINE,
    INSERTED_ACCEL_MM_S2,
    INSERTED_TAG,
    INSERTED_VELOCITY_MM_S as INSERTED_VELOCITY_MM_S,
    LIMIT_LINE_ANYWHERE,
    NORMAL_TAG,
    RAISE_LINES,
    LimitSwitcher,
    is_limit_line,
    normal_lines,
    raise_lines,
)
from .samples_writer import SamplesWriter  # noqa: F401  (its former home: tests and callers import it from here)
from .step_rules import (
    SETTLE_WINDOW_S,
    StepRules,
    hold_xyz_during_e_at_rest,
    lengthen_short_segments,
    merge_short_segments,
    settle_edges,
)
from .trapezoids import rest_to_rest_stretches, trapezoid_feed_mm_s

MM_PER_INCH = 25.4
XYZ_DECIMALS = 4  #: mm (0.1 um); one more under G20
E_DECIMALS = 5
F_DECIMALS = 3
#: The segment-rate cap holds over any this many consecutive segments (Marlin's planner holds 16 blocks).
RATE_WINDOW = 16
#: Longest a segment lengthened to Marlin's minimum in steps may last (s): slower motion is not averaged
#: over longer (it would smear a pre-actuation that starts from rest).
MAX_MERGED_S = 0.025


#: Kept under their old names: the raised lines are now inserted by a LimitSwitcher.
FIRMWARE_LINES = RAISE_LINES
firmware_lines = raise_lines


def firmware_notes(firmware: str, accel_mm_s2: float, velocity_mm_s: float, *, inserted: bool = False) -> list[str]:
    """The firmware settings that must hold for the timed G-code to be executed as planned.

    With ``inserted`` the writer puts :func:`firmware_lines` after the header (and again
    after each of the source's own limit lines), so the notes name those values.
    """
    if inserted:
        a = f"{INSERTED_ACCEL_MM_S2:.0f}"
        v = f"{INSERTED_VELOCITY_MM_S:.0f}"
    else:
        a = f"{accel_mm_s2:.0f}"
        v = f"{velocity_mm_s:.0f}"
    if firmware == "klipper":
        notes = [
            "firmware input shaping must be off: SET_INPUT_SHAPER SHAPER_FREQ_X=0 SHAPER_FREQ_Y=0",
            f"acceleration limits at or above the planned ones: SET_VELOCITY_LIMIT ACCEL>={a} (max_accel in printer.cfg), VELOCITY>={v}",
            "minimum cruise ratio 0 and a square corner velocity well above the segment-to-segment speed changes",
            "pressure advance smoothing as you tuned it (it does not change the timing)",
            "max_z_accel and max_extrude_only_accel / _velocity (printer.cfg) as the profile's Z and E limits: each "
            "Z-only and E-only move is one G1 whose F is the cruise speed of its trapezoid at those limits",
        ]
    elif firmware == "reprapfirmware":
        notes = [
            'firmware input shaping must be off: M593 P"none"',
            f"acceleration limits at or above the planned ones: M201 X{a} Y{a} Z{a} and M204 P{a} T{a} or higher; M203 >= {v} mm/s",
        ]
    else:
        notes = [
            "firmware input shaping / FT_MOTION must be off: M593 F0 (or M493 S0)",
            f"acceleration limits at or above the planned ones: M201 X{a} Y{a} Z{a} and M204 P{a} R{a} T{a} or higher; M203 X{v} Y{v} or higher",
            "minimum segment time off: M205 B0 (Marlin slows segments shorter than it)",
        ]
        if inserted:
            notes.append("LIMITED_MAX_ACCEL_EDITING / LIMITED_MAX_FR_EDITING off in the firmware build (they clamp M201/M203)")
    notes.append("print from the SD card / virtual SD (serial streaming at 115200 baud cannot keep up with ~500 lines/s)")
    if inserted:
        notes.append("the lines ending '" + INSERTED_TAG.strip() + "' set this before each stretch of timed G1s (again "
                     "after each of the source's own limit lines, kept verbatim); the lines ending '"
                     + NORMAL_TAG.strip() + "' restore the normal limits before every line where the firmware moves "
                     "by itself (homing, parking, pauses, macros, a cancelled object's jump) and after the last move")
        notes.append("speed override 100 % (M220 S100 is inserted): changing the speed on the printer detunes the "
                     "compensation")
    return notes


def peak_accel_mm_s2(limits: Any) -> float:
    """The highest acceleration a set of motion limits allows (printing, travel or retraction), mm/s^2."""
    vals = [limits.accel_mm_s2] + [v for v in (limits.travel_accel_mm_s2, limits.retract_accel_mm_s2) if v < float("inf")]
    return max(vals)


def timed_header(
    profile: Any, *, compensation: str, limits_mode: str, junction: str, tolerance_mm: float,
    max_segments_per_s: float, normal: Any, notes: Sequence[str] = (), firmware_lines: bool = True,
) -> list[str]:
    """The header comment lines (without ``; ``) of a timed G-code file planned with ``profile``.

    ``normal`` are the firmware's normal limits (``profile.firmware.resolved(profile.limits)``),
    ``notes`` more lines (e.g. the slicer's final output name), ``firmware_lines`` whether
    the writer inserts the limit lines (the notes then name their values).
    """
    lim = profile.limits
    fw = profile.writer.firmware
    header = [
        first_header_line(__version__, 1.0 / profile.sample_period_s),
        f"profile: {profile.name} ({profile.kind}); compensation: {compensation}; limits: {limits_mode}; junction: {junction}",
        f"sample period: {profile.sample_period_s * 1e3:g} ms; decimation tolerance: {tolerance_mm:g} mm; "
        f"at most {max_segments_per_s:g} segments/s over any {RATE_WINDOW} consecutive; each G1's F sets its planned duration",
        f"planned limits (profile): {lim.velocity_mm_s:g} mm/s, {lim.accel_mm_s2:g} mm/s^2, jerk {lim.jerk_mm_s3:g} mm/s^3",
    ] + list(notes) + [
        "must hold: " + s for s in firmware_notes(fw, peak_accel_mm_s2(lim), lim.velocity_mm_s, inserted=firmware_lines)
    ]
    header.append("normal limits (restored wherever the firmware moves by itself, and at the end): "
                  + "; ".join(normal_lines(fw, normal)) + ", then the file's own last limit lines")
    if compensation != "none":
        header.append("a G92 that changes X, Y or Z, a G28, every line where the firmware moves by itself and "
                      "every object's start and end are executed at rest on the path (the compensation settles "
                      "before them and restarts after a G28 or a firmware travel)")
    return header


class TimedGcodeWriter:
    """Streaming timed G-code writer.

    Parameters
    ----------
    dst : path
        Output file (written atomically).
    sample_period_s : float
    tolerance_mm : float
        Decimation tolerance: largest deviation of the written segments from the
        samples (where the segment-rate cap allows).
    max_segments_per_s : float
        Cap on the segment rate: any :data:`RATE_WINDOW` consecutive segments last at
        least ``RATE_WINDOW / max_segments_per_s`` (single segments may be shorter: the
        firmware's look-ahead buffer absorbs that), except where non-motion lines or
        changes of move kind force breaks closer than that.
    header : list of str
        Comment lines (without ``;``) written first.
    limits : LimitSwitcher, optional
        Inserts the raised limits before every stretch of timed G1s and the normal ones
        before every line where the firmware moves by itself and after the last G1
        (:mod:`gcode_fbs.output.firmware_lines`); None: no lines inserted.
    summary_slot : bool
        Reserve a comment line after the header that :meth:`close` fills with the
        trailer (so nothing follows the source's last line: slicers put their
        configuration block there and read it back from the end).
    mode : int, optional
        File mode of the output (default: 0666 less the umask).
    rules : StepRules, optional
        Apply the firmware's per-move rules (:mod:`gcode_fbs.output.step_rules`): every
        segment long enough in motor steps to run as timed, E at planned rest written E-only.
    """

    #: Width of the reserved summary line, characters (without the terminator).
    SUMMARY_WIDTH = 240

    def __init__(
        self, dst, *, sample_period_s: float, tolerance_mm: float, max_segments_per_s: float, header: list[str],
        record: bool = False, limits: LimitSwitcher | None = None, summary_slot: bool = False, mode: int | None = None,
        rules: StepRules | None = None,
    ):
        self.rules = rules
        #: points dropped to meet the step rule, segments still under it, E moves written E-only
        self.merged_points = 0
        self.short_segments = 0
        self.e_only_holds = 0
        #: G4 lines written for G1s Marlin would drop, their total time, the rounding carried to the next
        self.dwells = 0
        self.dwell_time_s = 0.0
        self._dwell_carry_s = 0.0
        #: segments Klipper's check_move would refuse as over-extrusion, and the planned instant of the first
        self.over_extrusion = 0
        self.over_extrusion_t_s: float | None = None
        self.ts = float(sample_period_s)
        self.tol = float(tolerance_mm)
        self.min_mean = 1.0 / (max_segments_per_s * self.ts)  # samples per segment, on average over a window
        self.window = RATE_WINDOW
        self.out = AtomicFile(dst)
        if mode is not None:
            self.out.set_mode(mode)
        self.fh = self.out.fh
        for h in header:
            self.fh.write(f"; {h}\n".encode())
        self._summary_at: int | None = None
        if summary_slot:
            self._summary_at = self.fh.tell()
            self.fh.write(b";" + b" " * (self.SUMMARY_WIDTH - 1) + b"\n")
        self.limits = limits
        if limits is not None:
            self.fh.write(limits.header())
        self._after_g1 = self.fh.tell()  # file offset right after the last G1 written
        self.state = ModalState()
        self._last: np.ndarray | None = None  # last sample (machine xyz e) of the previous chunk
        self._last_index = -1  # global sample index of that sample
        self._written: list[float] | None = None  # last written position, file units, logical
        self.segments = 0
        self.moving_time_s = 0.0
        #: peak written segment speed (mm/s), peak per-axis acceleration between segments
        #: (mm/s^2), and the planned instants where they occur
        self.peak_speed_mm_s = 0.0
        self.peak_speed_t_s = 0.0
        self.peak_accel_mm_s2 = 0.0
        self.peak_accel_t_s = 0.0
        self._v_prev: np.ndarray | None = None
        self._dur_prev = 0.0
        self.passthrough_lines = 0
        self.max_deviation_mm = 0.0
        #: with ``record``: (start, end) planned time in s of every G1 written, in order
        self.record: list[tuple[int, int]] | None = [] if record else None
        self._g0 = 0
        self._first_line = True
        #: Z-only / E-only moves written as one trapezoid each: start sample -> (end sample, accel mm/s^2, ...)
        self._trapezoids: dict[int, tuple[int, float, int, float]] = {}  # ... kind (0 Z, 1 E), feed cap mm/s
        self._corner_owed = False

    @classmethod
    def for_profile(
        cls, dst, profile: Any, *, compensation: str, limits_mode: str, junction: str, tolerance_mm: float,
        max_segments_per_s: float, normal: Any, notes: Sequence[str] = (), firmware_lines: bool = True,
        rules: StepRules | None = None, mode: int | None = None,
    ) -> TimedGcodeWriter:
        """The writer ``process_file`` uses: :func:`timed_header`, the limit lines (``firmware_lines``), a summary slot."""
        header = timed_header(profile, compensation=compensation, limits_mode=limits_mode, junction=junction,
                              tolerance_mm=tolerance_mm, max_segments_per_s=max_segments_per_s, normal=normal,
                              notes=notes, firmware_lines=firmware_lines)
        return cls(
            dst, sample_period_s=profile.sample_period_s, tolerance_mm=tolerance_mm, max_segments_per_s=max_segments_per_s,
            header=header, limits=LimitSwitcher(profile.writer.firmware, normal) if firmware_lines else None,
            summary_slot=True, mode=mode, rules=rules,
        )

    # the modal position written last, in file units (logical coordinates)
    def _logical(self, p: np.ndarray) -> list[float]:
        off = self.state.offset_mm
        scale = 1.0 / MM_PER_INCH if self.state.inches else 1.0
        return [(p[0] - off[0]) * scale, (p[1] - off[1]) * scale, (p[2] - off[2]) * scale, (p[3] - off[3]) * scale]

    def write_chunk(self, chunk: Chunk) -> None:
        """Decimate and write one chunk (chunks must come in order)."""
        n = len(chunk)
        if n == 0:
            return
        ts = self.ts
        g0 = chunk.start_index
        first = self._last is None
        o = 0 if first else 1  # the previous chunk's last sample goes first (no stacked copies)
        pos = np.empty((n + o, 4))
        xyz = np.asarray(chunk.xyz_mm, dtype=float)
        pos[o:, :3] = xyz
        pos[o:, 3] = chunk.e_mm
        planned = chunk.planned_xyz_mm
        resid = None
        if planned is not None:
            resid = np.empty((n + o, 3))
            np.subtract(np.asarray(planned, dtype=float), xyz, out=resid[o:])  # contiguous operands: faster
        if not first:
            pos[0] = self._last
            if resid is not None:
                resid[0] = self._last_resid
            g0 -= 1
            kind = np.concatenate([[self._last_kind], chunk.kind])
        else:
            kind = chunk.kind
        if self.rules is not None and resid is not None:
            plan_xyz = np.empty((n + o, 3))
            np.add(xyz, resid[o:], out=plan_xyz[o:])  # pos[:, :3] + resid, from the contiguous copy
            if o:
                np.add(pos[0, :3], resid[0], out=plan_xyz[0])
            held = hold_xyz_during_e_at_rest(pos, plan_xyz, self.rules)
            if held:
                self.e_only_holds += held
                resid = plan_xyz - pos[:, :3]
        m = pos.shape[0]
        forced = np.zeros(m, dtype=bool)
        forced[1:] = kind[1:] != kind[:-1]
        rules = self.rules if self.rules is not None and self.rules.min_steps > 0 else None
        hard = np.zeros(m, dtype=bool) if rules is not None else None
        for mk in chunk.markers:
            li = mk.index - g0
            forced[li] = True
            exact = _needs_exact_point(mk.event)
            if li >= 1 and (isinstance(mk.event, Reposition) or (exact and mk.t_s < mk.index * ts - 1e-9)):
                forced[li - 1] = True
            if hard is not None and exact:
                hard[li] = True
                if isinstance(mk.event, Reposition) and li >= 1:
                    hard[li - 1] = True
        curv = second_difference(pos)
        keep = decimate_rate_capped(pos, self.tol, min_mean_samples=self.min_mean, window=self.window, forced=forced, curvature=curv)
        if rules is not None:
            p0, p1 = pos[:-1], pos[1:]  # equal neighbours (finite samples): a zero difference, without np.diff
            xyz_still = p1[:, 0] == p0[:, 0]
            xyz_still &= p1[:, 1] == p0[:, 1]
            xyz_still &= p1[:, 2] == p0[:, 2]
            e_still = p1[:, 3] == p0[:, 3]
            e_only = xyz_still & ~e_still
            rest = xyz_still & e_still
            hard[1:-1] |= (e_only[1:] != e_only[:-1]) | (rest[1:] != rest[:-1])  # E-only stretches, rests keep their ends
            Q = rules.motor_columns(pos[:, :3])  # the motors once per chunk, for both rules
            hard |= settle_edges(pos[:, :3], pos[:, 3], rules, int(round(SETTLE_WINDOW_S / ts)), Q=Q)  # a settle too
            keep = lengthen_short_segments(pos[:, :3], pos[:, 3], keep, hard, rules,
                                           max_samples=int(round(MAX_MERGED_S / ts)), Q=Q)
        if self.rules is not None and (self.rules.trapezoid_accel_z_mm_s2 > 0 or self.rules.trapezoid_accel_e_mm_s2 > 0):
            keep = self._trapezoid_moves(pos, keep, forced, g0)
        self.max_deviation_mm = max(self.max_deviation_mm, max_deviation(pos, keep, self.tol, curvature=curv))
        self._emit(pos, resid, keep, chunk.markers, g0, first)
        self._last = pos[-1].copy()
        self._last_resid = np.zeros(3) if resid is None else resid[-1].copy()
        self._last_kind = kind[-1]
        self._last_index = g0 + m - 1

    def _trapezoid_moves(self, pos: np.ndarray, keep: np.ndarray, forced: np.ndarray, g0: int) -> np.ndarray:
        """One segment per Z-only or E-only move from rest to rest (output/trapezoids.py): its inner points
        dropped, its F set in :meth:`_lines` to the firmware trapezoid's cruise speed."""
        r = self.rules
        edge = tuple(2.0 * x * self.ts * self.ts for x in (r.trapezoid_accel_z_mm_s2, r.trapezoid_accel_e_mm_s2))
        a, b, kind = rest_to_rest_stretches(pos, forced, edge)  # an acceleration of 0: none of that kind
        if a.size == 0:
            return keep
        acc = np.where(kind == 0, r.trapezoid_accel_z_mm_s2, r.trapezoid_accel_e_mm_s2)
        vmax = np.where(kind == 0, r.trapezoid_velocity_z_mm_s, r.trapezoid_velocity_e_mm_s)
        ok = np.isfinite(acc) & (acc > 0)
        a, b, acc, kind, vmax = a[ok], b[ok], acc[ok], kind[ok], vmax[ok]
        if a.size == 0:
            return keep
        cover = np.zeros(pos.shape[0] + 1, dtype=np.int64)
        np.add.at(cover, a + 1, 1)
        np.add.at(cover, b, -1)
        inner = np.cumsum(cover[:-1]) > 0  # samples a+1 .. b-1 of some stretch
        mask = np.zeros(pos.shape[0], dtype=bool)
        mask[keep] = True
        mask &= ~inner
        mask[a] = mask[b] = True
        for i, j, ac, k, vm in zip((a + g0).tolist(), (b + g0).tolist(), acc.tolist(), kind.tolist(), vmax.tolist()):
            self._trapezoids[i] = (j, ac, k, vm)
        return np.flatnonzero(mask)

    def _corner_stops(self, block: G1Block, rows: list[int]) -> _WithDwells:
        """Klipper lines around each Z trapezoid: created under square_corner_velocity 0, its junctions with
        the G1s before and after it are 0 (toolhead.Move.calc_junction takes the smaller of both moves'
        junction_deviation), so it runs from rest to rest as its F assumes; the G1 after it is created
        under the raised value again (written before it, or before the next G1 of the file)."""
        at, texts = [], []
        for r in rows:
            at.append(r)
            texts.append(CORNER_STOP_LINE)
            if r + 1 < len(block):
                at.append(r + 1)
                texts.append(CORNER_RAISE_LINE)
            else:
                self._corner_owed = True
        return _WithDwells(block, at, texts)

    def _trapezoid_feeds(self, vals: np.ndarray, d: np.ndarray, dist: np.ndarray, t_s: np.ndarray,
                         unit: float) -> list[int]:
        """F of each segment :meth:`_trapezoid_moves` made: the cruise speed of the firmware's trapezoid.
        Returns the rows of the Z-only ones."""
        idx = np.rint(t_s / self.ts).astype(np.int64).tolist()
        z_rows = []
        for r in range(len(idx) - 1):
            hit = self._trapezoids.pop(idx[r], None)
            if hit is None or hit[0] != idx[r + 1]:
                continue
            length = dist[r] if dist[r] > 0 else abs(d[r, 3])
            if length > 0:
                dur = float(t_s[r + 1] - t_s[r])
                vals[r, 4] = 60.0 * min(trapezoid_feed_mm_s(length * unit, dur, hit[1]), hit[3]) / unit
                if hit[2] == 0:
                    z_rows.append(r)
        return z_rows

    def _emit(self, pos: np.ndarray, resid: np.ndarray | None, keep: np.ndarray, markers: list, g0: int, first: bool) -> None:
        rows = np.take(pos, keep, axis=0)  # a row gather by fancy index is ~7x slower
        tk = (keep + g0) * self.ts
        if self._written is None:
            self._written = self._logical(rows[0].tolist())
        if not markers:
            self._run(rows, tk, [])
            return
        # Build the sequence of points to write through (kept samples plus the exact instants
        # of events that fall between samples), with the events attached after their point.
        # The sequence is cut into runs wherever the modal state or the position is reset.
        jm = np.searchsorted(keep, np.array([mk.index - g0 for mk in markers], dtype=np.int64)).tolist()
        seq_rows: list[np.ndarray] = []
        seq_t: list[np.ndarray] = []
        after: list[tuple[int, Any, list]] = []  # (sequence index, event, position) in order
        count = 0

        def add(r: np.ndarray, t: np.ndarray) -> None:
            nonlocal count
            if r.shape[0]:
                seq_rows.append(r)
                seq_t.append(t)
                count += r.shape[0]

        add(rows[:1], tk[:1])
        j_cur = 0
        i = 0
        nm = len(markers)
        while i < nm:
            j = jm[i]
            grp = [markers[i]]
            i += 1
            while i < nm and jm[i] == j:
                grp.append(markers[i])
                i += 1
            if j == 0:
                if first:
                    after.extend((0, mk.event, rows[0].tolist()) for mk in grp)
                continue  # else: written with the previous chunk
            if any(isinstance(mk.event, Reposition) for mk in grp):
                add(rows[j_cur + 1 : j], tk[j_cur + 1 : j])
                for mk in grp:
                    after.append((count - 1, mk.event, rows[j].tolist()))
                add(rows[j : j + 1], tk[j : j + 1])  # starts a new run (the marker resets the position)
                j_cur = j
                continue
            t_m = grp[0].t_s
            if j > j_cur and t_m < tk[j] - 1e-9 and any(_needs_exact_point(mk.event) for mk in grp):
                # The event falls between two samples: split the interval at its instant so the
                # line executes exactly where and when it did (a G92 there must see that position).
                add(rows[j_cur + 1 : j], tk[j_cur + 1 : j])
                frac = (t_m - tk[j - 1]) / (tk[j] - tk[j - 1])
                p_m = np.asarray(grp[0].position_mm, dtype=float)
                if resid is not None:
                    ka, kb = keep[j - 1], keep[j]
                    p_m[:3] -= resid[ka] + frac * (resid[kb] - resid[ka])
                add(p_m[None, :], np.array([t_m]))
                after.extend((count - 1, mk.event, p_m.tolist()) for mk in grp)
                add(rows[j : j + 1], tk[j : j + 1])
                j_cur = j
                continue
            add(rows[j_cur + 1 : j + 1], tk[j_cur + 1 : j + 1])
            j_cur = max(j_cur, j)
            after.extend((count - 1, mk.event, rows[j].tolist()) for mk in grp)
        add(rows[j_cur + 1 :], tk[j_cur + 1 :])
        R = np.concatenate(seq_rows)
        T = np.concatenate(seq_t)
        self._run(R, T, after)

    def _run(self, R: np.ndarray, T: np.ndarray, after: list) -> None:
        """Write G1s through the points ``R`` (times ``T``) and each event after its point.

        Events that change the modal state or reset the position end a vectorised run.
        """
        if self.rules is not None and self.rules.min_steps > 0:
            R, T, after = self._apply_step_rule(R, T, after)
        na = len(after)
        k = 0
        run_start = 0
        last = R.shape[0] - 1
        while True:
            r = k
            while r < na and not isinstance(after[r][1], (StateChange, Reposition)):
                r += 1
            run_end = after[r][0] if r < na else last
            # where a line must run at its exact point, the G1 ending there stays (with a G4 if Marlin drops it)
            at_lines = [idx - run_start - 1 for idx, ev, _ in after[k:r] if idx > run_start and _needs_exact_point(ev)]
            if r < na and run_end > run_start:  # a state change or a reposition follows the run
                at_lines.append(run_end - run_start - 1)
            lines = self._lines(R[run_start : run_end + 1], T[run_start : run_end + 1], keep_rows=at_lines)
            done = 0
            for idx, ev, p in after[k:r]:
                upto = idx - run_start
                if upto > done:
                    self._write_g1(lines.text(done, upto))
                    done = upto
                self._marker(ev, p)
            if done < len(lines):
                self._write_g1(lines.text(done))
            if r >= na:
                break
            k = r
            reposition = False
            while k < na and after[k][0] == run_end:
                reposition |= isinstance(after[k][1], Reposition)
                self._marker(after[k][1], after[k][2])
                k += 1
            run_start = run_end + 1 if reposition else run_end
            if run_start > last:
                break

    def _apply_step_rule(self, R: np.ndarray, T: np.ndarray, after: list) -> tuple[np.ndarray, np.ndarray, list]:
        """Drop the points that would make segments too short in motor steps (Marlin's MIN_STEPS_PER_SEGMENT).

        Points where the modal state changes, the position is reset or E turns stay; a
        plain line at a dropped point moves to the kept point after it.
        """
        n = R.shape[0]
        hard = np.zeros(n, dtype=bool)
        hard[0] = hard[-1] = True
        for idx, ev, _ in after:
            if isinstance(ev, (StateChange, ETurn)) or (isinstance(ev, Passthrough) and ev.firmware_moves):
                hard[idx] = True
            elif isinstance(ev, Reposition):
                hard[idx] = True
                hard[min(idx + 1, n - 1)] = True
        keep, short, R = merge_short_segments(R, hard, self.rules, T, MAX_MERGED_S)
        self.short_segments += short
        if keep.all():
            return R, T, after
        self.merged_points += int(n - np.count_nonzero(keep))
        kept = np.flatnonzero(keep)  # a dropped point's events go to the kept point after it (as _emit does)
        new_index = np.searchsorted(kept, [idx for idx, _, _ in after]).tolist()
        return R[keep], T[keep], [(j, ev, p) for j, (_, ev, p) in zip(new_index, after)]

    def _write_g1(self, text: bytes) -> None:
        if not text:
            return
        if self.limits is not None:
            raised = self.limits.raised
            self.fh.write(self.limits.before_g1())
            if self._corner_owed:  # a Z trapezoid ended the last block: the raised corner velocity again
                self._corner_owed = False
                if raised:
                    self.fh.write(CORNER_RAISE_LINE)
        self.fh.write(text)
        self._after_g1 = self.fh.tell()

    @property
    def inserted_lines(self) -> int:
        """Lines the writer inserted (raised and normal limits, the header's M220)."""
        return 0 if self.limits is None else self.limits.inserted

    def _lines(self, rows: np.ndarray, t_s: np.ndarray, keep_rows: Sequence[int] = ()) -> G1Block:
        """The G1s from ``rows[0]`` (already reached) through ``rows[-1]`` at the times ``t_s``.

        One line of the block per interval (none where nothing moves); updates the
        written position.  Vectorised: the modal state must not change within.
        """
        if rows.shape[0] < 2:
            return G1Block(np.empty((0, 5)), np.empty((0, 4), dtype=bool), (0, 0, 0, 0, 0))
        st = self.state
        off = np.asarray(st.offset_mm, dtype=float)
        scale = 1.0 / MM_PER_INCH if st.inches else 1.0
        logical = (rows[1:] - off) * scale
        w = np.asarray(self._written, dtype=float)
        dxyz = 5 if st.inches else XYZ_DECIMALS
        decs = (dxyz, dxyz, dxyz, E_DECIMALS)
        absolute = (st.absolute_xyz, st.absolute_xyz, st.absolute_xyz, st.absolute_e)
        firm = np.empty_like(logical)
        for c in range(4):
            if absolute[c]:
                firm[:, c] = np.round(logical[:, c], decs[c])
            else:
                firm[:, c] = w[c] + np.round(logical[:, c] - w[c], decs[c])
        d = np.empty_like(firm)  # np.diff with w prepended, without the stacked copy
        np.subtract(firm[0], w, out=d[0])
        np.subtract(firm[1:], firm[:-1], out=d[1:])
        vals = np.empty((firm.shape[0], 5))
        for c in range(4):
            d[:, c] = np.round(d[:, c], decs[c])
            vals[:, c] = firm[:, c] if absolute[c] else d[:, c]
        changed = d != 0.0
        unit = MM_PER_INCH if st.inches else 1.0
        dwells = None
        if self.rules is not None and self.rules.min_steps > 0:
            fw = self._marlin_drops(firm, w, off, unit, changed, decs, keep_rows)
            if fw is not None:  # Marlin drops some: no G1 for them, their time becomes a G4, their motion joins the next
                written, d, dropped, last_written = fw
                changed = (d != 0.0) & written[:, None]
                for c in range(4):
                    if not absolute[c]:
                        vals[:, c] = d[:, c]
                dwells = self._dwell_texts(dropped, np.diff(t_s))
        if self._first_line and st.absolute_xyz and changed.any():
            # The firmware's position before our first move may not be the one we plan from
            # (synthetic input, a start script that homes): state every axis once.
            changed[int(np.argmax(changed.any(axis=1))), :3] = True
            self._first_line = False
        live = changed[:, 0] | changed[:, 1] | changed[:, 2] | changed[:, 3]  # rows with a line (columns: faster)
        if self.rules is not None:
            over = self.rules.over_extrusion(d * (MM_PER_INCH if st.inches else 1.0))
            if over.any():
                if self.over_extrusion_t_s is None:
                    self.over_extrusion_t_s = float(t_s[int(np.argmax(over))])
                self.over_extrusion += int(np.count_nonzero(over))
        dist = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
        dur = np.diff(t_s)
        self._track_rates(d[:, :3] * unit, dur, t_s)
        dist_f = dist
        if self.rules is not None and self.rules.min_steps > 0 and self.rules.axis_steps_per_mm is not None:
            dist_f = self._marlin_lengths(w, d, dist, off, unit)
        with np.errstate(divide="ignore", invalid="ignore"):
            vals[:, 4] = 60.0 * np.where(dist_f > 0, dist_f, np.abs(d[:, 3])) / dur
        z_rows = self._trapezoid_feeds(vals, d, dist, t_s, unit) if self._trapezoids else []
        out = G1Block(vals, changed, (dxyz, dxyz, dxyz, E_DECIMALS, F_DECIMALS), live=live)
        if z_rows and self.limits is not None:
            out = self._corner_stops(out, z_rows)
        if dwells is not None:
            out = _WithDwells(out, *dwells)
            self._written = last_written  # a dropped row's motion is not written yet
        else:
            self._written = firm[-1].tolist()
        if self.record is not None:
            self.record.extend(zip(t_s[:-1][live].tolist(), t_s[1:][live].tolist()))
        self.segments += int(np.count_nonzero(live))
        self.moving_time_s += float(dur[live].sum())
        return out

    def _marlin_lengths(self, w: np.ndarray, d: np.ndarray, dist: np.ndarray, off: np.ndarray,
                        unit: float) -> np.ndarray:
        """The length (file units) Marlin times each row's G1 by: between its targets rounded to whole steps
        (:meth:`StepRules.marlin_lengths_mm`), from the position written before it (``w`` then each row's move
        ``d``, as written).  A row whose XYZ Marlin rounds to no step keeps ``dist`` (it is dropped, or timed
        by E: :meth:`_marlin_drops`).  Rounding moved the time of a 38 um G1 by 19 % (30 ms planned, 35.6 ms
        under Marlin's rule), and of the cube's 147597 G1s by -5.5 .. +6.4 s in all."""
        xyz = np.empty((d.shape[0] + 1, 3))
        xyz[0] = w[:3]
        np.cumsum(d[:, :3], axis=0, out=xyz[1:])
        xyz[1:] += w[:3]
        xyz = xyz * unit + off[:3]  # machine mm: what Marlin's planner position is in
        moved = (d[:, 0] != 0.0) | (d[:, 1] != 0.0) | (d[:, 2] != 0.0)
        out = dist.copy()
        k = np.flatnonzero(moved)
        if k.size:
            length = self.rules.marlin_lengths_mm(xyz)[k] / unit
            ok = length > 0.0
            out[k[ok]] = length[ok]
        return out

    def _marlin_drops(self, firm: np.ndarray, w: np.ndarray, off: np.ndarray, unit: float,
                      changed: np.ndarray, decs: tuple, keep_rows: Sequence[int] = ()) -> tuple | None:
        """The G1s Marlin would drop, or None when there are none.

        Marlin ``planner.cpp`` (``_buffer_steps`` / ``_populate_block``): a block under
        ``MIN_STEPS_PER_SEGMENT`` steps on every motor and E from the planner's position is "queued
        and done" without moving, and that position stays where the last executed block ended.
        Only rows without an E step are dropped here (the creep of a settling command; a sub-step E
        goes with the motion into the next G1); a move with E steps under the minimum stays a G1 (an E
        turn of a wipe keeps its point), and, as Marlin drops it, a G4 gets its time.  ``firm`` (n, 4) are the positions the G1s write (file units,
        logical), ``w`` the last one written.  Steps: ``LROUND(pos * steps_per_mm)`` of the profile's motor
        coordinates (:meth:`StepRules.motor_steps`; for an H-bot Marlin rounds X and Y, not the motors:
        the counts may differ by one at a boundary).  The rows ``keep_rows`` (a line that must run at its
        exact point follows them) stay G1s whatever their steps, so the position at the line is the
        planned one; one Marlin drops gets a G4 of its time too (listed in the dropped rows).  Returns ``(written (n,) bool, d (n, 4) each
        row's move from the last written position, dropped rows, the last written position)``: a
        dropped row gets no G1, its motion joins the next row written; a row with enough E steps but
        too few on every motor (Marlin would time it by E, ``millimeters = |E|``) is written E-only and
        its XYZ motion is left to the next.
        """
        rules = self.rules
        n = firm.shape[0]
        pts = np.vstack([w[None, :], firm])
        Q = np.rint(rules.motor_steps(pts[:, :3] * unit + off[:3]))
        QE = np.rint(pts[:, 3] * unit * rules.steps_per_mm_e)
        ms = rules.min_steps
        dq = np.abs(np.diff(Q, axis=0))
        de = np.abs(np.diff(QE))
        live = changed[:, 0] | changed[:, 1] | changed[:, 2] | changed[:, 3]
        dq_max = np.maximum(np.maximum(dq[:, 0], dq[:, 1]), dq[:, 2])
        cand = live & (np.maximum(dq_max, de) < ms)  # dropped by Marlin, E steps or not
        xyz_moves = changed[:, 0] | changed[:, 1] | changed[:, 2]
        cand |= xyz_moves & (dq_max < ms) & (de >= ms)  # Marlin would time it by E
        if not cand.any():  # a kept row Marlin drops counts: it gets its G4 below
            return None
        keep_set = set(keep_rows)
        written = live.copy()
        first = int(np.argmax(cand))  # before it every row is written, and moves from the row before
        ref = first
        while ref > 0 and not live[ref - 1]:
            ref -= 1
        Ql, QEl, P = Q.tolist(), QE.tolist(), pts.tolist()
        pq, pe, wref = Ql[ref], QEl[ref], list(P[ref])
        dropped: list[int] = []
        e_only = 0  # rows written E-only
        d = np.diff(pts, axis=0)
        for k in range(first, n):  # sequential: a dropped row leaves the planner's position behind
            r = k + 1
            p = P[r]
            if p == wref:  # the position written already: no line
                written[k] = False
                d[k] = 0.0
                continue
            q = Ql[r]
            m = max(abs(q[0] - pq[0]), abs(q[1] - pq[1]), abs(q[2] - pq[2]))
            written[k] = True
            if max(m, abs(QEl[r] - pe)) < ms:
                if QEl[r] == pe and k not in keep_set:  # not an E step either: no G1, its time a G4
                    written[k] = False
                    d[k] = 0.0
                    dropped.append(k)
                else:  # the G1 stays, its sub-step E with it: a line must run at its point, or it has E steps
                    # under the minimum (its E point); Marlin drops it and joins it to the next block, so a G4 gets
                    # its time (relative E: the next row moves from its point)
                    d[k] = (p[0] - wref[0], p[1] - wref[1], p[2] - wref[2], p[3] - wref[3])
                    wref = list(p)
                    dropped.append(k)
                continue
            if k not in keep_set and m < ms and (p[0] != wref[0] or p[1] != wref[1] or p[2] != wref[2]):
                # too few XYZ steps for Marlin, enough E steps: it would time the move by E (its F, set for the
                # XYZ length, then feeds the E: a sub-step creep during an unretraction took seconds): written
                # E-only, the XYZ motion left to the next row that moves enough
                d[k] = (0.0, 0.0, 0.0, p[3] - wref[3])
                wref[3] = p[3]
                pe = QEl[r]
                e_only += 1
                continue
            d[k] = (p[0] - wref[0], p[1] - wref[1], p[2] - wref[2], p[3] - wref[3])
            pq, pe, wref = q, QEl[r], list(p)
        if not dropped and not e_only:
            return None
        for c in range(4):
            d[:, c] = np.round(d[:, c], decs[c])
        return written, d, dropped, wref

    def _dwell_texts(self, rows: list, dur: np.ndarray) -> tuple[list[int], list[bytes]]:
        """``G4 P<ms>`` for each stretch of consecutive dropped rows (``dur``: each row's duration), at its first
        row: Marlin ``gcode/G4.cpp`` waits for the queue to empty, then the time, which the dropped G1s would
        have lost.  The rounding to whole milliseconds is carried to the next."""
        at: list[int] = []
        texts: list[bytes] = []
        k = 0
        while k < len(rows):
            j = k
            while j + 1 < len(rows) and rows[j + 1] == rows[j] + 1:
                j += 1
            t = float(dur[rows[k] : rows[j] + 1].sum()) + self._dwell_carry_s
            ms = int(round(t * 1000.0))
            self._dwell_carry_s = t - ms / 1000.0
            if ms > 0:
                at.append(rows[k])
                texts.append(b"G4 P%d\n" % ms)
                self.dwells += 1
                self.dwell_time_s += ms / 1000.0
            k = j + 1
        return at, texts

    def _track_rates(self, d_mm: np.ndarray, dur: np.ndarray, t_s: np.ndarray) -> None:
        """Peak speed of the written segments and peak per-axis acceleration between them.

        As :func:`gcode_fbs.safety.segment_rates`: a segment's velocity is its length over
        its duration, the acceleration at a junction the velocity change over the time
        between the two segments' midpoints (intervals not written count as at rest).
        """
        o = 0 if self._v_prev is None else 1  # the previous segment's velocity goes first (no stacked copies)
        vel = np.empty((d_mm.shape[0] + o, 3))
        np.divide(d_mm, dur[:, None], out=vel[o:])
        v = vel[o:]
        sq = v[:, 0] * v[:, 0]  # per column: faster than a row reduction
        sq += v[:, 1] * v[:, 1]
        sq += v[:, 2] * v[:, 2]
        speed = np.sqrt(sq, out=sq)
        i = int(np.argmax(speed))
        if speed[i] > self.peak_speed_mm_s:
            self.peak_speed_mm_s = float(speed[i])
            self.peak_speed_t_s = float(t_s[i])
        if o:
            vel[0] = self._v_prev
            dur = np.concatenate([[self._dur_prev], dur])
            t_j = t_s
        else:
            t_j = t_s[1:]
        if vel.shape[0] >= 2:
            dv = vel[1:] - vel[:-1]
            np.abs(dv, out=dv)
            acc = np.maximum(dv[:, 0], dv[:, 1])  # per column: faster
            np.maximum(acc, dv[:, 2], out=acc)
            acc /= 0.5 * (dur[1:] + dur[:-1])
            j = int(np.argmax(acc))
            if acc[j] > self.peak_accel_mm_s2:
                self.peak_accel_mm_s2 = float(acc[j])
                self.peak_accel_t_s = float(t_j[j])
        self._v_prev = vel[-1].copy()
        self._dur_prev = float(dur[-1])

    def _marker(self, ev: Any, p: list) -> None:
        if isinstance(ev, Passthrough):
            raw = ev.raw
            nl = raw.count(b"\n")
            self.passthrough_lines += nl + (not raw.endswith(b"\n"))
            sw = self.limits
            if sw is None:
                self.fh.write(raw)
                return
            if ev.firmware_moves:
                self.fh.write(sw.restore())
            if nl <= 1:
                self.fh.write(raw)
                if is_limit_line(raw):
                    after = sw.source_limit(raw)
                    if after and not raw.endswith(b"\n"):
                        self.fh.write(b"\n")  # a last line without a terminator
                    self.fh.write(after)
                return
            # Several lines the planner joined (they share one instant): find the limit lines
            # in place, without splitting millions of lines into objects.
            view = memoryview(raw)
            done = 0
            for m in LIMIT_LINE_ANYWHERE.finditer(raw):
                end = raw.find(b"\n", m.start())
                end = len(raw) if end < 0 else end + 1
                self.fh.write(view[done:end])
                after = sw.source_limit(raw[m.start() : end])
                if after and not raw[end - 1 : end] == b"\n":
                    self.fh.write(b"\n")
                self.fh.write(after)
                done = end
            self.fh.write(view[done:])
        elif isinstance(ev, StateChange):
            # The firmware does not move: re-express where it is in the new terms (G92
            # sets the named axes to their values there; they differ by the rounding only).
            old = self.state
            unit = MM_PER_INCH if old.inches else 1.0
            machine = [w * unit + o for w, o in zip(self._written, old.offset_mm)]
            self.state = ev.state
            self._written = self._logical(machine)
        elif isinstance(ev, Reposition):
            self._written = self._logical(list(ev.position_mm))
            self._v_prev = None  # the firmware is at rest after homing

    def _restore_after_last_g1(self) -> None:
        """The normal limits right after the last G1 (before the source's trailing lines)."""
        if self.limits is None or not self.limits.dirty:
            return
        fh = self.fh
        fh.flush()
        end = fh.tell()
        with open(self.out.tmp, "rb") as r:
            r.seek(self._after_g1)
            tail = r.read(end - self._after_g1)
        fh.seek(self._after_g1)
        fh.write(self.limits.restore(at_last_g1=True))
        fh.write(tail)

    def close(self, trailer: list[str] = ()) -> None:
        """Restore the normal limits, write the trailer (into the reserved summary line if there is one), commit."""
        self._restore_after_last_g1()
        if self._summary_at is None:
            for t in trailer:
                self.fh.write(f"; {t}\n".encode())
        elif trailer:
            text = ("; " + "; ".join(trailer)).encode()
            if len(text) > self.SUMMARY_WIDTH:
                text = text[: self.SUMMARY_WIDTH - 3] + b"..."
            end = self.fh.tell()
            self.fh.seek(self._summary_at)
            self.fh.write(text.ljust(self.SUMMARY_WIDTH))
            self.fh.seek(end)
        self.out.commit()

    def abort(self) -> None:
        self.out.abort()

    # -- the ChunkWriter protocol (gcode_fbs.output.chunk_writer)
    def trailer(self, totals: RunTotals) -> list[str]:
        """The run's figures, for the summary line: segments, timing, deviation, peaks, what was clamped or is over."""
        lines = [
            f"gcode-fbs result: {self.segments} G1 segments, {self.moving_time_s:.3f} s of motion, "
            f"{totals.duration_s:.3f} s planned, max deviation {self.max_deviation_mm:.4f} mm",
            f"highest planned acceleration limit: {max(peak_accel_mm_s2(x) for x in totals.limits_used):g} mm/s^2",
            f"written segments peak at {self.peak_speed_mm_s:.0f} mm/s and {self.peak_accel_mm_s2:.0f} mm/s^2 per axis",
        ]
        if totals.clamped_samples:
            lines.append(f"{totals.clamped_samples} command samples clamped onto the travel")
        if self.over_extrusion:
            lines.append(f"{self.over_extrusion} segments over Klipper's max_extrude_cross_section "
                         f"(first at {self.over_extrusion_t_s:.3f} s)")
        return lines

    def finish(self, totals: RunTotals) -> pathlib.Path:
        """Write :meth:`trailer` and commit (:meth:`close`); the output's path."""
        self._flush_carried()
        self.close(self.trailer(totals))
        return self.out.dst

    def _flush_carried(self) -> None:
        """The motion of creeps Marlin would drop is carried into the next G1 that moves enough
        (:meth:`_marlin_drops`); at the end of the file there is none, so one last G1 goes to the
        planned end (sub-step: Marlin drops it without moving, but its position is the file's, so a
        G92, the end G-code and the firmware's own position see the planned end)."""
        if self._last is None or self._written is None or self.rules is None or self.rules.min_steps <= 0:
            return
        rows = np.vstack([self._last, self._last])
        t_s = np.array([self._last_index, self._last_index + 1]) * self.ts
        lines = self._lines(rows, t_s, keep_rows=[0])
        if len(lines):
            self._write_g1(lines.text(0))

    def stats(self) -> WriterStats:
        return WriterStats(
            segments=self.segments, moving_time_s=self.moving_time_s, passthrough_lines=self.passthrough_lines,
            inserted_lines=self.inserted_lines, max_deviation_mm=self.max_deviation_mm,
            peak_speed_mm_s=self.peak_speed_mm_s, peak_accel_mm_s2=self.peak_accel_mm_s2,
            over_extrusion_segments=self.over_extrusion, merged_points=self.merged_points,
        )

    def written_rates(self) -> WrittenRates | None:
        """The peaks so far against the inserted firmware lines' limits; None without inserted lines."""
        if self.limits is None:
            return None
        return WrittenRates(self.peak_speed_mm_s, self.peak_speed_t_s, self.peak_accel_mm_s2, self.peak_accel_t_s,
                            INSERTED_VELOCITY_MM_S, INSERTED_ACCEL_MM_S2)


class _WithDwells:
    """A :class:`G1Block` with ``G4`` lines spliced in: ``texts[i]`` before the line of row ``at[i]`` (a row
    without a G1 of its own)."""

    __slots__ = ("block", "at", "texts")

    def __init__(self, block: G1Block, at: list[int], texts: list[bytes]) -> None:
        self.block, self.at, self.texts = block, at, texts

    def __len__(self) -> int:
        return len(self.block)

    def text(self, a: int = 0, b: int | None = None) -> bytes:
        end = len(self.block) if b is None else b
        parts = []
        done = a
        for r, t in zip(self.at, self.texts):
            if a <= r < end:
                parts.append(self.block.text(done, r))
                parts.append(t)
                done = r
        parts.append(self.block.text(done, end))
        return b"".join(parts)


def _needs_exact_point(ev: Any) -> bool:
    """Must this marker's line run exactly at its planned point (a modal-state change, a reset, an E turn,
    a line where the firmware moves by itself)?  A plain line may run at the next segment end instead."""
    return isinstance(ev, (StateChange, Reposition, ETurn)) or (isinstance(ev, Passthrough) and ev.firmware_moves)
