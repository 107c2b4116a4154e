"""FBS with racking compensation for the H-frame's coupled LPV model (Sec. 2.4, App. C).

Model (Eq. 2.17-2.20): ``x = Gxx x_dm``, ``θ = Gxθ x_dm``,
``y = Gyy y_dm + D_xd θ`` with ``D_xd = diag(x_d - pivot)`` (the LPV
simplification about the pivot, REFERENCE §1.1).

* Decoupled (Eq. 2.16 then 2.23; windowed Eq. B.3 then C.4): the x command is
  solved first; the racking it will cause, ``D_xd Gxθ x_dm``, is then a known
  input and is subtracted from the y target before the y axis's own LTI solve.
  ``D_xd`` only scales rows, so ``D_xd N~_xθ p_x`` is the elementwise product of
  ``x_d - pivot`` and the predicted angle ``Gxθ x_dm``: no LPV matrix is formed
  and both axes keep their pre-inverted LTI gains.  The angle is predicted from
  the *final* x coefficients (which is what Eq. 2.23 states for the full
  preview); Eq. C.4 uses the current window's provisional x coefficients for
  the part not yet committed -- using the committed ones costs one more window
  of preview and predicts the racking the command will actually cause.
  The x coefficients are by default not Eq. B.3's (x fitted alone) but those
  of Eq. C.3 with ``D_xd`` frozen at a design lever arm (still LTI and
  pre-inverted, :mod:`.xsolve`): an x command fitted to ``x_d`` alone
  excites racking the y basis cannot cancel, and on ``hframe_ender5`` with its
  default L = 2 that doubled the contour error against the coupled solve.
  ``design_lever_mm=0`` restores Eq. B.3.
* Coupled (Eq. 2.22; windowed Eq. C.3): x and y coefficients solved jointly per
  window from the stacked, position-scheduled matrix; it must be factorised
  anew for every window because ``D_xd`` changes.

Also the full-preview versions on the normalised basis of Eq. (2.9)-(2.11),
used for Fig. 2.7.
"""

from __future__ import annotations

import functools
import time

import numpy as np
import scipy.linalg

from ...dynamics.kernels import lfilter
from ...errors import CompensationError
from ..core.bspline import normalized_basis_matrix, uniform_kernel
from ..core.cache import solver as cached_solver
from ..core.filtered import TruncatedImpulse, filtered_kernel, shifted_columns, truncate_impulse
from ..core.lti import STABLE_RADIUS, LtiFbsStream, LtiWindowSolver, past_count, window_matrices
from ..core.settings import WindowSettings
from ..core.stream import WindowStream
from .xsolve import FixedLeverXSolver, FixedLeverXStream


def default_design_lever_mm(pivot_x_mm: float) -> float:
    """RMS of ``x - pivot`` over an x travel ``0 .. 2 pivot`` (pivot at mid-travel): ``pivot / sqrt(3)``."""
    return abs(float(pivot_x_mm)) / np.sqrt(3.0)


def _near_flags(f: np.ndarray, k: int, since: int, span: int) -> tuple[np.ndarray, int]:
    """Per sample ``i < k`` of the flags ``f`` (entries from ``k`` on: the samples after, as far as known):
    a flag within ``span`` samples before or after it, the last flag before ``f[0]`` lying ``since + 1``
    samples back.  Returns the marks and the samples since the last flag at ``k``."""
    if since > span and not f.any():  # nothing flagged within a window's length: no mark
        return np.zeros(k, bool), since + k
    cs = np.concatenate([[0], np.cumsum(f)])
    i = np.arange(k)
    ahead = cs[np.minimum(i + span + 1, f.size)] > cs[i]
    behind = (cs[i + 1] > cs[np.maximum(i - span, 0)]) | (i + 1 + since <= span)
    hits = np.flatnonzero(f[:k])
    return ahead | behind, (int(k - 1 - hits[-1]) if hits.size else since + k)


