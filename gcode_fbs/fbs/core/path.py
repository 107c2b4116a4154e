"""Robust FBS of a Cartesian machine's x and y solved jointly, its error rows in path coordinates (issue 16).

The contour error is the distance of the nozzle from the path: an error along the path
(a lag or a lead on a straight stretch) costs none of it.  The per-axis solves of
:mod:`.lti` weigh every sample's x and y errors alike, so the off-nominal models' rows
(:mod:`.robust`) spend the window's freedom on the along-path error an acceleration
leaves on a mistuned plant (about ``(1 - 1/f^2) a / w^2``: 20 um at ``f = 0.8`` on
cartesian_generic), which the contour error does not count.  Here each window solves x
and y together (App. B's window, Eq. B.2-B.3, for two coefficient sequences) with the
error of sample ``i`` of every model weighed as ``e^T C_i e``,
``C_i = n_i n_i^T + w_t t_i t_i^T`` (``t_i``: the planned path's direction there, ``n_i``
its normal; ``C_i = I`` where the plan rests: a stop must be met, no lag is left at it).
With ``w_t << 1`` the window may trade along-path error for normal error of the
off-nominal models, as an input shaper's delay does (its delay costs no contour error).

Cost: with the window matrices the same for every window (LTI, uniform knots), the joint
Gram is ``sum_i (C_i (x) K_i)`` of per-row blocks ``K_i = sum_m w_m a_mi a_mi^T`` built once;
a window costs three weighted sums of them, a Cholesky of ``2 n_C`` unknowns, and the
past's effect per model.  A window whose rows all share one ``C`` (at rest, a straight
line) reuses a factor (cached by ``C``).  The recursion is time-varying, so windows are
solved one by one (no unrolled FIR as :class:`~.lti.LtiFbsStream`'s).

Effort (:mod:`.effort`): every window carries effort rows ``lambda |D2 (N p - x_C)|^2`` per axis
(:func:`~.lti.effort_matrices`, ``lambda`` = ``fbs-robust``'s ``path_effort``, default 1), and a window
whose committed samples break an axis's bound is solved again along :data:`~.effort.LADDER`'s larger
weights (no bounded least squares, no step back).  Measured on the cut PrusaSlicer cube (the
first 2000 lines; 306 s of motion): without effort rows the command peaks at 11.6 / 12.8 m/s^2
(x / y; the default bound 4.5, the plan's own junction steps 11.2 / 11.0) and the ladder, or
:func:`~.effort.bounded_solve` on the joint problem, then leaves 170-380 um of contour error (the
windows after a held one cannot recover within the bound); at ``lambda = 0.3`` two windows still
fail and the error is 42 um; at 1 the peaks are 4.2 / 4.3 m/s^2 and one window climbs the ladder.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.linalg

from .bspline import evaluate_uniform, uniform_kernel
from .lti import WindowMatrices
from .settings import WindowSettings
from .stream import WindowStream

#: along-path error weight of the path-coordinate rows (the normal's is 1).  Measured on the cut
#: PrusaSlicer cube on cartesian_generic (max printing contour error / MZV's, nominal and worst of
#: f x0.8..1.2, damping x0.5..2 (6 of the 15 points); corner weight 0.5): without effort rows or bound,
#: 1 (the per-axis multi-model solve) 0.44 / 1.30, 0.1 0.54 / 0.86, 0.02 0.36 / 0.60, 0.005 0.35 / 0.53;
#: with effort rows lambda 1 and the bound: 0.02 0.54 / 0.63, 0.005 0.61 / 0.68 (corner weight 0.25:
#: 0.50 / 0.76)
TANGENT_WEIGHT = 0.02
#: planned speed (mm/s) below which a sample counts as at rest (``C = I``)
REST_SPEED_MM_S = 1.0
#: factors of the straight-window cache kept (memory only)
CACHE_SIZE = 64


#: samples either side of a sample over which its path direction is compared (a corner: ``C = I``);
#: 0: no corner rule.  Measured as TANGENT_WEIGHT's figures, no effort bound: 10 samples and 10 degrees
#: 0.45 / 1.13, 5 samples and 60 degrees 0.50 / 0.67 (and more samples over the bound): the robust
#: solve's gain is at the junctions, so none
CORNER_SAMPLES = 0
#: the direction changing by more than this (degrees) within those samples makes a corner
CORNER_DEG = 60.0


def path_weights(xy: np.ndarray, tangent_weight: float, rest_step_mm: float, corner: int = CORNER_SAMPLES,
                 corner_deg: float = CORNER_DEG, slow_mm: float = 0.0) -> tuple[np.ndarray, ...]:
    """``(c_xx, c_xy, c_yy)`` of ``C_i = n n^T + w_t t t^T`` at rows ``corner + 1 .. len(xy) - corner - 2``
    of ``xy`` (``t`` from the central difference).  ``C = I`` at rest (a step below ``rest_step_mm``)
    and near a corner (the direction ``corner`` samples before and after differing by more than
    ``corner_deg``, or one of them at rest): a junction is met in both coordinates, as the per-axis
    solve meets it (the path rows alone would turn the command sharply there, lagging up to it).
    ``slow_mm`` > 0 (mm per sample): the along-path weight rises to 1 as the planned speed ``v`` falls,
    ``w_t' = w_t + (1 - w_t) exp(-(v / slow_mm)^2)`` (the H-frame's contour rows' ramp,
    :func:`~..hframe.weighted.motion_weights`): a junction's slow-down is met in both coordinates."""
    d = xy[2:] - xy[:-2]
    sp = np.hypot(d[:, 0], d[:, 1])
    moving = sp > rest_step_mm
    inv = np.where(moving, 1.0 / np.where(moving, sp, 1.0), 0.0)
    tx, ty = d[:, 0] * inv, d[:, 1] * inv
    h = int(corner)
    n = tx.size - 2 * h
    mid = slice(h, h + n)
    if h > 0:
        cos = tx[:n] * tx[2 * h:] + ty[:n] * ty[2 * h:]  # 0 if either end rests
        moving = moving[mid] & (cos >= np.cos(np.radians(corner_deg)))
        tx, ty = tx[mid], ty[mid]
    w = float(tangent_weight)
    if slow_mm > 0.0:
        w = w + (1.0 - w) * np.exp(-(0.5 * sp[mid] / float(slow_mm)) ** 2)  # sp: two samples' step
    # n = (-ty, tx): n n^T + w t t^T
    cxx = np.where(moving, ty * ty + w * tx * tx, 1.0)
    cyy = np.where(moving, tx * tx + w * ty * ty, 1.0)
    cxy = np.where(moving, (w - 1.0) * tx * ty, 0.0)
    return cxx, cxy, cyy


