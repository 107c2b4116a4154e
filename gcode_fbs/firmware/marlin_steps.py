"""Marlin's per-block step rules (``planner.cpp`` ``Planner::_populate_block`` / ``_buffer_steps``).

What Marlin makes of each G1 before it plans speeds: targets rounded to whole steps,
the motors' step counts (COREXY: A = X + Y, B = X - Y; delta: the carriages), the
``MIN_STEPS_PER_SEGMENT`` rules (a block whose X/Y/Z motors all make fewer steps is
timed by |E|; one with fewer on every motor and E is dropped and joins the next), and
each block's nominal speed and acceleration under the per-axis limits, E included.
Pure numpy; used by :class:`gcode_fbs.firmware.marlin.MarlinModel`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..limits import MotionLimits
from .base import Geometry, axis_accel_limits, axis_velocity_limits, empty_geometry, limit_by_axes, parse_moves

if TYPE_CHECKING:
    from .marlin import MarlinSettings


def _lround(x: np.ndarray) -> np.ndarray:
    """C's ``lround``: nearest integer, halves away from zero (Marlin's ``LROUND``)."""
    return (np.sign(x) * np.floor(np.abs(x) + 0.5)).astype(np.int64)


@dataclass(frozen=True)
class MarlinBlocks:
    """What Marlin's ``_populate_block`` makes of a move list (before any speed planning).

    Attributes
    ----------
    geometry : Geometry
        The blocks that are queued (``length_mm`` = Marlin's ``millimeters``).
    axis_mm : ndarray (K, 4)
        Each block's distance on the planner's axes, mm: X Y Z E (COREXY: A = X + Y,
        B = X - Y; delta: the carriages) -- what M203 / M201 limit.
    motor_steps : ndarray (K, 4)
        ``block->steps`` of the three motors and E (whole numbers unless the step rules are off).
    junction_mm : ndarray (K, 4)
        The vector Marlin's junction rule normalises: ``axis_mm``, except on a delta,
        where it is the Cartesian XYZ distance and E (``cart_dist_mm``).
    e_timed : ndarray (K,) bool
        Blocks whose XYZ motors all make fewer than ``MIN_STEPS_PER_SEGMENT`` steps: timed by |E|.
    dropped : ndarray (D,) int
        Input moves dropped (fewer steps than that on every motor and E); their
        distance joins the next queued block.
    """

    geometry: Geometry
    axis_mm: np.ndarray
    motor_steps: np.ndarray
    e_timed: np.ndarray
    dropped: np.ndarray
    junction_mm: np.ndarray


def marlin_blocks(moves: Iterable[Sequence], settings: MarlinSettings,
                  start_mm: Sequence[float] = (0.0, 0.0, 0.0)) -> MarlinBlocks:
    """Apply Marlin's step rules (``planner.cpp`` ``_populate_block`` / ``_buffer_steps``) to a move list.

    ``moves``: ``[(end_xyz_mm, feed_mm_s[, e_mm]), ...]``; E is accumulated from 0.
    """
    ends, feeds, es = parse_moves(moves)
    n = ends.shape[0]
    if n == 0:
        z = np.zeros((0, 4))
        return MarlinBlocks(empty_geometry(), z, z, np.zeros(0, bool), np.zeros(0, np.int64), z)
    p0 = np.asarray(start_mm, dtype=np.float64).reshape(3)
    pts = np.vstack([p0[None, :], ends])
    e_abs = np.concatenate(([0.0], np.cumsum(es)))
    spm = np.asarray(settings.steps_per_mm, float)
    spm_e = float(settings.steps_per_mm_e)
    kin = settings.kinematics
    axes_pos = np.asarray(settings.joint_map(pts), float) if kin == "delta" else pts
    if settings.min_steps_per_segment == 0:
        # No step rules: exact distances, nothing dropped (the pre-step-rule model).
        tgt = axes_pos * spm
        tgt_e = e_abs * spm_e
    else:
        tgt = _lround(axes_pos * spm).astype(np.float64)  # target = LROUND(pos * steps_per_mm)
        tgt_e = _lround(e_abs * spm_e).astype(np.float64)
    min_steps = settings.min_steps_per_segment
    corexy = kin == "corexy"
    sx, sy, sz = (float(v) for v in spm)
    T = tgt.tolist()
    TE = tgt_e.tolist()
    P = pts.tolist()
    keep_idx, starts, axis_rows, step_rows, e_timed, dropped, lengths = [], [], [], [], [], [], []
    px, py, pz = T[0]  # the planner's position, in steps
    pe = TE[0]
    last = 0  # index into pts of the commanded point the queued blocks have reached
    for k in range(n):
        tx, ty, tz = T[k + 1]
        dx, dy, dz, de = tx - px, ty - py, tz - pz, TE[k + 1] - pe  # steps_dist
        if corexy:
            ma, mb, mc = abs(dx + dy), abs(dx - dy), abs(dz)
        else:
            ma, mb, mc = abs(dx), abs(dy), abs(dz)
        esteps = abs(de)
        step_event_count = max(ma, mb, mc, esteps)
        if step_event_count < min_steps or step_event_count == 0:  # a "zero-length" block: dropped
            dropped.append(k)
            continue
        xm, ym, zm, em = dx / sx, dy / sy, dz / sz, de / spm_e
        axis = (xm + ym, xm - ym, zm, em) if corexy else (xm, ym, zm, em)
        enough = max(ma, mb, mc) >= min_steps if min_steps > 0 else max(ma, mb, mc) > 0
        if not enough:  # !XYZ_HAS_ENOUGH_STEPS: millimeters = |E|
            length = abs(em)
        elif kin == "delta":  # kinematic: the Cartesian length is passed in (hints.millimeters)
            length = math.dist(P[k + 1], P[last])
        else:
            length = math.sqrt(xm * xm + ym * ym + zm * zm)  # get_move_distance of the step-rounded X/Y/Z
        if not length > 0:
            dropped.append(k)
            continue
        keep_idx.append(k)
        starts.append(last)
        axis_rows.append(axis)
        step_rows.append((ma, mb, mc, esteps))
        e_timed.append(not enough)
        lengths.append(length)
        px, py, pz, pe = tx, ty, tz, TE[k + 1]
        last = k + 1
    idx = np.asarray(keep_idx, np.int64)
    K = idx.size
    if K == 0:
        z = np.zeros((0, 4))
        return MarlinBlocks(empty_geometry(), z, z, np.zeros(0, bool), np.asarray(dropped, np.int64), z)
    start = pts[np.asarray(starts, np.int64)]
    end = pts[idx + 1]
    length = np.asarray(lengths)
    unit = (end - start) / length[:, None]
    axis_mm = np.asarray(axis_rows)
    geom = Geometry(start, end, unit, length, feeds[idx], idx, axis_mm[:, 3].copy())
    junction = np.column_stack([end - start, axis_mm[:, 3]]) if kin == "delta" else axis_mm
    return MarlinBlocks(geom, axis_mm, np.asarray(step_rows, float), np.asarray(e_timed, bool),
                        np.asarray(dropped, np.int64), junction)


def axis_limits(limits: MotionLimits, settings: MarlinSettings) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis (X Y Z E, or A B Z E) maximum feed and acceleration: ``M203`` / ``M201``.

    E falls back on the settings' defaults where the limits leave it unset (inf).
    """
    v = np.append(axis_velocity_limits(limits), limits.velocity_e_mm_s)
    a = np.append(axis_accel_limits(limits), limits.accel_e_mm_s2)
    if not math.isfinite(v[3]):
        v[3] = settings.max_feedrate_e_mm_s
    if not math.isfinite(a[3]):
        a[3] = settings.max_accel_e_mm_s2
    return v, a


def marlin_speed_and_accel(blocks: MarlinBlocks, limits: MotionLimits,
                          settings: MarlinSettings) -> tuple[np.ndarray, np.ndarray]:
    """Nominal speed and acceleration of each block (``_populate_block``).

    Speed: the feed (capped by the path limit) times ``speed_factor``, the largest
    factor keeping every axis (E included) within its M203 maximum.  Acceleration: a
    block with no XYZ steps takes ``M204 R``; the others ``M204 P`` (with E steps) or
    ``T`` (without), capped so that no axis, E included, exceeds its M201 maximum.
    """
    geom = blocks.geometry
    K = len(geom)
    if K == 0:
        return np.zeros(0), np.zeros(0)
    vmax, amax = axis_limits(limits, settings)
    per_mm = blocks.axis_mm / geom.length_mm[:, None]  # axis distance per mm of the block
    v = np.minimum(geom.feed_mm_s, limits.velocity_mm_s)
    v = limit_by_axes(v, per_mm, vmax)
    esteps = blocks.motor_steps[:, 3] > 0
    travel = limits.travel_accel_mm_s2 if math.isfinite(limits.travel_accel_mm_s2) else limits.accel_mm_s2
    a = np.where(esteps, float(limits.accel_mm_s2), float(travel))
    a = limit_by_axes(a, per_mm, amax)
    retract = limits.retract_accel_mm_s2 if math.isfinite(limits.retract_accel_mm_s2) else settings.retract_accel_mm_s2
    no_xyz = ~np.any(blocks.motor_steps[:, :3] > 0, axis=1)  # !XYZ_HAS_STEPS: a retract / recover move
    a = np.where(no_xyz, float(retract), a)
    return v, a


def marlin_step_floor(xyz_mm: np.ndarray, steps_per_mm: Sequence[float], min_steps_per_segment: int,
                      kinematics: str = "corexy", *, ends: str = "crossings", return_ends: bool = False):
    """A sampled command (N, 3) as Marlin's block rules let any G1s carry it: the step floor.

    Candidate G1 ends are the instants where an axis's command crosses a whole step (``ends=
    "crossings"``, linear between samples: there that axis's target is exact) and every sample
    (``ends="samples"`` takes the samples only, as a G1 per sample would).  Each end's target is
    rounded to whole steps per axis (``LROUND(pos * steps_per_mm)``, ``_populate_block``); a block is
    kept where some XYZ motor (COREXY: A = X + Y, B = X - Y) makes at least
    ``min_steps_per_segment`` steps since the last kept end, as Marlin drops shorter ones and
    joins their distance to the next.  Kept ends are taken greedily, except that a rest (the
    first of a run of samples where the command stays, and the last sample) is always reached:
    earlier kept ends within fewer steps of it are given up, so the command stops where the
    step grid puts it and not short of it.  Between kept ends the motion is linear in time: one
    block at one speed, whose Bresenham steps (``stepper.cpp``, centred: the k-th of n at
    (k - 1/2) / n of the block) are its half-step crossings, so the line is what the steps
    encode, as the Klipper floor's decoding (``klippy_steps.crossing_positions_at``) takes them; a
    block from a rest leaves it at the rest's last sample (a G4 before it).  Marlin's trapezoid
    within a block (its acceleration at the block's ends) is left out.  E steps are not counted: a
    block with enough E steps but fewer XYZ ones is timed by |E| (``!XYZ_HAS_ENOUGH_STEPS``), not by
    its path.  Returns the floor (N, 3); with ``return_ends`` also the kept ends' times (in
    samples, fractional) and positions (K, 3).
    """
    if kinematics not in ("corexy", "cartesian"):
        raise ValueError(f"step floor: kinematics {kinematics!r} not modelled (corexy, cartesian)")
    if ends not in ("crossings", "samples"):
        raise ValueError(f"step floor: ends {ends!r} (crossings, samples)")
    xyz = np.asarray(xyz_mm, float)
    n = xyz.shape[0]
    if n == 0:
        return (xyz.copy(), np.zeros(0), np.zeros((0, 3))) if return_ends else xyz.copy()
    spm = np.asarray(steps_per_mm, float).reshape(3)
    q = np.arange(n, dtype=float)
    cand = q
    if ends == "crossings" and n > 1:
        from ..output.steps import joint_trajectory_to_steps  # noqa: PLC0415

        times, _, _ = joint_trajectory_to_steps(q, xyz * spm[None, :] + 0.5, np.ones(3))  # whole-step crossings
        cand = np.unique(np.concatenate([q, *times]))
    pos = np.column_stack([np.interp(cand, q, xyz[:, j]) for j in range(3)])
    tgt = _lround(pos * spm[None, :])
    mot = (np.column_stack([tgt[:, 0] + tgt[:, 1], tgt[:, 0] - tgt[:, 1], tgt[:, 2]]) if kinematics == "corexy"
           else tgt)
    # at rest: the command itself stays (within 1e-9 mm) until the next sample
    same_next = np.concatenate([np.all(np.abs(np.diff(xyz, axis=0)) <= 1e-9, axis=1), [False]])
    rest = same_next.copy()  # the first sample of a rest, and the last sample
    rest[1:] &= ~same_next[:-1]
    rest[-1] = True
    on_sample = cand == np.round(cand)
    rest_c = np.zeros(cand.size, bool)
    rest_c[on_sample] = rest[cand[on_sample].astype(np.int64)]
    M = mot.tolist()
    R = rest_c.tolist()
    need = max(int(min_steps_per_segment), 1)

    def far(i: int, j: int) -> bool:
        a, b = M[i], M[j]
        return max(abs(a[0] - b[0]), abs(a[1] - b[1]), abs(a[2] - b[2])) >= need

    keep = [0]
    for k in range(1, cand.size):
        if R[k]:
            if M[k] != M[keep[-1]]:
                while len(keep) > 1 and not far(keep[-1], k):
                    keep.pop()
            keep.append(k)  # on the last end's target: no block, a G4 until the rest ends
        elif far(keep[-1], k):
            keep.append(k)
    idx = np.asarray(keep, np.int64)
    t_end = cand[idx]
    # each block leaves its start at once, or from a rest at the rest's last sample
    change = np.concatenate([[0], np.cumsum(~same_next[:-1])])  # index of a run of samples at rest
    last_of_run = (np.searchsorted(change, change, side="right") - 1).astype(float)
    t_leave = t_end[:-1].copy()
    from_rest = rest_c[idx[:-1]]
    t_leave[from_rest] = last_of_run[t_end[:-1][from_rest].astype(np.int64)]
    t_leave = np.minimum(t_leave, t_end[1:])
    knots_t = np.concatenate([t_end[:1], np.column_stack([t_leave, t_end[1:]]).ravel()])
    end_mm = tgt[idx] / spm[None, :]
    vals = np.empty((2 * idx.size - 1, 3))
    vals[0] = end_mm[0]
    vals[1::2] = end_mm[:-1]
    vals[2::2] = end_mm[1:]
    out = np.column_stack([np.interp(q, knots_t, vals[:, j]) for j in range(3)])
    return (out, t_end, end_mm) if return_ends else out
