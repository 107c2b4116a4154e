"""Contour-weighted rows for the H-frame's robust window solves (issue 16; ``robust_rows``).

The robust solves (:mod:`.racking`, :mod:`.xsolve`) fit every model's window rows
(Eq. B.3 / C.3 stacked over the model set, the windowed Eq. 2.16 / 2.23) with one
weight per row.  Along-path lag costs no contour error, perpendicular error does:
with the path's unit tangent ``t`` and normal ``n`` at a sample, the contour form
of an error ``e`` is ``e^T Q e``, ``Q = n n^T + w_t t t^T`` (``w_t << 1``).

* ``motion``: each axis's rows weighted ``Q_axis,axis = n_axis^2 + w_t t_axis^2``
  (:func:`motion_weights`): the contour weight where the path is axis-aligned, an
  approximation elsewhere.
* ``contour`` (:func:`contour_rows`): ``Q`` split exactly over the decoupled solves.
  y is solved after x (Eq. 2.23) and knows the x command, hence (through the nominal
  ``Gxx``) the x error it leaves; ``e^T Q e = Q_yy (e_y - c e_x)^2 + (det Q / Q_yy) e_x^2``
  with ``c = -Q_xy / Q_yy``: the y rows target ``y_d + c e_x`` at weight ``Q_yy`` (on a
  diagonal y lags with x instead of leaving the path) and the x rows weigh the Schur
  complement ``w_t / Q_yy``.

Near a stop an along-path error of either sign leaves the path (past the corner, or
behind the next move's start): the along-path weight rises to 1 as the planned speed
falls (``SLOW_MM``); at a rest both axes weigh 1, so the window's end meets the path.

A window's rows then have their own weights ``W``; the weighted least squares
``min sum_m |W^1/2 (A_m p - b_m)|^2`` is solved per window from its Gram
``sum_r w_r K_r`` (``K_r = sum_m a_mr a_mr^T``: the window operator is the same in
every window, so the blocks are summed once per chunk of ``CHUNK_ROWS`` rows, the
weights held constant over a chunk) and a Cholesky factor, cached by weight pattern
(straight stretches and rests repeat theirs).  The cost is the models' past columns
read once per window (the racking x solve's 7904 x 840 on ``hframe_ender5``: ~8 ms):
about 100x the fixed-gain solve's, so the rows are an option, not ``auto``.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from ..core.cache import shared
from ..core.lti import LtiFbsStream
from .xsolve import FixedLeverXStream, _WindowStack

#: the weight of the along-path (tangent) error relative to the perpendicular one
TANGENT_WEIGHT = 0.002
#: rows over which a window's weights are held constant (one Gram block per chunk)
CHUNK_ROWS = 4
#: the metric of the bounded solve's correction: "weighted" (the window's own rows) or "uniform"
BOUNDED_METRIC = "weighted"
#: distinct weight patterns kept (their Cholesky factors)
CACHE_SIZE = 512


#: speed (mm per sample) below which the along-path weight rises back to 1 (near a stop an along-path
#: error of either sign leaves the path: past the corner, or behind the next move's start)
SLOW_MM = 0.03


def _tangent(dx, dy, tangent_weight: float, slow_mm: float):
    """The unit tangent ``(t_x, t_y)`` of the per-sample motion (0 at rest) and the along-path weight
    ``w_t' = w_t + (1 - w_t) exp(-(v / slow_mm)^2)`` (``v`` the speed in mm per sample)."""
    dx, dy = np.asarray(dx, float), np.asarray(dy, float)
    sp = np.hypot(dx, dy)
    moving = sp > 0.0
    tx = np.where(moving, dx / np.where(moving, sp, 1.0), 0.0)
    ty = np.where(moving, dy / np.where(moving, sp, 1.0), 0.0)
    wt = float(tangent_weight)
    if slow_mm > 0.0:
        wt = wt + (1.0 - wt) * np.exp(-(sp / slow_mm) ** 2)
    return tx, ty, wt