class PathWindowSolver:
    """The per-row blocks and past matrices of the joint x/y window solve (built once per model set).

    Parameters
    ----------
    mats_x, mats_y : sequence of WindowMatrices
        Each model's window matrices (Eq. B.2) of x and of y, the nominal first; model ``k`` of x and
        of y are the same plant scaling (:func:`~.robust.band_corners`, paired by index).
    weights : sequence of float
        Weight of each model's squared error (:class:`~.lti.LtiWindowSolver` scales its rows by
        ``sqrt`` of it).
    settings : WindowSettings
    row0 : int
    tangent_weight : float
        ``w_t`` of ``C_i``.
    """

    def __init__(self, mats_x: Sequence[WindowMatrices], mats_y: Sequence[WindowMatrices], weights: Sequence[float],
                 settings: WindowSettings, row0: int, tangent_weight: float = TANGENT_WEIGHT, effort_weight: float = 0.0,
                 slow_mm: float = 0.0):
        if len(mats_x) != len(mats_y) or len(weights) != len(mats_x) or not mats_x:
            raise ValueError("the path solve needs one weight and one x and y model per model")
        self.settings, self.row0 = settings, int(row0)
        self.tangent_weight = float(tangent_weight)
        self.slow_mm = float(slow_mm)
        w2 = np.asarray(weights, float)
        # the columns any model's rows see (the last basis functions start past the window: zero columns)
        n = max(int(np.flatnonzero(np.abs(m.current).max(axis=0) > 0)[-1]) + 1 for m in (*mats_x, *mats_y))
        self.n_cur = n
        ax = np.stack([m.current[:, :n] for m in mats_x])  # (M, L_C, n)
        ay = np.stack([m.current[:, :n] for m in mats_y])
        self.n_past = (max(m.past.shape[1] for m in mats_x), max(m.past.shape[1] for m in mats_y))
        self.past = [self._pad_past([m.past for m in mats], npc) for mats, npc in zip((mats_x, mats_y), self.n_past)]
        lc = ax.shape[1]
        # K_i of every row, flattened: k_xx[i] = sum_m w_m a^x_mi a^x_mi^T (n * n)
        # (the symmetric xx and yy blocks by their upper triangle: half the memory a window's sum reads)
        self._tri = np.triu_indices(n)
        self.k_xx = np.einsum("m,mic,mid->icd", w2, ax, ax)[:, self._tri[0], self._tri[1]].copy()
        self.k_xy = np.einsum("m,mic,mid->icd", w2, ax, ay).reshape(lc, n * n)
        self.k_yy = np.einsum("m,mic,mid->icd", w2, ay, ay)[:, self._tri[0], self._tri[1]].copy()
        m_count = ax.shape[0]
        # sum_m w_m A_m^T v_m for the right-hand side as one product: (M L_C, n)
        self.wa = ((w2[:, None, None] * ax).reshape(m_count * lc, n), (w2[:, None, None] * ay).reshape(m_count * lc, n))
        self.abar = ((w2[:, None, None] * ax).sum(axis=0), (w2[:, None, None] * ay).sum(axis=0))  # sum_m w_m A_m
        self.past = [p.reshape(m_count * lc, -1) for p in self.past]  # (M L_C, n_p): every model's past effect at once
        self.sums = (self.k_xx.sum(axis=0), self.k_xy.sum(axis=0), self.k_yy.sum(axis=0))
        self._cache: dict = {}
        # effort rows lambda |D2 (N p - x_C)|^2 per axis (lti.effort_matrices), at lambda = 1: the command's
        # acceleration held near the plan's (the effort ladder's rungs, :class:`PathFbsStream`)
        from .lti import effort_matrices  # noqa: PLC0415

        self.effort_weight = float(effort_weight)
        self.effort = []
        for npc in self.n_past:
            ac, ap, d2 = effort_matrices(uniform_kernel(settings.degree, settings.knot_spacing), settings, self.row0, npc)
            ac = ac[:, :n]
            self.effort.append((ac.T @ ac, ac.T @ d2, ac.T @ ap))

    @staticmethod
    def _pad_past(pasts: list[np.ndarray], n_p: int) -> np.ndarray:
        """Each model's ``N_PC`` (columns: coefficient ``J - 1 - q``) zero-padded to ``n_p`` columns,
        ``(M, L_C, n_p)``."""
        out = np.zeros((len(pasts), pasts[0].shape[0], n_p))
        for k, p in enumerate(pasts):
            out[k, :, :p.shape[1]] = p
        return out

    def _factor(self, cxx, cxy, cyy, lam: float):
        n = self.n_cur
        key = None
        if np.ptp(cxx) < 1e-12 and np.ptp(cxy) < 1e-12 and np.ptp(cyy) < 1e-12:
            key = (round(float(cxx[0]), 12), round(float(cxy[0]), 12), round(float(cyy[0]), 12), lam)
            hit = self._cache.get(key)
            if hit is not None:
                return hit
            sxx, sxy, syy = self.sums
            gxx, gxy, gyy = key[0] * sxx, key[1] * sxy, key[2] * syy
        else:
            gxx, gxy, gyy = cxx @ self.k_xx, cxy @ self.k_xy, cyy @ self.k_yy
        g = np.empty((2 * n, 2 * n))
        iu, ju = self._tri
        g[iu, ju] = gxx
        g[ju, iu] = gxx
        g[n + iu, n + ju] = gyy
        g[n + ju, n + iu] = gyy
        if lam > 0.0:
            g[:n, :n] += lam * self.effort[0][0]
            g[n:, n:] += lam * self.effort[1][0]
        g[:n, n:] = gxy.reshape(n, n)
        g[n:, :n] = g[:n, n:].T
        try:
            fac = scipy.linalg.cho_factor(g, lower=False, check_finite=False)
        except np.linalg.LinAlgError:  # pragma: no cover - a singular window: a tiny ridge
            g[np.diag_indices_from(g)] += 1e-12 * np.trace(g) / g.shape[0]
            fac = scipy.linalg.cho_factor(g, lower=False, check_finite=False)
        if key is not None:
            if len(self._cache) >= CACHE_SIZE:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = fac
        return fac

    def solve(self, x_c: np.ndarray, c: tuple[np.ndarray, ...], past_x: np.ndarray, past_y: np.ndarray,
              lam: float | None = None):
        """The window's coefficients ``(p_x, p_y)`` (``n_cur`` each).

        ``x_c``: the desired rows ``(L_C, 2)``; ``c``: :func:`path_weights` at those rows;
        ``past_x`` / ``past_y``: the past coefficients ``J - 1, J - 2, ...`` (``n_past`` each);
        ``lam``: the effort rows' weight (default ``effort_weight``)."""
        cxx, cxy, cyy = c
        n = self.n_cur
        lam = self.effort_weight if lam is None else float(lam)
        fac = self._factor(cxx, cxy, cyy, lam)
        # residual targets of model m: X - N_PC,m p_P (Eq. B.3), weighed by C_i
        lc = cxx.size
        qx = (self.past[0] @ past_x).reshape(-1, lc)  # (M, L_C)
        qy = (self.past[1] @ past_y).reshape(-1, lc)
        rx = cxx * x_c[:, 0] + cxy * x_c[:, 1]
        ry = cxy * x_c[:, 0] + cyy * x_c[:, 1]
        b = np.empty(2 * n)
        b[:n] = rx @ self.abar[0] - (cxx * qx + cxy * qy).ravel() @ self.wa[0]
        b[n:] = ry @ self.abar[1] - (cxy * qx + cyy * qy).ravel() @ self.wa[1]
        if lam > 0.0:
            (_, ex, epx), (_, ey, epy) = self.effort
            b[:n] += lam * (ex @ x_c[:, 0] - epx @ past_x)
            b[n:] += lam * (ey @ x_c[:, 1] - epy @ past_y)
        p = scipy.linalg.cho_solve(fac, b, check_finite=False)
        return p[:n], p[n:]


