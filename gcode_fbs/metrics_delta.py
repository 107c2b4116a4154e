"""Per-carriage acceleration measures of a simulated delta motion (the Tables 4.4-4.7 measure).

Pure numpy: the simulated carriage positions against the desired ones.
"""

from __future__ import annotations

import numpy as np

__all__ = ["carriage_acceleration_stats"]


def carriage_acceleration_stats(simulated_joints_mm: np.ndarray, desired_joints_mm: np.ndarray,
                                sample_period_s: float, names: tuple[str, ...] = ("A", "B", "C")) -> dict:
    """RMS and maximum carriage acceleration, simulated and desired, and of their difference.

    Accelerations are central second differences ``(q[k+1] - 2 q[k] + q[k-1]) / Ts^2``
    (mm/s^2) over the interior samples.

    Parameters
    ----------
    simulated_joints_mm, desired_joints_mm : ndarray (N, 3)
        Carriage positions (e.g. ``simulate_delta(...).joints_mm`` and the IK of the
        planned trajectory).
    sample_period_s : float
    names : tuple of str
        Carriage names for the keys.

    Returns
    -------
    dict
        ``{name: {"rms_mm_s2", "max_mm_s2", "desired_rms_mm_s2", "desired_max_mm_s2",
        "error_rms_mm_s2", "error_max_mm_s2"}}``; ``error`` is simulated minus desired.
    """
    q = np.asarray(simulated_joints_mm, float)
    qd = np.asarray(desired_joints_mm, float)
    if q.shape != qd.shape or q.ndim != 2:
        raise ValueError(f"simulated and desired joints must have the same (N, k) shape, got {q.shape} and {qd.shape}")
    if q.shape[1] != len(names):
        raise ValueError(f"{q.shape[1]} joint columns but {len(names)} names")
    ts2 = float(sample_period_s) ** 2
    if q.shape[0] < 3:
        acc = np.zeros((0, q.shape[1]))
        accd = acc
    else:
        acc = (q[2:] - 2.0 * q[1:-1] + q[:-2]) / ts2
        accd = (qd[2:] - 2.0 * qd[1:-1] + qd[:-2]) / ts2
    err = acc - accd

    def rms(a):
        return float(np.sqrt(np.mean(a * a))) if a.size else 0.0

    def mx(a):
        return float(np.max(np.abs(a))) if a.size else 0.0

    return {n: {"rms_mm_s2": rms(acc[:, i]), "max_mm_s2": mx(acc[:, i]),
                "desired_rms_mm_s2": rms(accd[:, i]), "desired_max_mm_s2": mx(accd[:, i]),
                "error_rms_mm_s2": rms(err[:, i]), "error_max_mm_s2": mx(err[:, i])}
            for i, n in enumerate(names)}
