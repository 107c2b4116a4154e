"""Shared pieces of the firmware planner models: block geometry, trapezoids, sampling.

A firmware turns each G1 into a *block*: a straight segment traversed with a
trapezoidal speed profile (constant acceleration ``a`` up from the entry speed,
cruise, constant deceleration ``a`` down to the exit speed).  The models differ
in how they choose entry/cruise/exit speeds (junction rules, look-ahead depth,
buffer starvation); the geometry and the sampling of the result are shared.

A move is ``(end_xyz_mm, feed_mm_s)`` or ``(end_xyz_mm, feed_mm_s, e_mm)`` with
``e_mm`` the filament distance of the move (relative, signed).  With E the block's
length is what the firmware times the feed against: the XYZ length, or ``|e_mm|``
for an extrude-only move (Klipper ``toolhead.py`` ``Move.__init__``; Marlin's own
rule is in :mod:`.marlin`).

Everything here is pure numpy (mm, s).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import GcodeFbsError
from ..limits import MotionLimits

#: Moves shorter than this (mm) are dropped, as firmwares drop moves below one step.
MIN_MOVE_MM = 1e-6


@dataclass(frozen=True)
class Geometry:
    """Straight blocks from a start point through a list of end points.

    Attributes
    ----------
    start_mm : ndarray (K, 3)
    end_mm : ndarray (K, 3)
    unit : ndarray (K, 3)
        XYZ displacement per mm of the block's length: the unit direction of a block
        timed by its XYZ length, shorter (zero for extrude-only) for one timed by E.
        ``start + unit * s`` is the position after ``s`` mm of the block.
    length_mm : ndarray (K,)
        The length the firmware's trapezoid covers (XYZ length, or |E| for a block
        timed by E).
    feed_mm_s : ndarray (K,)
        Requested feed of each block (> 0).
    source : ndarray (K,) int
        Index of the input move each block came from (zero-length moves are dropped;
        for Marlin, the last of the moves merged into the block).
    e_mm : ndarray (K,)
        Filament distance of each block (0 when the moves carry no E).
    """

    start_mm: np.ndarray
    end_mm: np.ndarray
    unit: np.ndarray
    length_mm: np.ndarray
    feed_mm_s: np.ndarray
    source: np.ndarray
    e_mm: np.ndarray

    @property
    def extrude_only(self) -> np.ndarray:
        """Blocks without XYZ motion (timed by E)."""
        return ~np.any(self.unit != 0.0, axis=1)

    def __len__(self) -> int:
        return int(self.length_mm.size)


def parse_moves(moves: Iterable[Sequence]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(ends (K, 3), feeds (K,), e (K,))`` of a move list, validated.

    Raises
    ------
    ValueError
        On a non-finite coordinate or E, or a feed that is not > 0.
    """
    moves = list(moves)
    if not moves:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0)
    try:  # the fast path: a regular list
        ends = np.array([mv[0] for mv in moves], dtype=np.float64)
        feeds = np.array([mv[1] for mv in moves], dtype=np.float64)
        es = np.array([mv[2] if len(mv) > 2 else 0.0 for mv in moves], dtype=np.float64)
        ok = (ends.ndim == 2 and ends.shape[1] == 3 and bool(np.isfinite(ends).all())
              and bool(np.all((feeds > 0) & np.isfinite(feeds))) and bool(np.isfinite(es).all()))
    except (TypeError, ValueError):
        ok = False
    if ok:
        return ends, feeds, es
    for k, mv in enumerate(moves):  # find and name the bad move
        end, feed = mv[0], mv[1]
        e = np.asarray(end, dtype=np.float64).reshape(-1)
        if e.size != 3 or not np.all(np.isfinite(e)):
            raise ValueError(f"move {k}: end must be 3 finite numbers, got {end!r}")
        f = float(feed)
        if not (f > 0 and math.isfinite(f)):
            raise ValueError(f"move {k}: feed_mm_s must be finite and > 0, got {feed!r}")
        if len(mv) > 2 and not math.isfinite(float(mv[2])):
            raise ValueError(f"move {k}: e_mm must be finite, got {mv[2]!r}")
    raise ValueError("moves must be (end_xyz_mm, feed_mm_s[, e_mm]) tuples")


def empty_geometry() -> Geometry:
    z = np.zeros((0, 3))
    return Geometry(z, z, z, np.zeros(0), np.zeros(0), np.zeros(0, np.int64), np.zeros(0))


