"""A model of Marlin 2's classic planner executing a stream of G1 moves.

What is modelled (Marlin 2.x ``planner.cpp`` / ``stepper.cpp`` behaviour, classic
trapezoids, ``S_CURVE_ACCELERATION`` and ``CLASSIC_JERK`` off, ``JD_HANDLE_SMALL_SEGMENTS`` on):

- A ring buffer of ``BLOCK_BUFFER_SIZE`` (16) blocks, of which at most 15 are in use.
  Lines reach the planner no faster than ``max_segments_per_s`` (the serial line or
  the parser) and only when a slot is free; the look-ahead sees only the buffer, and
  the newest block is always planned to end at ``MINIMUM_PLANNER_SPEED`` (0.05 mm/s).
- Each block: nominal speed = feed capped by the path and per-axis maximum feed rates;
  acceleration = ``M204`` value capped so that no axis exceeds its ``M201`` maximum.
- ``SLOWDOWN``: when a block is added while 2 .. ``BLOCK_BUFFER_SIZE/2 - 1`` blocks are
  waiting (not yet executing) and its time at nominal speed is below ``M205 B``
  (``min_segment_time``, default 20 ms), the block is stretched to
  ``t + 2 (B - t) / moves_queued``.
- Junction deviation: ``v^2 = a_j · JD · sin(θ/2) / (1 - sin(θ/2))`` with ``a_j`` the block
  acceleration limited along the junction vector; for blocks < 1 mm turning by more than
  45°, also ``v^2 <= L · a_j / θ`` (the small-segment arc rule; θ here is computed exactly
  where Marlin uses a polynomial approximation good to 0.033 rad); capped by both blocks'
  nominal speeds; a 180° reversal gets ``MINIMUM_PLANNER_SPEED``.  A block added while no
  block is waiting starts from rest.
- Reverse and forward passes over the waiting blocks on every insertion; a block's
  trapezoid is frozen when the stepper takes it, and so is the entry speed of the next.
- ``BLOCK_DELAY_FOR_1ST_MOVE``: a block added to an empty buffer waits up to 100 ms for
  a third block before the stepper takes it.

- Steps (``planner.cpp`` ``_populate_block``): each target is rounded to whole steps
  (``LROUND(pos * steps_per_mm)``) and the block's motor steps are the differences
  from the planner's position in steps (COREXY: motors ``A = X + Y``, ``B = X - Y``;
  delta: the carriages).  A block whose X/Y/Z motors all make fewer than
  ``MIN_STEPS_PER_SEGMENT`` steps has ``millimeters = |E|``, so its F times the
  filament; one with fewer steps than that on every motor and E
  (``step_event_count``) is dropped without advancing the position, so its distance
  joins the next block (``_buffer_steps`` returns "queued and done").  XYZ lengths
  are those of the step-rounded displacement.
- Per-axis limits on every motor and E (``M203``, ``M201``, incl. E): nominal speed
  and acceleration capped so that no axis exceeds its maximum; a block with no XYZ
  steps at all uses the retract acceleration (``M204 R``), one without E steps the
  travel acceleration (``M204 T``).  The junction vector is the block's
  axis-space (XYZE, motor-space on COREXY) direction, as Marlin's
  ``normalize_junction_vector``.

- ``G4 P<ms>`` / ``S<s>`` (``gcode/G4.cpp``): ``planner.synchronize()`` (every block queued
  before it runs to its end) and then ``dwell()`` waits the time; no later line reaches the
  planner before the wait is over, and the block after it starts from an empty buffer (so
  from rest, after the first-move delay or 3 blocks).  :meth:`MarlinModel.plan` takes the
  dwells as ``(index of the move after it, seconds)``.

Not modelled: step-rate quantisation of the trapezoid, LIN_ADVANCE, feed-rate
overrides, the stepper's maximum step frequency, delta segmentation
(``DELTA_SEGMENTS_PER_SECOND``), float32 arithmetic, G92 (E is accumulated from 0).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from ..limits import MotionLimits
from .base import (
    Plan,
    jd_factor,
    junction_cos,
    limit_by_axes,
    peak_speed,
    sample_plan,
)
from .marlin_steps import MarlinBlocks, axis_limits, marlin_blocks, marlin_speed_and_accel

__all__ = ["MarlinBlocks", "MarlinModel", "MarlinSettings", "junction_speed_sq", "marlin_blocks",
           "slowdown_segment_time_s"]


@dataclass(frozen=True)
class MarlinSettings:
    """Firmware settings of the Marlin model (defaults: Marlin 2 ``Configuration_adv.h``).

    Attributes
    ----------
    block_buffer_size : int
        ``BLOCK_BUFFER_SIZE`` (16); at most ``block_buffer_size - 1`` blocks are queued.
    min_segment_time_s : float
        ``M205 B`` / ``DEFAULT_MINSEGMENTTIME`` (20000 µs).
    slowdown : bool
        ``SLOWDOWN`` enabled (default in Marlin).
    slowdown_divisor : int
        ``SLOWDOWN_DIVISOR`` (2): slow-down applies when 2 .. size/divisor - 1 blocks wait.
    min_planner_speed_mm_s : float
        ``MINIMUM_PLANNER_SPEED`` (0.05 mm/s).
    first_move_delay_s : float
        ``BLOCK_DELAY_FOR_1ST_MOVE`` (100 ms).
    max_segments_per_s : float
        Rate at which G1 lines reach the planner (``inf``: as fast as slots free up).
        The default, 360 lines/s, is a 115200-baud serial link (11520 bytes/s at 8N1)
        carrying 32-byte timed G1 lines; printing from SD on a 32-bit board is faster.
    small_segments : bool
        ``JD_HANDLE_SMALL_SEGMENTS`` (on by default).
    min_steps_per_segment : int
        ``MIN_STEPS_PER_SEGMENT`` (6, ``Configuration_adv.h``); 0 turns the step rules off
        (blocks are then timed by their exact XYZ length, no rounding).
    kinematics : str
        Marlin's motor map: ``"cartesian"`` (motors = axes), ``"corexy"`` (A = X + Y,
        B = X - Y; an H-bot is the same map) or ``"delta"`` (carriages from ``joint_map``).
    steps_per_mm : 3 floats
        ``M92 X Y Z`` (``DEFAULT_AXIS_STEPS_PER_UNIT`` 80, 80, 400); for a delta the
        carriages' steps per mm.
    steps_per_mm_e : float
        ``M92 E`` (500).
    joint_map : callable or None
        Delta only: ``xyz_mm (N, 3) -> carriage positions mm (N, 3)`` (the inverse kinematics).
    max_feedrate_e_mm_s, max_accel_e_mm_s2, retract_accel_mm_s2 : float
        ``DEFAULT_MAX_FEEDRATE`` E (25), ``DEFAULT_MAX_ACCELERATION`` E (10000),
        ``DEFAULT_RETRACT_ACCELERATION`` (3000): used where the limits the model is given
        leave ``velocity_e_mm_s`` / ``accel_e_mm_s2`` / ``retract_accel_mm_s2`` unset (inf);
        a file's M203 E / M201 E / M204 R reach the limits and win.
    """

    block_buffer_size: int = 16
    min_segment_time_s: float = 0.020
    slowdown: bool = True
    slowdown_divisor: int = 2
    min_planner_speed_mm_s: float = 0.05
    first_move_delay_s: float = 0.100
    max_segments_per_s: float = 115200 / 10 / 32
    small_segments: bool = True
    min_steps_per_segment: int = 6
    kinematics: str = "cartesian"
    steps_per_mm: tuple[float, float, float] = (80.0, 80.0, 400.0)
    steps_per_mm_e: float = 500.0
    joint_map: Callable[[np.ndarray], np.ndarray] | None = None
    max_feedrate_e_mm_s: float = 25.0
    max_accel_e_mm_s2: float = 10000.0
    retract_accel_mm_s2: float = 3000.0

    def __post_init__(self) -> None:
        if self.kinematics not in ("cartesian", "corexy", "delta"):
            raise ValueError(f"kinematics must be cartesian, corexy or delta, got {self.kinematics!r}")
        if self.kinematics == "delta" and self.joint_map is None:
            raise ValueError("a delta needs joint_map (xyz -> carriage positions)")
        if self.min_steps_per_segment < 0:
            raise ValueError("min_steps_per_segment must be >= 0")
        spm = tuple(float(v) for v in self.steps_per_mm)
        if len(spm) != 3 or not all(v > 0 and math.isfinite(v) for v in spm) or not self.steps_per_mm_e > 0:
            raise ValueError("steps_per_mm must be 3 finite numbers > 0 and steps_per_mm_e > 0")
        object.__setattr__(self, "steps_per_mm", spm)
        for name in ("max_feedrate_e_mm_s", "max_accel_e_mm_s2", "retract_accel_mm_s2"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if self.block_buffer_size < 3:
            raise ValueError("block_buffer_size must be >= 3")
        if not (self.max_segments_per_s > 0):
            raise ValueError("max_segments_per_s must be > 0 (inf for unlimited)")
        if self.min_segment_time_s < 0 or self.first_move_delay_s < 0:
            raise ValueError("times must be >= 0")


def slowdown_segment_time_s(segment_time_s: float, moves_queued: int, settings: MarlinSettings) -> float:
    """The time Marlin's ``SLOWDOWN`` gives a block of nominal duration ``segment_time_s``.

    ``t + 2 (B - t) / moves_queued`` when ``2 <= moves_queued <= size/divisor - 1`` and
    ``t < B``; otherwise ``t`` unchanged.
    """
    hi = settings.block_buffer_size // settings.slowdown_divisor - 1
    if settings.slowdown and 2 <= moves_queued <= hi:
        diff = settings.min_segment_time_s - segment_time_s
        if diff > 0:
            return segment_time_s + 2.0 * diff / moves_queued
    return segment_time_s


def junction_speed_sq(
    prev_unit: np.ndarray,
    unit: np.ndarray,
    accel_mm_s2: float,
    length_mm: float,
    junction_deviation_mm: float,
    axis_accel_mm_s2: np.ndarray,
    *,
    small_segments: bool = True,
    min_planner_speed_mm_s: float = 0.05,
) -> float:
    """Marlin's junction-deviation limit ``v^2`` (mm²/s²) at the start of a block.

    Not yet capped by the nominal speeds (the caller does that).
    """
    cos_t = junction_cos(prev_unit, unit)
    if cos_t > 0.999999:
        return min_planner_speed_mm_s**2
    cos_t = max(cos_t, -0.999999)
    jvec = unit - prev_unit
    nrm = float(np.linalg.norm(jvec))
    jvec = jvec / nrm if nrm > 0 else unit
    a_j = float(limit_by_axes(np.array([accel_mm_s2]), jvec[None, :], axis_accel_mm_s2)[0])
    v2 = a_j * junction_deviation_mm * jd_factor(cos_t)
    if small_segments and length_mm < 1.0 and cos_t < -0.7071067812:
        theta = math.acos(-cos_t)  # the turn angle, pi - junction angle
        theta = max(theta, 0.033)  # Marlin's approximation bottoms out at 0.033 rad
        v2 = min(v2, length_mm * a_j / theta)
    return v2



def _dwell_gates(dwells: Sequence[tuple[int, float]], source: np.ndarray, K: int) -> tuple[np.ndarray, float]:
    """The G4 time each of the ``K`` blocks waits behind (dwells between its source move and the block
    before's, added up), and the dwell time after the last block."""
    gate_s = np.zeros(K)
    if not len(dwells):
        return gate_s, 0.0
    dm = np.asarray([int(m) for m, _ in dwells], np.int64)
    ds = np.asarray([max(float(d), 0.0) for _, d in dwells], float)
    # dwell j sits before block b when source[b-1] < m_j <= source[b] (blocks after dropped moves included)
    b_of = np.searchsorted(np.asarray(source, np.int64), dm, side="left")
    np.add.at(gate_s, b_of[b_of < K], ds[b_of < K])
    return gate_s, float(ds[b_of >= K].sum())


class _BlockStates:
    """The per-block state of one run of :meth:`MarlinModel.plan` (arrays indexed by block) and its steps:
    admitting a block to the buffer, re-planning the waiting blocks, handing one to the stepper."""

    def __init__(self, L: np.ndarray, acc: np.ndarray, v_feed: np.ndarray, junit: np.ndarray,
                 cfg: MarlinSettings, limits: MotionLimits):
        K = len(L)
        self.L, self.acc, self.v_feed, self.junit = L, acc, v_feed, junit
        self.cfg, self.limits = cfg, limits
        self.ax_acc = axis_limits(limits, cfg)[1]
        self.vmin = cfg.min_planner_speed_mm_s
        self.vmin2 = self.vmin * self.vmin
        self.nominal = np.zeros(K)
        self.max_entry2 = np.zeros(K)
        self.entry2 = np.zeros(K)  # current entry speed^2 (final once frozen)
        self.t_start = np.zeros(K)
        self.v_exit = np.zeros(K)
        self.queued_at_insert = np.zeros(K, np.int64)
        self.slowed = np.zeros(K, bool)

    def admit(self, b: int, waiting: deque[int], prev_nominal2: float) -> float:
        """Block ``b`` enters the buffer behind ``waiting``: its nominal speed (SLOWDOWN) and entry limit; its nominal^2."""
        cfg, L, nominal, max_entry2 = self.cfg, self.L, self.nominal, self.max_entry2
        moves_queued = len(waiting)
        self.queued_at_insert[b] = moves_queued
        seg_t = L[b] / self.v_feed[b]
        new_t = slowdown_segment_time_s(seg_t, moves_queued, cfg)
        self.slowed[b] = new_t > seg_t
        nominal[b] = L[b] / new_t
        nom2 = nominal[b] ** 2
        if moves_queued and prev_nominal2 > 0:
            p = waiting[-1]
            v2 = junction_speed_sq(
                self.junit[p], self.junit[b], self.acc[b], L[b], self.limits.junction_deviation_mm, self.ax_acc,
                small_segments=cfg.small_segments, min_planner_speed_mm_s=self.vmin,
            )
            max_entry2[b] = min(v2, nom2, prev_nominal2)
        else:
            max_entry2[b] = 0.0  # nothing waiting ahead of it: it starts from rest
        self.entry2[b] = min(self.vmin2, nom2, max_entry2[b]) if max_entry2[b] > 0 else 0.0
        return nom2

    def recalc(self, idx: list[int]) -> None:
        """Re-plan the waiting blocks ``idx`` (oldest first)."""
        nominal, max_entry2, entry2, acc, L = self.nominal, self.max_entry2, self.entry2, self.acc, self.L
        # Reverse pass: newest block ends at vmin (at most its nominal speed: _populate_block's
        # NOMORE(minimum_planner_speed_sqr, sq(nominal_speed))); the first waiting block's entry is
        # fixed (it equals the exit of the executing block, or rest).
        nxt2 = min(self.vmin2, nominal[idx[-1]] ** 2)
        for j in range(len(idx) - 1, 0, -1):
            b = idx[j]
            e2 = min(max_entry2[b], nxt2 + 2.0 * acc[b] * L[b])
            entry2[b] = e2
            nxt2 = e2
        # Forward pass: no block may enter faster than the previous one can accelerate to.
        for j in range(1, len(idx)):
            p, b = idx[j - 1], idx[j]
            reach2 = entry2[p] + 2.0 * acc[p] * L[p]
            if entry2[b] > reach2:
                entry2[b] = reach2

    def start(self, b: int, now: float, nxt: int) -> float:
        """The stepper takes block ``b`` at ``now`` (``nxt``: the next waiting block, -1 none): freeze its
        trapezoid; the instant it ends."""
        entry2, nominal, acc, L = self.entry2, self.nominal, self.acc, self.L
        exit2 = entry2[nxt] if nxt >= 0 else min(self.vmin2, nominal[b] ** 2)
        v0 = math.sqrt(entry2[b])
        v1 = math.sqrt(exit2)
        vp = float(peak_speed(L[b], v0, nominal[b], v1, acc[b]))
        self.t_start[b] = now
        self.v_exit[b] = v1
        ta = max(vp - v0, 0.0) / acc[b]
        td = max(vp - v1, 0.0) / acc[b]
        d_cr = max(L[b] - (vp + v0) * 0.5 * ta - (vp + v1) * 0.5 * td, 0.0)
        return now + ta + td + (d_cr / vp if vp > 0 else 0.0)

    def plan(self, blocks: MarlinBlocks) -> Plan:
        """The executed trapezoids, once every block has run."""
        info = {
            "moves_queued": self.queued_at_insert,
            "slowed": self.slowed,
            "max_entry_mm_s": np.sqrt(self.max_entry2),
            "feed_mm_s": self.v_feed,
            "e_timed": blocks.e_timed,
            "dropped": blocks.dropped,
            "motor_steps": blocks.motor_steps,
        }
        v_entry = np.sqrt(self.entry2)
        K = len(self.L)
        v_peak = peak_speed(self.L, v_entry, self.nominal, self.v_exit, self.acc) if K else np.zeros(0)
        return Plan(blocks.geometry, self.t_start, v_entry, v_peak, self.v_exit, self.acc, self.nominal, info)


class MarlinModel:
    """Marlin's planner as a function of the moves it is fed.

    Parameters
    ----------
    settings : MarlinSettings, optional
    """

    name = "marlin"

    def __init__(self, settings: MarlinSettings | None = None):
        self.settings = settings or MarlinSettings()

    def plan(
        self,
        moves: Iterable[tuple[Sequence[float], float]],
        limits: MotionLimits,
        *,
        start_mm: Sequence[float] = (0.0, 0.0, 0.0),
        dwells: Sequence[tuple[int, float]] = (),
    ) -> Plan:
        """Simulate the buffer, planner and stepper hand-over; return the executed trapezoids.

        Parameters
        ----------
        moves : iterable of (end_xyz_mm, feed_mm_s)
        limits : MotionLimits
            The firmware's limits: ``velocity*`` (M203), ``accel_mm_s2`` (M204), ``accel_[xyz]_mm_s2``
            (M201), ``junction_deviation_mm`` (M205 J).
        start_mm : 3 floats
            Where the machine is before the first move.
        dwells : sequence of (int, float)
            ``G4`` lines: ``(m, dwell_s)`` for a dwell between moves ``m - 1`` and ``m`` (``m`` may be
            ``len(moves)``: after the last).  Marlin's ``G4`` waits for the queue to empty, then the time.
        """
        cfg = self.settings
        blocks = marlin_blocks(moves, cfg, start_mm)
        geom = blocks.geometry
        K = len(geom)
        v_feed, acc = marlin_speed_and_accel(blocks, limits, cfg)
        # The junction vector: the block's axis-space direction, E included (normalize_junction_vector).
        jnorm = np.linalg.norm(blocks.junction_mm, axis=1)
        junit = blocks.junction_mm / np.where(jnorm > 0, jnorm, 1.0)[:, None]
        st = _BlockStates(geom.length_mm, acc, v_feed, junit, cfg, limits)
        cap = cfg.block_buffer_size - 1

        arrival = np.arange(K) / cfg.max_segments_per_s if math.isfinite(cfg.max_segments_per_s) else np.zeros(K)
        waiting: deque[int] = deque()  # planned, not yet taken by the stepper
        busy = -1
        busy_end = -math.inf
        delay_deadline = math.inf  # first-move delay pending while the stepper is idle
        t_last_insert = 0.0
        prev_nominal2 = 0.0
        i = 0
        done = 0
        gate_s, dwell_after_s = _dwell_gates(dwells, geom.source, K)
        gate_open = -math.inf  # the instant the pending dwell ends (inf: it has not started)
        gated = False

        def take(now: float) -> None:
            nonlocal busy, busy_end
            b = waiting.popleft()
            busy_end = st.start(b, now, waiting[0] if waiting else -1)
            busy = b

        while done < K:
            ring = len(waiting) + (1 if busy >= 0 else 0)
            if i < K and gate_s[i] > 0 and not gated:
                if ring == 0:  # planner.synchronize() is over: dwell() starts now
                    gate_open = max(t_last_insert, busy_end if busy_end > -math.inf else 0.0, arrival[i] if i == 0 else 0.0)
                    gate_open += gate_s[i]
                    gated = True
                else:
                    gate_open = math.inf
            t_ins = max(arrival[i], t_last_insert, gate_open) if (i < K and ring < cap) else math.inf
            t_done = busy_end if busy >= 0 else math.inf
            t_delay = delay_deadline if (busy < 0 and waiting) else math.inf
            now = min(t_ins, t_done, t_delay)
            if now == math.inf:  # cannot happen: something is always pending until all are done
                raise RuntimeError("Marlin model stalled")
            if t_done <= now:
                busy = -1
                done += 1
                if waiting and delay_deadline == math.inf:
                    take(now)
                continue
            if t_ins <= now:
                b = i
                i += 1
                gated = False
                gate_open = -math.inf
                t_last_insert = now
                prev_nominal2 = st.admit(b, waiting, prev_nominal2)
                was_empty = ring == 0
                waiting.append(b)
                st.recalc(list(waiting))
                if busy < 0:
                    if was_empty:
                        delay_deadline = now + cfg.first_move_delay_s
                    if len(waiting) >= 3 or cfg.first_move_delay_s == 0:
                        delay_deadline = math.inf
                        take(now)
                continue
            # first-move delay ran out
            delay_deadline = math.inf
            take(now)
        plan = st.plan(blocks)
        plan.info["dwell_s"] = float(sum(max(float(d), 0.0) for _, d in dwells))
        plan.info["dwell_after_s"] = dwell_after_s
        return plan

    def execute(
        self,
        moves: Iterable[tuple[Sequence[float], float]],
        limits: MotionLimits,
        *,
        start_mm: Sequence[float] = (0.0, 0.0, 0.0),
        dt_s: float = 0.001,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The trajectory Marlin makes of ``moves``, sampled every ``dt_s`` (default 1 kHz).

        Returns ``(t_s (N,), xyz_mm (N, 3))``; t = 0 is when the first line reaches the planner.
        """
        return sample_plan(self.plan(moves, limits, start_mm=start_mm), dt_s)
