"""Jerk-limited (S-curve) velocity profiles along one straight segment: pure math.

A segment of length ``L`` is entered at speed ``v0`` and left at ``v1`` with zero
tangential acceleration at both ends.  In between it follows up to seven
constant-jerk phases (the classic 7-segment profile)::

    +J, 0, -J   (accelerate v0 -> vp)   0 (cruise at vp)   -J, 0, +J   (decelerate vp -> v1)

A speed change ``dv`` between two instants of zero acceleration takes
``T(dv) = dv/A + A/J`` when the acceleration limit is reached (``dv >= A^2/J``)
and ``T(dv) = 2 sqrt(dv/J)`` when it is not; in both cases the profile is
symmetric in time, so the distance it covers is ``(va + vb)/2 * T(|vb - va|)``.
That closed form drives the look-ahead passes (:func:`reachable_speed_mm_s`) and
the peak-speed search (:func:`peak_speed_mm_s`).

Everything takes numpy arrays (or floats) and broadcasts; ``jerk = inf`` gives the
trapezoidal (acceleration-limited) profile.
"""

from __future__ import annotations

import math

import numpy as np

#: Phase jerk signs of the 7 phases, in units of the segment's jerk limit.
PHASE_JERK_SIGN = np.array([1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 1.0])


def ramp_times_s(dv_mm_s, accel_mm_s2, jerk_mm_s3):
    """Jerk and constant-acceleration phase durations of a speed change ``dv >= 0``.

    Returns
    -------
    tj_s, ta_s : ndarray
        Each of the two constant-jerk phases lasts ``tj_s``; the constant-acceleration
        phase between them lasts ``ta_s`` (0 when the acceleration limit is not reached).
    """
    dv = np.maximum(np.asarray(dv_mm_s, dtype=float), 0.0)
    a = np.asarray(accel_mm_s2, dtype=float)
    j = np.asarray(jerk_mm_s3, dtype=float)
    dv_lim = a * a / j  # speed change at which the acceleration limit is just reached
    trap = dv >= dv_lim
    with np.errstate(divide="ignore", invalid="ignore"):
        tj = np.where(trap, a / j, np.sqrt(dv / j))
        ta = np.where(trap, dv / a - a / j, 0.0)
    return tj, np.maximum(ta, 0.0)


def ramp_time_s(dv_mm_s, accel_mm_s2, jerk_mm_s3):
    """Duration of a jerk-limited speed change ``|dv|`` between two instants of zero acceleration."""
    tj, ta = ramp_times_s(np.abs(dv_mm_s), accel_mm_s2, jerk_mm_s3)
    return 2.0 * tj + ta


def ramp_distance_mm(va_mm_s, vb_mm_s, accel_mm_s2, jerk_mm_s3):
    """Distance covered while changing speed from ``va`` to ``vb`` (zero acceleration at both ends)."""
    va = np.asarray(va_mm_s, dtype=float)
    vb = np.asarray(vb_mm_s, dtype=float)
    return 0.5 * (va + vb) * ramp_time_s(vb - va, accel_mm_s2, jerk_mm_s3)


def reachable_speed_mm_s(v_from_mm_s: float, dist_mm: float, accel_mm_s2: float, jerk_mm_s3: float) -> float:
    """Highest speed reachable from ``v_from`` within ``dist`` (scalar; used by the passes).

    The inverse of :func:`ramp_distance_mm` in its second argument: the ``v >= v_from``
    with ``ramp_distance_mm(v_from, v) == dist``.  Acceleration and deceleration are
    symmetric, so the same value is the highest entry speed from which ``v_from`` can
    still be reached by braking over ``dist``.
    """
    v0 = v_from_mm_s
    a = accel_mm_s2
    j = jerk_mm_s3
    if dist_mm <= 0.0:
        return v0
    c = a * a / j  # dv at which the acceleration limit is reached
    if c > 0.0:
        # Triangular acceleration: dv = j w^2, dist = (2 v0 + j w^2) w  ->  w^3 + (2 v0/j) w - dist/j = 0.
        # Cardano with x^3 + 3p x - 2q = 0: x = A - p/A, A^3 = q + sqrt(q^2 + p^3), written
        # as 2q / (A^2 + p + (p/A)^2) to avoid cancellation when p >> q.
        p = 2.0 * v0 / (3.0 * j)
        q = dist_mm / (2.0 * j)
        big = math.cbrt(q + math.sqrt(q * q + p * p * p))
        w = 2.0 * q / (big * big + p + (p / big) ** 2)
        dv = j * w * w
        if dv <= c:
            return v0 + dv
    # Trapezoidal acceleration: (v^2 - v0^2)/(2a) + (v + v0) c/(2a) = dist.
    disc = (c - 2.0 * v0) ** 2 + 8.0 * a * dist_mm
    return 0.5 * (-c + math.sqrt(disc))


