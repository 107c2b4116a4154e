"""The thesis's test path: a 120 x 20 mm rectangle traversed counter-clockwise with a stop at
each corner (Fig. 2.6, Table 2.3), as an exact-stop jerk-limited trajectory sampled at 1 kHz.

Used by the Table 2.4 benchmark and the tests, so they do not depend on the
G-code reader; the S-curve math is the planner's (:mod:`gcode_fbs.planning.scurve`).
"""

from __future__ import annotations

import numpy as np

from .planning.scurve import phase_states, segment_phases


def polyline_trajectory(vertices_mm: np.ndarray, speed_mm_s: float, accel_mm_s2: float, jerk_mm_s3: float,
                        sample_period_s: float = 1e-3, rest_before_s: float = 0.3,
                        rest_after_s: float = 0.5) -> np.ndarray:
    """Exact-stop, jerk-limited motion through ``vertices_mm`` (stopping at every vertex), sampled.

    Parameters
    ----------
    vertices_mm : ndarray (k, 2 or 3)
    speed_mm_s, accel_mm_s2, jerk_mm_s3 : float
        Path limits.
    sample_period_s : float
    rest_before_s, rest_after_s : float
        Rest at the first / last vertex before and after the motion.

    Returns
    -------
    ndarray (N, 3)
        Sampled positions (z = 0 if the vertices are 2-D).
    """
    v = np.asarray(vertices_mm, dtype=float)
    if v.shape[1] == 2:
        v = np.column_stack([v, np.zeros(len(v))])
    seg = np.diff(v, axis=0)
    length = np.linalg.norm(seg, axis=1)
    n = length.size
    zeros = np.zeros(n)
    dur, vp = segment_phases(length, zeros, zeros, np.full(n, speed_mm_s), np.full(n, accel_mm_s2),
                             np.full(n, jerk_mm_s3))
    s0, v0, a0, jk = phase_states(zeros, vp, zeros, dur, np.full(n, accel_mm_s2), np.full(n, jerk_mm_s3), length)
    t_start = np.concatenate([[0.0], np.cumsum(dur.sum(axis=1))])[:-1] + rest_before_s
    total = t_start[-1] + dur[-1].sum() + rest_after_s if n else rest_before_s + rest_after_s
    t = np.arange(int(np.floor(total / sample_period_s)) + 1) * sample_period_s
    out = np.tile(v[0], (t.size, 1))
    for i in range(n):
        d = seg[i] / length[i]
        tau = t - t_start[i]
        ph_start = np.concatenate([[0.0], np.cumsum(dur[i])])
        inside = (tau >= 0)
        s = np.full(t.size, 0.0)
        for p in range(7):
            m = inside & (tau >= ph_start[p]) & (tau < ph_start[p + 1])
            dt = tau[m] - ph_start[p]
            s[m] = s0[i, p] + v0[i, p] * dt + a0[i, p] * dt**2 / 2 + jk[i, p] * dt**3 / 6
        s[tau >= ph_start[-1]] = length[i]
        s = np.clip(s, 0.0, length[i])
        out[inside] = v[i] + np.outer(s[inside], d)
    return out


def thesis_rectangle(speed_mm_s: float, accel_mm_s2: float, jerk_mm_s3: float = 5e7,
                     corner_mm: tuple[float, float] = (80.0, 140.0), size_mm: tuple[float, float] = (120.0, 20.0),
                     **kwargs) -> tuple[np.ndarray, np.ndarray]:
    """The rectangle of Fig. 2.6 (CCW from one corner, stopping at each corner).

    The default placement x 80..200, y 140..160 is REFERENCE §1.1's.

    Returns
    -------
    trajectory_mm : ndarray (N, 3)
    vertices_mm : ndarray (5, 2)
        The closed path (first vertex repeated at the end).
    """
    x0, y0 = corner_mm
    w, h = size_mm
    verts = np.array([[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h], [x0, y0]])
    return polyline_trajectory(verts, speed_mm_s, accel_mm_s2, jerk_mm_s3, **kwargs), verts
