"""Z-only and E-only motion written as one G1 per rest-to-rest move, timed by the firmware's own trapezoid.

Klipper runs these moves within limits that no G-code raises: a move with Z within
``max_z_accel * move_d / |dz|`` (``kinematics/corexy.py``, ``check_move``) and an
extrude-only move within ``max_extrude_only_accel`` / ``_velocity`` (``kinematics/extruder.py``,
``PrinterExtruder.check_move``).  Written as 1 kHz pieces, each with the F of its average
speed, such a move runs long in klippy:

- extrude-only moves get no junction speed (``toolhead.Move.calc_junction`` returns for a
  move that is not kinematic), so every piece of a priming ramp starts and ends at rest
  (measured: a 58 ms unretraction in 5 pieces took 82 ms);
- a Z ramp's pieces meet at the lower of their two speeds (``calc_junction``: the junction
  is capped by both moves' ``max_cruise_v2``), so each piece spends its time accelerating
  from the speed of the one before at ``max_z_accel`` (measured: +8.5 ms for a 0.25 s
  Z move in 8 ms pieces, +4.9 ms in 2 ms pieces; 19 ms per z hop of the printable rectangle).

One G1 from rest to rest with the cruise speed ``v`` of a trapezoid at the limit ``a`` whose
time is the planned time ``T`` (``L / v + v / a = T``, :func:`trapezoid_feed_mm_s`) is what
Klipper's look-ahead (``toolhead.Move.set_junction`` with start and end at rest) times in
exactly ``T``, when the printer's limit is the profile's (``accel_z_mm_s2`` =
``max_z_accel``, ``accel_e_mm_s2`` = ``max_extrude_only_accel``, as the shipped printer.cfg
has them).  Such a G1's F is its cruise speed, not its average: its planned time is the
trapezoid's (:func:`trapezoid_time_s`).
"""

from __future__ import annotations

import numpy as np

#: XYZ and E resolution of the written G1s (mm): motion below half of it is not written.
_XYZ_RES_MM = 1e-4
_E_RES_MM = 1e-5


def trapezoid_feed_mm_s(length_mm: float, duration_s: float, accel_mm_s2: float) -> float:
    """The cruise speed of a rest-to-rest trapezoid at ``accel_mm_s2`` that covers ``length_mm`` in ``duration_s``.

    ``L / v + v / a = T`` (cruise at ``v``, ramps of ``v / a`` each), the smaller root;
    where even the triangle (``2 sqrt(L / a)``) is slower than ``T`` the triangle's peak.
    """
    a, t, L = float(accel_mm_s2), float(duration_s), float(length_mm)
    disc = a * a * t * t - 4.0 * a * L
    if disc <= 0.0:
        return float(np.sqrt(a * L))
    return 0.5 * (a * t - np.sqrt(disc))


def trapezoid_time_s(length_mm, feed_mm_s, accel_mm_s2):
    """Time of a rest-to-rest move at cruise ``feed_mm_s`` and ``accel_mm_s2`` (a triangle if it is too short)."""
    L = np.asarray(length_mm, float)
    v = np.asarray(feed_mm_s, float)
    a = np.asarray(accel_mm_s2, float)
    return np.where(L >= v * v / a, L / v + v / a, 2.0 * np.sqrt(L / a))


def rest_to_rest_stretches(pos: np.ndarray, forced: np.ndarray,
                           max_edge_mm: tuple[float, float] = (np.inf, np.inf)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The stretches of samples ``pos`` (m, 4: x, y, z, e) that move Z only or E only, one direction each.

    Returns ``(start, end, kind)``: sample indices (the stretch moves from ``start`` to
    ``end``) and kind 0 for Z-only, 1 for E-only.  Motion is compared at the written
    resolution; a stretch with a ``forced`` sample inside (a line at that instant), or
    one that touches the first or last sample (it may go on in the next chunk), is left out,
    and so is one whose first or last interval moves more than ``max_edge_mm`` (Z, E): it
    does not start or end at rest (a junction the planner blends; from rest a move covers at
    most ``2 a ts^2`` in the first whole interval).  With compensation
    :func:`gcode_fbs.firmware.stages.z_moves_apart` keeps XY at rest around a Z-only move.
    """
    m = pos.shape[0]
    if m < 3:
        z = np.zeros(0, np.int64)
        return z, z, z
    q = np.empty_like(pos)
    np.rint(pos[:, :3] / _XYZ_RES_MM, out=q[:, :3])
    np.rint(pos[:, 3] / _E_RES_MM, out=q[:, 3])
    d = np.diff(q, axis=0)
    moved = d != 0.0
    xy = moved[:, 0] | moved[:, 1]
    starts, ends, kinds = [], [], []
    for kind, mask, col in ((0, ~xy & moved[:, 2] & ~moved[:, 3], 2), (1, ~xy & ~moved[:, 2] & moved[:, 3], 3)):
        label = np.where(mask, np.sign(d[:, col]), 0.0)
        edge = np.flatnonzero(np.diff(np.concatenate(([0.0], label, [0.0]))) != 0)  # where the label changes
        a, b = edge[:-1], edge[1:]  # intervals a .. b-1 share a label: samples a .. b
        ok = label[np.minimum(a, label.size - 1)] != 0
        a, b = a[ok], b[ok]
        ok = (a >= 1) & (b <= m - 2)
        a, b = a[ok], b[ok]
        raw = np.abs(np.diff(pos[:, col]))
        ok = (raw[a] <= max_edge_mm[kind]) & (raw[b - 1] <= max_edge_mm[kind])
        a, b = a[ok], b[ok]
        if forced is not None and a.size:
            cf = np.concatenate(([0], np.cumsum(forced.astype(np.int64))))
            ok = cf[b] - cf[a + 1] == 0  # no forced sample in a+1 .. b-1
            a, b = a[ok], b[ok]
        starts.append(a)
        ends.append(b)
        kinds.append(np.full(a.size, kind, np.int64))
    order = np.argsort(np.concatenate(starts), kind="stable")
    return tuple(np.concatenate(x)[order] for x in (starts, ends, kinds))
