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
        return np.asarray(self.kinematics.to_joints(xyz_mm), dtype=float) * self.steps_per_unit

    @classmethod
    def from_profile(cls, profile: Any, extruder: Any = None) -> "StepRules":
        """The profile's motors; the minimum segment only for Marlin (Klipper and RepRapFirmware have none).

        ``extruder`` (an ``ExtruderSettings``; default the profile's) gives Klipper's extrusion limit.
        """
        kin = profile.kinematics
        ext = extruder if extruder is not None else profile.extruder
        min_steps = int(profile.firmware.min_steps_per_segment) if profile.writer.firmware == "marlin" else 0
        area = np.pi * ext.filament_diameter_mm ** 2 / 4.0
        ratio = ext.max_extrude_cross_section_mm2(profile.firmware) / area
        return cls(kin, np.asarray(kin.steps_per_unit, dtype=float), float(kin.steps_per_mm_e), min_steps,
                   float(ratio), float(ext.nozzle_diameter_mm * ratio))


def _max_abs_cols(d: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(np.abs(d[:, 0]), np.abs(d[:, 1])), np.abs(d[:, 2]))  # per column: faster


def hold_xyz_during_e_at_rest(pos: np.ndarray, planned_xyz: np.ndarray, rules: StepRules) -> int:
    """Hold the command's XYZ still wherever the plan moves only E, if it moves less than a segment there.

    ``pos`` (n, 4) is the command (xyz, e), changed in place; ``planned_xyz`` (n, 3).  A
    stretch of samples in which the planned XYZ does not move and E does is held at the
    command's position before it when the command's own motion over the stretch stays under
    the rule's threshold on every motor (under a segment Marlin would execute as timed); the
    deferred motion goes into the first segment after it; an unretraction (E fed) is held
    however far the command moves (Klipper refuses E fed on a short XY move).  Returns the
    number of stretches held.
    """
    n = pos.shape[0]
    if n < 2:
        return 0
    dp = np.diff(planned_xyz, axis=0)
    still = (dp[:, 0] == 0.0) & (dp[:, 1] == 0.0) & (dp[:, 2] == 0.0) & (np.diff(pos[:, 3]) != 0.0)
    if not still.any():
        return 0
    # runs of intervals k (samples k -> k+1) where only E is planned to move
    edges = np.diff(np.concatenate(([False], still, [False])).astype(np.int8))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)  # exclusive, in interval indices
    held = 0
    thr = rules.xyz_threshold
    for a, b in zip(starts.tolist(), ends.tolist()):
        anchor = pos[a, :3]
        if pos[b, 3] <= pos[a, 3]:  # a retraction may ride on real motion: Klipper limits it, does not refuse it
            q = rules.motor_steps(pos[a : b + 1, :3])
            if _max_abs_cols(q - q[0]).max() >= thr:
                continue
        pos[a + 1 : b + 1, :3] = anchor  # an unretraction always: on XY motion Klipper would refuse it
        held += 1
    return held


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


