"""FBS settings derived from the plant where the profile leaves them unset (Sec. 4.3.1).

* ``knot_spacing`` L: "the knot vector spacing ... should be set at a higher
  frequency than any resonance mode" -- here ``KNOTS_PER_PERIOD`` knots per period
  of the highest modal frequency of the plants to be inverted
  (``L = floor(f_s / (KNOTS_PER_PERIOD * f_max))``, at least 1).  Four per period
  is what lets the H-frame's 113.8 Hz racking mode be shaped (L = 2 at 1 kHz);
  the thesis's L = 20 puts the knots at 50 Hz, below every mode of that machine.
* ``window_points`` L_C: "long enough for the impulse response ... to settle
  close to zero" -- the longest settling time (to ``SETTLE_TOLERANCE`` of the
  peak) of the plants, rounded up to whole knot spans, and at least
  ``2 (m + 1)`` knot spans.
* ``coefficients`` n_C: every basis function that reaches into the window,
  ``L_C / L + m``.
* ``update`` n_up: a third of the window's knot spans, halved until the window
  recursion is well inside its stability limit.
* ``impulse_tolerance``: 1e-6 of the peak.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from ...errors import CompensationError
from .filtered import settling_samples


@dataclass(frozen=True, slots=True)
class WindowSettings:
    """Settings of the limited-preview solve (all integers except the tolerance).

    Attributes
    ----------
    degree : int
        B-spline degree ``m``.
    knot_spacing : int
        ``L``, samples between knots.
    window_points : int
        ``L_C``, trajectory samples per window.
    coefficients : int
        ``n_C``, coefficients solved per window.
    update : int
        ``n_up``, coefficients kept per window (``1 <= n_up <= n_C``).
    impulse_tolerance : float
        Relative threshold at which the plant's impulse response is truncated.
    """

    degree: int
    knot_spacing: int
    window_points: int
    coefficients: int
    update: int
    impulse_tolerance: float = 1e-6

    def __post_init__(self) -> None:
        for name in ("degree", "knot_spacing", "window_points", "coefficients", "update"):
            v = getattr(self, name)
            if int(v) != v or v < (0 if name == "degree" else 1):
                raise ValueError(f"FBS {name} must be a positive integer, got {v!r}")
        if self.update > self.coefficients:
            raise ValueError(f"FBS update (n_up = {self.update}) must not exceed coefficients (n_C = {self.coefficients})")
        if self.update * self.knot_spacing > self.window_points:
            raise ValueError(
                f"FBS window advance n_up * L = {self.update * self.knot_spacing} samples exceeds the window "
                f"(L_C = {self.window_points}); the window must overlap the samples it commits"
            )
        if not 0 < self.impulse_tolerance < 1:
            raise ValueError(f"FBS impulse_tolerance must be in (0, 1), got {self.impulse_tolerance!r}")

    @property
    def advance(self) -> int:
        """Samples the window moves per solve, ``n_up L``."""
        return self.update * self.knot_spacing



KNOTS_PER_PERIOD = 4.0
SETTLE_TOLERANCE = 1e-3
DEFAULT_DEGREE = 5
DEFAULT_IMPULSE_TOLERANCE = 1e-6
FALLBACK_KNOT_SPACING = 5  #: plants without a resonance (FIR, delay)

SETTING_NAMES = tuple(f.name for f in fields(WindowSettings))


def highest_mode_hz(plant: Any, dt_s: float) -> float:
    """Highest frequency (Hz) of the plant's complex poles (0 if it has none)."""
    try:
        poles = np.asarray(plant.poles())
    except AttributeError:
        poles = np.roots(np.atleast_1d(np.asarray(plant[1], float))) if not isinstance(plant, np.ndarray) else np.zeros(0)
    cplx = poles[np.abs(poles.imag) > 1e-12]
    if cplx.size == 0:
        return 0.0
    return float(np.abs(np.angle(cplx)).max() / (2 * math.pi * dt_s))


def derive_settings(plants: Iterable[Any], dt_s: float, given: Any = None,
                    overrides: dict | None = None) -> WindowSettings:
    """Complete the FBS settings for a set of plants.

    Parameters
    ----------
    plants : iterable of DiscreteLTI (or ``(b, a)``)
        The transfer functions the FBS will filter its basis through.
    dt_s : float
        Sample period.
    given : FbsSettings-like or None
        The profile's settings; attributes that are None are derived.
    overrides : dict, optional
        Explicit values (e.g. from the command line) that win over ``given``;
        the string ``"auto"`` asks for the derived value.

    Returns
    -------
    WindowSettings
    """
    plants = list(plants)
    vals = {n: getattr(given, n, None) for n in SETTING_NAMES}
    for k, v in (overrides or {}).items():
        if k not in SETTING_NAMES:
            raise CompensationError(f"unknown FBS setting {k!r}; choose from {', '.join(SETTING_NAMES)}")
        if isinstance(v, str) and v.lower() == "auto":
            vals[k] = None  # derive it even if the profile sets it
        elif v is not None:
            vals[k] = v
    m = int(vals["degree"]) if vals["degree"] is not None else DEFAULT_DEGREE
    tol = float(vals["impulse_tolerance"]) if vals["impulse_tolerance"] is not None else DEFAULT_IMPULSE_TOLERANCE
    L = vals["knot_spacing"]
    if L is None:
        f_max = max((highest_mode_hz(p, dt_s) for p in plants), default=0.0)
        L = FALLBACK_KNOT_SPACING if f_max <= 0 else max(1, int(math.floor(1.0 / (dt_s * KNOTS_PER_PERIOD * f_max))))
    L = int(L)
    LC = vals["window_points"]
    if LC is None:
        settle = max((settling_samples(p, SETTLE_TOLERANCE) for p in plants), default=1)
        LC = max(-(-settle // L), 2 * (m + 1)) * L
    LC = int(LC)
    nC = int(vals["coefficients"]) if vals["coefficients"] is not None else -(-LC // L) + m
    nup = vals["update"]
    if nup is None:
        nup = max(1, min(nC, LC // (3 * L)))
    try:
        return WindowSettings(degree=m, knot_spacing=L, window_points=LC, coefficients=nC, update=int(nup),
                              impulse_tolerance=tol)
    except ValueError as exc:
        raise CompensationError(str(exc)) from None