def reachable_speed_array(v_from_mm_s, dist_mm, accel_mm_s2, jerk_mm_s3):
    """Vectorised :func:`reachable_speed_mm_s` (numpy arrays, broadcast)."""
    v0, d, a, j = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (v_from_mm_s, dist_mm, accel_mm_s2, jerk_mm_s3)))
    c = a * a / j
    with np.errstate(divide="ignore", invalid="ignore"):
        p = 2.0 * v0 / (3.0 * j)
        q = d / (2.0 * j)
        big = np.cbrt(q + np.sqrt(q * q + p * p * p))
        w = np.where(big > 0, 2.0 * q / (big * big + p + (p / big) ** 2), 0.0)
        dv = j * w * w
    tri = (c > 0) & (dv <= c)
    disc = (c - 2.0 * v0) ** 2 + 8.0 * a * np.maximum(d, 0.0)
    trap = 0.5 * (-c + np.sqrt(disc))
    out = np.where(tri, v0 + np.where(np.isfinite(dv), dv, 0.0), trap)
    return np.where(d > 0, out, v0)


def peak_speed_mm_s(length_mm, v0_mm_s, v1_mm_s, vcap_mm_s, accel_mm_s2, jerk_mm_s3, iterations: int = 60):
    """Highest cruise speed ``vp <= vcap`` of a segment entered at ``v0`` and left at ``v1``.

    ``vp`` is the largest speed with ``ramp_distance(v0, vp) + ramp_distance(vp, v1) <= L``;
    the left-over distance is cruised at ``vp``.  Found by bisection (the distance is
    increasing in ``vp``), vectorised over segments; the result never overshoots.
    ``v0`` and ``v1`` must be mutually reachable within ``L`` (the passes ensure it).
    """
    L, v0, v1, vcap, a, j = (
        np.atleast_1d(np.asarray(x, dtype=float))
        for x in np.broadcast_arrays(length_mm, v0_mm_s, v1_mm_s, vcap_mm_s, accel_mm_s2, jerk_mm_s3)
    )
    lo = np.maximum(v0, v1)
    hi = np.maximum(vcap, lo)
    vp = hi.copy()
    idx = np.nonzero(ramp_distance_mm(v0, hi, a, j) + ramp_distance_mm(hi, v1, a, j) > L)[0]
    if idx.size:
        lo_s, hi_s = lo[idx], hi[idx]
        L_s, v0_s, v1_s, a_s, j_s = L[idx], v0[idx], v1[idx], a[idx], j[idx]
        # ramp_distance_mm(v0, mid) + ramp_distance_mm(mid, v1), the same operations with the
        # per-segment constants taken out of the loop.
        aj_s = a_s / j_s
        c_s = a_s * a_s / j_s

        def ramp_s(dv):
            trap = dv >= c_s
            with np.errstate(divide="ignore", invalid="ignore"):
                tj = np.where(trap, aj_s, np.sqrt(dv / j_s))
                ta = np.where(trap, dv / a_s - aj_s, 0.0)
            return 2.0 * tj + np.maximum(ta, 0.0)

        for _ in range(iterations):
            mid = 0.5 * (lo_s + hi_s)
            ok = (0.5 * (v0_s + mid) * ramp_s(np.abs(mid - v0_s))
                  + 0.5 * (mid + v1_s) * ramp_s(np.abs(v1_s - mid))) <= L_s
            lo_n = np.where(ok, mid, lo_s)
            hi_n = np.where(ok, hi_s, mid)
            if np.array_equal(lo_n, lo_s) and np.array_equal(hi_n, hi_s):
                break  # a fixed point: the remaining iterations would change nothing
            lo_s, hi_s = lo_n, hi_n
        vp[idx] = lo_s
    return vp


