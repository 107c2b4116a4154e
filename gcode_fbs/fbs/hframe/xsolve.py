"""The x command of the decoupled racking FBS, solved with the racking it causes in view.

The thesis's decoupled controller (Eq. 2.16 / B.3 for x, then Eq. 2.23 / C.4 for
y) fits the x command to ``x_d`` alone.  Its racking ``D_xd N~_xθ p_x`` must
then be cancelled by the y axis, whose filtered basis ``N~_yy`` cannot represent
all of it: what lies outside that span (mostly the ringing of the racking mode,
113.8 Hz on ``hframe_ender5``, a few knots per period) stays as y error.  The
coupled solve (Eq. 2.22 / C.3) avoids exciting that part, at a small cost in x.

Here the x coefficients are those of the coupled window solve of Eq. (C.3) with
``D_xd`` frozen at one design lever arm ``d0`` (``D_xd = d0 I``).  With the
lever fixed the stacked matrix is LTI, so its pseudo-inverse is computed once,
exactly as for Eq. (B.3), and the window recursion is unrolled into an FIR over
windows (no per-window factorisation).  The y coefficients of that solve are
internal (a shadow of y that carries the recursion); the y command itself is
still solved by Eq. (C.4) from the committed x command with the true,
position-dependent lever (:class:`~gcode_fbs.fbs.hframe.racking.DecoupledRackingStream`).
``d0 = 0`` gives Eq. (B.3) exactly.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from ...safety import check_window_gain
from ..core.bspline import uniform_kernel
from ..core.cache import shared
from ..core.filtered import TruncatedImpulse, filtered_kernel
from ..core.lti import (
    BoundedParts,
    LtiFbsStream,
    effort_matrices,
    model_qr,
    past_count,
    recursion_fir,
    stacked_pinv,
    whitened_pinv,
    window_matrices,
)
from ..core.settings import WindowSettings


class FixedLeverXSolver:
    """Window update of Eq. (C.3) with ``D_xd = d0 I``: ``[p_x; p_y]_up = K [x_C; y_C] - M [p_x; p_y]_past``.

    Parameters
    ----------
    x_imp, theta_imp, y_imp : TruncatedImpulse
        ``Gxx``, ``Gxθ`` and ``Gyy``.
    settings : WindowSettings
    lever_mm : float
        ``d0``, the design lever arm ``x - pivot`` (mm).
    rcond : float
        Relative singular-value cut-off of the pseudo-inverse.
    """

    def __init__(self, x_imp, theta_imp, y_imp, settings: WindowSettings, lever_mm: float, rcond: float = 1e-10,
                 *, weights=None, effort_weight: float = 0.0):
        self.settings = s = settings
        self.lever_mm = float(lever_mm)
        # one model, or the models of a robust solve: lists of (x, theta, y) impulses stacked (first: nominal)
        xs, ts, ys = ([i] if isinstance(i, TruncatedImpulse) else list(i) for i in (x_imp, theta_imp, y_imp))
        if not len(xs) == len(ts) == len(ys):
            raise ValueError("x, racking and y need one impulse response per model")
        w = np.ones(len(xs)) if weights is None else np.asarray(weights, float)
        L, LC, nC, nup = s.knot_spacing, s.window_points, s.coefficients, s.update
        kern = uniform_kernel(s.degree, L)
        # the stacked window matrices (and their QR) depend on the models alone: the rungs of an effort
        # ladder share them (built once per model set; kept only once a rung is needed: tens of MB)
        args = (xs, ts, ys, tuple(float(v) for v in w), s, self.lever_mm)
        stack = shared(_WindowStack, *args) if effort_weight > 0.0 else _WindowStack(*args)
        self._stack_args, self._rcond, self._weights, self._bounded = args, rcond, w, None  # for bounded_parts()
        self.row0, self.n_past = stack.row0, stack.n_past
        n_p = self.n_past
        rows = np.r_[0:nup, nC:nC + nup]  # the committed x and (shadow) y coefficients
        single = len(xs) == 1 and w[0] == 1.0 and effort_weight == 0.0
        if single:
            u, sv, vt = scipy.linalg.svd(stack.blocks[0], full_matrices=False)
            keep = sv > rcond * sv[0]
            self.gain = (vt[keep][:, rows].T / sv[keep]) @ u[:, keep].T  # K, (2 n_up, 2 L_C)
            m_full = self.gain @ stack.pasts[0]
        else:
            extra = None
            if effort_weight > 0.0:
                ac, ap, d2 = effort_matrices(kern, s, self.row0, n_p)
                sq = np.sqrt(effort_weight)  # on the x command only (the shadow y is internal)
                extra = sq * np.hstack([ac, np.zeros_like(ac)])
            model_rows, past_rows, qr = stack.stacked()
            k_m, k_e = stacked_pinv(model_rows, extra, rcond, qr)
            k_m, k_e = k_m[rows], k_e[rows]
            r2 = 2 * LC  # each model's rows target [x_C; y_C] itself (weight w_i)
            self.gain = sum(wi * k_m[:, i * r2:(i + 1) * r2] for i, wi in enumerate(w))
            m_full = k_m @ past_rows
            if effort_weight > 0.0:
                self.gain = self.gain + np.hstack([k_e @ (sq * d2), np.zeros((rows.size, LC))])
                m_full = m_full + k_e @ (sq * np.hstack([ap, np.zeros_like(ap)]))
        check_window_gain(self.gain, what="FBS racking x window (Eq. C.3, fixed lever)")
        # past gains ordered oldest first, as the coefficient arrays are stored
        self.past_gain_x = m_full[:, :n_p][:, ::-1].copy()
        self.past_gain_y = m_full[:, n_p:][:, ::-1].copy()
        self.recursion_fir = self._recursion_fir()
        # [R_(K-1)^T; ...; R_0^T] of the x rows, applied to [u_(w-K+1), ..., u_w] in one product
        self.recursion_stack = (None if self.recursion_fir is None else
                                np.concatenate([r[:nup].T for r in self.recursion_fir[::-1]], axis=0).copy())

    def bounded_parts(self) -> BoundedParts:
        """The whole window's solve of Eq. (C.3) at the fixed lever (x and shadow y coefficients) and its
        Gram inverse, for the bounded solve (:meth:`~..core.lti.LtiWindowSolver.bounded_parts`)."""
        if self._bounded is None:
            s = self.settings
            nC, nup, n_p, r2 = s.coefficients, s.update, self.n_past, 2 * s.window_points
            model_rows, past_rows, qr = shared(_WindowStack, *self._stack_args).stacked()
            pinv, white = whitened_pinv(model_rows, self._rcond, qr)  # (2 n_C, rows), (2 n_C, r)
            gain = sum(wi * pinv[:, i * r2:(i + 1) * r2] for i, wi in enumerate(self._weights))
            m_full = pinv @ past_rows
            self._bounded = BoundedParts(gain=gain, n_past=n_p, whiten=white,
                                         committed=np.r_[0:nup, nC:nC + nup], n_cur=nC,
                                         past_gain_x=m_full[:, :n_p][:, ::-1].copy(),
                                         past_gain_y=m_full[:, n_p:][:, ::-1].copy())
        return self._bounded

    def _step(self, u: np.ndarray, hx: np.ndarray, hy: np.ndarray) -> np.ndarray:
        return u - self.past_gain_x @ hx - self.past_gain_y @ hy

    def _recursion_fir(self) -> np.ndarray | None:
        """Blocks ``R_k`` (2 n_up x 2 n_up) of ``p_w = sum_k R_k u_(w-k)`` (:func:`~..core.lti.recursion_fir`)."""
        return recursion_fir(self._step, self.settings.update, self.n_past, 2)

    def recursion_radius(self) -> float:
        """Spectral radius of the window-to-window recursion of both axes' coefficients."""
        cached = getattr(self, "_radius", None)
        if cached is None:
            cached = self._radius = self._recursion_radius()
        return cached

    def _transition(self) -> tuple[np.ndarray, np.ndarray, int]:
        """The window-to-window map ``T`` of the state (the last ``size`` x coefficients then the last ``size``
        y coefficients, oldest first), the rows of ``T`` that are not a shift, and ``size``."""
        nup, n_p = self.settings.update, self.n_past
        size = max(n_p, nup)
        t = np.zeros((2 * size, 2 * size))
        for ax in (0, 1):
            o = ax * size
            t[o:o + size - nup, o + nup:o + size] = np.eye(size - nup)
            rows = slice(o + size - nup, o + size)
            g = slice(ax * nup, (ax + 1) * nup)
            t[rows, size - n_p:size] = -self.past_gain_x[g]
            t[rows, 2 * size - n_p:2 * size] = -self.past_gain_y[g]
        new = np.r_[size - nup:size, 2 * size - nup:2 * size]
        return t, new, size

    def _recursion_radius(self) -> float:
        if self.n_past == 0:
            return 0.0
        return float(np.abs(np.linalg.eigvals(self._transition()[0])).max())

    def recursion_below(self, limit: float, max_windows: int = 64) -> bool:
        """Whether :meth:`recursion_radius` is below ``limit``, the eigenvalues of ``T`` only if needed.

        ``rho(T) <= ||T^k||^(1/k)`` for every ``k`` (Gelfand's formula; the Frobenius norm bounds the
        spectral one): ``T^k`` by ``k`` windows of the recursion (``T`` is a shift but for its ``2 n_up``
        new rows), tested every 8 windows, usually settles it (``hframe_ender5``: radius 0.30, the bound
        0.74 at ``k = 16``, in ~0.1 s where the eigenvalues of the 840 x 840 ``T`` take ~0.8 s)."""
        cached = getattr(self, "_radius", None)
        if cached is not None or self.n_past == 0:
            return self.recursion_radius() < limit
        t, new, size = self._transition()
        nup = self.settings.update
        keep = np.r_[0:size - nup, size:2 * size - nup]  # the shifted rows, from rows nup later
        dense = t[new]
        x = np.eye(2 * size)
        for k in range(1, max_windows + 1):
            nxt = np.empty_like(x)
            nxt[keep] = x[keep + nup]
            nxt[new] = dense @ x
            x = nxt
            if k % 8 == 0 and np.linalg.norm(x) < limit ** k:
                return True
        return self.recursion_radius() < limit


