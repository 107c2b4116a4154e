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
one rung meets it; if none does, the rung (the plain solve included) whose samples exceed the
bound least is kept and the window recorded as a failure.  Nothing is clipped afterwards.

Pure numpy.
"""

from __future__ import annotations

import numpy as np

from ...errors import CompensationError
from ..core.bspline import uniform_kernel
from ..core.effort import LADDER, PLAN_WINDOW
from .solve import _potrf, _potrs, _scale_gram

__all__ = ["BoundedWindows", "CarriageBound", "EffortRows", "one_floor"]

_MAX, _MIN = np.maximum.reduce, np.minimum.reduce  # without ndarray.max's Python wrapper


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


def one_floor(thr_a: np.ndarray, thr_v: np.ndarray) -> tuple[float, float] | None:
    """The floors ``(a, v)`` as floats when the three carriages share them (:meth:`BoundedWindows._within_floors`'s
    shortcut), else None."""
    ta, tv = thr_a, thr_v
    return (float(ta[0]), float(tv[0])) if ta[0] == ta[1] == ta[2] and tv[0] == tv[1] == tv[2] else None


class BoundedWindows:
    """The effort ladder of :class:`~.lpv.DeltaLpvStream`'s windows (module doc), a mixin: it reads the
    stream's ``_limiters`` and ``_eff`` (:class:`EffortRows`), its command history and its plan."""

    def limiters(self) -> dict:
        """The carriages' effort limiters (``a``, ``b``, ``c``; empty without bounds)."""
        return {} if self._limiters is None else dict(zip("abc", self._limiters))

    def _check(self, new: np.ndarray, worst: bool = False):
        """The carriages whose samples ``K - 1 .. K + n - 2`` (the last committed one, then ``new``
        but its last) break their bound: ``[(carriage, violation or EffortFailure)]``."""
        K, W = self._K, PLAN_WINDOW
        hist = self._history(2)[::-1]  # v[K - 2], v[K - 1]
        c = np.concatenate([hist, new])
        i0 = K - 1
        if not worst and self._within_floors(c):  # within the limits themselves (the bound is never below them)
            return []
        idx = np.arange(i0 - 1 - W, i0 + new.shape[0] + 1 + W)
        plan = self._x[np.clip(idx - self._x0, 0, None), :3] * (idx >= 0)[:, None]
        out = []
        for i, lim in enumerate(self._limiters):
            ci = np.ascontiguousarray(c[:, i])
            if hasattr(lim.bound, "set_plan"):
                lim.bound.set_plan(plan[:, i])
            bad = lim.violation(ci, i0, plan[:, i])
            if bad is not None:
                out.append((i, lim.worst(ci, i0, plan[:, i]) if worst else bad))
        return out

    def _within_floors(self, c: np.ndarray) -> bool:
        """Every difference of the samples ``c`` (n + 2, 3) within the carriages' floors (``_thr_a``, ``_thr_v``:
        per sample; ``_thr_one``: the pair of floats when every carriage has the same).  The second difference in the order of operations of the limiter's
        (``c[2:] - 2 c[1:-1] + c[:-2]``); NaN fails.  With one floor for all carriages (the usual case)
        the test is on the extremes of the whole array (a comparison broadcast over 3 columns is slow)."""
        d2 = c[1:-1] * 2.0
        np.subtract(c[2:], d2, out=d2)
        np.add(d2, c[:-2], out=d2)
        one = self._thr_one
        if one is not None:
            a, v = one
            if not (_MAX(d2, axis=None) <= a and -_MIN(d2, axis=None) <= a):
                return False
            d = c[2:] - c[1:-1]
            return bool(_MAX(d, axis=None) <= v and -_MIN(d, axis=None) <= v)
        d = c[2:] - c[1:-1]
        return bool((np.abs(d2) <= self._thr_a).all() and (np.abs(d) <= self._thr_v).all())

    def _excess(self, new: np.ndarray) -> float:
        """The largest |rate| / bound of the samples ``new`` would commit (0 within the bound)."""
        worst = 0.0
        for _, f in self._check(new, worst=True):
            worst = max(worst, abs(f.value) / max(abs(f.limit), 1e-12))
        return worst

    def _bounded(self, p: np.ndarray, prep: dict, nt_q: np.ndarray, tail: np.ndarray, k0: int):
        """The window's coefficients along the effort ladder (module doc of :mod:`.effort`)."""
        new = self._candidate(p)
        if not self._check(new):
            return p, new
        LC = self._LC
        known = np.zeros((LC + 2, 3))
        known[:2] = self._history(2)[::-1]
        nt = min(tail.shape[0], LC)
        known[2:2 + nt] = tail[:nt]
        idx = np.arange(k0 - 2, k0 + LC)
        plan = self._x[np.clip(idx - self._x0, 0, None), :3] * (idx >= 0)[:, None]
        e_rhs = self._eff.rhs(known, plan)  # nt_q: N_C^T q (the robust set's sum), unscaled
        rung = 0
        best = (self._excess(new), 0, p, new)  # the least excess met so far (rung 0: the plain solve)
        for rung in range(1, len(LADDER)):
            lam = LADDER[rung]
            G, sc = _scale_gram(prep["G_raw"] + lam * self._eff.gram)
            R, info = _potrf(G, lower=0, clean=1, overwrite_a=1)  # Eq. 4.25 with the effort rows
            if info != 0:
                raise CompensationError(f"delta FBS window with effort rows is rank deficient (Cholesky info {info})")
            x, info = _potrs(R, sc * (nt_q + lam * e_rhs), lower=0)  # Eq. 4.28-4.29
            if info != 0:
                raise CompensationError(f"delta FBS window: triangular solve failed (info {info})")
            p = (sc * x).reshape(self._n, 3)[:self._nup]
            new = self._candidate(p)
            if not self._check(new):
                break
            ex = self._excess(new)
            if ex < best[0]:
                best = (ex, rung, p, new)
        else:
            # no rung meets the bound: keep the least excess (the effort rows hold the command near the
            # plan's own acceleration, which at a junction taken at speed can be the larger one)
            _, rung, p, new = best
            self._candidate(p)
            for i, fail in self._check(new, worst=True):
                self._limiters[i].failures.append(fail)
        for lim in self._limiters:
            lim.rungs[rung] = lim.rungs.get(rung, 0) + 1
        return p, new
