"""Limited-preview (windowed) FBS for an LTI plant, App. B Eq. (B.2)-(B.3), and full-preview FBS, Eq. (2.16).

Window geometry (uniform knots, see :mod:`.bspline`): coefficient ``j`` belongs to
the basis function living on samples ``(j L, (j + m + 1) L)``.  The window of the
first still-free coefficient ``J`` holds the ``L_C`` rows ``J L + r0 .. J L + r0 + L_C - 1``
(``r0`` = first row the basis function ``J`` can influence through the plant),
its ``n_C`` current coefficients are ``J .. J + n_C - 1`` and the past ones
``J - 1, J - 2, ...`` enter through ``N_PC`` (Eq. B.2).  Only the first ``n_up``
current coefficients are kept; the window then advances by ``n_up L`` samples.

Because the plant is LTI and the knots uniform, every window has the same
``N_C`` and ``N_PC``; the solve of Eq. (B.3) is therefore linear and fixed,
``p_C = K (x_dC - N_PC p_P)`` with ``K`` the first ``n_up`` rows of ``pinv(N_C)``,
so a window costs two small matrix-vector products.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.linalg

from ...safety import check_window_gain
from .bspline import uniform_basis_matrix, uniform_kernel
from .filtered import TruncatedImpulse, filtered_kernel, shifted_columns
from .settings import WindowSettings
from .stream import WindowStream

#: largest accepted spectral radius of a window recursion (the LTI solvers' and the racking x solve's)
STABLE_RADIUS = 0.9


@dataclass(frozen=True, slots=True)
class WindowMatrices:
    """``N_C`` and ``N_PC`` (Eq. B.2) of one filtered kernel in the common window geometry.

    ``past[:, q]`` is the column of coefficient ``J - 1 - q``.
    """

    current: np.ndarray  # (L_C, n_C)
    past: np.ndarray  # (L_C, n_P)


def past_count(fkernel_len: int, row0: int, knot_spacing: int) -> int:
    """Number of past coefficients whose filtered basis function reaches the window's first row."""
    # coefficient J-1-q reaches row J L + r0 iff r0 + (q + 1) L < len(f)
    return max(0, -(-(fkernel_len - row0) // knot_spacing) - 1)


def window_matrices(fkernel: np.ndarray, settings: WindowSettings, row0: int, n_past: int | None = None) -> WindowMatrices:
    """Filtered B-spline matrices of the window (Eq. B.2), shared by every window of an LTI plant."""
    L = settings.knot_spacing
    rows = row0 + np.arange(settings.window_points)
    if n_past is None:
        n_past = past_count(fkernel.size, row0, L)
    cur = shifted_columns(fkernel, rows, np.arange(settings.coefficients) * L)
    past = shifted_columns(fkernel, rows, -(np.arange(n_past) + 1) * L)
    return WindowMatrices(current=cur, past=past)


def pinv_rows(a: np.ndarray, n_rows: int, rcond: float = 1e-10) -> np.ndarray:
    """First ``n_rows`` rows of the Moore-Penrose inverse of ``a`` (Eq. B.3), singular values below ``rcond * s_max`` dropped."""
    u, s, vt = scipy.linalg.svd(a, full_matrices=False)
    keep = s > rcond * s[0] if s.size else s.astype(bool)
    return (vt[keep].T[:n_rows] / s[keep]) @ u[:, keep].T


class LtiWindowSolver:
    """The fixed linear window update of an LTI plant: ``p_up = K x_C - M p_P`` (Eq. B.3).

    Parameters
    ----------
    impulse : TruncatedImpulse
        The plant's truncated impulse response.
    settings : WindowSettings
    row0 : int, optional
        First window row relative to ``J L``; default ``1 + impulse.delay``.
    rcond : float
        Relative singular-value cut-off of the pseudo-inverse.
    """

    def __init__(self, impulse: TruncatedImpulse, settings: WindowSettings, row0: int | None = None, rcond: float = 1e-10):
        self.settings = settings
        self.impulse = impulse
        self.kernel = uniform_kernel(settings.degree, settings.knot_spacing)
        self.fkernel = filtered_kernel(self.kernel, impulse)
        self.row0 = 1 + impulse.delay if row0 is None else int(row0)
        mats = window_matrices(self.fkernel, settings, self.row0)
        self.matrices = mats
        self.gain = pinv_rows(mats.current, settings.update, rcond)  # K, (n_up, L_C)
        # A plant zero near a knot frequency makes a combination of basis functions
        # nearly invisible at the output and Eq. B.3's solve amplifies it: refuse.
        check_window_gain(self.gain, what="FBS window (Eq. B.3)")
        # past coefficients ordered oldest first, so the update reads p[J - n_P : J] directly
        self.past_gain = (self.gain @ mats.past)[:, ::-1].copy()  # M, (n_up, n_P)
        self.n_past = mats.past.shape[1]
        self.recursion_fir = self._recursion_fir()
        # [R_(K-1)^T; ...; R_0^T]: applied to [u_(w-K+1), ..., u_w] in one product
        self.recursion_stack = (None if self.recursion_fir is None else
                                np.concatenate([r.T for r in self.recursion_fir[::-1]], axis=0).copy())

    def _recursion_fir(self) -> np.ndarray | None:
        """Impulse response of the window recursion ``p_w = u_w - M p_past`` (Eq. B.3); see
        :func:`recursion_fir`."""
        M = self.past_gain
        return recursion_fir(lambda u, h: u - M @ h, self.settings.update, self.n_past, 1)

    def recursion_radius(self) -> float:
        """Spectral radius of the window-to-window recursion of the coefficients.

        The committed coefficients feed the next windows through ``N_PC``
        (Eq. B.3); errors in them die out only if this is below 1.
        """
        M, n_p, nup = self.past_gain, self.n_past, self.settings.update
        if n_p == 0:
            return 0.0
        size = max(n_p, nup)
        T = np.zeros((size, size))  # state: the last `size` coefficients, oldest first
        T[: size - nup, nup:] = np.eye(size - nup)
        T[size - nup:, size - n_p:] = -M
        return float(np.abs(np.linalg.eigvals(T)).max())


def recursion_fir(step: Callable[..., np.ndarray], update: int, n_past: int, parts: int,
                  max_windows: int = 64, eps: float = 1e-13) -> np.ndarray | None:
    """Blocks ``R_k`` of ``p_w = sum_k R_k u_(w-k)``: a window recursion unrolled into an FIR.

    ``step(u, *hist)`` is one window update, ``u`` minus the past coefficients' effect;
    the committed block has ``parts`` groups of ``update`` rows (one per coefficient
    sequence: x, or x and y), each with its own history ``(n_past, width)``, oldest first.
    The recursion is stable, so its response decays geometrically; it is applied as a
    short FIR over the windows (vectorised, no Python loop) once its terms fall below
    ``eps``.  Returns None if it has not decayed within ``max_windows`` windows (the
    stream then runs the recursion window by window).
    """
    width = parts * update
    hist = [np.zeros((n_past, width)) for _ in range(parts)]  # responses to a unit u_0
    blocks = []
    for k in range(max_windows):
        blk = np.asarray(step(np.eye(width) if k == 0 else np.zeros((width, width)), *hist), dtype=float)
        blocks.append(blk)
        if n_past == 0:
            return np.array(blocks)
        hist = [np.concatenate([h, blk[i * update:(i + 1) * update]])[-n_past:] for i, h in enumerate(hist)]
        if k > 0 and np.abs(blk).max() < eps and max(np.abs(h).max() for h in hist) < eps:
            # the trailing blocks below eps too (the response is not monotone; their sum
            # times a coefficient of ~100 mm is below 1e-10 mm): a shorter FIR to apply
            n = len(blocks) - 1
            while n > 1 and np.abs(blocks[n - 1]).max() < eps:
                n -= 1
            return np.array(blocks[:n])
    return None


class LtiFbsStream(WindowStream):
    """Streaming windowed FBS of one scalar signal through one LTI plant (Eq. B.3).

    Input and output are deviations from the starting rest value; before the
    first sample the signal and all coefficients are at rest (zero).

    ``push(target)`` returns the command samples that are final; ``finish(tail)``
    solves the remaining windows with ``tail`` (default: the last value held) as
    the desired samples past the end and returns the rest, so that the total
    output length equals the total input length.  Buffers, counts and padding are
    :class:`~.stream.WindowStream`'s.

    A solver with several desired signals per sample or further (internal)
    coefficient sequences overrides :meth:`_window_inputs` and :meth:`_loop_step`
    and passes ``width`` / ``columns``.
    """

    def __init__(self, solver: LtiWindowSolver, width: int = 1, columns: int = 1):
        super().__init__(solver.settings, solver.row0, max(solver.n_past, solver.settings.degree), width, columns)
        self.solver = solver
        fir = solver.recursion_fir
        self._u_hist = np.zeros((0 if fir is None else fir.shape[0] - 1, width * self._nup))

    def _window_inputs(self, starts: np.ndarray) -> np.ndarray:
        """``u = K x_C`` of every window starting at the absolute rows ``starts``, (n_win, n_up)."""
        view = np.lib.stride_tricks.sliding_window_view(self._x[:, 0], self._LC)
        return view[starts - self._x0] @ self.solver.gain.T

    def _loop_step(self, u: np.ndarray, j: int) -> None:
        """One window of Eq. B.3 (when the recursion is not unrolled): ``p = u - M p_past``."""
        n_p = self.solver.n_past
        self._set_coef(j, u - self.solver.past_gain @ self._coef_seq(j - n_p, j, 0), 0)

    def _solve(self, n_win: int) -> None:
        L, nup = self._L, self._nup
        starts = (self._J + np.arange(n_win) * nup) * L + self.row0
        bx = self._window_inputs(starts)  # K x_C for every window at once
        fir = self.solver.recursion_fir
        if fir is not None:
            # p_w = u_w - M p_past unrolled: p_w = sum_k R_k u_(w-k) (Eq. B.3 for all windows at once)
            k_len = fir.shape[0]
            u = np.concatenate([self._u_hist, bx])
            # rows u_(w-K+1) .. u_w side by side, times [R_(K-1); ...; R_0] stacked: one matrix product
            stacked = np.lib.stride_tricks.sliding_window_view(u, (k_len, u.shape[1]))[:, 0].reshape(n_win, -1)
            pw = stacked @ self.solver.recursion_stack
            self._u_hist = u[u.shape[0] - (k_len - 1):] if k_len > 1 else u[:0]
            self._set_coef(self._J, pw.ravel(), 0)  # the stack holds sequence 0's rows only
        else:
            j = self._J
            for w in range(n_win):  # the recursion through the past coefficients (Eq. B.3)
                self._loop_step(bx[w], j)
                j += nup
        self._J += n_win * nup


def fbs_full(impulse: TruncatedImpulse | np.ndarray, target: np.ndarray, degree: int, knot_spacing: int,
             rcond: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """Full-preview FBS (Eq. 2.16) on the uniform basis, starting at rest.

    Parameters
    ----------
    impulse : TruncatedImpulse or ndarray
        Plant impulse response (truncated).
    target : ndarray, shape (E + 1,)
        Desired output, deviation from the rest value at ``t = 0``.
    degree, knot_spacing : int

    Returns
    -------
    command : ndarray, shape (E + 1,)
        ``N p*`` (the optimised command).
    coeffs : ndarray
        ``p*``, one per basis function starting inside the trajectory.
    """
    target = np.asarray(target, dtype=float)
    n = target.size
    h = impulse.h if isinstance(impulse, TruncatedImpulse) else np.asarray(impulse, dtype=float)
    N = uniform_basis_matrix(n, degree, knot_spacing)
    f = filtered_kernel(uniform_kernel(degree, knot_spacing), h)
    Nf = shifted_columns(f, np.arange(n), np.arange(N.shape[1]) * knot_spacing)  # G N, Eq. (2.12)
    p = scipy.linalg.lstsq(Nf, target, cond=rcond)[0]  # Eq. (2.16)
    return N @ p, p
