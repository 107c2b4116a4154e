"""Bounded actuator effort by construction (issue 16): a bounded window solve, then a ladder of effort weights.

Every window is solved first with the plain nominal or robust solve (the fast unrolled
recursion).  If the samples it commits break the bound, that window is solved again by
the bounded solve (:func:`bounded_solve`): the window's own least squares (Eq. B.3, or
C.3 for the racking x solve) with the command's acceleration and velocity held within
the bound at every sample it commits and at those the next window commits (its
preview) -- the constrained optimum, which holds only the samples that need it, at their
bound.  The first window of a stretch that needs the bound steps back first: the window
before (free, its samples kept open) is solved bounded too, since its preview reaches
this window's samples (a free command ahead of the plan that must then stop at a corner
within the bound may leave no recovery: 1 mm of error on the thesis rectangle at the
planned limits without it).  If the committed samples still break the bound (the
first samples of a window are nearly fixed by the committed past), the window before
goes one rung higher and this one is solved again, up to the ladder of effort rows
``sqrt(lambda) D2 (N p - x_C)`` (:func:`~.lti.effort_matrices`, ``lambda`` in
:data:`LADDER`; its last rung nearly follows the plan); a window that meets the bound
on no rung is recorded as a failure and keeps the last rung's command.  The bound is
checked on the committed 1 kHz samples in the stream's coordinates (an axis, a
carriage), as second and first differences.

Rungs (:meth:`~.lti.LtiFbsStream._rung`): 0 the plain solve, 1 the bounded solve, ``k >= 2``
the ladder's ``LADDER[k - 1]``.  The delta's LPV windows (:mod:`gcode_fbs.fbs.delta.effort`)
use the ladder alone.

Nothing is clipped afterwards: every committed coefficient is a window solution,
so the compensation of the windows around stays consistent (their recursion
through the past coefficients sees the coefficients actually committed).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

#: effort weights tried per window, in order (``lambda`` of :func:`~.lti.effort_matrices`; the
#: first is the unpenalised solve); 1 weighs 1000 mm/s^2 of acceleration change like 1 um of error
LADDER = (0.0, 1e-4, 1e-3, 1e-2, 0.1, 1.0, 10.0, 1e3, 1e5)

#: samples either side over which the plan's own peak widens the bound (:meth:`EffortLimiter.limits`)
PLAN_WINDOW = 2

#: relative slack of the check (rounding of the second difference)
SLACK = 1e-9

#: passes of the bounded solve (:func:`bounded_solve`): each adds the samples still over their bound
PASSES = 8
#: the samples the bounded solve holds within the bound: the window's own committed ones and those
#: the next ``HORIZON_UPDATES - 1`` windows commit (its preview; not to the window's end, where the
#: solve is barely determined)
HORIZON_UPDATES = 2
#: where the bounded solve aims a held sample: this far inside its bound (relative)
MARGIN = 1e-6


def _window_max(v: np.ndarray, n: int) -> np.ndarray:
    """``max(v[i .. i + 2 W])`` for ``i < n`` (``W = PLAN_WINDOW``), by shifts (short windows)."""
    out = v[:n].copy()
    for k in range(1, 2 * PLAN_WINDOW + 1):
        np.maximum(out, v[k:k + n], out=out)
    return out


def _over(v, n: int) -> np.ndarray:
    """``v`` (a scalar or ``n`` values) as ``n`` values (``np.broadcast_to``, without its overhead)."""
    a = np.asarray(v, float)
    if a.shape == (n,):
        return a
    return np.full(n, float(a)) if a.ndim == 0 else np.broadcast_to(a, (n,))


def rate_rows(kernel: np.ndarray, knot_spacing: int, n_cur: int, n_back: int, n_samples: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """The command's second and first differences at window ``J``'s samples ``J L - 1 + t``, ``t < n_samples``.

    Returns ``(E_C, E_P)``, each ``(2 n_samples, .)``: rows ``t`` the second difference
    ``c(s+1) - 2 c(s) + c(s-1)``, rows ``n_samples + t`` the first ``c(s+1) - c(s)`` (as
    :meth:`EffortLimiter.violation` takes them, per sample: mm per sample squared, mm per
    sample), of the spline ``c = N p`` (``kernel``: :func:`~.bspline.uniform_kernel`) for the
    current coefficients ``J .. J + n_cur - 1`` (``E_C``) and the ``n_back`` before, oldest first (``E_P``).
    """
    from .filtered import shifted_columns  # noqa: PLC0415

    L = int(knot_spacing)
    rows = np.arange(-2, n_samples)  # samples J L - 2 .. J L + n_samples - 1
    out = []
    for shifts in (np.arange(n_cur) * L, (np.arange(n_back) - n_back) * L):
        c = shifted_columns(kernel, rows, shifts)
        out.append(np.vstack([c[2:] - 2.0 * c[1:-1] + c[:-2], c[2:] - c[1:-1]]))
    return out[0], out[1]


def bounded_solve(c: np.ndarray, f0: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  passes: int = PASSES) -> tuple[np.ndarray, bool]:
    """The window's least squares with its command's rates held within bounds (a least-distance program).

    With ``A = U S V^T`` the window's (weighted, stacked) model rows, ``p = p0 + V S^-1 z`` changes
    the window's squared error by exactly ``|z|^2`` (``p0`` the free solve, Eq. B.3: ``A^T (A p0 - b) = 0``),
    and the command's rates by ``C z`` (``C = E V S^-1``).  The constrained least squares is then
    ``min |z|`` subject to ``lo <= f0 + C z <= hi``: Lawson and Hanson's least-distance program,
    solved through one non-negative least squares (``scipy.optimize.nnls``) on the rows that break
    their bound; rows that break it after are added, for at most ``passes`` rounds.

    Parameters
    ----------
    c : ndarray (n_rows, r)
        ``C``.
    f0, lo, hi : ndarray (n_rows,)
        The free solve's rates and their bounds, ``lo <= 0 <= hi``.

    Returns
    -------
    z : ndarray (r,)
    ok : bool
        Every row within its bound (to the check's rounding).
    """
    import scipy.optimize  # noqa: PLC0415

    sc = 1.0 / np.maximum(np.maximum(hi, -lo), 1e-300)  # rows in units of their bound
    f0n, lon, hin = f0 * sc, lo * sc, hi * sc
    cn = c * sc[:, None]
    tol = 1e-9
    z = np.zeros(c.shape[1])
    f = f0n
    held_up = np.zeros(f.size, dtype=bool)  # rows in the program: at most their upper bound
    held_dn = np.zeros(f.size, dtype=bool)  # at least their lower bound
    for _ in range(passes):
        new_up, new_dn = (f > hin + tol) & ~held_up, (f < lon - tol) & ~held_dn
        if not (new_up.any() or new_dn.any()):
            break
        held_up |= new_up
        held_dn |= new_dn
        # G z >= h: -C z >= f0 - hi (upper), C z >= lo - f0 (lower), aimed MARGIN inside
        g = np.vstack([-cn[held_up], cn[held_dn]])
        h = np.concatenate([f0n[held_up] - hin[held_up] * (1.0 - MARGIN), lon[held_dn] * (1.0 - MARGIN) - f0n[held_dn]])
        e = np.vstack([g.T, h[None]])
        rhs = np.zeros(e.shape[0])
        rhs[-1] = 1.0
        u, _ = scipy.optimize.nnls(e, rhs, maxiter=50 * e.shape[1])
        res = e @ u - rhs
        if abs(res[-1]) < 1e-12:  # infeasible (to rounding): keep the last solution
            break
        z = -res[:-1] / res[-1]
        f = f0n + cn @ z
    ok = bool(np.all((f <= hin + tol) & (f >= lon - tol)))
    return z, ok


@dataclass(frozen=True, slots=True)
class AxisBound:
    """Symmetric limits of one stream's command: ``|a| <= accel_mm_s2``, ``|v| <= velocity_mm_s``."""

    accel_mm_s2: float
    velocity_mm_s: float

    floor_per_sample = True  #: see :meth:`EffortLimiter.violation` (the limits are constants)

    def __call__(self, i0: int, i1: int) -> tuple[float, float, float, float]:
        a, v = self.accel_mm_s2, self.velocity_mm_s
        return -a, a, -v, v

    def floor(self, i0: int, i1: int) -> tuple[float, float]:
        """``(A, V)``: ``|a| <= A`` and ``|v| <= V`` meet the bound at every sample (see :meth:`EffortLimiter.violation`)."""
        return self.accel_mm_s2, self.velocity_mm_s


@dataclass(slots=True)
class EffortFailure:
    """A window whose committed samples break the bound even at the ladder's last rung."""

    sample: int  #: the stream's sample index of the worst excess (0 = the stream's first sample)
    value: float  #: the acceleration (mm/s^2) or velocity (mm/s) there
    limit: float  #: the bound it breaks (signed: the side it breaks)
    quantity: str  #: "acceleration" or "velocity"


@dataclass
class EffortLimiter:
    """The ladder of solvers and the bound of one window stream.

    Parameters
    ----------
    solvers : list
        One window solver per rung (or a callable that builds it), ``solvers[0]`` the stream's
        own (fast path).
    bound : callable ``(i0, i1) -> (a_lo, a_hi, v_lo, v_hi)``
        Limits (scalars or arrays over samples ``i0 .. i1 - 1``) in the stream's units.
    dt_s : float
    """

    solvers: list
    bound: Callable
    dt_s: float
    failures: list = field(default_factory=list)
    rungs: dict = field(default_factory=dict)  #: windows solved at each rung > 0

    def solver(self, k: int):
        """Rung ``k``'s solver; a rung given as a callable (no argument) is built when first needed
        (most windows never leave rung 0, and the robust modes' matrices are costly)."""
        s = self.solvers[k]
        if callable(s) and not hasattr(s, "gain"):
            s = self.solvers[k] = s()
        return s

    def limits(self, i0: int, n: int, plan: np.ndarray | None):
        """The bound at samples ``i0 .. i0 + n - 1``, widened where the plan itself goes past it.

        ``plan``: the planned samples ``i0 - 1 - W .. i0 + n + W`` (``W = PLAN_WINDOW``) or None.
        A junction the planner takes at speed (junction deviation) changes the velocity within a
        sample: the plan's own second difference there can exceed any acceleration limit, and no
        command that follows the plan can avoid it; the bound there is the plan's peak within
        ``W`` samples (an input shaper, a convex combination of the plan, stays within it)."""
        a_lo, a_hi, v_lo, v_hi = (_over(v, n) for v in self.bound(i0, i0 + n))
        if plan is None:
            return a_lo, a_hi, v_lo, v_hi
        pa = np.abs(plan[2:] - 2.0 * plan[1:-1] + plan[:-2]) / (self.dt_s * self.dt_s)
        pv = np.abs(plan[2:] - plan[1:-1]) / self.dt_s
        pa, pv = _window_max(pa, n), _window_max(pv, n)
        return np.minimum(a_lo, -pa), np.maximum(a_hi, pa), np.minimum(v_lo, -pv), np.maximum(v_hi, pv)

    def violation(self, c: np.ndarray, i0: int, plan: np.ndarray | None = None) -> tuple[int, float, float, str] | None:
        """First sample (absolute) where the command breaks the bound, with its value and limit.

        ``c`` holds the command at samples ``i0 - 1 .. i0 + n``; checked: acceleration and
        velocity at samples ``i0 .. i0 + n - 1`` (``plan``: see :meth:`limits`, or a callable giving it,
        called only if needed).  A bound with ``floor(i0, i1) -> (A, V)`` (scalars: ``|a| <= A`` and
        ``|v| <= V`` lie within its limits at every sample) lets a command inside the floor pass
        without the limits being formed; one whose ``floor_per_sample`` is true (the floor holds at each
        sample of the range by that sample's own limits) has them formed only from the first to the
        last sample outside the floor (the same answer: no other sample can break the bound).
        """
        n = c.size - 2
        if n <= 0:
            return None
        acc = (c[2:] - 2.0 * c[1:-1] + c[:-2]) / (self.dt_s * self.dt_s)
        vel = (c[2:] - c[1:-1]) / self.dt_s
        floor = getattr(self.bound, "floor", None)
        if floor is not None:
            # cheap and exact: a command within the bound's floor everywhere breaks no bound (the widened,
            # slackened limits below are never tighter than it); NaN fails the test and is checked in full
            fa, fv = floor(i0, i0 + n)
            aa, av = np.abs(acc), np.abs(vel)
            over = (aa > fa) | (av > fv)  # NaN is never over (nor, below, ever bad)
            if not over.any():
                if aa.max() <= fa and av.max() <= fv:
                    return None
            elif getattr(self.bound, "floor_per_sample", False):
                # only a sample outside the floor can break the bound, and the limits are formed sample
                # by sample: those of the first to the last sample outside it, from that sub-range alone
                k0 = int(np.argmax(over))
                k1 = n - int(np.argmax(over[::-1]))
                if callable(plan):
                    plan = plan()
                sub = None if plan is None else plan[k0:k1 + 2 + 2 * PLAN_WINDOW]
                return self._first_bad(acc[k0:k1], vel[k0:k1], i0 + k0, sub)
        if callable(plan):
            plan = plan()
        return self._first_bad(acc, vel, i0, plan)

    def _first_bad(self, acc: np.ndarray, vel: np.ndarray, i0: int, plan: np.ndarray | None
                   ) -> tuple[int, float, float, str] | None:
        """:meth:`violation`'s check of the rates ``acc``, ``vel`` at samples ``i0 ..`` against :meth:`limits`."""
        n = acc.size
        a_lo, a_hi, v_lo, v_hi = self.limits(i0, n, plan)
        bad_a = (acc > a_hi + SLACK * np.abs(a_hi) + 1e-6) | (acc < a_lo - SLACK * np.abs(a_lo) - 1e-6)
        bad_v = (vel > v_hi + SLACK * np.abs(v_hi) + 1e-9) | (vel < v_lo - SLACK * np.abs(v_lo) - 1e-9)
        bad = bad_a | bad_v
        if not bad.any():
            return None
        k = int(np.argmax(bad))
        if bad_a[k]:
            lim = np.broadcast_to(a_hi if acc[k] > 0 else a_lo, (n,))[k]
            return i0 + k, float(acc[k]), float(lim), "acceleration"
        lim = np.broadcast_to(v_hi if vel[k] > 0 else v_lo, (n,))[k]
        return i0 + k, float(vel[k]), float(lim), "velocity"

    def worst(self, c: np.ndarray, i0: int, plan: np.ndarray | None = None) -> EffortFailure:
        """The largest excess over the bound among samples ``i0 .. i0 + n - 1`` (for the report)."""
        acc = (c[2:] - 2.0 * c[1:-1] + c[:-2]) / (self.dt_s * self.dt_s)
        vel = (c[2:] - c[1:-1]) / self.dt_s
        n = acc.size
        a_lo, a_hi, v_lo, v_hi = self.limits(i0, n, plan)
        ea = np.maximum(acc - a_hi, a_lo - acc) / np.maximum(np.abs(a_hi), 1e-9)
        ev = np.maximum(vel - v_hi, v_lo - vel) / np.maximum(np.abs(v_hi), 1e-9)
        if ea.max() >= ev.max():
            k = int(np.argmax(ea))
            return EffortFailure(i0 + k, float(acc[k]), float(a_hi[k] if acc[k] > 0 else a_lo[k]), "acceleration")
        k = int(np.argmax(ev))
        return EffortFailure(i0 + k, float(vel[k]), float(v_hi[k] if vel[k] > 0 else v_lo[k]), "velocity")


class SampleLog:
    """A signal's samples by absolute index (0 = the stream's first sample), appended as they come.

    Before sample 0 the signal rests at 0 (deviations from rest); past the last sample
    known it holds its last value.  Keeps at least the last ``keep`` samples.
    """

    def __init__(self, keep: int = 1 << 20):
        self._buf = np.zeros(0)  # the samples from _i0 on in _buf[:_n] (room to grow beyond)
        self._n = 0
        self._i0 = 0
        self._keep = int(keep)

    @property
    def _v(self) -> np.ndarray:
        return self._buf[:self._n]

    def append(self, values: np.ndarray) -> None:
        values = np.asarray(values, float).ravel()
        need = self._n + values.size
        if need > self._buf.size:  # grow geometrically: appending costs the new samples, not the log
            buf = np.empty(max(need, min(2 * self._buf.size, 2 * self._keep + 65536), 4096))
            buf[:self._n] = self._buf[:self._n]
            self._buf = buf
        self._buf[self._n:need] = values
        self._n = need
        if self._n > 2 * self._keep:
            cut = self._n - self._keep
            self._buf[:self._keep] = self._buf[cut:self._n]
            self._n = self._keep
            self._i0 += cut

    def values(self, i0: int, i1: int) -> np.ndarray:
        """Samples ``i0 .. i1 - 1`` (rest before 0, the last value held after the end)."""
        a, b = i0 - self._i0, i1 - self._i0
        if i0 >= 0 and a >= 0 and b <= self._n:  # inside the log: a copy of the slice
            return self._buf[a:b].copy()
        idx = np.arange(i0, i1) - self._i0
        v = self._v
        if v.size == 0:
            return np.zeros(idx.size)
        out = v[np.clip(idx, 0, v.size - 1)]
        return np.where(np.arange(i0, i1) < 0, 0.0, out)

    def rates(self, i0: int, i1: int, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Second and first differences (mm/s^2, mm/s) at samples ``i0 .. i1 - 1``, as the check takes them."""
        c = self.values(i0 - 1, i1 + 1)
        return (c[2:] - 2.0 * c[1:-1] + c[:-2]) / (dt_s * dt_s), (c[2:] - c[1:-1]) / dt_s


@dataclass
class BeltBound:
    """An H-frame axis's limits from the belt motors ``a = x + y``, ``b = x - y`` and the other axis.

    ``|u + o| <= A_a`` and ``|u - o| <= A_b`` (``u`` this axis, ``o`` the other; the same for
    velocity) give ``u`` in ``[max(-A_a - o, o - A_b), min(A_a - o, o + A_b)]``.  ``other`` is a
    :class:`SampleLog` of the other axis: the y stream reads the x command itself (exact);
    the x stream reads the planned y and keeps ``reserve`` of each limit for y's correction.
    """

    accel_mm_s2: tuple[float, float]
    velocity_mm_s: tuple[float, float]
    other: SampleLog
    dt_s: float
    reserve: tuple[float, float] = (0.0, 0.0)  #: (accel, velocity) kept back for the other axis
    axis_cap: tuple[float, float] = (np.inf, np.inf)  #: (accel, velocity) bound of the axis itself too

    #: see :meth:`EffortLimiter.violation`: sample i's limits read the other axis at sample i only
    floor_per_sample = True

    def __call__(self, i0: int, i1: int):
        oa, ov = self.other.rates(i0, i1, self.dt_s)
        (aa, ab), (va, vb) = self.accel_mm_s2, self.velocity_mm_s
        ra, rv = self.reserve
        aa, ab, va, vb = aa - ra, ab - ra, va - rv, vb - rv
        ca, cv = self.axis_cap
        a_lo, a_hi = np.maximum(-aa - oa, oa - ab), np.minimum(aa - oa, oa + ab)
        v_lo, v_hi = np.maximum(-va - ov, ov - vb), np.minimum(va - ov, ov + vb)
        # the other axis past its own share leaves an empty interval: then hold this axis at 0 .. its side
        a_lo, a_hi = np.minimum(np.maximum(a_lo, -ca), 0.0), np.maximum(np.minimum(a_hi, ca), 0.0)
        v_lo, v_hi = np.minimum(np.maximum(v_lo, -cv), 0.0), np.maximum(np.minimum(v_hi, cv), 0.0)
        return a_lo, a_hi, v_lo, v_hi

    def floor(self, i0: int, i1: int) -> tuple[float, float]:
        """``(A, V)``: ``|a| <= A``, ``|v| <= V`` lie within :meth:`__call__`'s limits at every sample.

        With ``M = max |o|``: ``aa - o >= aa - M`` and ``o + ab >= ab - M``, and rounding is monotone,
        so ``a_hi >= min(aa - M, ab - M, cap)`` and ``a_lo <= -min(...)`` as computed (the same for v);
        ``-inf`` (no floor) if that is negative."""
        oa, ov = self.other.rates(i0, i1, self.dt_s)
        (aa, ab), (va, vb) = self.accel_mm_s2, self.velocity_mm_s
        ra, rv = self.reserve
        aa, ab, va, vb = aa - ra, ab - ra, va - rv, vb - rv
        ca, cv = self.axis_cap
        ma = float(np.abs(oa).max()) if oa.size else 0.0
        mv = float(np.abs(ov).max()) if ov.size else 0.0
        fa = min(aa - ma, ab - ma, ca)
        fv = min(va - mv, vb - mv, cv)
        return (fa if fa >= 0.0 else -np.inf), (fv if fv >= 0.0 else -np.inf)