def build_geometry(
    moves: Iterable[Sequence], start_mm: Sequence[float] = (0.0, 0.0, 0.0), *, min_move_mm: float = MIN_MOVE_MM
) -> Geometry:
    """Blocks of a move list ``[(end_xyz_mm, feed_mm_s[, e_mm]), ...]`` starting at ``start_mm``.

    A move whose XYZ length is at most ``min_move_mm`` is extrude-only: its length
    is ``|e_mm|`` (Klipper ``toolhead.py`` ``Move.__init__``: ``move_d`` is the
    largest extra-axis distance, below 1e-9 mm of XYZ); with no E either it is dropped.

    Raises
    ------
    ValueError
        On a non-finite coordinate or a feed that is not > 0.
    """
    ends, feeds, es = parse_moves(moves)
    p0 = np.asarray(start_mm, dtype=np.float64).reshape(3)
    if ends.shape[0] == 0:
        return empty_geometry()
    pts = np.vstack([p0[None, :], ends])
    d = np.diff(pts, axis=0)
    L = np.linalg.norm(d, axis=1)
    moving = L > min_move_mm
    keep = moving | (np.abs(es) > min_move_mm)
    # A dropped (or extrude-only) move's end must not become a silent jump: the next block starts
    # where the last moving block ended.
    starts = np.empty_like(d)
    last = p0.copy()
    for k in range(d.shape[0]):
        starts[k] = last
        if moving[k]:
            last = pts[k + 1]
    idx = np.nonzero(keep)[0]
    start = starts[idx]
    end = np.where(moving[idx, None], pts[idx + 1], start)
    dd = end - start
    xyz_len = np.linalg.norm(dd, axis=1)
    length = np.where(moving[idx], xyz_len, np.abs(es[idx]))
    unit = np.where(moving[idx, None], dd / np.where(xyz_len > 0, xyz_len, 1.0)[:, None], 0.0)
    return Geometry(start, end, unit, length, feeds[idx], idx.astype(np.int64), es[idx])


def axis_velocity_limits(limits: MotionLimits) -> np.ndarray:
    """Per-axis velocity limits (x, y, z), mm/s (``inf`` where unlimited)."""
    return np.array([limits.velocity_x_mm_s, limits.velocity_y_mm_s, limits.velocity_z_mm_s], float)


def axis_accel_limits(limits: MotionLimits) -> np.ndarray:
    """Per-axis acceleration limits (x, y, z), mm/s^2 (``inf`` where unlimited)."""
    return np.array([limits.accel_x_mm_s2, limits.accel_y_mm_s2, limits.accel_z_mm_s2], float)


def limit_by_axes(value: np.ndarray, direction: np.ndarray, axis_max: np.ndarray) -> np.ndarray:
    """Largest value along ``direction`` whose axis components respect ``axis_max``.

    ``min(value, min_i axis_max_i / |direction_i|)`` row by row (``direction`` (K, J)
    axis distances per mm of the block, ``axis_max`` (J,)); the rule Marlin and
    Klipper apply to feeds and accelerations.
    """
    dirs = np.abs(np.asarray(direction, dtype=np.float64))
    with np.errstate(divide="ignore"):
        ratio = np.where(dirs > 1e-12, axis_max[None, :] / np.where(dirs > 1e-12, dirs, 1.0), np.inf)
    return np.minimum(np.asarray(value, dtype=np.float64), ratio.min(axis=1))


def block_speed_and_accel(geom: Geometry, limits: MotionLimits) -> tuple[np.ndarray, np.ndarray]:
    """Nominal speed (feed capped by path and per-axis velocity) and acceleration of each block."""
    v = np.minimum(geom.feed_mm_s, limits.velocity_mm_s)
    v = limit_by_axes(v, geom.unit, axis_velocity_limits(limits))
    a = np.full(len(geom), float(limits.accel_mm_s2))
    a = limit_by_axes(a, geom.unit, axis_accel_limits(limits))
    return v, a


class FirmwareRefusal(GcodeFbsError, ValueError):
    """The firmware refuses a move and stops the print there (Klipper's ``command_error``).

    Attributes
    ----------
    index : int
        Index of the refused move in the model's input.
    message : str
        The firmware's own message.
    plan : Plan or None
        What the firmware executed before it stopped (the moves before the refused one).
    """

    def __init__(self, index: int, message: str, plan: Plan | None = None, *, line: int | None = None):
        super().__init__(message, line=line)
        self.index = int(index)
        self.plan = plan


