"""Bounded carriage effort of the delta LPFBS by construction (issue 16).

The window least squares of :mod:`.lpv` (Eq. 4.3-4.6, solved by QR: Eq. 4.25-4.29) gets
effort rows, as the LTI core's ladder does (:mod:`gcode_fbs.fbs.core.effort`):

    sqrt(lambda) (D2 v - D2 x_d)

per carriage, ``v`` the (unfiltered) command spline at the window's rows, ``x_d`` the
planned carriage deviations, ``D2`` the second difference (mm per sample squared: at
1 kHz 1e-3 is 1000 mm/s^2, weighed like 1 um of position error at ``lambda = 1``).  The
rows run from the sample before the window (the last committed samples enter as known
values) to the window's last but one row.  The spline basis is the same in every window,
so the rows' Gram ``lambda E^T E`` is one fixed matrix added to the window's ``N_C^T N_C``
(Eq. 4.21): a rung costs one more Cholesky factorisation (Eq. 4.25) of that window.

Every window is solved first with ``lambda = 0`` (the plain solve); if the samples it
commits break a carriage's bound (:class:`~gcode_fbs.fbs.core.effort.EffortLimiter`:
acceleration and velocity of the 1 kHz samples, widened where the plan itself goes past
it) the window is solved again along :data:`~gcode_fbs.fbs.core.effort.LADDER` until
one rung meets it; if none does the last (most bounded) command is kept and the window
recorded as a failure.  Nothing is clipped afterwards.

Pure numpy.
"""

from __future__ import annotations

import numpy as np

from ..core.bspline import uniform_kernel
from ..core.effort import PLAN_WINDOW

__all__ = ["CarriageBound", "EffortRows"]


class EffortRows:
    """The effort rows of one window geometry (module doc).

    Parameters
    ----------
    degree, knot_spacing, window_points, n_cur : int
        ``m``, ``L``, ``L_C`` and the current coefficients per carriage ``n``.
    row0 : int
        The window's first row relative to ``J L`` (the delta's: 1).

    Attributes
    ----------
    ec : ndarray (L_C, n)
        ``D2`` of the current basis functions at the rows (one carriage).
    gram : ndarray (3 n, 3 n)
        ``E^T E`` ordered ``(c, i)`` (coefficient, carriage) as the window's unknowns.
    """

    def __init__(self, degree: int, knot_spacing: int, window_points: int, n_cur: int, row0: int = 1):
        m, L, LC, n = int(degree), int(knot_spacing), int(window_points), int(n_cur)
        self.window_points, self.n_cur, self.row0 = LC, n, int(row0)
        kern = uniform_kernel(m, L)
        # the spline at samples J L + row0 - 2 + t, t = 0 .. L_C + 1, per unit current coefficient J + c:
        # basis J + c at sample J L + s is kern[s - c L]
        s = self.row0 - 2 + np.arange(LC + 2)[:, None] - L * np.arange(n)[None, :]
        ok = (s >= 0) & (s < kern.size)
        basis = np.where(ok, kern[np.clip(s, 0, kern.size - 1)], 0.0)
        self.ec = basis[2:] - 2.0 * basis[1:-1] + basis[:-2]  # (L_C, n)
        ete = self.ec.T @ self.ec
        self.gram = np.kron(ete, np.eye(3))  # (c, i) x (c', i')

    def rhs(self, known: np.ndarray, plan: np.ndarray) -> np.ndarray:
        """``E^T (D2 x_d - D2 v_known)`` ordered ``(c, i)``, (3 n,).

        Parameters
        ----------
        known : ndarray (L_C + 2, 3)
            The command's known part at samples ``J L + row0 - 2 ..``: the two committed
            samples before the window, then the committed coefficients' tail (zero beyond it).
        plan : ndarray (L_C + 2, 3)
            The planned carriage deviations at the same samples.
        """
        d = plan - known
        d2 = d[2:] - 2.0 * d[1:-1] + d[:-2]  # (L_C, 3)
        return (self.ec.T @ d2).ravel()  # (n, 3) -> (c, i)


class CarriageBound:
    """One carriage's bound, relative to what the plan asks of it (a delta's "planned").

    A delta's planner limits the nozzle; a carriage near its tower moves up to ~2.6 times
    faster than the nozzle, and its planned acceleration follows.  The carriage's planned
    acceleration (velocity) at a sample is therefore the larger of the profile's planned
    value (``[limits]``) and the plan's own peak within :data:`~gcode_fbs.fbs.core.effort.PLAN_WINDOW`
    samples, and the bound is the ``[actuators]`` factor on it (default 1.5 and 1.25:
    :mod:`gcode_fbs.profiles.actuators`), never below the ``[actuators]`` limit itself.

    :meth:`set_plan` gives the planned samples before each check; the object is then the
    ``bound`` of an :class:`~gcode_fbs.fbs.core.effort.EffortLimiter` (which widens it by the
    plan's peak once more: a no-op here).
    """

    def __init__(self, accel_mm_s2: float, velocity_mm_s: float, planned_accel_mm_s2: float,
                 planned_velocity_mm_s: float, dt_s: float):
        self.accel_mm_s2, self.velocity_mm_s = float(accel_mm_s2), float(velocity_mm_s)
        self.fa = self.accel_mm_s2 / float(planned_accel_mm_s2)
        self.fv = self.velocity_mm_s / float(planned_velocity_mm_s)
        self.dt_s = float(dt_s)
        self._a = self._v = None

    def set_plan(self, plan: np.ndarray) -> None:
        """``plan``: the planned samples ``i0 - 1 - W .. i0 + n + W`` of the next check (``W = PLAN_WINDOW``)."""
        from ..core.effort import _window_max  # noqa: PLC0415

        n = plan.size - 2 - 2 * PLAN_WINDOW
        pa = np.abs(plan[2:] - 2.0 * plan[1:-1] + plan[:-2]) / (self.dt_s * self.dt_s)
        pv = np.abs(plan[2:] - plan[1:-1]) / self.dt_s
        self._a = np.maximum(self.accel_mm_s2, self.fa * _window_max(pa, n))
        self._v = np.maximum(self.velocity_mm_s, self.fv * _window_max(pv, n))

    def __call__(self, i0: int, i1: int):
        a, v = self._a[:i1 - i0], self._v[:i1 - i0]
        return -a, a, -v, v