class DecoupledRackingStream:
    """Streaming decoupled racking FBS (x first, then Eq. C.4 / 2.23 for y).

    Parameters
    ----------
    x_solver, y_solver : LtiWindowSolver
        Window solvers of ``Gxx`` and ``Gyy``.
    theta_ba : tuple (b, a)
        ``Gxθ`` (x command mm -> rad), used to predict the racking angle.
    pivot_x_mm : float
    lever : {"command", "desired"}
        ``D_xd`` of the y solve from the x command (the plant's lever arm) or from ``x_d``.
    design_lever_mm : float, optional
        Lever arm ``d0`` at which x is solved by Eq. (C.3) with ``D_xd = d0 I``
        (:class:`~gcode_fbs.fbs.hframe.xsolve.FixedLeverXSolver`); default
        :func:`default_design_lever_mm`.  0 solves x by Eq. (B.3) alone, as the
        thesis's decoupled controller does; so does an unstable or
        ill-conditioned fixed-lever window (``x_solve`` says which ran).
    rcond : float
        Relative singular-value cut-off of the fixed-lever solve.

    Notes
    -----
    ``push(x_dev, y_dev, x_abs)`` takes the desired x and y as deviations from
    the start (rest) position and the absolute desired x (for ``D_xd``), and
    returns ``(x_cmd_dev, y_cmd_dev)`` of equal length.
    """

    def __init__(self, x_solver: LtiWindowSolver, y_solver: LtiWindowSolver, theta_ba, pivot_x_mm: float,
                 lever: str = "command", design_lever_mm: float | None = None, rcond: float = 1e-10,
                 x_models=None, effort=None, theta_models=None, tangent_weight: float | None = None,
                 contour_x_ba=None, contour_above_mm: float | None = None, contour_y_ba=None):
        if lever not in ("command", "desired"):
            raise ValueError(f"lever must be 'command' or 'desired', got {lever!r}")
        self.lever = lever
        # contour-weighted rows (:mod:`.weighted`): the along-path weight, None for uniform rows
        self.tangent_weight = None if tangent_weight is None else float(tangent_weight)
        self._last_xy = None  # the previous planned (x, y) deviation, for the motion's direction
        self._wy_pending = np.zeros(0)
        # contour rows (:func:`.weighted.contour_rows`): Gxx (b, a) predicting the x error the y target follows
        self._cx_ba = None
        if contour_x_ba is not None and self.tangent_weight is not None:
            self._cx_ba = tuple(np.atleast_1d(np.asarray(v, float)) for v in contour_x_ba)
            self._cx_zi = np.zeros(max(v.size for v in self._cx_ba) - 1)
            self._c_pending = np.zeros(0)
            self._xd_pending = np.zeros(0)
        # adaptive contour rows (robust_rows=adaptive): the windows within a window's length of a sample where the
        # plan run on the nominal plant (Gxx, Gyy, uncompensated) is off by more than this take the contour rows
        self.contour_above_mm = None
        if contour_above_mm is not None and self._cx_ba is not None and contour_y_ba is not None:
            self.contour_above_mm = float(contour_above_mm)
            self._mask_ba = [self._cx_ba, tuple(np.atleast_1d(np.asarray(v, float)) for v in contour_y_ba)]
            self._mask_zi = [np.zeros(max(v.size for v in ba) - 1) for ba in self._mask_ba]
            self._mask_span = int(x_solver.settings.window_points)
            self._since = self._since_fed = self._mask_span + 1  # samples since the last one off by more (none yet)
            self._flag_pending = np.zeros(0, bool)  # per sample not yet fed to y: off by more
        self.x_solver, self.y_solver, self.theta_ba = x_solver, y_solver, theta_ba
        self._b = np.atleast_1d(np.asarray(theta_ba[0], float))
        self._a = np.atleast_1d(np.asarray(theta_ba[1], float))
        self.design_lever_mm = default_design_lever_mm(pivot_x_mm) if design_lever_mm is None else float(design_lever_mm)
        # robust: the (x, theta, y) impulses and weights of every model of the x solve (first: nominal)
        self._x_models = x_models
        # effort (issue 16): (ladder of effort weights, bound of x given the planned-y log, bound of y
        # given the x-command log, the two logs, dt); None: unbounded
        self.effort = effort
        self._xs = self._x_stream(x_solver, y_solver, rcond)
        # with effort bounds the y stream reads (target, planned y): its effort rows hold the command's
        # acceleration near the planned y's, not near the racking-corrected target's
        if self.tangent_weight is None:
            self._ys = LtiFbsStream(y_solver, columns=1 if effort is None else 2, effort=self._limiter(y_solver, effort, "y"))
        elif self.contour_above_mm is not None:
            from .weighted import AdaptiveAxisStream  # noqa: PLC0415

            self._ys = AdaptiveAxisStream(y_solver, effort=self._limiter(y_solver, effort, "y"))
        else:
            from .weighted import WeightedAxisStream, loop_solver  # noqa: PLC0415

            ys = loop_solver(y_solver)
            self._ys = WeightedAxisStream(ys, effort=self._limiter(ys, effort, "y"))
        self._zi = np.zeros(max(self._a.size, self._b.size) - 1)
        # robust: the racking angle predicted as the weighted mean over the model set's Gxθ, ((b, a), w)
        # each (the y solve fits every model's y target at once; with one y plant that is the mean target)
        self._theta_models = None
        if theta_models is not None and len(theta_models) > 1:
            tot = float(sum(w for _, w in theta_models))
            self._theta_models = [(np.atleast_1d(np.asarray(b, float)), np.atleast_1d(np.asarray(a, float)), w / tot)
                                  for (b, a), w in theta_models]
            self._zis = [np.zeros(max(a.size, b.size) - 1) for b, a, _ in self._theta_models]
        self.pivot_x_mm = float(pivot_x_mm)
        self._y_pending = np.zeros(0)  # desired y_dev awaiting the x command of the same samples
        self._lever_pending = np.zeros(0)  # x_d - pivot of the same samples
        self._x_out = np.zeros(0)  # x commands not yet returned (y lags behind)
        self._x_last = 0.0
        self._x_start_minus_pivot: float | None = None

    @staticmethod
    def _limiter(solver, effort, axis: str, make=None):
        """The effort ladder of one axis's stream (None without ``effort``)."""
        if effort is None:
            return None
        from ..core.effort import EffortLimiter  # noqa: PLC0415

        ladder, x_bound, y_bound, _, _, dt_s = effort
        if make is None:
            def make(lam):
                return cached_solver(LtiWindowSolver, solver.impulses, solver.settings, row0=solver.row0,
                                     weights=solver.weights, effort_weight=lam)
        rungs = [functools.partial(make, lam) for lam in ladder[1:]]  # built when first needed
        return EffortLimiter([solver] + rungs, x_bound if axis == "x" else y_bound, dt_s)

    def _x_stream(self, x_solver: LtiWindowSolver, y_solver: LtiWindowSolver, rcond: float):
        """x by Eq. (C.3) at the design lever if its recursion is stable, else by Eq. (B.3) alone."""
        self.x_solve = "B.3"
        if self.design_lever_mm == 0.0:
            return LtiFbsStream(x_solver, effort=self._limiter(x_solver, self.effort, "x"))
        if self._x_models is None:
            theta_imp = truncate_impulse((self._b, self._a), x_solver.settings.impulse_tolerance)
            trios, weights = (x_solver.impulse, theta_imp, y_solver.impulse), None
        else:
            xs, ts, ys, weights = self._x_models
            trios = (xs, ts, ys)
        try:
            sol = (cached_solver(FixedLeverXSolver, *trios, x_solver.settings, self.design_lever_mm, rcond)
                   if weights is None else
                   cached_solver(FixedLeverXSolver, *trios, x_solver.settings, self.design_lever_mm, rcond,
                                 weights=weights))
        except CompensationError:  # the window gain check refused it: keep the checked Eq. B.3 solver
            return LtiFbsStream(x_solver, effort=self._limiter(x_solver, self.effort, "x"))
        if not sol.recursion_below(STABLE_RADIUS):
            return LtiFbsStream(x_solver, effort=self._limiter(x_solver, self.effort, "x"))
        self.x_solve = "C.3 at the design lever"

        def make(lam):
            return cached_solver(FixedLeverXSolver, *trios, x_solver.settings, self.design_lever_mm, rcond,
                                 weights=weights, effort_weight=lam)
        if self.contour_above_mm is not None:
            from ..core.effort import PLAN_WINDOW  # noqa: PLC0415
            from .weighted import AdaptiveXStream, HeldBeltBound  # noqa: PLC0415

            # x within its belt bound wherever y's widened bound may take y's plan, in the contour windows
            held = None if self.effort is None else HeldBeltBound(self.effort[1], PLAN_WINDOW)
            return AdaptiveXStream(sol, effort=self._limiter(sol, self.effort, "x", make), held_bound=held)
        if self.tangent_weight is not None:
            from .weighted import WeightedXStream, loop_solver  # noqa: PLC0415

            sol = loop_solver(sol)
            return WeightedXStream(sol, effort=self._limiter(sol, self.effort, "x", make))
        return FixedLeverXStream(sol, effort=self._limiter(sol, self.effort, "x", make))

    @property
    def latency(self) -> int:
        return self._xs.latency + self._ys.latency

    def _theta(self, cx: np.ndarray, keep: bool = True) -> np.ndarray:
        """The racking angle ``Gxθ x_dm`` the x command ``cx`` causes (the model set's weighted mean if robust)."""
        if self._theta_models is None:
            theta, zi = lfilter(self._b, self._a, cx, zi=self._zi)
            if keep:
                self._zi = zi
            return theta
        theta = np.zeros(cx.size)
        for i, (b, a, w) in enumerate(self._theta_models):
            t, zi = lfilter(b, a, cx, zi=self._zis[i])
            t *= w  # theta += w t, in place (the same operations: no temporaries over the chunk)
            theta += t
            if keep:
                self._zis[i] = zi
        return theta

    def _feed_y(self, cx: np.ndarray) -> np.ndarray:
        if cx.size:
            theta = self._theta(cx)
            k = cx.size
            # y_d - D Gxθ x_dm (Eq. 2.23); D = diag(x_d - pivot) as in the thesis, or the x command's
            # own lever arm, which the decoupled solve knows exactly once x is committed
            lever = self._lever_pending[:k] if self.lever == "desired" else cx + self._x_start_minus_pivot
            planned_y = self._y_pending[:k]
            target = planned_y - lever * theta
            self._y_pending = self._y_pending[k:]
            wy = None
            if self.tangent_weight is not None:
                wy, self._wy_pending = self._wy_pending[:k], self._wy_pending[k:]
            mark = None
            if self._cx_ba is not None:
                # y follows the x error the committed x command leaves (nominal Gxx): the contour form's
                # best y error given x's (Eq. 2.23's target moved by c e_x)
                x_out, self._cx_zi = lfilter(self._cx_ba[0], self._cx_ba[1], cx, zi=self._cx_zi)
                c, self._c_pending = self._c_pending[:k], self._c_pending[k:]
                xd, self._xd_pending = self._xd_pending[:k], self._xd_pending[k:]
                if self.contour_above_mm is not None:  # the contour shift where the rows are marked
                    mark = self._fed_marks(k)
                    c = np.where(mark != 0.0, c, 0.0)
                target = target + c * (x_out - xd)
            self._lever_pending = self._lever_pending[k:]
            self._x_out = np.concatenate([self._x_out, cx])
            self._x_last = cx[-1]
            extra = [] if mark is None else [mark]
            if self.effort is None:
                return self._ys.push(target if wy is None else np.column_stack([target, wy, *extra]))
            self.effort[4].append(cx)  # the x command, for y's belt bound
            cols = [target, planned_y] + ([] if wy is None else [wy]) + extra
            return self._ys.push(np.column_stack(cols))
        return np.zeros(0)

    def _pop(self, cy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = cy.size
        cx, self._x_out = self._x_out[:k], self._x_out[k:]
        return cx, cy

    def _excited(self, x_dev: np.ndarray, y_dev: np.ndarray) -> np.ndarray:
        """Per sample: the plan run uncompensated on the nominal ``Gxx``, ``Gyy`` is off by more than
        ``contour_above_mm`` there (a corner the uniform rows leave an error at; the error is linear in the
        plan, so a slow print has none)."""
        err2 = np.zeros(x_dev.size)
        for k, v in enumerate((x_dev, y_dev)):
            out, self._mask_zi[k] = lfilter(*self._mask_ba[k], v, zi=self._mask_zi[k])
            err2 += (out - v) ** 2
        return err2 > self.contour_above_mm ** 2

    def _adaptive_rows(self, dx: np.ndarray, dy: np.ndarray, flags: np.ndarray):
        """:func:`.weighted.contour_rows` of the pushed samples where a contour window may read them: within a
        window's length (the marks) and one more (the windows that read a marked row) of a flagged sample,
        and the push's last ones (a flag in the next push marks them back); 1, 1, 0 elsewhere (unread)."""
        from . import weighted  # noqa: PLC0415

        reach = 2 * self._mask_span + self._xs._LC
        if flags.any() or self._since <= reach:
            return weighted.contour_rows(dx, dy, self.tangent_weight, weighted.SLOW_MM)
        n = dx.size
        t = max(0, n - reach)
        wx, wy, c = np.ones(n), np.ones(n), np.zeros(n)
        wx[t:], wy[t:], c[t:] = weighted.contour_rows(dx[t:], dy[t:], self.tangent_weight, weighted.SLOW_MM)
        return wx, wy, c

    def _mark_x(self, flags: np.ndarray) -> np.ndarray:
        """The x rows' mark of the pushed samples (:func:`_near_flags`, looking ahead within the push); the rows
        before the push that are still buffered are marked back (a window with a marked row is solved by its
        contour rows: the solved ones are final)."""
        span = self._mask_span
        mark, self._since = _near_flags(flags, flags.size, self._since, span)
        hits = np.flatnonzero(flags)
        if hits.size and self._xs.columns == 5:  # (an Eq. B.3 x stream has no marks: y alone is adaptive)
            xs = self._xs
            lo = max(xs._n_in - (span - int(hits[0])), xs._x0)
            if lo < xs._n_in:
                xs._x[lo - xs._x0:, -1] = 1.0
        return mark

    def _fed_marks(self, k: int) -> np.ndarray:
        """The y rows' mark of the next ``k`` samples fed (and where the y target takes the contour shift):
        :func:`_near_flags`, looking a window's length ahead (those samples are pushed: y is fed behind x)."""
        mark, self._since_fed = _near_flags(self._flag_pending[:k + self._mask_span], k, self._since_fed,
                                            self._mask_span)
        self._flag_pending = self._flag_pending[k:]
        return mark.astype(float)

    def push(self, x_dev: np.ndarray, y_dev: np.ndarray, x_abs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x_dev = np.asarray(x_dev, float)
        if self._x_start_minus_pivot is None and x_dev.size:
            self._x_start_minus_pivot = float(np.asarray(x_abs, float)[0] - x_dev[0]) - self.pivot_x_mm
        self._y_pending = np.concatenate([self._y_pending, np.asarray(y_dev, float)])
        self._lever_pending = np.concatenate([self._lever_pending, np.asarray(x_abs, float) - self.pivot_x_mm])
        if self.effort is not None:
            self.effort[3].append(y_dev)  # the planned y, for x's belt bound
        y_dev = np.asarray(y_dev, float)
        if self.tangent_weight is not None and x_dev.size:
            from . import weighted  # noqa: PLC0415

            prev = self._last_xy if self._last_xy is not None else (x_dev[0], y_dev[0])
            dx = np.diff(np.concatenate([[prev[0]], x_dev]))
            dy = np.diff(np.concatenate([[prev[1]], y_dev]))
            self._last_xy = (x_dev[-1], y_dev[-1])
            if self._cx_ba is None:
                wx, wy = weighted.motion_weights(dx, dy, self.tangent_weight, weighted.SLOW_MM)
            elif self.contour_above_mm is None:
                wx, wy, c = weighted.contour_rows(dx, dy, self.tangent_weight, weighted.SLOW_MM)
            else:
                flags = self._excited(x_dev, y_dev)
                wx, wy, c = self._adaptive_rows(dx, dy, flags)
                self._flag_pending = np.concatenate([self._flag_pending, flags])
                mark_x = self._mark_x(flags).astype(float)
            if self._cx_ba is not None:
                self._c_pending = np.concatenate([self._c_pending, c])
                self._xd_pending = np.concatenate([self._xd_pending, x_dev])
            self._wy_pending = np.concatenate([self._wy_pending, wy])
            if self._xs.columns == 4:
                cx = self._xs.push(np.column_stack([x_dev, y_dev, wx, wy]))
                return self._pop(self._feed_y(cx))
            if self._xs.columns == 5:  # the adaptive rows' mark last
                cx = self._xs.push(np.column_stack([x_dev, y_dev, wx, wy, mark_x]))
                return self._pop(self._feed_y(cx))
        # the x stream reads x (Eq. B.3) or x and y (Eq. C.3 at the design lever): its first `columns`
        cx = self._xs.push(np.column_stack([x_dev, y_dev])[:, :self._xs.columns])
        return self._pop(self._feed_y(cx))

    def finish(self) -> tuple[np.ndarray, np.ndarray]:
        y_final = self._y_pending[-1] if self._y_pending.size else 0.0
        cy = [self._feed_y(self._xs.finish())]
        lever_final = self._x_last + (self._x_start_minus_pivot or 0.0)
        # past the end the x command rests at its final value; the angle still rings down
        n_tail = self._ys.latency + 2 * self._ys.solver.settings.knot_spacing
        theta_tail = self._theta(np.full(n_tail, self._x_last), keep=False)
        tail = y_final - lever_final * theta_tail
        if self.effort is not None:
            tail = np.column_stack([tail, np.full(n_tail, y_final)])
        if self.tangent_weight is not None:  # past the end: at rest
            tail = np.column_stack([tail, np.ones(n_tail)])
        if self.contour_above_mm is not None:  # unmarked
            tail = np.column_stack([tail, np.zeros(n_tail)])
        cy.append(self._ys.finish(tail=tail))
        return self._pop(np.concatenate(cy))


class CoupledRackingStream(WindowStream):
    """Streaming coupled racking FBS: the joint window solve of Eq. (C.3).

    Parameters
    ----------
    x_imp, theta_imp, y_imp : TruncatedImpulse
        Truncated impulse responses of ``Gxx``, ``Gxθ`` and ``Gyy``.
    settings : WindowSettings
        Shared by both axes.
    pivot_x_mm : float
    rcond : float
        Relative singular-value cut-off of the per-window least-squares solve.
    """

    def __init__(self, x_imp: TruncatedImpulse, theta_imp: TruncatedImpulse, y_imp: TruncatedImpulse,
                 settings: WindowSettings, pivot_x_mm: float, rcond: float = 1e-10, lever: str = "command"):
        if lever not in ("command", "desired"):
            raise ValueError(f"lever must be 'command' or 'desired', got {lever!r}")
        self.lever = lever
        self.settings = s = settings
        self.pivot_x_mm = float(pivot_x_mm)
        self.rcond = rcond
        kern = uniform_kernel(s.degree, s.knot_spacing)
        fx, ft, fy = (filtered_kernel(kern, i) for i in (x_imp, theta_imp, y_imp))
        self.row0 = 1 + min(x_imp.delay, theta_imp.delay, y_imp.delay)
        n_p = max(past_count(f.size, self.row0, s.knot_spacing) for f in (fx, ft, fy))
        self.n_past = n_p
        mx, mt, my = (window_matrices(f, s, self.row0, n_p) for f in (fx, ft, fy))
        # past columns oldest first (coefficient J - n_P first)
        self._xc, self._xp = mx.current, mx.past[:, ::-1].copy()
        self._tc, self._tp = mt.current, mt.past[:, ::-1].copy()
        self._yc, self._yp = my.current, my.past[:, ::-1].copy()
        rows = self.row0 + np.arange(s.window_points)
        # the x command over the window's rows: past (oldest first) and current basis functions
        self._bp = shifted_columns(kern, rows, -np.arange(n_p, 0, -1) * s.knot_spacing)
        self._bc = shifted_columns(kern, rows, np.arange(s.coefficients) * s.knot_spacing)
        # coefficient sequences p_x, p_y; desired rows x_dev, y_dev, lever (x_d - pivot)
        super().__init__(s, self.row0, max(n_p, s.degree), width=2, columns=3)

    def _solve(self, n_win: int) -> None:
        s, L, r0 = self.settings, self._L, self.row0
        LC, nC, nup, n_p = s.window_points, s.coefficients, s.update, self.n_past
        zeros = np.zeros((LC, nC))
        for _ in range(n_win):
            J = self._J
            w = self._rows(J * L + r0, J * L + r0 + LC)
            d = w[:, 2:3]  # D_xd of the window's rows
            pxp, pyp = self._coef_seq(J - n_p, J, 0), self._coef_seq(J - n_p, J, 1)
            rhs = np.concatenate([w[:, 0] - self._xp @ pxp,
                                  w[:, 1] - d[:, 0] * (self._tp @ pxp) - self._yp @ pyp])
            a = np.block([[self._xc, zeros], [d * self._tc, self._yc]])  # Eq. (C.3)
            sol = scipy.linalg.lstsq(a, rhs, cond=self.rcond, lapack_driver="gelsy", check_finite=False)[0]
            if self.lever == "command":
                # D_xd re-scheduled on the x command this solution gives (the plant model's lever arm)
                d = (w[:, 2] - w[:, 0] + self._bp @ pxp + self._bc @ sol[:nC])[:, None]
                rhs[LC:] = w[:, 1] - d[:, 0] * (self._tp @ pxp) - self._yp @ pyp
                a[LC:, :nC] = d * self._tc
                sol = scipy.linalg.lstsq(a, rhs, cond=self.rcond, lapack_driver="gelsy", check_finite=False)[0]
            self._set_coef(J, sol[:nup], 0)
            self._set_coef(J, sol[nC:nC + nup], 1)
            self._J += nup

    def _emit(self, limit: int) -> tuple[np.ndarray, np.ndarray]:
        cx, cy = self._emit_spline(limit, (0, 1))
        return cx, cy

    def push(self, x_dev: np.ndarray, y_dev: np.ndarray, x_abs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Desired x, y (deviations from the start) and the absolute x (for ``D_xd``); the final (x, y) commands."""
        return self._push_rows(np.column_stack([x_dev, y_dev, np.asarray(x_abs, float) - self.pivot_x_mm]))


# --- full preview (Fig. 2.7) ------------------------------------------------------------------

def _filter_columns(ba, n_mat: np.ndarray) -> np.ndarray:
    b, a = ba
    return lfilter(np.atleast_1d(b), np.atleast_1d(a), n_mat, axis=0)  # G N (lifted product, App. A)


def racking_full(gxx_ba, gxtheta_ba, gyy_ba, x_dev: np.ndarray, y_dev: np.ndarray, lever_mm: np.ndarray,
                 n_basis: int, degree: int = 5, coupled: bool = False, rcond: float = 1e-12):
    """Full-preview racking FBS: decoupled (Eq. 2.16 + 2.23) or coupled (Eq. 2.22).

    Parameters
    ----------
    gxx_ba, gxtheta_ba, gyy_ba : tuple (b, a)
    x_dev, y_dev : ndarray (E + 1,)
        Desired x and y, deviations from the start (rest) position.
    lever_mm : ndarray (E + 1,)
        ``x_d - pivot`` (the diagonal of ``D_xd``).
    n_basis : int
        ``n + 1`` basis functions per axis (Eq. 2.9-2.11).
    coupled : bool

    Returns
    -------
    x_cmd_dev, y_cmd_dev : ndarray (E + 1,)
    solve_s : float
        Time spent forming and solving the least-squares problem.
    """
    n_s = x_dev.size
    N = normalized_basis_matrix(n_s, degree, n_basis)
    t0 = time.perf_counter()
    nx, nt, ny = (_filter_columns(ba, N) for ba in (gxx_ba, gxtheta_ba, gyy_ba))
    dnt = lever_mm[:, None] * nt  # D_xd N~_xθ
    if coupled:
        a = np.block([[nx, np.zeros_like(ny)], [dnt, ny]])  # Eq. (2.22)
        p = scipy.linalg.lstsq(a, np.concatenate([x_dev, y_dev]), cond=rcond, lapack_driver="gelsd")[0]
        px, py = p[:n_basis], p[n_basis:]
    else:
        px = scipy.linalg.lstsq(nx, x_dev, cond=rcond, lapack_driver="gelsd")[0]  # Eq. (2.16)
        py = scipy.linalg.lstsq(ny, y_dev - dnt @ px, cond=rcond, lapack_driver="gelsd")[0]  # Eq. (2.23)
    solve_s = time.perf_counter() - t0
    return N @ px, N @ py, solve_s