def motion_weights(dx: np.ndarray, dy: np.ndarray, tangent_weight: float = TANGENT_WEIGHT,
                   slow_mm: float = SLOW_MM) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis row weights ``(w_x, w_y)`` from the path's per-sample motion ``(dx, dy)`` (mm per sample).

    ``w_axis = n_axis^2 + w_t' t_axis^2 = 1 - (1 - w_t') t_axis^2`` with ``t`` the unit tangent of the
    motion and ``w_t' = w_t + (1 - w_t) exp(-(v / slow_mm)^2)`` (``v`` the speed): 1 on both axes at rest."""
    tx, ty, wt = _tangent(dx, dy, tangent_weight, slow_mm)
    k = 1.0 - wt
    return 1.0 - k * tx * tx, 1.0 - k * ty * ty


def contour_rows(dx: np.ndarray, dy: np.ndarray, tangent_weight: float = TANGENT_WEIGHT,
                 slow_mm: float = SLOW_MM) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row weights of the decoupled solves for the contour form ``e^T Q e``, ``Q = n n^T + w_t' t t^T``.

    The y solve runs after x, knowing the x command: for a given x error ``e_x`` the best y error is
    ``-Q_xy / Q_yy e_x`` at weight ``Q_yy`` (so ``e^T Q e = Q_yy (e_y + Q_xy / Q_yy e_x)^2 + det Q / Q_yy e_x^2``);
    the x solve then sees its error at the Schur complement ``det Q / Q_yy = w_t' / Q_yy``.  Returns
    ``(w_x, w_y, c)``: ``w_x = w_t' / Q_yy``, ``w_y = Q_yy`` and ``c = -Q_xy / Q_yy`` (the y target moves by
    ``c e_x``: on a diagonal, y lags with x instead of leaving the path).  ``w_t'`` as :func:`motion_weights`."""
    tx, ty, wt = _tangent(dx, dy, tangent_weight, slow_mm)
    wt = np.broadcast_to(wt, tx.shape)
    qyy = 1.0 - (1.0 - wt) * ty * ty  # n_y^2 + w_t t_y^2
    qxy = (wt - 1.0) * tx * ty  # n_x n_y + w_t t_x t_y, n = (-t_y, t_x)
    return wt / qyy, qyy, -qxy / qyy


