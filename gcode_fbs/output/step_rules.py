"""The firmware's per-move rules applied to the points the timed writer is about to write.

Two rules decide whether a G1 runs as timed (numpy in/out; the writer calls these):

- Marlin ``planner.cpp`` (``_populate_block``): a block under ``MIN_STEPS_PER_SEGMENT`` (6)
  steps on every X/Y/Z *motor* has its length set to its E distance, so it is timed by
  E; under it on every axis, E included, it is dropped and its distance joins the next
  block.  :func:`merge_short_segments` removes points until every written segment moves
  at least that many steps on some motor, or is an E-only move of as many E steps.
- An E move while the planned path is at rest (a retraction, an unretraction) is written
  as an E-only move, as slicers write it (:func:`hold_xyz_during_e_at_rest`): the
  compensated command's sub-step wobble there carried a large E on a tiny XY move, which
  Marlin times by E and Klipper's ``check_move`` refuses as over-extrusion
  ("Move exceeds maximum extrusion").

Step counts are estimated from the motor coordinates (``kinematics.to_joints`` times the
steps per unit); a firmware rounds each axis's target to whole steps, and for an H-bot
(Marlin COREXY: A = X + Y, B = X - Y) the sum of two rounded axes differs from the
rounded sum by less than 2 steps, so a segment is taken as long enough when it moves
at least ``min_steps + 1`` steps (continuous) on some motor.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class StepRules:
    """What the writer needs to apply the rules: the motor map and the thresholds."""

    kinematics: Any  #: ``to_joints(xyz_mm) -> (n, 3)`` joint coordinates
    steps_per_unit: np.ndarray  #: (3,) steps per joint unit
    steps_per_mm_e: float
    min_steps: int = 6  #: Marlin's MIN_STEPS_PER_SEGMENT (0: no minimum)
    #: Klipper's check_move: E per mm of motion above this is refused ...
    max_extrude_ratio: float = 4 * 0.4 ** 2 / (np.pi * 1.75 ** 2 / 4)
    #: ... unless the move's E is at most this (mm)
    tiny_extrude_mm: float = 0.4 * 4 * 0.4 ** 2 / (np.pi * 1.75 ** 2 / 4)
    #: Klipper: Z-only and E-only moves from rest to rest written as one G1 each, timed by the firmware's
    #: trapezoid at these limits (max_z_accel, max_extrude_only_accel; output/trapezoids.py); 0: off
    trapezoid_accel_z_mm_s2: float = 0.0
    trapezoid_accel_e_mm_s2: float = 0.0
    #: ... their feeds capped at max_z_velocity, max_extrude_only_velocity (Move.limit_speed would)
    trapezoid_velocity_z_mm_s: float = np.inf
    trapezoid_velocity_e_mm_s: float = np.inf
    #: Marlin's ``M92`` X Y Z (a Cartesian printer's motors; COREXY / an H-bot: X and Y at the motors' steps per
    #: mm of belt): it times a G1 by the length between its targets rounded to whole steps (None: the exact
    #: length, as Klipper and Marlin's delta, whose ``hints.millimeters`` is the Cartesian length)
    axis_steps_per_mm: tuple[float, float, float] | None = None

    def over_extrusion(self, d_mm: np.ndarray) -> np.ndarray:
        """Segments (rows of xyz-e deltas, mm) Klipper's ``check_move`` would refuse."""
        de = d_mm[:, 3]
        dxy = np.sqrt(d_mm[:, 0] * d_mm[:, 0] + d_mm[:, 1] * d_mm[:, 1])
        dist = np.sqrt(dxy * dxy + d_mm[:, 2] * d_mm[:, 2])
        return (dxy > 0.0) & (de > self.tiny_extrude_mm) & (de > self.max_extrude_ratio * dist)

    @property
    def xyz_threshold(self) -> float:
        """Continuous motor steps a segment needs (the E-at-rest hold uses at least 1: a step)."""
        return max(self.min_steps, 0) + 1.0

    @property
    def e_threshold(self) -> float:
        return float(self.min_steps)

    def motor_steps(self, xyz_mm: np.ndarray) -> np.ndarray:
        """(n, 3) motor positions in steps (continuous)."""
        q = np.asarray(self.kinematics.to_joints(xyz_mm), dtype=float)
        out = np.empty(q.shape)
        for c in range(3):  # per column: broadcasting over a last axis of 3 is several times slower
            np.multiply(q[:, c], self.steps_per_unit[c], out=out[:, c])
        return out

    def motor_columns(self, xyz_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The motor positions in steps as three contiguous (n,) arrays (the values of :meth:`motor_steps`)."""
        q = np.asarray(self.kinematics.to_joints(xyz_mm), dtype=float)
        return tuple(q[:, c] * self.steps_per_unit[c] for c in range(3))

    @classmethod
    def from_profile(cls, profile: Any, extruder: Any = None) -> StepRules:
        """The profile's motors; the minimum segment only for Marlin (Klipper and RepRapFirmware have none).

        ``extruder`` (an ``ExtruderSettings``; default the profile's) gives Klipper's extrusion limit.
        """
        kin = profile.kinematics
        ext = extruder if extruder is not None else profile.extruder
        min_steps = int(profile.firmware.min_steps_per_segment) if profile.writer.firmware == "marlin" else 0
        area = np.pi * ext.filament_diameter_mm ** 2 / 4.0
        ratio = ext.max_extrude_cross_section_mm2(profile.firmware) / area
        lim = profile.limits
        trap = (float(lim.accel_z_mm_s2), float(lim.accel_e_mm_s2), float(lim.velocity_z_mm_s),
                float(lim.velocity_e_mm_s)) if profile.writer.firmware == "klipper" else (0.0, 0.0, np.inf, np.inf)
        axis = None
        if min_steps > 0 and profile.kind in ("cartesian", "hframe"):  # the Marlin model rounds only with its rules on
            spu = np.asarray(kin.steps_per_unit, dtype=float)
            jac = np.abs(np.asarray(kin.jacobian(np.zeros(3)), dtype=float))  # joint units per mm of x, y, z
            axis = (float(spu[0] * jac[0, 0]), float(spu[1] * jac[1, 1]) if profile.kind == "cartesian"
                    else float(spu[0] * jac[0, 0]), float(spu[2] * jac[2, 2]))
        return cls(kin, np.asarray(kin.steps_per_unit, dtype=float), float(kin.steps_per_mm_e), min_steps,
                   float(ratio), float(ext.nozzle_diameter_mm * ratio), *trap, axis_steps_per_mm=axis)

    def marlin_lengths_mm(self, points_mm: np.ndarray) -> np.ndarray:
        """The XYZ length Marlin times each move between consecutive ``points_mm`` ((n + 1, 3) machine
        coordinates) by (``planner.cpp`` ``_populate_block``: the targets ``LROUND(pos * steps_per_mm)`` per
        axis, ``millimeters`` from the rounded X/Y/Z distances); (n,).  The exact lengths without
        :attr:`axis_steps_per_mm`.  Each point is rounded once."""
        pts = np.asarray(points_mm, dtype=float)
        if self.axis_steps_per_mm is None:
            d = np.diff(pts, axis=0)
        else:
            spm = np.asarray(self.axis_steps_per_mm, dtype=float)
            d = np.diff(_lround(pts * spm), axis=0) / spm
        return np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])


def _lround(x: np.ndarray) -> np.ndarray:
    """C's ``lround`` (Marlin's ``LROUND``): nearest integer, halves away from zero."""
    return np.copysign(np.floor(np.abs(x) + 0.5), x)


def _max_abs_cols(d: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(np.abs(d[:, 0]), np.abs(d[:, 1])), np.abs(d[:, 2]))  # per column: faster


def hold_xyz_during_e_at_rest(pos: np.ndarray, planned_xyz: np.ndarray, rules: StepRules) -> int:
    """Hold the command's XYZ still wherever the plan moves only E, if it moves less than a segment there.

    ``pos`` (n, 4) is the command (xyz, e), changed in place; ``planned_xyz`` (n, 3).  A
    stretch of samples in which the planned XYZ does not move and E does is held at the
    command's position before it when the command's own motion over the stretch stays under
    the rule's threshold on every motor (under a segment Marlin would execute as timed); the
    deferred motion goes into the first segment after it; an unretraction (E fed) is held
    however far the command moves (Klipper refuses E fed on a short XY move), but finishes
    early where the command starts to pre-actuate the next move inside it
    (:func:`_feed_earlier`).  Returns the number of stretches held.
    """
    n = pos.shape[0]
    if n < 2:
        return 0
    p0, p1 = planned_xyz[:-1], planned_xyz[1:]  # equal neighbours (finite samples): a zero difference
    still = p1[:, 0] == p0[:, 0]
    still &= p1[:, 1] == p0[:, 1]
    still &= p1[:, 2] == p0[:, 2]
    still &= pos[1:, 3] != pos[:-1, 3]
    if not still.any():
        return 0
    # runs of intervals k (samples k -> k+1) where only E is planned to move
    edges = np.diff(np.concatenate(([False], still, [False])).astype(np.int8))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)  # exclusive, in interval indices
    # a retraction may ride on real motion: Klipper limits it, does not refuse it; an unretraction is
    # held always (on XY motion Klipper would refuse it)
    held = np.ones(starts.size, dtype=bool)
    ret = pos[ends, 3] <= pos[starts, 3]
    r = np.flatnonzero(ret)
    if r.size:
        a, b = starts[r], ends[r]
        flat, own = _ranges(a, b + 1)
        q = rules.motor_steps(pos[flat, :3])
        first = np.cumsum(b + 1 - a) - (b + 1 - a)  # row of each run's start in q
        d = _max_abs_cols(q - q[first[own]])
        held[r] = np.maximum.reduceat(d, first) < rules.xyz_threshold
    a, b = starts[held], ends[held]
    ends_at = b.copy()  # the last sample held still
    u = np.flatnonzero(~ret[held])
    if u.size:
        ends_at[u] = _feed_earlier(pos, a[u], b[u], rules)
    if a.size:
        flat, own = _ranges(a + 1, ends_at + 1)
        pos[flat, :3] = pos[a[own], :3]
    return int(a.size)


#: A settle: the command stays within this many motor steps over :data:`SETTLE_WINDOW_S` or longer.
SETTLE_STEPS = 0.25
SETTLE_WINDOW_S = 0.02


def _window_spread(q: np.ndarray, n: int) -> np.ndarray:
    """``max(q[k:k + n]) - min(q[k:k + n])`` for every ``k`` (``len(q) - n + 1`` values), by doubling:
    windows of 1, 2, 4, ... samples, then two overlapping ones (max and min are exact: the same values
    as a direct reduction over each window, at O(len(q) log n) instead of O(len(q) n))."""
    hi, lo, span = q, q, 1
    while 2 * span <= n:
        hi, lo = np.maximum(hi[:-span], hi[span:]), np.minimum(lo[:-span], lo[span:])
        span *= 2
    rem = n - span  # 0 <= rem < span: windows [k, k + span) and [k + rem, k + n) cover [k, k + n)
    if rem:
        hi, lo = np.maximum(hi[:-rem], hi[rem:]), np.minimum(lo[:-rem], lo[rem:])
    return hi - lo


def settle_edges(xyz_mm: np.ndarray, e_mm: np.ndarray, rules: StepRules, window: int,
                 Q: tuple | None = None) -> np.ndarray:
    """The first and last samples of each settle: a stretch in which the command creeps (every motor
    within :data:`SETTLE_STEPS` over any ``window`` samples of it, E still), as at a stop.

    Marlin drops the creep's G1s (under its minimum in steps); a segment end kept where the settle
    starts makes the approach end there, so the dwell written for the dropped G1s happens at the point
    the command settles at and the creep's few steps are not joined to the motion after it (across a
    corner: a cut).  ``Q``: the motor columns of ``xyz_mm`` (:meth:`StepRules.motor_columns`), if the
    caller has them.  Returns (m,) bool.
    """
    m = xyz_mm.shape[0]
    out = np.zeros(m, dtype=bool)
    if window < 1 or m <= window:
        return out
    if Q is None:
        Q = rules.motor_columns(xyz_mm)
    e = np.asarray(e_mm, dtype=float)
    cols = ((np.asarray(Q[0], dtype=float), SETTLE_STEPS), (np.asarray(Q[1], dtype=float), SETTLE_STEPS),
            (np.asarray(Q[2], dtype=float), SETTLE_STEPS), (e, 0.0))
    quiet = _quiet_windows(cols, m, window)
    if quiet is None:
        return out
    cover = np.zeros(m + 1, dtype=np.int64)  # samples inside some quiet window: k .. k + window
    k = np.flatnonzero(quiet)
    np.add.at(cover, k, 1)
    np.add.at(cover, k + window + 1, -1)
    inside = np.cumsum(cover[:m]) > 0
    edge = np.diff(inside.astype(np.int8))
    out[np.flatnonzero(edge == 1) + 1] = True  # a settle's first sample
    out[np.flatnonzero(edge == -1)] = True  # and its last
    out[0] = out[-1] = False
    return out


def _quiet_windows(cols: tuple, m: int, window: int) -> np.ndarray | None:
    """``quiet[k]`` (k < m - window): every column's spread over samples ``k .. k + window`` within its
    tolerance; None where no window is.  A window's spread bounds each step inside it, so only windows
    whose ``window`` steps are all within the tolerances are candidates; the spreads are taken over the
    candidates' samples alone (gathered: a candidate window lies whole inside one gathered stretch, and
    max - min is exact however it is reduced: the same booleans as over every window)."""
    nw = m - window
    ok = np.ones(m - 1, dtype=bool)
    for q, tol in cols:
        ok &= np.abs(np.diff(q)) <= tol
    if not ok.any():
        return None
    bad = np.concatenate(([0], np.cumsum(~ok)))  # steps over the tolerance before each sample
    cand = bad[window : window + nw] == bad[:nw]  # no such step inside the window k .. k + window
    if not cand.any():
        return None
    quiet = np.zeros(nw, dtype=bool)
    if cand.all():
        sel = slice(None)
        kc = slice(None)
    else:
        cover = np.zeros(m + 1, dtype=np.int64)  # samples of some candidate window
        k = np.flatnonzero(cand)
        cover[k] += 1  # k distinct: plain fancy adds
        np.add.at(cover, k + window + 1, -1)
        sel = np.flatnonzero(np.cumsum(cover[:m]) > 0)
        rank = np.zeros(m, dtype=np.int64)
        rank[sel] = np.arange(sel.size)
        kc = rank[k]  # each candidate window's first sample among the gathered ones
    good = None
    for q, tol in cols:
        w = _window_spread(q[sel], window + 1)[kc] <= tol
        good = w if good is None else good & w
    quiet[cand] = good
    return quiet if quiet.any() else None


#: An unretraction ends earlier, to leave the command free to pre-actuate, by at most this share of it.
MAX_FEED_SHORTENING = 0.5


def _feed_earlier(pos: np.ndarray, a: np.ndarray, b: np.ndarray, rules: StepRules) -> np.ndarray:
    """Finish each unretraction (samples ``a..b``) before the command starts to pre-actuate the next move.

    The compensated command pre-actuates the move after an unretraction while the plan still
    rests: held still there, that motion would all go into the first segment after it (a jump
    of up to the whole pre-actuation).  Where the samples from ``c + 1`` to ``b`` each move a
    quarter motor step or more and ``c`` does not (``a < c < b``, the feed shortened by at most
    :data:`MAX_FEED_SHORTENING`), the feed's E profile is compressed into ``a..c`` (the same
    amount, faster) and the command is free from ``c`` on, with E still: no segment then
    carries E and XY motion together.  Changes ``pos[:, 3]`` in place; returns the last
    sample to hold still for each (``b`` where the feed is left as it was).
    """
    flat, own = _ranges(a, b + 1)
    q = rules.motor_steps(pos[flat, :3])
    first = np.cumsum(b + 1 - a) - (b + 1 - a)
    step = np.zeros(flat.size)
    step[1:] = _max_abs_cols(np.diff(q, axis=0))
    step[first] = 0.0
    # the pre-actuation: the samples at the end moving a quarter step or more each; c is the one before
    quiet = step < 0.25
    c = np.maximum.reduceat(np.where(quiet, flat, a[own]), first)
    ok = (c > a) & (c < b) & (c - a >= (1.0 - MAX_FEED_SHORTENING) * (b - a))
    out = b.copy()
    for k in np.flatnonzero(ok).tolist():  # one per unretraction that pre-actuates (a few per layer)
        ak, bk, ck = int(a[k]), int(b[k]), int(c[k])
        e = pos[ak : bk + 1, 3].copy()
        t = (np.arange(ak, ck + 1) - ak) * ((bk - ak) / (ck - ak))  # the feed's own time, in samples from a
        pos[ak : ck + 1, 3] = np.interp(t, np.arange(bk - ak + 1, dtype=float), e)
        pos[ck + 1 : bk + 1, 3] = e[-1]
        out[k] = ck
    return out


#: A point where the path turns by more than this is a corner the merged segments keep.
CORNER_COS = float(np.cos(np.radians(20.0)))


def _corners(xyz: np.ndarray, q: np.ndarray, thr: float) -> np.ndarray:
    """Points where the path turns by more than 20 degrees.

    The merge keeps such a vertex where the short piece before it can join the segment
    before (else the vertex is cut, by less than the threshold in steps).
    """
    n = xyz.shape[0]
    out = np.zeros(n, dtype=bool)
    if n < 3:
        return out
    d = np.diff(xyz, axis=0)
    step = _max_abs_cols(np.diff(q, axis=0)) > 0.01  # a direction at all
    v1, v2 = d[:-1], d[1:]
    dot = v1[:, 0] * v2[:, 0] + v1[:, 1] * v2[:, 1] + v1[:, 2] * v2[:, 2]
    n1 = np.sqrt(v1[:, 0] * v1[:, 0] + v1[:, 1] * v1[:, 1] + v1[:, 2] * v1[:, 2])
    n2 = np.sqrt(v2[:, 0] * v2[:, 0] + v2[:, 1] * v2[:, 1] + v2[:, 2] * v2[:, 2])
    turn = (dot < CORNER_COS * n1 * n2) & step[:-1] & step[1:]
    out[1:-1] = turn
    return out


def _rest_edges(dq: np.ndarray, de: np.ndarray) -> np.ndarray:
    """Points where a rest starts or ends (a merged segment never spans part of a rest: its time would move)."""
    still = (dq == 0.0) & (de == 0.0)
    out = np.zeros(dq.size + 1, dtype=bool)
    out[1:-1] = still[1:] != still[:-1]
    return out


def _moves_before(i: int, keep, q0, q1, q2, qe, lo: int = 0) -> bool:
    """True when the kept segment ending at ``i`` moves (joining a rest would shift the motion in time);
    the search back stops at ``lo``."""
    h = i - 1
    while h > lo and not keep[h]:
        h -= 1
    return q0[h] != q0[i] or q1[h] != q1[i] or q2[h] != q2[i] or qe[h] != qe[i]


def merge_short_segments(points: np.ndarray, hard: np.ndarray, rules: StepRules, t_s: np.ndarray | None = None,
                         max_s: float = 0.0) -> tuple[np.ndarray, int, np.ndarray]:
    """Which points to keep so that every segment between kept points runs as timed under Marlin's rule.

    Parameters
    ----------
    points : ndarray (n, 4)
        Machine xyz (mm) and cumulative e (mm) of the points the writer would write through.
    hard : ndarray (n,) of bool
        Points that must stay (the first and last, modal-state changes, repositions, E turns).
    rules : StepRules
    t_s : ndarray (n,), optional
        The points' planned times; with ``max_s`` > 0 no merged segment lasts longer than that
        (slow motion stays in short segments rather than being averaged over a long time).

    Returns
    -------
    keep : ndarray (n,) of bool
    short : int
        Segments still under the rule (an E move too small, between two hard points).
    points : ndarray (n, 4)
        ``points``, or a copy in which a short move between two hard points is held still
        (its motion, under the threshold, goes into the next segment).

    Notes
    -----
    Greedy from the left: from each kept point the next one kept is the first at which the
    motion since the kept point reaches the threshold on some motor (or, with XYZ still, on E),
    or that moves nothing at all, or a hard point.  Only the stretches around a short segment
    are visited in Python.
    """
    n = points.shape[0]
    keep = np.ones(n, dtype=bool)
    if n < 2:
        return keep, 0, points
    q = rules.motor_steps(points[:, :3])
    qe = points[:, 3] * rules.steps_per_mm_e
    thr, thr_e = rules.xyz_threshold, rules.e_threshold
    dq = _max_abs_cols(np.diff(q, axis=0))
    de = np.abs(np.diff(qe))
    ok = (dq >= thr) | ((dq == 0.0) & ((de >= thr_e) | (de == 0.0)))
    bad = np.flatnonzero(~ok)
    if bad.size == 0:
        return keep, 0, points
    corner = _corners(points[:, :3], q, thr)
    hard = _merge_hard(hard, dq, de)
    t_l = np.asarray(t_s, dtype=float) if (t_s is not None and max_s > 0) else None
    short = _greedy_merge(keep, bad, q, qe, hard, corner, thr, thr_e, t_l, max_s)
    return keep, short, _hold_still_short(points, keep, q, qe, thr, t_s, max_s)


def _merge_hard(hard: np.ndarray, dq: np.ndarray, de: np.ndarray) -> np.ndarray:
    """The points the merge keeps whatever: the given ones, the edges of rests, and the ends of
    every E-only stretch (XYZ exactly still, E moving: written E-only, never merged into the
    XYZ motion around it)."""
    hard = hard | _rest_edges(dq, de)
    e_only = (dq == 0.0) & (de != 0.0)
    if e_only.any():
        edge = np.flatnonzero(np.diff(e_only.astype(np.int8)) != 0) + 1
        hard[edge] = True
    return hard


def _greedy_merge(keep_l: np.ndarray, bad: np.ndarray, q: np.ndarray, qe_l: np.ndarray, hard_l: np.ndarray,
                  corner_l: np.ndarray, thr: float, thr_e: float, t_l: np.ndarray | None, max_s: float) -> int:
    """The greedy walk of :func:`merge_short_segments` from each short segment's start (``bad``):
    clears ``keep_l`` in place and returns the count of segments still short.

    Scalar access, only around the short segments (few: the sample-level pass lengthened the
    rest).  Nothing before the first short segment is looked at (lo): the pass has always
    worked from there.
    """
    short = 0
    b = 0
    nb = bad.size
    lo = int(bad[0])
    q0, q1, q2 = q[:, 0], q[:, 1], q[:, 2]
    last = q.shape[0] - 1
    bad_l = bad.tolist()
    while b < nb:
        i = bad_l[b]  # kept: the start of a short segment
        j = i + 1
        a0, a1, a2, ei = q0[i], q1[i], q2[i], qe_l[i]
        while j < last and not hard_l[j]:
            m = max(abs(q0[j] - a0), abs(q1[j] - a1), abs(q2[j] - a2))
            if m >= thr or (t_l is not None and t_l[j] - t_l[i] > max_s):
                break
            if m == 0.0:
                e = abs(qe_l[j] - ei)
                if e >= thr_e or e == 0.0:
                    break
            if corner_l[j] and i > lo and not hard_l[i] and not corner_l[i] and _moves_before(i, keep_l, q0, q1, q2, qe_l, lo):
                keep_l[i] = False  # keep the vertex: the short piece before it joins the segment before
                break
            keep_l[j] = False
            j += 1
        else:
            m = max(abs(q0[j] - a0), abs(q1[j] - a1), abs(q2[j] - a2))
            e = abs(qe_l[j] - ei)
            if not (m >= thr or (m == 0.0 and (e >= thr_e or e == 0.0))):
                # the short remainder before a hard point: join it to the segment before, if that is free,
                # else hold XYZ there (its sub-threshold motion goes into the next segment)
                if i > lo and not hard_l[i] and _moves_before(i, keep_l, q0, q1, q2, qe_l, lo):
                    keep_l[i] = False
                elif e != 0.0 and (m > 0.0 or e < thr_e):
                    short += 1
        while b < nb and bad_l[b] < j:
            b += 1
    return short


def _hold_still_short(points: np.ndarray, keep: np.ndarray, q: np.ndarray, qe: np.ndarray, thr: float,
                      t_s: np.ndarray | None, max_s: float) -> np.ndarray:
    """A short XYZ move left between kept points (before a hard point) with no E: XYZ held still
    there instead (in a copy: the caller's points are not changed); its sub-threshold motion
    goes into the next segment."""
    idx = np.flatnonzero(keep)
    qk = q[idx]
    dk = _max_abs_cols(np.diff(qk, axis=0))
    ek = np.diff(qe[idx])
    still_short = (dk > 0.0) & (dk < thr) & (ek == 0.0)
    if t_s is not None and max_s > 0:
        still_short &= np.diff(np.asarray(t_s)[idx]) <= max_s  # slow motion left as it is, not held
    still_short = np.flatnonzero(still_short)
    if still_short.size:
        points = points.copy()
        for k in still_short.tolist():
            points[idx[k + 1], :3] = points[idx[k], :3]
    return points


def lengthen_short_segments(xyz_mm: np.ndarray, e_mm: np.ndarray, keep: np.ndarray, hard: np.ndarray,
                            rules: StepRules, max_samples: int = 0, Q: tuple | None = None) -> np.ndarray:
    """Move the decimated segment ends so that each segment meets Marlin's minimum in steps, at sample resolution.

    Parameters
    ----------
    xyz_mm, e_mm : ndarray (m, 3), (m,)
        The samples the decimation chose from.
    keep : ndarray of int
        The decimation's kept sample indices (sorted; first and last sample included).
    hard : ndarray (m,) of bool
        Samples that must stay kept (modal-state changes, repositions, E turns, firmware lines).
    max_samples : int
        Longest a lengthened segment may last, in samples (0: no limit).
    Q : tuple of three (m,) arrays, optional
        The motor columns of ``xyz_mm`` (:meth:`StepRules.motor_columns`), if the caller has them.

    Returns
    -------
    ndarray of int
        The new kept indices.  A short segment is extended to the first *sample* at which
        the motion since its start reaches the threshold on some motor (so an acceleration
        from rest is not merged into the long segment after it); a corner of the decimated
        path inside that reach is kept instead when the short piece can join the segment
        before; where no sample before the next hard one reaches the threshold the piece
        joins the segment before (a rest is never joined).  What remains short is left to
        :func:`merge_short_segments` on the written points.

    Notes
    -----
    The segments are chosen greedily from the left: from each segment start ``s`` the next
    end is a function of ``s`` alone (:func:`_successors`, vectorised over the samples the
    walk can reach), except at the few starts where a corner or a short remainder before a
    hard sample makes it depend on the segment before.  The walk through the plain
    successors is found by pointer doubling (numpy); only those few starts are visited in
    Python, in order.

    The successors are computed for more starts than the walk visits, on purpose: on slow
    motion the walk hops a few samples at a time, and which samples it lands on is known only by
    walking; the closure from the kept and hard samples alone needs many rounds of
    :func:`_first_reach` per chunk and measured slower (commit ffbb6a5).
    """
    thr, thr_e = rules.xyz_threshold, rules.e_threshold
    K = np.asarray(keep, dtype=np.int64)
    if K.size < 2 or rules.min_steps <= 0:
        return K
    if Q is None:
        Q = rules.motor_columns(xyz_mm)
    qe = np.asarray(e_mm, dtype=float) * rules.steps_per_mm_e
    ok = _meets(Q, qe, K[:-1], K[1:], thr, thr_e)
    if ok.all():
        return K
    m = qe.size
    last = int(K[-1])
    qk = np.empty((K.size, 3))
    for c in range(3):
        qk[:, c] = Q[c][K]
    corner_k = _corners(np.asarray(xyz_mm)[K], qk, thr)
    hard = np.asarray(hard, dtype=bool).copy()
    hard[K[0]] = hard[K[-1]] = True
    hard_idx = np.flatnonzero(hard)
    ctx = _Walk(Q, qe, hard, hard_idx, np.append(K[corner_k], m + 1), thr, thr_e,
                int(max_samples) if max_samples else m, bool(max_samples))
    # successors of every sample the walk can reach: the kept points, the hard samples (a remainder
    # resumes there), every sample from which the way to the next kept point is short, and what those
    # lead to (samples from which it is long lead to that kept point)
    onk = np.zeros(last, dtype=bool)
    onk[K[:-1]] = True
    nxt = K[1:][np.cumsum(onk) - 1]  # the next kept point after each sample
    direct = _meets(Q, qe, slice(0, last), nxt, thr, thr_e)  # from every sample (a slice: no gather)
    direct[K[:-1]] = ok
    ctx.nxt, ctx.direct = nxt, direct
    V, N, absorb, info_h, info_c = _reach_all(ctx, K, hard_idx, direct, ok, m, last)
    comp, A, levels = _double(V, N, absorb, m, last)
    seeds, edits = _walk(ctx, K, V, N, comp, A, levels, info_h, info_c, last)
    return _kept(V, comp, A.size, seeds, levels, edits, m)


def _reach_all(ctx: _Walk, K: np.ndarray, hard_idx: np.ndarray, direct: np.ndarray, ok: np.ndarray, m: int,
               last: int) -> tuple:
    """The successor of every sample the walk of :func:`lengthen_short_segments` can reach:
    ``(V, N, absorb, info_h, info_c)``: the reachable samples (sorted), each one's next segment
    end, whether it is absorbed, and at the starts that depend on the segment before, h and the corner."""
    N = np.empty(m, dtype=np.int64)
    absorb = np.zeros(m, dtype=bool)
    done = np.zeros(m + 1, dtype=bool)
    done[last:] = True
    start = ~direct
    start[K[:-1]] = True
    start[hard_idx[hard_idx < last]] = True
    todo = np.flatnonzero(start)
    info_h = np.empty(m, dtype=np.int64)  # at the starts that depend on the segment before: h and the corner
    info_c = np.empty(m, dtype=np.int64)
    while todo.size:
        done[todo] = True
        nx, xs, aux = ctx.successors(todo)
        N[todo] = nx
        absorb[todo] = xs
        if aux is not None:
            xu, h, corner_at, capped = aux
            info_h[xu] = h
            info_c[xu] = corner_at
            if capped.any():  # a capped remainder resumes at x + window
                nx = np.concatenate((nx, xu[capped] + ctx.window))
        nx = nx[~done[nx]]
        if nx.size > 1:
            nx.sort()
            nx = nx[np.concatenate(([True], nx[1:] != nx[:-1]))]
        todo = nx
    V = np.flatnonzero(done[:m])  # the reachable samples, sorted; last ones terminal
    return V, N, absorb, info_h, info_c


def _double(V: np.ndarray, N: np.ndarray, absorb: np.ndarray, m: int, last: int) -> tuple:
    """Pointer doubling over the plain successors: ``(comp, A, levels)``, where ``A`` is where each
    reachable sample's plain stretch ends and ``levels[l]`` the point ``2**l`` plain steps on (or that end)."""
    comp = np.full(m, -1, dtype=np.int64)
    comp[V] = np.arange(V.size)
    nv = V.size
    term = V >= last
    A = np.arange(nv)
    sel = ~term & ~absorb[V]
    A[sel] = comp[N[V[sel]]]
    levels = [A]
    while True:
        A2 = A[A]
        if np.array_equal(A2, A):
            break
        A = A2
        levels.append(A)
    return comp, A, levels


def _before_end(levels: list, c: int, end: int) -> int:
    """The point before ``end`` on the plain stretch from ``c`` (``c != end``): binary lifting over the
    doubling's levels (a jump is taken while it stays short of the end, which every level maps to itself)."""
    for L in reversed(levels):
        nx = int(L[c])
        if nx != end:
            c = nx
    return c


def _walk(ctx: _Walk, K: np.ndarray, V: np.ndarray, N: np.ndarray, comp: np.ndarray, A: np.ndarray,
          levels: list, info_h: np.ndarray, info_c: np.ndarray, last: int) -> tuple[list, list]:
    """The walk: plain stretches by the doubling, the starts that depend on the segment before in
    Python.  Returns the seeds (in the doubling's numbering) and the edits ``(sample dropped,
    samples kept instead)``, in order."""
    Q, qe, thr = ctx.Q, ctx.qe, ctx.thr
    seeds = []
    edits = []  # (sample dropped, samples kept instead), in order
    rem = []  # (x, h, the point before x) of each short remainder
    seed, prev = int(K[0]), -1
    q0, q1, q2 = Q
    while True:
        c = int(comp[seed])
        seeds.append(c)
        xc = int(A[c])
        x = int(V[xc])
        if x >= last:
            break
        p = int(V[_before_end(levels, c, xc)]) if xc != c else prev
        if p < 0 or not (q0[p] != q0[x] or q1[p] != q1[x] or q2[p] != q2[x] or qe[p] != qe[x]):
            seed, prev = int(N[x]), x  # the segment before is a rest (or there is none): the plain successor
            continue
        h, corner_at = int(info_h[x]), int(info_c[x])
        if corner_at >= 0:
            edits.append((x, [corner_at]))  # keep the corner: the short piece joins the segment before
            seed, prev = corner_at, p
            continue
        # the short remainder before a hard sample (resolved below, all at once: the walk resumes at h,
        # and needs the point before h only where h itself depends on it)
        edits.append((x, None))
        rem.append((x, h, p))
        if A[comp[h]] == comp[h]:
            new = _remainders(Q, qe, [rem.pop()], thr)[0]
            edits[-1] = (x, new)
            prev = new[-2] if len(new) > 1 else p
        seed = h
    if rem:
        it = iter(_remainders(Q, qe, rem, thr))
        edits = [(x, new if new is not None else next(it)) for x, new in edits]
    return seeds, edits


def _kept(V: np.ndarray, comp: np.ndarray, nv: int, seeds: list, levels: list, edits: list, m: int) -> np.ndarray:
    """The kept sample indices: every point the seeds' plain stretches pass through, then the edits."""
    mark = np.zeros(nv, dtype=bool)
    S = np.asarray(seeds, dtype=np.int64)
    mark[S] = True
    for L in levels:
        mark[L[S]] = True
        S = np.flatnonzero(mark)
    out = np.zeros(m, dtype=bool)
    out[V[mark]] = True
    for x, new in edits:
        out[x] = False
        out[new] = True
    return np.flatnonzero(out)


def _motion(Q: tuple, a: np.ndarray, b) -> np.ndarray:
    """Largest motion in steps on any motor between samples ``a`` and ``b`` (index arrays)."""
    q0, q1, q2 = Q
    d = np.abs(q0[b] - q0[a])
    np.maximum(d, np.abs(q1[b] - q1[a]), out=d)
    np.maximum(d, np.abs(q2[b] - q2[a]), out=d)
    return d


def _meets(Q: tuple, qe: np.ndarray, a: np.ndarray, b: np.ndarray, thr: float, thr_e: float) -> np.ndarray:
    """Does the segment from sample ``a`` to ``b`` meet the rule (enough steps on a motor; or XYZ still and
    enough E steps, or nothing moving)?"""
    d = _motion(Q, a, b)
    g = d >= thr
    z = np.flatnonzero(d == 0.0)  # E decides only where no motor moves (E gathered there only)
    if z.size:
        za = z + (a.start or 0) if isinstance(a, slice) else np.asarray(a)[z]
        zb = z + (b.start or 0) if isinstance(b, slice) else np.asarray(b)[z]
        e = np.abs(qe[zb] - qe[za])
        g[z] = (e >= thr_e) | (e == 0.0)
    return g


class _Walk:
    """What the successor of a segment start depends on (one chunk)."""

    def __init__(self, Q, qe, hard, hard_idx, corner_idx, thr, thr_e, window, capped):
        self.Q, self.qe, self.hard = Q, qe, hard
        self.nxt = self.direct = None  # per sample: the next kept point; is the way there long enough
        self.hard_idx, self.corner_idx = hard_idx, corner_idx
        self.thr, self.thr_e, self.window, self.capped = thr, thr_e, window, capped

    def successors(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple | None]:
        """The next segment end from each start in ``s`` (sorted samples before the last kept one).

        Returns the ends, whether the end may depend on the segment before (a corner or a short
        remainder, then resolved by the walk), and for those starts the arrays ``(start, h, corner
        or -1, capped)``.
        """
        thr, thr_e, W = self.thr, self.thr_e, self.window
        nxt = self.nxt[s]
        direct = self.direct[s]
        xs = np.zeros(s.size, dtype=bool)
        j = np.flatnonzero(~direct)
        if j.size == 0:
            return nxt, xs, None
        u = s[j]
        h0 = self.hard_idx[np.searchsorted(self.hard_idx, u, side="right")]  # the next hard sample
        first = _first_reach(self.Q, self.qe, u, thr, thr_e, W)
        # slow motion (a settling creep, a pre-actuation starting from rest): a segment may not average
        # it over longer than the window; if the minimum is not reached by then, the decimation's own
        # segment stays (Marlin joins it to the next block, by under min_steps)
        capped = (h0 - u > W) if self.capped else np.zeros(u.size, dtype=bool)
        noreach = capped & (first > W)
        h = np.where(capped, u + W, h0)
        k = u + first
        reach = k <= h
        end = np.where(reach, k, h)
        m_end = _motion(self.Q, u, end)
        cnext = self.corner_idx[np.searchsorted(self.corner_idx, u, side="right")]
        corner = cnext < end
        x = ~noreach & ~self.hard[u] & (corner | ((~reach | (k == h)) & (m_end < thr)))
        nxt[j] = np.where(noreach, nxt[j], end)
        xs[j] = x
        aux = None
        if x.any():
            w = np.flatnonzero(x)
            aux = (u[w], h[w], np.where(corner[w], cnext[w], -1), capped[w])
        return nxt, xs, aux


def _first_reach(Q: tuple, qe: np.ndarray, s: np.ndarray, thr: float, thr_e: float, window: int) -> np.ndarray:
    """For each start in ``s``: the offset (1..window) of the first later sample a segment from it may end
    at under the rule, or window + 1 (vectorised: one pass per offset over the starts still looking; the
    starts' own motor values gathered once, E only where no motor moves, the set still looking compacted
    when it has shrunk by a third)."""
    m = qe.size
    first = np.full(s.size, window + 1, dtype=np.int64)
    todo = np.arange(s.size)
    st = s
    q0, q1, q2 = Q
    a0, a1, a2 = q0[st], q1[st], q2[st]
    live = None  # mask over the current arrays of the starts still looking (None: all)
    n_live = st.size
    b_buf, d_buf, t_buf = np.empty(st.size, np.int64), np.empty(st.size), np.empty(st.size)
    for j in range(1, window + 1):
        if n_live == 0:
            break
        if live is not None and 3 * n_live < 2 * st.size:  # compact
            todo, st, a0, a1, a2 = todo[live], st[live], a0[live], a1[live], a2[live]
            live = None
        if st[-1] + j >= m:  # starts too near the end have no sample at this offset: they stop looking
            inb = st + j < m
            todo, st, a0, a1, a2 = todo[inb], st[inb], a0[inb], a1[inb], a2[inb]
            if live is not None:
                live = live[inb]
            if st.size == 0:
                break
        n = st.size
        b = np.add(st, j, out=b_buf[:n])
        # _meets(Q, qe, st, st + j, thr, thr_e), the same operations, into buffers (b < m: clip never clips)
        d, t = d_buf[:n], t_buf[:n]
        np.abs(np.subtract(np.take(q0, b, out=d, mode="clip"), a0, out=d), out=d)
        np.abs(np.subtract(np.take(q1, b, out=t, mode="clip"), a1, out=t), out=t)
        np.maximum(d, t, out=d)
        np.abs(np.subtract(np.take(q2, b, out=t, mode="clip"), a2, out=t), out=t)
        np.maximum(d, t, out=d)
        g = d >= thr
        z = np.flatnonzero(d == 0.0)  # E decides only where no motor moves (few samples: E gathered there only)
        if z.size:
            e = np.abs(qe[b[z]] - qe[st[z]])
            g[z] = (e >= thr_e) | (e == 0.0)
        if live is not None:
            g &= live
        first[todo[g]] = j
        live = ~g if live is None else live & ~g
        n_live = int(np.count_nonzero(live))
    return first


def _remainders(Q: tuple, qe: np.ndarray, rem: list, thr: float) -> list:
    """The points kept instead of each short remainder ``(x, h, p)`` before a hard sample ``h`` (``x`` the
    remainder's start, ``p`` the point before it), vectorised over the remainders.

    The motion ends at ``r``, the first sample from which nothing moves until ``h``; the last segment
    starts at the last sample ``y`` in ``(p, x]`` a full segment from both ``p`` and ``r`` (kept: ``y, r``),
    else the piece joins the segment before (kept: ``r``); ``h`` follows unless it is ``r``.
    """
    x, h, p = (np.asarray(c, dtype=np.int64) for c in zip(*rem))
    q0, q1, q2 = Q
    # r: after the last sample in (x, h] that differs from h
    flat, own = _ranges(x + 1, h + 1)
    hh = h[own]
    diff = (q0[flat] != q0[hh]) | (q1[flat] != q1[hh]) | (q2[flat] != q2[hh]) | (qe[flat] != qe[hh])
    last_moving = np.maximum.reduceat(np.where(diff, flat, -1), np.cumsum(h - x) - (h - x))
    r = np.where(last_moving >= 0, last_moving + 1, x + 1)
    # y: the last sample in (p, x] at least a segment from both p and r
    flat, own = _ranges(p + 1, x + 1)
    ok = (_motion(Q, r[own], flat) >= thr) & (_motion(Q, p[own], flat) >= thr)
    y = np.maximum.reduceat(np.where(ok, flat, -1), np.cumsum(x - p) - (x - p))
    out = []
    for yi, ri, hi in zip(y.tolist(), r.tolist(), h.tolist()):
        new = [yi, ri] if yi >= 0 else [ri]
        if ri != hi:
            new.append(hi)
        out.append(new)
    return out


def _ranges(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The samples of the ranges ``lo[i]:hi[i]`` (all non-empty) one after another, and the range of each."""
    n = hi - lo
    own = np.repeat(np.arange(lo.size), n)
    flat = np.arange(own.size) - np.repeat(np.cumsum(n) - n, n) + lo[own]
    return flat, own