@dataclass(frozen=True)
class Plan:
    """What a firmware model decided: one trapezoid per block on a time line.

    Attributes
    ----------
    geometry : Geometry
    t_start_s : ndarray (K,)
        When each block starts (a block may start after the previous ended: a stall).
    v_entry_mm_s, v_peak_mm_s, v_exit_mm_s, accel_mm_s2 : ndarray (K,)
        The trapezoid of each block.
    nominal_mm_s : ndarray (K,)
        The cruise speed the firmware allowed (after its own slow-downs).
    info : dict
        Model-specific diagnostics (arrays or numbers).
    """

    geometry: Geometry
    t_start_s: np.ndarray
    v_entry_mm_s: np.ndarray
    v_peak_mm_s: np.ndarray
    v_exit_mm_s: np.ndarray
    accel_mm_s2: np.ndarray
    nominal_mm_s: np.ndarray
    info: dict

    @property
    def phase_times_s(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Durations of the accelerate, cruise and decelerate phases of each block."""
        return trapezoid_phases(
            self.geometry.length_mm, self.v_entry_mm_s, self.v_peak_mm_s, self.v_exit_mm_s, self.accel_mm_s2
        )[:3]

    @property
    def duration_s(self) -> np.ndarray:
        """Duration of each block, s."""
        ta, tc, td = self.phase_times_s
        return ta + tc + td

    @property
    def t_end_s(self) -> float:
        """When the last block ends (0 for an empty plan), plus any dwell after it (``info["dwell_after_s"]``)."""
        after = float(self.info.get("dwell_after_s", 0.0)) if isinstance(self.info, dict) else 0.0
        if len(self.geometry) == 0:
            return after
        return float(self.t_start_s[-1] + self.duration_s[-1]) + after

    @property
    def stall_s(self) -> float:
        """Total time the machine stood still between blocks (buffer starvation, start delay)."""
        if len(self.geometry) == 0:
            return 0.0
        ends = self.t_start_s + self.duration_s
        gaps = self.t_start_s[1:] - ends[:-1]
        return float(self.t_start_s[0] + np.clip(gaps, 0.0, None).sum())


def peak_speed(length_mm, v_entry, v_nominal, v_exit, accel) -> np.ndarray:
    """Highest speed of a trapezoid: the nominal one, or the triangle's apex if the block is short.

    The apex of accelerate-then-decelerate over ``L``: ``v^2 = (2 a L + v0^2 + v1^2) / 2``.
    """
    L = np.asarray(length_mm, float)
    v0 = np.asarray(v_entry, float)
    v1 = np.asarray(v_exit, float)
    a = np.asarray(accel, float)
    apex = np.sqrt(np.maximum((2.0 * a * L + v0 * v0 + v1 * v1) / 2.0, 0.0))
    vp = np.minimum(np.asarray(v_nominal, float), apex)
    return np.maximum(vp, np.maximum(v0, v1))


def trapezoid_phases(length_mm, v_entry, v_peak, v_exit, accel):
    """Phase durations ``(t_acc, t_cruise, t_dec)`` and distances ``(d_acc, d_dec)`` of trapezoids."""
    L = np.asarray(length_mm, float)
    v0 = np.asarray(v_entry, float)
    vp = np.asarray(v_peak, float)
    v1 = np.asarray(v_exit, float)
    a = np.asarray(accel, float)
    t_acc = np.maximum(vp - v0, 0.0) / a
    t_dec = np.maximum(vp - v1, 0.0) / a
    d_acc = (vp + v0) * 0.5 * t_acc
    d_dec = (vp + v1) * 0.5 * t_dec
    d_cr = np.maximum(L - d_acc - d_dec, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_cr = np.where(vp > 0, d_cr / np.where(vp > 0, vp, 1.0), 0.0)
    return t_acc, t_cr, t_dec, d_acc, d_dec


def written_plan(moves: Iterable[Sequence], own_s: np.ndarray, start_mm: Sequence[float] = (0.0, 0.0, 0.0),
                 dwells: Sequence[tuple[int, float]] = ()) -> Plan:
    """The file's own timing as a plan: every move at one speed for its own time ``own_s`` (s, one per move),
    one after the other, each ``G4`` (``(moves before it, s)``) a rest: the command a timed file writes
    before any firmware plans it (what survives the file itself, apart from what its planner does).

    Moves without XYZ length keep their time at rest (an E-only move); zero-length moves take their time too.
    """
    geom = build_geometry(moves, start_mm)
    own = np.asarray(own_s, dtype=np.float64).reshape(-1)
    n = own.size
    gap = np.zeros(n + 1)
    for m, d in dwells:
        gap[min(max(int(m), 0), n)] += max(float(d), 0.0)
    start = np.cumsum(gap[:n] + np.concatenate(([0.0], own[:-1]))) if n else np.zeros(0)
    src = np.asarray(geom.source, np.int64)
    dur = own[src]
    v = np.where(dur > 0, geom.length_mm / np.where(dur > 0, dur, 1.0), 0.0)
    K = len(geom)
    total = float(gap.sum() + own.sum())
    after = total - (float(start[src[-1]] + own[src[-1]]) if K else 0.0)
    info = {"dwell_s": float(gap.sum()), "dwell_after_s": after}
    return Plan(geom, start[src], v, v, v, np.full(K, 1e30), v, info)  # no acceleration phase to speak of


def sample_plan(plan: Plan, dt_s: float = 0.001, t_end_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Sample a plan's position every ``dt_s`` from t = 0 to the end (inclusive).

    Returns
    -------
    t_s : ndarray (N,)
        ``n * dt_s`` for ``n = 0 .. ceil(T / dt_s)``.
    xyz_mm : ndarray (N, 3)
        Position at each sample (see :func:`evaluate_plan`).
    """
    T = plan.t_end_s if t_end_s is None else float(t_end_s)
    n = int(math.ceil(T / dt_s - 1e-9)) + 1
    t = np.arange(n) * dt_s
    return t, evaluate_plan(plan, t)


def evaluate_plan(plan: Plan, t_s: np.ndarray) -> np.ndarray:
    """Position (N, 3) of a plan at times ``t_s``.

    On a block: its start plus the trapezoid's distance along its direction; between
    blocks (stalls) and after the end: where the last block ended; before the first
    block: its start.
    """
    geom = plan.geometry
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    if len(geom) == 0:
        return np.zeros((t.size, 3))
    ta, tc, td, da, dd = trapezoid_phases(
        geom.length_mm, plan.v_entry_mm_s, plan.v_peak_mm_s, plan.v_exit_mm_s, plan.accel_mm_s2
    )
    k = np.searchsorted(plan.t_start_s, t, side="right") - 1
    before = k < 0
    k = np.clip(k, 0, len(geom) - 1)
    dur = ta[k] + tc[k] + td[k]
    tau = np.clip(t - plan.t_start_s[k], 0.0, dur)
    v0 = plan.v_entry_mm_s[k]
    vp = plan.v_peak_mm_s[k]
    a = plan.accel_mm_s2[k]
    L = geom.length_mm[k]
    s = np.empty_like(t)
    in_acc = tau <= ta[k]
    in_cr = (~in_acc) & (tau <= ta[k] + tc[k])
    in_dec = ~(in_acc | in_cr)
    s[in_acc] = v0[in_acc] * tau[in_acc] + 0.5 * a[in_acc] * tau[in_acc] ** 2
    s[in_cr] = da[k][in_cr] + vp[in_cr] * (tau[in_cr] - ta[k][in_cr])
    u = tau[in_dec] - ta[k][in_dec] - tc[k][in_dec]
    s[in_dec] = L[in_dec] - dd[k][in_dec] + vp[in_dec] * u - 0.5 * a[in_dec] * u**2
    s = np.clip(s, 0.0, L)
    # The end of each block is its exact end point (no drift from the trapezoid arithmetic).
    done = tau >= dur
    s[done] = L[done]
    xyz = geom.start_mm[k] + geom.unit[k] * s[:, None]
    xyz[before] = geom.start_mm[0]
    return xyz


def junction_cos(prev_unit: np.ndarray, unit: np.ndarray) -> float:
    """``cos θ`` of the junction angle θ as both firmwares define it: ``-prev · next``.

    θ = π for a straight continuation (cos θ = -1), θ = 0 for a full reversal (cos θ = 1).
    """
    return float(-np.dot(prev_unit, unit))


def jd_factor(cos_theta: float) -> float:
    """``sin(θ/2) / (1 - sin(θ/2))``, the junction-deviation radius factor (inf when straight)."""
    s = math.sqrt(max(0.5 * (1.0 - cos_theta), 0.0))
    if s >= 1.0 - 1e-12:
        return math.inf
    return s / (1.0 - s)