def _moves_before(i: int, keep: list, q0: list, q1: list, q2: list, qe: list) -> bool:
    """True when the kept segment ending at ``i`` moves (joining a rest would shift the motion in time)."""
    h = i - 1
    while h > 0 and not keep[h]:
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
    hard = hard | _rest_edges(dq, de)
    # An E-only stretch (XYZ exactly still, E moving) keeps its ends: it is written E-only,
    # never merged into the XYZ motion around it.
    e_only = (dq == 0.0) & (de != 0.0)
    if e_only.any():
        edge = np.flatnonzero(np.diff(e_only.astype(np.int8)) != 0) + 1
        hard[edge] = True
    short = 0
    b = 0
    nb = bad.size
    # plain Python floats from here: scalar access to numpy arrays is the slow part of this loop
    lo = int(bad[0])
    q0, q1, q2 = (q[lo:, c].tolist() for c in range(3))
    qe_l = qe[lo:].tolist()
    hard_l = hard[lo:].tolist()
    corner_l = corner[lo:].tolist()
    keep_l = [True] * (n - lo)
    last = n - 1 - lo
    bad_l = (bad - lo).tolist()
    t_l = t_s[lo:].tolist() if (t_s is not None and max_s > 0) else None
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
            if corner_l[j] and i > 0 and not hard_l[i] and not corner_l[i] and _moves_before(i, keep_l, q0, q1, q2, qe_l):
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
                if i > 0 and not hard_l[i] and _moves_before(i, keep_l, q0, q1, q2, qe_l):
                    keep_l[i] = False
                elif e != 0.0 and (m > 0.0 or e < thr_e):
                    short += 1
        while b < nb and bad_l[b] < j:
            b += 1
    keep[lo:] = keep_l
    # A short XYZ move left between kept points (before a hard point) with no E: hold XYZ still
    # there instead (a copy: the caller's points are not changed); its sub-threshold motion
    # goes into the next segment.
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
    return keep, short, points