def segment_phases(length_mm, v0_mm_s, v1_mm_s, vcap_mm_s, accel_mm_s2, jerk_mm_s3):
    """The seven phase durations and the cruise speed of each segment.

    Parameters
    ----------
    length_mm, v0_mm_s, v1_mm_s, vcap_mm_s, accel_mm_s2, jerk_mm_s3 : array_like, shape (n,)
        Segment length, entry and exit speed, speed cap, acceleration and jerk limit.

    Returns
    -------
    durations_s : ndarray, shape (n, 7)
        Durations of the phases ``+J, 0, -J, cruise, -J, 0, +J``.
    vp_mm_s : ndarray, shape (n,)
        Cruise (peak) speed.
    """
    L = np.asarray(length_mm, dtype=float)
    v0 = np.asarray(v0_mm_s, dtype=float)
    v1 = np.asarray(v1_mm_s, dtype=float)
    a = np.asarray(accel_mm_s2, dtype=float)
    j = np.asarray(jerk_mm_s3, dtype=float)
    vp = peak_speed_mm_s(L, v0, v1, vcap_mm_s, a, j)
    tj1, ta1 = ramp_times_s(vp - v0, a, j)
    tj2, ta2 = ramp_times_s(vp - v1, a, j)
    d_acc = 0.5 * (v0 + vp) * (2 * tj1 + ta1)
    d_dec = 0.5 * (vp + v1) * (2 * tj2 + ta2)
    with np.errstate(divide="ignore", invalid="ignore"):
        tc = np.where(vp > 0, np.maximum(L - d_acc - d_dec, 0.0) / vp, 0.0)
    durations = np.stack([tj1, ta1, tj1, tc, tj2, ta2, tj2], axis=-1)
    return durations, vp


def phase_states(v0_mm_s, vp_mm_s, v1_mm_s, durations_s, accel_mm_s2, jerk_mm_s3, length_mm):
    """Start state ``(s, v, a)`` and jerk of every phase of every segment.

    The state is integrated in closed form within each ramp and reset exactly at
    the ramp ends (``v = vp``, ``a = 0``), so rounding does not accumulate.

    Returns
    -------
    s0_mm, v0_mm_s, a0_mm_s2, jerk_mm_s3 : ndarray, shape (n, 7)
    """
    v0 = np.asarray(v0_mm_s, dtype=float)
    vp = np.asarray(vp_mm_s, dtype=float)
    v1 = np.asarray(v1_mm_s, dtype=float)
    T = np.asarray(durations_s, dtype=float)
    a = np.broadcast_to(np.asarray(accel_mm_s2, dtype=float), v0.shape)
    j = np.broadcast_to(np.asarray(jerk_mm_s3, dtype=float), v0.shape)
    L = np.asarray(length_mm, dtype=float)
    n = T.shape[0]
    s = np.empty((n, 7))
    v = np.empty((n, 7))
    acc = np.empty((n, 7))
    jj = np.where(np.isfinite(j), j, 0.0)  # infinite jerk: the jerk phases last 0 s
    jk = PHASE_JERK_SIGN[None, :] * jj[:, None]
    # Peak accelerations: the limit when the constant phase exists, else j * tj.
    a1 = np.where(T[:, 1] > 0, a, np.minimum(a, jj * T[:, 0]))
    a2 = np.where(T[:, 5] > 0, a, np.minimum(a, jj * T[:, 4]))
    tj1, ta1, tj2, ta2 = T[:, 0], T[:, 1], T[:, 4], T[:, 5]
    # Acceleration ramp: +J for tj1, constant a1 for ta1, -J for tj1.
    s[:, 0], v[:, 0], acc[:, 0] = 0.0, v0, 0.0
    s[:, 1] = v0 * tj1 + jj * tj1**3 / 6
    v[:, 1] = v0 + jj * tj1**2 / 2
    acc[:, 1] = a1
    s[:, 2] = s[:, 1] + v[:, 1] * ta1 + a1 * ta1**2 / 2
    v[:, 2] = v[:, 1] + a1 * ta1
    acc[:, 2] = a1
    # Cruise and deceleration start at the exact ramp ends.
    d_acc = 0.5 * (v0 + vp) * (2 * tj1 + ta1)
    d_dec = 0.5 * (vp + v1) * (2 * tj2 + ta2)
    s[:, 3], v[:, 3], acc[:, 3] = d_acc, vp, 0.0
    s[:, 4], v[:, 4], acc[:, 4] = L - d_dec, vp, 0.0
    # Deceleration ramp: -J for tj2, constant -a2 for ta2, +J for tj2.
    s[:, 5] = s[:, 4] + vp * tj2 - jj * tj2**3 / 6
    v[:, 5] = vp - jj * tj2**2 / 2
    acc[:, 5] = -a2
    s[:, 6] = s[:, 5] + v[:, 5] * ta2 - a2 * ta2**2 / 2
    v[:, 6] = v[:, 5] - a2 * ta2
    acc[:, 6] = -a2
    return s, v, acc, jk
