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
from ..core.filtered import TruncatedImpulse, filtered_kernel
from ..core.lti import LtiFbsStream, past_count, recursion_fir, window_matrices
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

    def __init__(self, x_imp: TruncatedImpulse, theta_imp: TruncatedImpulse, y_imp: TruncatedImpulse,
                 settings: WindowSettings, lever_mm: float, rcond: float = 1e-10):
        self.settings = s = settings
        self.lever_mm = float(lever_mm)
        L, LC, nC, nup = s.knot_spacing, s.window_points, s.coefficients, s.update
        kern = uniform_kernel(s.degree, L)
        fx, ft, fy = (filtered_kernel(kern, i) for i in (x_imp, theta_imp, y_imp))
        self.row0 = 1 + min(x_imp.delay, theta_imp.delay, y_imp.delay)
        self.n_past = n_p = max(past_count(f.size, self.row0, L) for f in (fx, ft, fy))
        mx, mt, my = (window_matrices(f, s, self.row0, n_p) for f in (fx, ft, fy))
        d0 = self.lever_mm
        zc, zp = np.zeros((LC, nC)), np.zeros((LC, n_p))
        a = np.block([[mx.current, zc], [d0 * mt.current, my.current]])  # Eq. (C.3), D_xd = d0 I
        u, sv, vt = scipy.linalg.svd(a, full_matrices=False)
        keep = sv > rcond * sv[0]
        rows = np.r_[0:nup, nC:nC + nup]  # the committed x and (shadow) y coefficients
        self.gain = (vt[keep][:, rows].T / sv[keep]) @ u[:, keep].T  # K, (2 n_up, 2 L_C)
        check_window_gain(self.gain, what="FBS racking x window (Eq. C.3, fixed lever)")
        past = np.block([[mx.past, zp], [d0 * mt.past, my.past]])  # N_PC of both axes, column q: J - 1 - q
        m_full = self.gain @ past
        # past gains ordered oldest first, as the coefficient arrays are stored
        self.past_gain_x = m_full[:, :n_p][:, ::-1].copy()
        self.past_gain_y = m_full[:, n_p:][:, ::-1].copy()
        self.recursion_fir = self._recursion_fir()
        # [R_(K-1)^T; ...; R_0^T] of the x rows, applied to [u_(w-K+1), ..., u_w] in one product
        self.recursion_stack = (None if self.recursion_fir is None else
                                np.concatenate([r[:nup].T for r in self.recursion_fir[::-1]], axis=0).copy())

    def _step(self, u: np.ndarray, hx: np.ndarray, hy: np.ndarray) -> np.ndarray:
        return u - self.past_gain_x @ hx - self.past_gain_y @ hy

    def _recursion_fir(self) -> np.ndarray | None:
        """Blocks ``R_k`` (2 n_up x 2 n_up) of ``p_w = sum_k R_k u_(w-k)`` (:func:`~..core.lti.recursion_fir`)."""
        return recursion_fir(self._step, self.settings.update, self.n_past, 2)

    def recursion_radius(self) -> float:
        """Spectral radius of the window-to-window recursion of both axes' coefficients."""
        nup, n_p = self.settings.update, self.n_past
        if n_p == 0:
            return 0.0
        size = max(n_p, nup)
        # state: the last `size` x coefficients then the last `size` y coefficients, oldest first
        t = np.zeros((2 * size, 2 * size))
        for ax in (0, 1):
            o = ax * size
            t[o:o + size - nup, o + nup:o + size] = np.eye(size - nup)
            rows = slice(o + size - nup, o + size)
            g = slice(ax * nup, (ax + 1) * nup)
            t[rows, size - n_p:size] = -self.past_gain_x[g]
            t[rows, 2 * size - n_p:2 * size] = -self.past_gain_y[g]
        return float(np.abs(np.linalg.eigvals(t)).max())


class FixedLeverXStream(LtiFbsStream):
    """Streaming x command of :class:`FixedLeverXSolver` (deviations from the starting rest).

    ``push(rows)`` takes desired ``(x, y)`` rows and returns the x command samples
    that are final; ``finish()`` holds the last row past the end and returns the
    rest (total output length = total input length).  The coefficient buffer holds
    two sequences: x, and the shadow y that carries the recursion of Eq. (C.3)
    (read only when the recursion is not unrolled).
    """

    def __init__(self, solver: FixedLeverXSolver):
        super().__init__(solver, width=2, columns=2)

    def _window_inputs(self, starts: np.ndarray) -> np.ndarray:
        LC, k = self._LC, self.solver.gain
        vx = np.lib.stride_tricks.sliding_window_view(self._x[:, 0], LC)[starts - self._x0]
        vy = np.lib.stride_tricks.sliding_window_view(self._x[:, 1], LC)[starts - self._x0]
        return vx @ k[:, :LC].T + vy @ k[:, LC:].T  # K [x_C; y_C] of every window, (n_win, 2 n_up)

    def _loop_step(self, u: np.ndarray, j: int) -> None:
        # the recursion of Eq. (C.3) through both axes' past coefficients
        n_p, nup = self.solver.n_past, self._nup
        p = self.solver._step(u, self._coef_seq(j - n_p, j, 0), self._coef_seq(j - n_p, j, 1))
        self._set_coef(j, p[:nup], 0)
        self._set_coef(j, p[nup:], 1)
