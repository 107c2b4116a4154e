"""The streaming planner: events in, 1 kHz trajectory chunks out (bounded memory).

Moves are buffered into blocks of up to ``block_segments`` segments.  A block is
planned (junction limits, backward/forward passes, S-curves) as if it ended at
rest; only the prefix whose speeds cannot change any more is committed (up to
the last junction whose speed was set by its cap rather than by braking
distance, see :func:`gcode_fbs.planning.lookahead.plan_speeds`), the rest waits
for more moves.  A ``Stop`` (dwell, barrier, homing ...) or the end of the
stream commits everything and brings the motion to rest.

Wherever the motion comes to rest the planner waits until the next sample
instant, so every stop (every vertex under ``exact-stop``) is sampled exactly;
this adds less than one sample period per stop.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple

import numpy as np

from ..errors import PlanningError
from ..gcode.model import LimitChange, Move, Passthrough, StateChange, Stop, Warning_
from ..limits import MotionLimits
from .lookahead import POLICIES, junction_speed_limits, plan_speeds
from .sampler import Pieces
from .scurve import phase_states, segment_phases

LIMITS_MODES = ("profile", "gcode", "min")
_EPS_POS_MM = 1e-6


@dataclass(frozen=True, slots=True)
class Reposition:
    """The machine was moved to ``position_mm`` by other means (e.g. G28) at a sample.

    The interval ending at this marker's sample is not motion to be written.
    """

    line: int
    position_mm: tuple[float, float, float, float]


class ETurn(NamedTuple):
    """A junction passed at speed where the extruder reverses (feeding into a retracting wipe).

    No line of the input: the writer keeps its exact instant as a segment end, so that
    the turning point of E is written and the filament fed and retracted are kept.
    """

    line: int


class Marker(NamedTuple):
    """Where a non-motion event happens: at sample ``index`` (the first at or after it).

    ``t_s`` is its exact instant (``(index - 1) * Ts < t_s <= index * Ts``) and
    ``position_mm`` the planned (x, y, z, e) there (the vertex between two moves).
    """

    index: int
    event: Any
    t_s: float
    position_mm: tuple


@dataclass(slots=True)
class Chunk:
    """A run of consecutive trajectory samples.

    Attributes
    ----------
    start_index : int
        Global index of the first sample; sample ``k`` is at ``t = k * sample_period_s``.
    t_s : ndarray (n,)
    xyz_mm : ndarray (n, 3)
        Commanded nozzle position, Cartesian machine coordinates.
    e_mm : ndarray (n,)
        Cumulative machine E.
    line : ndarray (n,) int64
        Source line of the move or stop being executed at each sample (0 before any).
    kind : ndarray (n,) int8
        MoveKind value of that move; -1 at rest.
    markers : list of Marker
        ``(index, event, t_s, position_mm)`` for every Passthrough, StateChange and
        :class:`Reposition`, in stream order (see :class:`Marker`).
    planned_xyz_mm : ndarray (n, 3) or None
        Set by the pipeline when a compensator replaced ``xyz_mm``: the planned
        trajectory it started from.
    derivatives : dict or None
        With ``derivatives=True``: ``speed_mm_s``, ``accel_mm_s2``, ``jerk_mm_s3`` (n,)
        along the path and ``vel_mm_s``, ``acc_mm_s2``, ``jrk_mm_s3`` (n, 4) per axis.
    """

    start_index: int
    t_s: np.ndarray
    xyz_mm: np.ndarray
    e_mm: np.ndarray
    line: np.ndarray
    kind: np.ndarray
    markers: list = field(default_factory=list)
    derivatives: dict | None = None
    planned_xyz_mm: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


_AXIS_V = ("velocity_x_mm_s", "velocity_y_mm_s", "velocity_z_mm_s", "velocity_e_mm_s")
_AXIS_A = ("accel_x_mm_s2", "accel_y_mm_s2", "accel_z_mm_s2", "accel_e_mm_s2")


class Planner:
    """Streaming jerk-limited look-ahead planner.

    Parameters
    ----------
    limits : MotionLimits
        The profile's limits.
    junction : {'deviation', 'square-corner', 'exact-stop'}
    limits_mode : {'profile', 'gcode', 'min'}
        Which limits apply: the profile's; the file's (M201/M203/M204/M205/
        SET_VELOCITY_LIMIT from their position on, the profile's where the file sets
        none); or the stricter of both (default).
    sample_period_s : float
    chunk_samples : int
        Samples per emitted chunk (the last may be shorter).
    pad_start_s, pad_end_s : float
        Rest before the first and after the last move (room for a compensator).
    derivatives : bool
        Also sample velocity, acceleration and jerk.
    block_segments : int
        Look-ahead buffer length.
    initial_position_mm : tuple
        Position (x, y, z, e) sampled before the first move.
    keep_pieces : bool
        Keep every piece in :attr:`pieces_log` (tests; unbounded memory).
    reposition_rest_s : float
        Rest at the new position after a reposition (a G28 mid-file) before the next
        move, like ``pad_start_s`` at the start (a compensator restarted there needs it).

    Examples
    --------
    >>> planner = Planner(MotionLimits(), junction="deviation")
    >>> chunks = [c for ev in events for c in planner.feed(ev)] + planner.finish()
    """

    def __init__(
        self,
        limits: MotionLimits,
        *,
        junction: str = "deviation",
        limits_mode: str = "min",
        sample_period_s: float = 0.001,
        chunk_samples: int = 65536,
        pad_start_s: float = 0.0,
        pad_end_s: float = 0.0,
        derivatives: bool = False,
        block_segments: int = 2048,
        initial_position_mm: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
        keep_pieces: bool = False,
        reposition_rest_s: float = 0.0,
    ):
        if junction not in POLICIES:
            raise PlanningError(f"unknown junction policy {junction!r}; choose from: {', '.join(POLICIES)}")
        if limits_mode not in LIMITS_MODES:
            raise PlanningError(f"unknown limits mode {limits_mode!r}; choose from: {', '.join(LIMITS_MODES)}")
        if not (sample_period_s > 0):
            raise PlanningError(f"sample period must be > 0, got {sample_period_s!r}")
        limits.validate("profile limits")
        self.profile_limits = limits
        self.junction = junction
        self.limits_mode = limits_mode
        self.ts = float(sample_period_s)
        self.chunk_samples = int(chunk_samples)
        self.pad_start_s = float(pad_start_s)
        self.pad_end_s = float(pad_end_s)
        self.derivatives = derivatives
        self.block_segments = int(block_segments)
        self.keep_pieces = keep_pieces
        self.reposition_rest_s = float(reposition_rest_s)
        self.pieces_log: list[Pieces] = []
        self.file_values: dict[str, float] = {}
        self._limit_sets: list[np.ndarray] = []
        self._limit_objs: list[MotionLimits] = []
        self._limit_cache: dict = {}
        self._set_limits(self._effective_limits())
        # look-ahead block (python lists, converted per plan)
        self._b_start: list = []
        self._b_end: list = []
        self._b_feed: list[float] = []
        self._b_kind: list[int] = []
        self._b_line: list[int] = []
        self._b_lim: list[int] = []
        self._v_entry = 0.0
        self._n_appended = 0  # segments appended so far (global)
        self._n_committed = 0
        self.pos: tuple | None = None  # end of the last appended move
        self._rest_pos = tuple(float(x) for x in initial_position_mm)  # where the machine is after the committed pieces
        self._t_end = 0.0  # end time of the committed pieces
        self._pieces: list[Pieces] = []
        self._pending_markers: list[tuple[int, Any]] = []  # (segment count, event)
        self._timed_markers: list[tuple[float, tuple, Any]] = []  # (time, position, event)
        self._e_sign = 0.0  # direction of E in the last committed segment that moved it
        self._k_next = 0  # next sample index to emit
        self._started = False
        self._last_line = 0
        self.segments = 0
        self.stops = 0
        self.warnings: list[Warning_] = []

    # ------------------------------------------------------------------ limits
    def _effective_limits(self) -> MotionLimits:
        prof = self.profile_limits
        if self.limits_mode == "profile" or not self.file_values:
            return prof
        filed = prof.with_values(**self.file_values)
        return filed if self.limits_mode == "gcode" else prof.stricter(filed)

    def _set_limits(self, lim: MotionLimits) -> None:
        if not math.isfinite(lim.accel_mm_s2):
            raise PlanningError("the acceleration limit must be finite")
        self._limit_objs.append(lim)
        self._limit_sets.append(np.array([getattr(lim, f.name) for f in fields(MotionLimits)]))
        self._cur_lim = len(self._limit_sets) - 1

    @property
    def limits(self) -> MotionLimits:
        """The limits in force for the next move."""
        return self._limit_objs[self._cur_lim]

    @property
    def limits_used(self) -> tuple[MotionLimits, ...]:
        """Every set of limits put in force so far, each once, in the order first set (the profile's first)."""
        return tuple(self._limit_objs)

    # ------------------------------------------------------------------ events
    def feed(self, event: Any) -> list[Chunk]:
        """Take the next event; return the chunks that became complete."""
        if isinstance(event, Move):
            return self._move(event)
        if isinstance(event, (Passthrough, StateChange)):
            self._marker(event)
            return []
        if isinstance(event, Stop):
            self._last_line = event.line
            out = self._commit(final=True)
            self._rest(max(event.dwell_s, 0.0), event.line)
            self._flush_markers_now()
            self.stops += 1
            return out + self._emit()
        if isinstance(event, LimitChange):
            if self.limits_mode != "profile":
                before = dict(self.file_values)
                self.file_values.update(event.values)
                if self.file_values != before:
                    key = tuple(sorted(self.file_values.items()))
                    cached = self._limit_cache.get(key)
                    if cached is None:
                        try:
                            lim = self._effective_limits()
                        except Exception as exc:  # ProfileError from with_values: locate it
                            raise PlanningError(f"{event.command}: {exc}", line=event.line) from None
                        self._set_limits(lim)
                        self._limit_cache[key] = len(self._limit_sets) - 1
                    else:
                        self._cur_lim = cached
            return []
        if isinstance(event, Warning_):
            self.warnings.append(event)
            return []
        return []

    def _marker(self, event: Any) -> None:
        if not self._b_start:
            lst, key = self._timed_markers, (self._t_end, self._rest_pos)
        else:
            lst, key = self._pending_markers, (self._n_appended,)
        if isinstance(event, Passthrough) and not (event.barrier or event.firmware_moves) and lst:
            # Consecutive plain lines at one instant travel as one event, their bytes
            # joined: a run of a million no-op lines at one vertex costs its bytes only.
            last = lst[-1]
            prev = last[-1]
            if (last[:-1] == key and isinstance(prev, Passthrough) and not (prev.barrier or prev.firmware_moves)
                    and prev.raw.endswith(b"\n")):
                if not isinstance(prev.raw, bytearray):
                    prev = Passthrough(prev.line, bytearray(prev.raw))
                    lst[-1] = (*key, prev)
                prev.raw.extend(event.raw)
                return
        lst.append((*key, event))

    def _flush_markers_now(self) -> None:
        for _, ev in self._pending_markers:
            self._timed_markers.append((self._t_end, self._rest_pos, ev))
        self._pending_markers.clear()

    def _move(self, mv: Move) -> list[Chunk]:
        start, end = mv.start, mv.end
        dx = end[0] - start[0]
        dy = end[1] - start[1]
        dz = end[2] - start[2]
        de = end[3] - start[3]
        if dx * dx + dy * dy + dz * dz < 1e-24 and abs(de) < 1e-12:
            return []
        if not (mv.feed_mm_s > 0 and math.isfinite(mv.feed_mm_s)):
            raise PlanningError(f"feed rate must be > 0, got {mv.feed_mm_s!r} mm/s", line=mv.line)
        out: list[Chunk] = []
        if not self._started:
            self._started = True
            self._rest_pos = tuple(start)
            if self.pad_start_s > 0:
                self._rest(self.pad_start_s, mv.line)
        elif start != self.pos and max(abs(a - b) for a, b in zip(start, self.pos)) > _EPS_POS_MM:
            # The machine was moved by something we do not plan (G28): stop, hold one sample, jump.
            out += self._commit(final=True)
            self._flush_markers_now()
            self._rest(self.ts, mv.line)
            self._rest_pos = tuple(start)
            self._timed_markers.append((self._t_end, tuple(start), Reposition(mv.line, tuple(start))))
            if self.reposition_rest_s > 0:
                self._rest(self.reposition_rest_s, mv.line)  # at the new position: room to pre-actuate
        self._b_start.append(start)
        self._b_end.append(end)
        self._b_feed.append(mv.feed_mm_s)
        self._b_kind.append(int(mv.kind))
        self._b_line.append(mv.line)
        self._b_lim.append(self._cur_lim)
        self._n_appended += 1
        self.segments += 1
        self.pos = end
        self._last_line = mv.line
        if len(self._b_start) >= self.block_segments:
            out += self._commit(final=False)
            out += self._emit()
        return out

    def finish(self) -> list[Chunk]:
        """End of the stream: come to rest, pad, and return the remaining chunks."""
        out = self._commit(final=True)
        self._flush_markers_now()
        self._rest(self.pad_end_s, self._last_line)
        out += self._emit(final=True)
        return out

    # ------------------------------------------------------------------ planning
    def _rest(self, duration_s: float, line: int) -> None:
        """Hold the current position until the next sample instant, then ``duration_s`` more."""
        k0 = math.ceil(self._t_end / self.ts - 1e-6)
        k1 = k0 + max(0, math.ceil(duration_s / self.ts - 1e-6))
        t1 = k1 * self.ts
        if t1 > self._t_end:
            p = np.array([self._rest_pos], dtype=float)
            self._append_pieces(
                Pieces(
                    np.array([self._t_end]), np.array([t1 - self._t_end]), np.zeros(1), np.zeros(1), np.zeros(1),
                    np.zeros(1), p, np.zeros((1, 4)), np.array([line], dtype=np.int64), np.array([-1], dtype=np.int8),
                )
            )
        self._t_end = t1

    def _append_pieces(self, p: Pieces) -> None:
        if p.n:
            self._pieces.append(p)
            if self.keep_pieces:
                self.pieces_log.append(p)

    def _commit(self, final: bool) -> list[Chunk]:
        n = len(self._b_start)
        if n == 0:
            return []
        start = np.array(self._b_start, dtype=float)
        end = np.array(self._b_end, dtype=float)
        feed = np.array(self._b_feed, dtype=float)
        kind = np.array(self._b_kind, dtype=np.int8)
        line = np.array(self._b_line, dtype=np.int64)
        lim = np.stack(self._limit_sets)[np.array(self._b_lim)]  # (n, n_fields)
        names = [f.name for f in fields(MotionLimits)]
        col = {nm: lim[:, i] for i, nm in enumerate(names)}

        delta = end - start
        lxyz = np.sqrt(np.einsum("ij,ij->i", delta[:, :3], delta[:, :3]))
        e_only = lxyz < 1e-12
        length = np.where(e_only, np.abs(delta[:, 3]), lxyz)
        d = delta / length[:, None]
        d[e_only, :3] = 0.0
        d[e_only, 3] = np.sign(delta[e_only, 3])
        u3 = d[:, :3]
        absd = np.abs(d)
        with np.errstate(divide="ignore"):
            vax = np.stack([col[k] for k in _AXIS_V], axis=1) / absd
            aax = np.stack([col[k] for k in _AXIS_A], axis=1) / absd
        has_e = np.abs(delta[:, 3]) > 0
        base_a = col["accel_mm_s2"]
        travel_a = np.where(np.isfinite(col["travel_accel_mm_s2"]), col["travel_accel_mm_s2"], base_a)
        retract_a = np.where(np.isfinite(col["retract_accel_mm_s2"]), col["retract_accel_mm_s2"], base_a)
        accel = np.where(e_only, retract_a, np.where(has_e, base_a, travel_a))
        accel = np.minimum(accel, aax.min(axis=1))
        vpath = np.where(e_only, np.inf, col["velocity_mm_s"])
        vcap = np.minimum(np.minimum(feed, vpath), vax.min(axis=1))
        jerk = col["jerk_mm_s3"]

        caps = np.empty(n + 1)
        caps[0] = self._v_entry
        caps[n] = 0.0
        if n > 1:
            jl = junction_speed_limits(
                u3[:-1], u3[1:], length[:-1], length[1:], np.minimum(accel[:-1], accel[1:]), self.junction,
                col["junction_deviation_mm"][1:], col["square_corner_velocity_mm_s"][1:],
            )
            caps[1:n] = np.minimum(jl, np.minimum(vcap[:-1], vcap[1:]))
        v, bound = plan_speeds(length, accel, jerk, caps, self._v_entry, 0.0)

        c = n
        if not final:
            cand = np.nonzero(bound[1:n])[0]
            if cand.size:
                c = int(cand[-1]) + 1
        sl = slice(0, c)
        t_before = self._t_end
        self._emit_segments(start[sl], d[sl], length[sl], v[: c + 1], vcap[sl], accel[sl], jerk[sl], line[sl], kind[sl])
        turns = self._e_turns(d[:c, 3], v[:c], start[:c], line[:c], t_before)
        n_timed = len(self._timed_markers)
        g_old = self._n_committed
        self._n_committed += c
        # Markers attached to committed junctions get their times.
        if self._pending_markers:
            keep = []
            for cnt, ev in self._pending_markers:
                if cnt <= self._n_committed:
                    i = cnt - 1 - g_old
                    self._timed_markers.append((float(self._seg_end[i]), tuple(self._seg_endpos[i].tolist()), ev))
                else:
                    keep.append((cnt, ev))
            self._pending_markers = keep
        if turns:
            tail = self._timed_markers[n_timed:] + turns
            tail.sort(key=lambda m: m[0])  # stable: the lines at one junction keep their order
            self._timed_markers[n_timed:] = tail
        for lst in (self._b_start, self._b_end, self._b_feed, self._b_kind, self._b_line, self._b_lim):
            del lst[:c]
        self._v_entry = float(v[c])
        if c == n:
            self._v_entry = 0.0
        return []

    def _e_turns(self, e_dir, v_entry, p0, line, t_first: float) -> list:
        """Timed :class:`ETurn` markers at the start of each segment entered at speed whose E
        direction is opposite to the last E motion before it (at rest the planner starts a
        segment on a sample instant, so the turning point is a sample already)."""
        sign = np.sign(e_dir)
        c = sign.shape[0]
        nz = sign != 0.0
        last = np.where(nz, np.arange(c), -1)
        np.maximum.accumulate(last, out=last)  # last segment <= i that moved E
        before = np.empty(c)
        before[0] = self._e_sign
        if c > 1:
            prev = last[:-1]
            before[1:] = np.where(prev >= 0, sign[np.maximum(prev, 0)], self._e_sign)
        if last[-1] >= 0:
            self._e_sign = float(sign[last[-1]])
        turns = np.flatnonzero(nz & (before * sign < 0.0) & (v_entry > 0.0))
        return [(t_first if i == 0 else float(self._seg_end[i - 1]), tuple(p0[i].tolist()), ETurn(int(line[i])))
                for i in turns.tolist()]

    def _emit_segments(self, p0, d, length, v, vcap, accel, jerk, line, kind) -> None:
        n = length.shape[0]
        v0 = v[:-1]
        v1 = v[1:]
        T, vp = segment_phases(length, v0, v1, vcap, accel, jerk)
        s0, sv0, sa0, sj = phase_states(v0, vp, v1, T, accel, jerk, length)
        seg_dur = T.sum(axis=1)
        # Segment start times; wait for the next sample instant wherever the motion is at rest.
        t0 = np.empty(n)
        rest = np.zeros(n)
        ts = self.ts
        t = self._t_end
        at_rest = (v0 == 0.0).tolist()
        durs = seg_dur.tolist()
        for i in range(n):
            if at_rest[i]:
                k = math.ceil(t / ts - 1e-6)
                rest[i] = max(k * ts - t, 0.0)
                t = max(k * ts, t)
            t0[i] = t
            t += durs[i]
        if v[-1] == 0.0:
            k = math.ceil(t / ts - 1e-6)
            t_final = max(k * ts, t)
        else:
            t_final = t
        self._seg_end = t0 + seg_dur
        self._seg_endpos = p0 + d * length[:, None]
        # 8 phases per segment: [rest, +J, 0, -J, cruise, -J, 0, +J]
        dur = np.concatenate([rest[:, None], T], axis=1)
        tstart = t0[:, None] - rest[:, None] + np.concatenate([np.zeros((n, 1)), np.cumsum(dur, axis=1)[:, :-1]], axis=1)
        z = np.zeros((n, 1))
        S = np.concatenate([z, s0], axis=1)
        V = np.concatenate([z, sv0], axis=1)
        A = np.concatenate([z, sa0], axis=1)
        Jk = np.concatenate([z, sj], axis=1)
        keep = (dur > 0).ravel()
        K = np.broadcast_to(kind[:, None], (n, 8)).copy()
        K[:, 0] = -1
        rep = np.repeat(np.arange(n), 8)[keep]
        pieces = Pieces(
            tstart.ravel()[keep], dur.ravel()[keep], S.ravel()[keep], V.ravel()[keep], A.ravel()[keep],
            Jk.ravel()[keep], np.take(p0, rep, axis=0), np.take(d, rep, axis=0), line[rep], K.ravel()[keep],
        )
        self._append_pieces(pieces)
        self._rest_pos = tuple((p0[-1] + d[-1] * length[-1]).tolist())
        if t_final > t:
            self._append_pieces(
                Pieces(
                    np.array([t]), np.array([t_final - t]), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1),
                    np.array([self._rest_pos]), np.zeros((1, 4)), line[-1:], np.array([-1], dtype=np.int8),
                )
            )
        self._t_end = t_final

    # ------------------------------------------------------------------ sampling
    def _emit(self, final: bool = False) -> list[Chunk]:
        out = []
        ts = self.ts
        k_avail = math.floor(self._t_end / ts + 1e-6)  # last sample instant covered by committed pieces
        while True:
            n_avail = k_avail - self._k_next + 1
            if n_avail <= 0:
                break
            if not final and n_avail < self.chunk_samples:
                break
            n = min(n_avail, self.chunk_samples)
            out.append(self._make_chunk(self._k_next, n, last=final and n == n_avail))
            self._k_next += n
        return out

    def _make_chunk(self, k0: int, n: int, last: bool) -> Chunk:
        ts = self.ts
        t = (k0 + np.arange(n)) * ts
        ev = None
        if self._pieces:
            pcs = Pieces.concat(self._pieces)
            if self.derivatives:
                ev = pcs.evaluate(t, True)
                pos = ev["pos_mm"]
                xyz, e_mm = np.ascontiguousarray(pos[:, :3]), np.ascontiguousarray(pos[:, 3])
                line, kind = ev["line"], ev["kind"]
            else:
                xyz, e_mm, line, kind = pcs.sample(t)
            self._pieces = [pcs.tail_from(float(t[-1]))]
        else:
            pos = np.tile(np.array(self._rest_pos, dtype=float), (n, 1))
            xyz, e_mm = np.ascontiguousarray(pos[:, :3]), np.ascontiguousarray(pos[:, 3])
            line = np.zeros(n, dtype=np.int64)
            kind = np.full(n, -1, dtype=np.int8)
        k_end = k0 + n
        markers = []
        if self._timed_markers:
            rest = []
            for tm, pm, e in self._timed_markers:
                k = math.ceil(tm / ts - 1e-6)
                if last:
                    k = min(k, k_end - 1)
                if k < k_end:
                    k = max(k, k0)
                    markers.append(Marker(k, e, min(tm, k * ts), pm))
                else:
                    rest.append((tm, pm, e))
            self._timed_markers = rest
        deriv = None
        if self.derivatives and ev is not None:
            deriv = {k: ev[k] for k in ("speed_mm_s", "accel_mm_s2", "jerk_mm_s3", "vel_mm_s", "acc_mm_s2", "jrk_mm_s3")}
        return Chunk(k0, t, xyz, e_mm, line, kind, markers, deriv)


