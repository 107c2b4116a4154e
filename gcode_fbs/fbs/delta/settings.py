"""Settings of the delta LPFBS (Sec. 4.3.1): the profile's ``[fbs]`` with unset ones derived.

Pure numpy on the delta model; the compensator is built (and these options checked) in
:func:`gcode_fbs.fbs.builders.build_delta`.

Options (all optional): the FBS settings ``degree``, ``knot_spacing``,
``window_points``, ``coefficients``, ``update``, ``impulse_tolerance`` (each may be
``"auto"``: derived by :func:`derive_delta_settings`), ``switch_coefficients``
(past coefficients per carriage the switching compensation moves, default
``m + 1``; at least 2; measured on the square at (-80, 0): 2 to 4 amplify the boundary
mismatch (2: the command leaves the workspace, 3: ~0.8 mm contour error, 4: +10 %),
12 or more leave the correction negligible), ``tail_tol`` (bound on the neglected model tail, default 1e-9),
``qr_method`` (``cholesky`` or ``householder``), ``baseline_at``.  The correction bound is the
profile's ``safety.max_correction_mm``, checked by :func:`gcode_fbs.safety.check_command`
for every machine kind.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...errors import CompensationError

__all__ = ["SETTINGS", "EXTRA", "derive_delta_settings", "window_length_procedure", "parse_xyz"]

SETTINGS = ("degree", "knot_spacing", "window_points", "coefficients", "update", "impulse_tolerance")
EXTRA = ("switch_coefficients", "tail_tol", "qr_method", "baseline_at", "effort", "model_grid_mm", "robust_weight", "robust_corners", "robust_tilt")
SETTLE_TOLERANCE = 1e-3  #: Sec. 4.3.1's example truncation threshold
GRID_SPACING_MM = 5.0  #: Sec. 4.3.1's grid


def window_length_procedure(model, tol: float = SETTLE_TOLERANCE, spacing_mm: float = GRID_SPACING_MM,
                            n_max: int = 4000) -> tuple[int, np.ndarray]:
    """Sec. 4.3.1's offline window length: the worst impulse-response settling over a workspace grid.

    Parameters
    ----------
    model : DeltaModel
    tol : float
        The impulse response counts as settled once every later sample is below
        ``tol`` times its peak (the thesis's example: 1e-3).
    spacing_mm : float
        Grid spacing over the printable disc (the thesis: 5 mm).

    Returns
    -------
    (int, ndarray (3,))
        Settling length in samples (the window length ``L_C`` before rounding to
        knot spans) and the configuration where it is worst.
    """
    from ...dynamics.delta import worst_settling_samples  # noqa: PLC0415

    return worst_settling_samples(model, tol=tol, spacing_mm=spacing_mm, n_max=n_max)


def derive_delta_settings(profile: Any, options: dict | None = None) -> dict:
    """The profile's ``[fbs]`` settings, with unset (or ``"auto"``) ones derived.

    * ``knot_spacing`` L: knots at least at the highest modal frequency over the
      workspace (Sec. 4.3.1: "higher than any resonance mode"), ``floor(1 / (Ts f_max))``;
    * ``window_points`` L_C: :func:`window_length_procedure` at ``impulse_tolerance``
      (default 1e-3), rounded up to whole knot spans;
    * ``coefficients`` n = L_C / L + m (every basis function reaching into the window);
    * ``update`` n_up = n / 2 (the thesis's 22 of 44).
    """
    given = getattr(profile, "fbs", None)
    vals = {k: getattr(given, k, None) for k in SETTINGS}
    for k, v in (options or {}).items():
        if k in SETTINGS:
            vals[k] = None if (isinstance(v, str) and v.lower() == "auto") else v
    model = profile.dynamics
    dt = float(profile.sample_period_s)
    m = int(vals["degree"]) if vals["degree"] is not None else 5
    tol = float(vals["impulse_tolerance"]) if vals["impulse_tolerance"] is not None else SETTLE_TOLERANCE
    L = vals["knot_spacing"]
    if L is None:
        from .models import workspace_grid  # noqa: PLC0415

        poles = model.parameterised().discrete_poles(workspace_grid(model.kinematics))
        f_max = float(np.max(np.abs(np.angle(poles))) / (2 * math.pi * dt))
        L = max(1, int(math.floor(1.0 / (dt * f_max)))) if f_max > 0 else 5
    L = int(L)
    LC = vals["window_points"]
    if LC is None:
        settle, _ = window_length_procedure(model, tol)
        LC = max(-(-settle // L), 2 * (m + 1)) * L
    LC = int(LC)
    n = int(vals["coefficients"]) if vals["coefficients"] is not None else LC // L + m
    nup = int(vals["update"]) if vals["update"] is not None else max(1, n // 2)
    for name, v, lo in (("degree", m, 1), ("knot_spacing", L, 1), ("window_points", LC, 2), ("coefficients", n, 1),
                        ("update", nup, 1)):
        if int(v) != v or v < lo:
            raise CompensationError(f"delta FBS {name} must be an integer >= {lo}, got {v!r}")
    if nup * L > LC:
        raise CompensationError(f"delta FBS: the window advance n_up L = {nup * L} exceeds the window L_C = {LC}")
    if not 0 < tol < 1:
        raise CompensationError(f"delta FBS impulse_tolerance must be in (0, 1), got {tol!r}")
    return {"degree": m, "knot_spacing": L, "window_points": LC, "coefficients": n, "update": nup,
            "impulse_tolerance": tol}


def parse_xyz(v: Any) -> tuple[float, float, float]:
    if isinstance(v, str):
        parts = [p for p in v.replace(";", ",").split(",") if p.strip()]
    else:
        parts = list(v)
    try:
        xyz = tuple(float(p) for p in parts)
    except (TypeError, ValueError):
        raise CompensationError(f"baseline_at must be 'X,Y,Z' in mm, got {v!r}") from None
    if len(xyz) != 3 or not all(math.isfinite(c) for c in xyz):
        raise CompensationError(f"baseline_at must be three finite numbers 'X,Y,Z' in mm, got {v!r}")
    return xyz  # type: ignore[return-value]