class _WindowStack:
    """The window matrices of Eq. (C.3) at the fixed lever of every model, stacked (read-only, shared)."""

    def __init__(self, xs, ts, ys, w, s: WindowSettings, d0: float):
        L, LC, nC = s.knot_spacing, s.window_points, s.coefficients
        kern = uniform_kernel(s.degree, L)
        fks = [[filtered_kernel(kern, i) for i in trio] for trio in zip(xs, ts, ys)]
        self.row0 = row0 = 1 + min(i.delay for i in list(xs) + list(ts) + list(ys))
        self.n_past = n_p = max(past_count(f.size, row0, L) for trio in fks for f in trio)
        zc, zp = np.zeros((LC, nC)), np.zeros((LC, n_p))
        blocks, pasts = [], []  # each model's current and past columns (column q: J - 1 - q)
        for wi, trio in zip(w, fks):
            mx, mt, my = (window_matrices(f, s, row0, n_p) for f in trio)
            blocks.append(wi * np.block([[mx.current, zc], [d0 * mt.current, my.current]]))  # Eq. (C.3), D_xd = d0 I
            pasts.append(wi * np.block([[mx.past, zp], [d0 * mt.past, my.past]]))  # N_PC
        self.blocks, self.pasts = (blocks, pasts) if len(blocks) == 1 else (None, None)
        self._stacked = None
        if len(blocks) > 1:  # kept stacked only (a robust set's stack is tens of MB)
            rows = np.vstack(blocks)
            del blocks
            self._stacked = (rows, np.vstack(pasts), model_qr(rows))

    def stacked(self) -> tuple[np.ndarray, np.ndarray, tuple | None]:
        """The models' rows stacked, current and past, and :func:`~..core.lti.model_qr` of the current ones."""
        if self._stacked is None:
            rows = np.vstack(self.blocks)
            self._stacked = (rows, np.vstack(self.pasts), model_qr(rows))
        return self._stacked