def plan_chunks(events: Iterable[Any], limits: MotionLimits, **kwargs: Any) -> Iterator[Chunk]:
    """Stream ``events`` through a :class:`Planner`; yields chunks in order."""
    planner = Planner(limits, **kwargs)
    for ev in events:
        yield from planner.feed(ev)
    yield from planner.finish()


@dataclass(slots=True)
class Trajectory:
    """A whole sampled trajectory in memory (short paths, tests, figures).

    Attributes mirror :class:`Chunk`; ``pieces`` is the analytic piece table
    (evaluate it anywhere with ``pieces.evaluate(t)``).
    """

    sample_period_s: float
    t_s: np.ndarray
    xyz_mm: np.ndarray
    e_mm: np.ndarray
    line: np.ndarray
    kind: np.ndarray
    markers: list
    derivatives: dict | None
    pieces: Pieces
    planner: Planner

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1]) if len(self.t_s) else 0.0

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


def plan_trajectory(events: Iterable[Any], limits: MotionLimits, **kwargs: Any) -> Trajectory:
    """Plan and sample ``events`` completely (keeps everything in memory)."""
    kwargs.setdefault("keep_pieces", True)
    planner = Planner(limits, **kwargs)
    chunks = [c for ev in events for c in planner.feed(ev)] + planner.finish()
    cat = lambda name: np.concatenate([getattr(c, name) for c in chunks])  # noqa: E731
    deriv = None
    if planner.derivatives and chunks and chunks[0].derivatives is not None:
        deriv = {k: np.concatenate([c.derivatives[k] for c in chunks]) for k in chunks[0].derivatives}
    pieces = Pieces.concat(planner.pieces_log) if planner.pieces_log else None
    return Trajectory(
        planner.ts, cat("t_s"), cat("xyz_mm"), cat("e_mm"), cat("line"), cat("kind"),
        [m for c in chunks for m in c.markers], deriv, pieces, planner,
    )