class WeightedWindowLS:
    """The stacked window least squares of a model set with per-row weights.

    ``min_p sum_m |W^1/2 (A_m p - (w_m t - P_m p_P))|^2`` over the models ``m`` (``A_m``, ``P_m``
    already scaled by the model weight ``w_m``: the rows of :func:`~..core.lti.model_qr`'s
    stack), ``t`` the window's target rows, ``W`` the row weights (the same for every model).

    Parameters
    ----------
    model_rows : ndarray (M R, n)
        The models' current columns stacked (model-major).
    past_rows : ndarray (M R, n_p)
    model_weights : sequence of float (M,)
    parts : int
        Row groups of a model's ``R`` rows with their own weight signal (2 for the racking x
        solve: x rows then y rows; 1 for one axis).
    chunk : int
        Rows per chunk (weights held constant over it).
    """

    def __init__(self, model_rows: np.ndarray, past_rows: np.ndarray, model_weights, parts: int = 1,
                 chunk: int = CHUNK_ROWS):
        w = np.asarray(model_weights, float)
        m = w.size
        r_all, n = model_rows.shape
        self.rows = r = r_all // m
        self.parts = parts
        self.per_part = r // parts
        a = model_rows.reshape(m, r, n)
        self.abar = np.tensordot(w, a, axes=(0, 0))  # sum_m w_m A_m: acts on W t
        self.a, self.p = model_rows, past_rows
        self.m, self.n = m, n
        edges = []
        for k in range(parts):
            base = k * self.per_part
            edges += [(base + i, base + min(i + chunk, self.per_part)) for i in range(0, self.per_part, chunk)]
        self.edges = edges
        self.chunk_of_row = np.empty(r, np.int64)
        for c, (i0, i1) in enumerate(edges):
            self.chunk_of_row[i0:i1] = c
        self.blocks = np.empty((len(edges), n, n))
        for c, (i0, i1) in enumerate(edges):
            s = a[:, i0:i1].reshape(-1, n)
            self.blocks[c] = s.T @ s
        self._flat = self.blocks.reshape(len(edges), n * n)
        scale = float(np.trace(self.blocks.sum(axis=0))) / n
        self._ridge = 1e-12 * scale
        self._cache: dict = {}

    def chunk_weights(self, row_weights: np.ndarray) -> np.ndarray:
        """The weight of each chunk: the mean of its rows' (a pattern, rounded for the cache)."""
        cw = np.add.reduceat(row_weights, [e[0] for e in self.edges]) / np.array([e[1] - e[0] for e in self.edges])
        return np.round(cw, 3)

    def factor(self, cw: np.ndarray):
        """The Cholesky factor (upper) of the Gram at chunk weights ``cw`` (cached by pattern)."""
        key = cw.tobytes()
        f = self._cache.get(key)
        if f is None:
            g = (cw @ self._flat).reshape(self.n, self.n)
            g[np.diag_indices(self.n)] += self._ridge
            f = scipy.linalg.cholesky(g, lower=False, check_finite=False)
            if len(self._cache) >= CACHE_SIZE:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = f
        return f

    def solve(self, row_weights: np.ndarray, target: np.ndarray, past: np.ndarray, whiten: bool = False):
        """The window's weighted least-squares solution ``p`` (n,) (and ``U^-1``, ``G = U^T U``, if ``whiten``:
        ``p + U^-1 z`` costs ``|z|^2`` more, as :func:`~..core.effort.bounded_solve` needs it).

        ``row_weights`` (R,): per-row weights (averaged per chunk); ``target`` (R,); ``past`` (n_p,):
        the past coefficients in the past columns' order."""
        cw = self.chunk_weights(row_weights)
        rw = cw[self.chunk_of_row]
        u = self.factor(cw)
        rhs = self.abar.T @ (rw * target)
        if past.size:
            pe = (self.p @ past).reshape(self.m, self.rows) * rw
            rhs -= self.a.T @ pe.ravel()
        p = scipy.linalg.cho_solve((u, False), rhs, check_finite=False)
        if not whiten:
            return p
        return p, scipy.linalg.solve_triangular(u, np.eye(self.n), lower=False, check_finite=False)


class _NoFir:
    """A window solver seen without its unrolled recursion (the weighted streams solve window by window)."""

    recursion_fir = None
    recursion_stack = None

    def __init__(self, solver):
        self._solver = solver

    def __getattr__(self, name):
        return getattr(self._solver, name)


def loop_solver(solver) -> _NoFir:
    """``solver`` for a weighted stream (its effort ladder's first rung must be this object)."""
    return solver if isinstance(solver, _NoFir) else _NoFir(solver)


class _WeightedMixin:
    """Window-by-window weighted solves over an :class:`~..core.lti.LtiFbsStream`'s buffers.

    A subclass sets ``_wls`` (:class:`WeightedWindowLS`) and implements :meth:`_window_rows`
    (targets and row weights of window ``j``) and :meth:`_past_vector`.  Rung 0 and the bounded
    solve (rung 1) are the weighted ones; higher rungs are the ladder's fixed solvers."""

    def _weighted(self, j: int, whiten: bool = False):
        target, weights = self._window_rows(j)
        return self._wls.solve(weights, target, self._past_vector(j), whiten=whiten)

    def _commit_free(self, j: int) -> None:
        p = self._weighted(j)
        self._store(j, p[self._committed][None])

    def _loop_step(self, u, j: int) -> None:
        self._commit_free(j)

    def _solve(self, n_win: int) -> None:
        if self.effort is None:
            super()._solve(n_win)
            return
        # one window at a time: a batch solved before its check would be solved again from its first
        # window that breaks the bound (each weighted window costs a solve of its own)
        for _ in range(n_win):
            self._solve_bounded(1)

    def _rung(self, j: int, k: int) -> None:
        if k == 0:
            self._commit_free(j)
            return
        super()._rung(j, k)

    def _constrained(self, j: int) -> None:
        from ..core.effort import bounded_solve  # noqa: PLC0415

        bp, e_c, e_p, _, n_back, n_s = self._rate_parts()
        if BOUNDED_METRIC == "uniform":
            p0, white = self._weighted(j), bp.whiten
        else:
            p0, white = self._weighted(j, whiten=True)
        f0 = e_c @ p0[:bp.n_cur] + e_p @ self._coef_seq(j - n_back, j, 0)
        lo, hi = self._rate_limits(j * self._L - 1, n_s)
        z, _ = bounded_solve(e_c @ white[:bp.n_cur], f0, lo, hi)
        self._store(j, (p0[bp.committed] + white[bp.committed] @ z)[None])