class PathFbsStream(WindowStream):
    """Streaming joint x/y windowed FBS with path-coordinate error rows (see the module's text).

    ``push(rows (n, 2))``: desired x, y (deviations from the starting rest); returns the command
    samples that are final ``(k, 2)``.  ``limiters``: the x and y :class:`~.effort.EffortLimiter`
    (their ``bound`` and records; their solvers unused) or None: a window whose committed samples
    break an axis's bound is solved again along :data:`~.effort.LADDER`'s effort weights.
    """

    def __init__(self, solver: PathWindowSolver, limiters: tuple | None = None,
                 rest_speed_mm_s: float = REST_SPEED_MM_S, dt_s: float = 0.001):
        s = solver.settings
        super().__init__(s, solver.row0, max(max(solver.n_past), s.degree + 2), width=2, columns=2)
        self.solver = solver
        self.limiters = limiters
        self._rest_step = 2.0 * float(rest_speed_mm_s) * float(dt_s)

    def _emit(self, limit: int):
        return np.column_stack(self._emit_spline(limit, (0, 1)))

    def _weights(self, r0: int) -> tuple[np.ndarray, ...]:
        """:func:`path_weights` of the window's rows ``r0 .. r0 + L_C - 1``: from the rows
        ``r0 - 1 - CORNER_SAMPLES`` on (rest before the first), the window's last row held after it
        (so that the weights do not depend on how the input arrived)."""
        h = CORNER_SAMPLES
        lo = r0 - 1 - h - self._x0
        xy = self._x[max(lo, 0):r0 + self._LC - self._x0]
        if lo < 0:  # before the first row: at rest
            xy = np.concatenate([np.zeros((-lo, 2)), xy])
        xy = np.concatenate([xy, np.repeat(xy[-1:], h + 1, axis=0)])
        return path_weights(xy, self.solver.tangent_weight, self._rest_step, h, slow_mm=self.solver.slow_mm)

    def _solve(self, n_win: int) -> None:
        sol, L, nup = self.solver, self._L, self._nup
        npx, npy = sol.n_past
        for _ in range(n_win):
            j = self._J
            r0 = j * L + self.row0
            x_c = self._rows(r0, r0 + self._LC)
            c = self._weights(r0)
            px = self._coef_seq(j - npx, j, 0)[::-1].copy()  # J - 1 first, as N_PC's columns (contiguous: BLAS)
            py = self._coef_seq(j - npy, j, 1)[::-1].copy()
            p_x, p_y = sol.solve(x_c, c, px, py)
            self._set_coef(j, np.column_stack([p_x[:nup], p_y[:nup]]))
            if self.limiters is not None:
                self._ladder(j, x_c, c, px, py)
            self._J = j + nup

    # -- bounded effort: the ladder of effort weights (:mod:`.effort`) ---------------------------
    def _command(self, q0: int, q1: int, k: int) -> np.ndarray:
        return evaluate_uniform(self._coef_seq(q0 - self._m, q1, k), self._m, self._L, 0, q1 - q0, self._phase)

    def _plan(self, i0: int, i1: int, k: int) -> np.ndarray:
        """The planned samples ``i0 - 1 - W .. i1 + W`` of axis ``k`` (rest before 0, the last held)."""
        from .effort import PLAN_WINDOW  # noqa: PLC0415

        idx = np.arange(i0 - 1 - PLAN_WINDOW, i1 + 1 + PLAN_WINDOW) - self._x0
        col = self._x[:, k]
        out = col[np.clip(idx, 0, col.size - 1)]
        return np.where(idx + self._x0 < 0, 0.0, out)

    def _violations(self, j: int, worst: bool = False) -> list:
        """Per axis, the first committed sample of window ``j`` over the bound (None: within), as
        :meth:`~.effort.EffortLimiter.violation` (``worst``: its :meth:`~.effort.EffortLimiter.worst`)."""
        L, nup = self._L, self._nup
        q0, i0 = j - 2, j * L - 1
        out = []
        for k, lim in enumerate(self.limiters):
            c = self._command(q0, j + nup, k)[i0 - 1 - q0 * L:]
            if worst:
                out.append(lim.worst(c, i0, self._plan(i0, (j + nup) * L - 1, k)))
            else:
                out.append(lim.violation(c, i0, lambda k=k: self._plan(i0, (j + nup) * L - 1, k)))
        return out

    def _ladder(self, j: int, x_c, c, px, py) -> None:
        """Window ``j`` again at each effort weight of the ladder until its committed samples meet the
        bound of both axes (the last rung kept and recorded as a failure if none does)."""
        from .effort import LADDER  # noqa: PLC0415

        bad = self._violations(j)
        if all(v is None for v in bad):
            return
        nup = self._nup
        base = self.solver.effort_weight
        used = 0
        for k, lam in enumerate(LADDER[1:], start=2):  # the ladder's rung numbers (1: the bounded solve, not used)
            if lam <= base:
                continue
            used = k
            p_x, p_y = self.solver.solve(x_c, c, px, py, lam)
            self._set_coef(j, np.column_stack([p_x[:nup], p_y[:nup]]))
            bad = self._violations(j)
            if all(v is None for v in bad):
                break
        for lim in self.limiters:
            lim.rungs[used] = lim.rungs.get(used, 0) + 1
        if any(v is not None for v in bad):
            for lim, v, w in zip(self.limiters, bad, self._violations(j, worst=True)):
                if v is not None:
                    lim.failures.append(w)


