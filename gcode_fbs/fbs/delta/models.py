"""The delta model where the LPFBS evaluates it: impulse responses and tail bounds (Ch. IV).

Pure numpy on :class:`~gcode_fbs.dynamics.delta.DeltaModel` and its parameterised form.
"""

from __future__ import annotations

import numpy as np

__all__ = ["direct_impulse_batch", "impulse_taps", "workspace_grid"]


def impulse_taps(model, tol: float, xyz_mm: np.ndarray, *, skip_fixed: bool) -> int:
    """Taps after which the impulse-response tail is below ``tol`` at every given configuration."""
    mf = model.parameterised().modal(np.asarray(xyz_mm, float).reshape(-1, 3))
    return int(np.max(mf.taps_for(tol, skip=mf.n_fixed if skip_fixed else 0))) + 1


def direct_impulse_batch(model, xyz_mm: np.ndarray, n: int, cache: dict | None = None,
                         keys=None) -> np.ndarray:
    """Impulse responses of the **direct** model (``DeltaModel.discrete``, Eq. 3.37-3.38) at N positions.

    The discrete state space is evaluated per position (optionally cached by
    ``keys``); the responses ``h[j] = C A^(j-1) B`` are then computed for all
    positions at once.  Returns (N, n, 3, 3).
    """
    xyz = np.asarray(xyz_mm, float).reshape(-1, 3)
    ads, bds = [], []
    for k, p in enumerate(xyz):
        key = None if keys is None else int(keys[k])
        ss = cache.get(key) if (cache is not None and key is not None) else None
        if ss is None:
            d = model.discrete(p)
            ss = (d.A, d.B)
            if cache is not None and key is not None:
                cache[key] = ss
        ads.append(ss[0])
        bds.append(ss[1])
    A = np.stack(ads)
    X = np.stack(bds).copy()  # (N, ns, 3)
    h = np.zeros((xyz.shape[0], n, 3, 3))
    q = slice(6, 9)  # output: the carriage positions (see DeltaModel.state_space)
    for j in range(1, n):
        h[:, j] = X[:, q, :]
        X = A @ X
    return h


def workspace_grid(kinematics, n_ring: int = 12) -> np.ndarray:
    """Centre and two rings of the printable disc (where the tail bounds are taken)."""
    r = kinematics.printable_radius_mm
    z = float(kinematics.z_range_mm[0])
    pts = [(0.0, 0.0, z)]
    for frac in (0.5, 1.0):
        for a in np.linspace(0, 2 * np.pi, n_ring, endpoint=False):
            pts.append((frac * r * np.cos(a), frac * r * np.sin(a), z))
    return np.array(pts)