def lengthen_short_segments(xyz_mm: np.ndarray, e_mm: np.ndarray, keep: np.ndarray, hard: np.ndarray,
                            rules: StepRules, max_samples: int = 0) -> np.ndarray:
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
    """
    thr, thr_e = rules.xyz_threshold, rules.e_threshold
    K = np.asarray(keep, dtype=np.int64)
    if K.size < 2 or rules.min_steps <= 0:
        return K
    q = rules.motor_steps(xyz_mm)
    qe = np.asarray(e_mm, dtype=float) * rules.steps_per_mm_e
    dq = _max_abs_cols(q[K[1:]] - q[K[:-1]])
    de = np.abs(qe[K[1:]] - qe[K[:-1]])
    ok = (dq >= thr) | ((dq == 0.0) & ((de >= thr_e) | (de == 0.0)))
    if ok.all():
        return K
    corner_k = _corners(xyz_mm[K], q[K], thr)
    corner_s = np.zeros(len(xyz_mm), dtype=bool)
    corner_s[K[corner_k]] = True
    hard = np.asarray(hard, dtype=bool).copy()
    hard[K[0]] = hard[K[-1]] = True
    hard_idx = np.flatnonzero(hard)
    # plain Python lists from here: the loop visits a few samples per short segment, and numpy's
    # per-call overhead on such small slices was most of the writer's time
    q0, q1, q2 = (q[:, c].tolist() for c in range(3))
    ql = qe.tolist()
    hard_l = hard.tolist()
    corner_l = corner_s.tolist()
    hard_list = hard_idx.tolist()

    first = _first_reach(q, qe, thr, thr_e, max_samples) if max_samples else None

    def reach(s: int, h: int) -> tuple[int, float]:
        """The first sample in (s, h] where the segment from s meets the rule (-1 if none), and the motion there."""
        if first is not None and h - s <= max_samples:
            k = s + first[s]
            if k <= h:
                return k, max(abs(q0[k] - q0[s]), abs(q1[k] - q1[s]), abs(q2[k] - q2[s]))
            return -1, max(abs(q0[h] - q0[s]), abs(q1[h] - q1[s]), abs(q2[h] - q2[s]))
        a0, a1, a2, ae = q0[s], q1[s], q2[s], ql[s]
        m = 0.0
        for k in range(s + 1, h + 1):
            m = max(abs(q0[k] - a0), abs(q1[k] - a1), abs(q2[k] - a2))
            if m >= thr:
                return k, m
            if m == 0.0:
                e = abs(ql[k] - ae)
                if e >= thr_e or e == 0.0:
                    return k, m
        return -1, m

    Kl = K.tolist()
    okl = ok.tolist()
    out = [Kl[0]]
    s = Kl[0]
    i = 0  # Kl[i] <= s < Kl[i + 1]
    n = len(Kl)
    hp = 0  # hard_list[hp] is the first hard sample after s
    while i < n - 1:
        nxt = Kl[i + 1]
        if s == Kl[i] and okl[i]:
            out.append(nxt)
            s = nxt
            i += 1
            continue
        if s != Kl[i]:  # s is a sample between kept points: test the way to the next kept one
            m = max(abs(q0[nxt] - q0[s]), abs(q1[nxt] - q1[s]), abs(q2[nxt] - q2[s]))
            e = abs(ql[nxt] - ql[s])
            if m >= thr or (m == 0.0 and (e >= thr_e or e == 0.0)):
                out.append(nxt)
                s = nxt
                i += 1
                continue
        while hard_list[hp] <= s:
            hp += 1
        h = hard_list[hp]  # the next hard sample
        if max_samples and h - s > max_samples:
            # slow motion (a settling creep, a pre-actuation starting from rest): a segment may not
            # average it over longer than max_samples; if the minimum is not reached by then, the
            # decimation's own segment stays (Marlin joins it to the next block, by under min_steps)
            k, _ = reach(s, s + max_samples)
            if k < 0:
                out.append(nxt)
                s = nxt
                i += 1
                continue
            h = s + max_samples
        k, m_h = reach(s, h)
        m_at = k if k >= 0 else h
        corner_at = next((c for c in range(s + 1, m_at) if corner_l[c]), -1)
        if corner_at >= 0 and len(out) > 1 and not hard_l[s] and _moves(q, qe, out[-2], s):
            out[-1] = corner_at  # keep the corner: the short piece joins the segment before
        elif (k < 0 or k == h) and m_h < thr and len(out) > 1 and not hard_l[s] and _moves(q, qe, out[-2], s):
            # the short remainder before a hard sample: start the last segment earlier, at the last
            # sample a full segment before h (the segment before keeps the rest), else join them
            a = out[-2]
            r = _rest_from(q, qe, s, h)  # a rest before h ends the motion there
            back = _max_abs_cols(q[a + 1 : s + 1] - q[r]) >= thr
            fore = _max_abs_cols(q[a + 1 : s + 1] - q[a]) >= thr
            both = np.flatnonzero(back & fore)
            if both.size:
                out[-1] = a + 1 + int(both[-1])
                out.append(r)
            else:
                out[-1] = r
            if r != h:
                out.append(h)
        else:
            out.append(m_at)
        s = out[-1]
        while i + 1 < n and Kl[i + 1] <= s:
            i += 1
    return np.asarray(out, dtype=np.int64)


def _first_reach(q: np.ndarray, qe: np.ndarray, thr: float, thr_e: float, window: int) -> list:
    """For every sample s: the offset (1..window) of the first later sample a segment from s may end at
    under the rule, or window + 1 (vectorised over the chunk, one pass per offset)."""
    m = q.shape[0]
    first = np.full(m, window + 1, dtype=np.int64)
    todo = np.ones(m, dtype=bool)
    for j in range(1, window + 1):
        if j >= m:
            break
        d = _max_abs_cols(q[j:] - q[:-j])
        e = np.abs(qe[j:] - qe[:-j])
        g = (d >= thr) | ((d == 0.0) & ((e >= thr_e) | (e == 0.0)))
        hit = np.flatnonzero(g & todo[: m - j])
        first[hit] = j
        todo[hit] = False
    return first.tolist()


def _rest_from(q: np.ndarray, qe: np.ndarray, s: int, h: int) -> int:
    """The first sample in (s, h] from which nothing moves until h (h itself if the last interval moves)."""
    d = (_max_abs_cols(q[s + 1 : h + 1] - q[h]) > 0.0) | (qe[s + 1 : h + 1] != qe[h])
    moving = np.flatnonzero(d)  # slice index k is sample s + 1 + k
    return s + 2 + int(moving[-1]) if moving.size else s + 1


def _moves(q: np.ndarray, qe: np.ndarray, a: int, b: int) -> bool:
    return bool(np.any(q[a] != q[b]) or qe[a] != qe[b])