class PathCore:
    """The compensator core of a Cartesian machine's joint x/y stream (columns 0, 1) and, if modelled, z's
    own LTI stream (column 2)."""

    def __init__(self, stream: PathFbsStream, z_stream=None):
        self.stream, self._z = stream, z_stream
        self._xy = np.zeros((0, 2))
        self._zr = np.zeros(0)

    def _collect(self, xy: np.ndarray, z: np.ndarray | None) -> np.ndarray:
        if self._z is None:
            return xy
        self._xy = np.concatenate([self._xy, xy])
        self._zr = np.concatenate([self._zr, z])
        k = min(self._xy.shape[0], self._zr.size)
        out = np.column_stack([self._xy[:k], self._zr[:k]])
        self._xy, self._zr = self._xy[k:], self._zr[k:]
        return out

    def push(self, dev: np.ndarray, xyz: np.ndarray) -> np.ndarray:
        return self._collect(self.stream.push(dev[:, :2]), self._z.push(dev[:, 2]) if self._z is not None else None)

    def finish(self) -> np.ndarray:
        return self._collect(self.stream.finish(), self._z.finish() if self._z is not None else None)

    def limiters(self) -> dict:
        """The effort limiters by axis (empty without effort bounds)."""
        out = dict(zip("xy", self.stream.limiters)) if self.stream.limiters is not None else {}
        if self._z is not None and getattr(self._z, "effort", None) is not None:
            out["z"] = self._z.effort
        return out