class FixedLeverXStream(LtiFbsStream):
    """Streaming x command of :class:`FixedLeverXSolver` (deviations from the starting rest).

    ``push(rows)`` takes desired ``(x, y)`` rows and returns the x command samples
    that are final; ``finish()`` holds the last row past the end and returns the
    rest (total output length = total input length).  The coefficient buffer holds
    two sequences: x, and the shadow y that carries the recursion of Eq. (C.3)
    (read only when the recursion is not unrolled, or by the effort ladder, which
    stores both).
    """

    parts = 2

    def __init__(self, solver: FixedLeverXSolver, effort=None):
        super().__init__(solver, width=2, columns=2, effort=effort)

    def _window_inputs(self, starts: np.ndarray, solver=None) -> np.ndarray:
        LC = self._LC
        k = (self.solver if solver is None else solver).gain
        if starts.size == 1:  # one window (the effort ladder): plain slices
            i = int(starts[0]) - self._x0
            vx, vy = self._x[i:i + LC, 0][None], self._x[i:i + LC, 1][None]
        else:
            vx = np.lib.stride_tricks.sliding_window_view(self._x[:, 0], LC)[starts - self._x0]
            vy = np.lib.stride_tricks.sliding_window_view(self._x[:, 1], LC)[starts - self._x0]
        return vx @ k[:, :LC].T + vy @ k[:, LC:].T  # K [x_C; y_C] of every window, (n_win, 2 n_up)

    def _past_effect(self, solver, j: int) -> np.ndarray:
        n_p = solver.n_past
        return solver.past_gain_x @ self._coef_seq(j - n_p, j, 0) + solver.past_gain_y @ self._coef_seq(j - n_p, j, 1)

    def _store(self, j0: int, pw: np.ndarray) -> None:
        nup = self._nup
        self._set_coef(j0, pw[:, :nup].ravel(), 0)
        self._set_coef(j0, pw[:, nup:].ravel(), 1)
