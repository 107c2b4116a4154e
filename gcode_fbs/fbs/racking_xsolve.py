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
position-dependent lever (:class:`~gcode_fbs.fbs.racking.DecoupledRackingStream`).
``d0 = 0`` gives Eq. (B.3) exactly.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from ..safety import check_window_gain
from .bspline import evaluate_uniform, phase_matrix, uniform_kernel
from .filtered import TruncatedImpulse, filtered_kernel
from .windowed import WindowSettings, past_count, window_matrices

#: largest accepted spectral radius of the window recursion (as for the LTI solvers)
STABLE_RADIUS = 0.9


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

    def _recursion_fir(self, max_windows: int = 64, eps: float = 1e-13) -> np.ndarray | None:
        """Blocks ``R_k`` (2 n_up x 2 n_up) of ``p_w = sum_k R_k u_(w-k)``; None if not decayed in ``max_windows``."""
        nup, n_p = self.settings.update, self.n_past
        two = 2 * nup
        hx = np.zeros((n_p, two))  # responses of the last n_P x coefficients to unit u_0, oldest first
        hy = np.zeros((n_p, two))
        blocks = []
        for k in range(max_windows):
            blk = self._step(np.eye(two) if k == 0 else np.zeros((two, two)), hx, hy)
            blocks.append(blk)
            if n_p == 0:
                return np.array(blocks)
            hx = np.concatenate([hx, blk[:nup]])[-n_p:]
            hy = np.concatenate([hy, blk[nup:]])[-n_p:]
            if k > 0 and np.abs(blk).max() < eps and max(np.abs(hx).max(), np.abs(hy).max()) < eps:
                return np.array(blocks[:-1])
        return None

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


class FixedLeverXStream:
    """Streaming x command of :class:`FixedLeverXSolver` (deviations from the starting rest).

    ``push(x_dev, y_dev)`` returns the x command samples that are final;
    ``finish()`` holds the last desired values past the end and returns the rest
    (total output length = total input length), like ``LtiFbsStream``.
    """

    def __init__(self, solver: FixedLeverXSolver):
        self.solver = solver
        s = solver.settings
        self._m, self._L, self._LC, self._nup = s.degree, s.knot_spacing, s.window_points, s.update
        self._phase = phase_matrix(self._m, self._L)
        self._pad = max(solver.n_past, self._m)
        self._px = np.zeros(self._pad + 1024)  # _px[j + pad - _poff] is x coefficient j
        self._py = np.zeros(self._pad + 1024)  # shadow y coefficients (loop recursion only)
        self._poff = 0
        self._J = 0
        self._xy = np.zeros((0, 2))  # desired x, y from absolute index _x0
        self._x0 = 0
        self._n_in = 0
        self._n_out = 0
        self._finished = False
        fir = solver.recursion_fir
        self._u_hist = np.zeros((0 if fir is None else fir.shape[0] - 1, 2 * self._nup))

    @property
    def latency(self) -> int:
        return self.solver.row0 + self._LC + self._nup * self._L

    def _grow(self, n: int) -> None:
        need = self._J + self._pad - self._poff + n + self._m + 1
        if need > self._px.size:
            extra = np.zeros(max(need - self._px.size, self._px.size))
            self._px = np.concatenate([self._px, extra])
            self._py = np.concatenate([self._py, extra])

    def _solve_available(self) -> None:
        L, LC, nup, r0 = self._L, self._LC, self._nup, self.solver.row0
        j_max = (self._n_in - r0 - LC) // L
        if j_max < self._J:
            return
        n_win = (j_max - self._J) // nup + 1
        self._grow(n_win * nup)
        starts = (self._J + np.arange(n_win) * nup) * L + r0 - self._x0
        k = self.solver.gain
        vx = np.lib.stride_tricks.sliding_window_view(self._xy[:, 0], LC)[starts]
        vy = np.lib.stride_tricks.sliding_window_view(self._xy[:, 1], LC)[starts]
        bu = vx @ k[:, :LC].T + vy @ k[:, LC:].T  # K [x_C; y_C] of every window, (n_win, 2 n_up)
        j = self._J + self._pad - self._poff
        if self.solver.recursion_fir is not None:
            k_len = self.solver.recursion_fir.shape[0]
            u = np.concatenate([self._u_hist, bu])
            stacked = np.lib.stride_tricks.sliding_window_view(u, (k_len, 2 * nup))[:, 0].reshape(n_win, -1)
            self._px[j:j + n_win * nup] = (stacked @ self.solver.recursion_stack).ravel()
            self._u_hist = u[u.shape[0] - (k_len - 1):] if k_len > 1 else u[:0]
        else:
            n_p = self.solver.n_past
            for w in range(n_win):  # the recursion of Eq. (C.3) through both axes' past coefficients
                p = self.solver._step(bu[w], self._px[j - n_p:j], self._py[j - n_p:j])
                self._px[j:j + nup], self._py[j:j + nup] = p[:nup], p[nup:]
                j += nup
        self._J += n_win * nup

    def _emit(self, limit: int) -> np.ndarray:
        L, m = self._L, self._m
        q0 = self._n_out // L
        base = q0 - m + self._pad - self._poff
        out = evaluate_uniform(self._px[base:], m, L, 0, self._J - q0, self._phase)[self._n_out - q0 * L:]
        out = out[: max(0, limit - self._n_out)]
        self._n_out += out.size
        keep_from = self._J * L + self.solver.row0 - self._x0
        if keep_from > 4096:
            self._xy = self._xy[keep_from:]
            self._x0 += keep_from
        cut = min(self._J - self.solver.n_past, self._n_out // L - m) - 1 + self._pad - self._poff
        if cut > 8192:
            self._px, self._py = self._px[cut:], self._py[cut:]
            self._poff += cut
        return out

    def push(self, x_dev: np.ndarray, y_dev: np.ndarray) -> np.ndarray:
        if self._finished:
            raise RuntimeError("push after finish")
        rows = np.column_stack([np.asarray(x_dev, float).ravel(), np.asarray(y_dev, float).ravel()])
        self._xy = np.concatenate([self._xy, rows])
        self._n_in += rows.shape[0]
        self._solve_available()
        return self._emit(self._n_in)

    def finish(self) -> np.ndarray:
        if self._finished:
            return np.empty(0)
        self._finished = True
        n, L = self._n_in, self._L
        need_rows = (-(-n // L) + 1) * L + self.solver.row0 + self._LC + self._nup * L
        extra = max(0, need_rows - n)
        last = self._xy[-1] if self._xy.shape[0] else np.zeros(2)
        self._xy = np.concatenate([self._xy, np.tile(last, (extra, 1))])
        self._n_in += extra
        self._solve_available()
        return self._emit(n)