class WeightedAxisStream(_WeightedMixin, LtiFbsStream):
    """One axis's robust window solve (Eq. B.3 over the model set) with per-row weights.

    Input rows: ``(target, w)`` or, with an effort ladder, ``(target, planned, w)``."""

    def __init__(self, solver, effort=None):
        solver = loop_solver(solver)
        super().__init__(solver, columns=2 if effort is None else 3, effort=effort)
        mats, w = solver._all_mats, solver.weights
        a = np.vstack([wi * m.current for wi, m in zip(w, mats)])
        pm = np.vstack([wi * m.past for wi, m in zip(w, mats)])
        self._wls = WeightedWindowLS(a, pm, w, parts=1, chunk=CHUNK_ROWS)
        self._committed = np.arange(self._nup)

    @property
    def _plan_column(self) -> int:
        return 1 if self.columns == 3 else 0

    def _window_rows(self, j: int):
        i = j * self._L + self.row0 - self._x0
        rows = self._x[i:i + self._LC]
        return rows[:, 0], rows[:, -1]

    def _past_vector(self, j: int) -> np.ndarray:
        n_p = self.solver.n_past
        return self._coef_seq(j - n_p, j, 0)[::-1]


class WeightedXStream(_WeightedMixin, FixedLeverXStream):
    """The racking x solve (Eq. C.3 at the design lever over the model set) with per-row weights.

    Input rows ``(x, y, w_x, w_y)``: the x rows weighted by ``w_x``, the shadow y rows by ``w_y``."""

    def __init__(self, solver, effort=None):
        solver = loop_solver(solver)
        LtiFbsStream.__init__(self, solver, width=2, columns=4, effort=effort)
        rows, pasts, _ = shared(_WindowStack, *solver._stack_args).stacked()
        self._wls = WeightedWindowLS(rows, pasts, solver._weights, parts=2, chunk=CHUNK_ROWS)
        s = solver.settings
        self._committed = np.r_[0:s.update, s.coefficients:s.coefficients + s.update]

    def _window_rows(self, j: int):
        i = j * self._L + self.row0 - self._x0
        rows = self._x[i:i + self._LC]
        return np.concatenate([rows[:, 0], rows[:, 1]]), np.concatenate([rows[:, 2], rows[:, 3]])

    def _past_vector(self, j: int) -> np.ndarray:
        n_p = self.solver.n_past
        return np.concatenate([self._coef_seq(j - n_p, j, 0)[::-1], self._coef_seq(j - n_p, j, 1)[::-1]])


class HeldBeltBound:
    """An H-frame x axis's belt bound (:class:`~..core.effort.BeltBound`) that holds at every shift of the other
    axis's log within ``±width`` samples (the intersection of the shifted intervals).

    The y stream's bound widens to y's own planned peak within ``PLAN_WINDOW`` samples (a plan's acceleration
    step lands within a sample); an x command bounded against the planned y of its own sample only can then
    leave y no room where y's plan steps (a corner where x stops as y starts: a belt at 1.1x its limit)."""

    def __init__(self, bound, width: int):
        self._bound, self._width = bound, int(width)

    def __getattr__(self, name):
        return getattr(self._bound, name)

    def __call__(self, i0: int, i1: int):
        w = self._width
        parts = [self._bound(i0 + k, i1 + k) for k in range(-w, w + 1)]
        a_lo = np.max([p[0] for p in parts], axis=0)
        a_hi = np.min([p[1] for p in parts], axis=0)
        v_lo = np.max([p[2] for p in parts], axis=0)
        v_hi = np.min([p[3] for p in parts], axis=0)
        return (np.minimum(a_lo, 0.0), np.maximum(a_hi, 0.0), np.minimum(v_lo, 0.0), np.maximum(v_hi, 0.0))
