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

from ..errors import CompensationError
from .bspline import evaluate_uniform, phase_matrix, uniform_basis_matrix, uniform_kernel
from ..safety import check_window_gain
from .filtered import TruncatedImpulse, filtered_kernel, shifted_columns

#: largest accepted spectral radius of a window recursion (the LTI solvers' and the racking x solve's)
STABLE_RADIUS = 0.9


@dataclass(frozen=True, slots=True)
class WindowSettings:
    """Settings of the limited-preview solve (all integers except the tolerance).

    Attributes
    ----------
    degree : int
        B-spline degree ``m``.
    knot_spacing : int
        ``L``, samples between knots.
    window_points : int
        ``L_C``, trajectory samples per window.
    coefficients : int
        ``n_C``, coefficients solved per window.
    update : int
        ``n_up``, coefficients kept per window (``1 <= n_up <= n_C``).
    impulse_tolerance : float
        Relative threshold at which the plant's impulse response is truncated.
    """

    degree: int
    knot_spacing: int
    window_points: int
    coefficients: int
    update: int
    impulse_tolerance: float = 1e-6

    def __post_init__(self) -> None:
        for name in ("degree", "knot_spacing", "window_points", "coefficients", "update"):
            v = getattr(self, name)
            if int(v) != v or v < (0 if name == "degree" else 1):
                raise ValueError(f"FBS {name} must be a positive integer, got {v!r}")
        if self.update > self.coefficients:
            raise ValueError(f"FBS update (n_up = {self.update}) must not exceed coefficients (n_C = {self.coefficients})")
        if self.update * self.knot_spacing > self.window_points:
            raise ValueError(
                f"FBS window advance n_up * L = {self.update * self.knot_spacing} samples exceeds the window "
                f"(L_C = {self.window_points}); the window must overlap the samples it commits"
            )
        if not 0 < self.impulse_tolerance < 1:
            raise ValueError(f"FBS impulse_tolerance must be in (0, 1), got {self.impulse_tolerance!r}")

    @property
    def advance(self) -> int:
        """Samples the window moves per solve, ``n_up L``."""
        return self.update * self.knot_spacing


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


class LtiFbsStream:
    """Streaming windowed FBS of one scalar signal through one LTI plant.

    Input and output are deviations from the starting rest value; before the
    first sample the signal and all coefficients are at rest (zero).

    ``push(target)`` returns the command samples that are final; ``finish(tail)``
    solves the remaining windows with ``tail`` (default: the last value held) as
    the desired samples past the end and returns the rest, so that the total
    output length equals the total input length.

    Subclasses with several desired signals per sample (rows of ``_x``) or further
    coefficient sequences override :meth:`_window_inputs`, :meth:`_loop_step`,
    :meth:`_grow_p` and :meth:`_drop_coefficients`.
    """

    #: desired samples per row of ``_x`` (None: a 1-D signal)
    _columns: int | None = None
    #: width of one window's ``u`` (the committed rows of all coefficient sequences)
    _u_width_factor = 1

    def __init__(self, solver: LtiWindowSolver):
        self.solver = solver
        s = solver.settings
        self._m, self._L, self._LC, self._nup = s.degree, s.knot_spacing, s.window_points, s.update
        self._phase = phase_matrix(self._m, self._L)
        self._pad = max(solver.n_past, self._m)  # zero coefficients of bases before t = 0
        self._p = np.zeros(self._pad + 1024)  # _p[j + pad - _poff] is coefficient j
        self._poff = 0  # coefficients dropped from the front of _p
        self._J = 0  # next free coefficient
        self._x = np.zeros(0 if self._columns is None else (0, self._columns))  # desired, from absolute index _x0
        self._x0 = 0
        self._n_in = 0
        self._n_out = 0  # samples emitted (always a multiple of L until finish)
        self._finished = False
        fir = solver.recursion_fir
        self._u_hist = np.zeros((0 if fir is None else fir.shape[0] - 1, self._u_width_factor * self._nup))

    # -- hooks -----------------------------------------------------------------------------
    def _window_inputs(self, starts: np.ndarray) -> np.ndarray:
        """``u = K x_C`` of every window starting at the rows ``starts`` of ``_x``, (n_win, n_up)."""
        view = np.lib.stride_tricks.sliding_window_view(self._x, self._LC)
        return view[starts] @ self.solver.gain.T

    def _loop_step(self, u: np.ndarray, j: int) -> None:
        """One window of Eq. B.3 (when the recursion is not unrolled): ``p = u - M p_past``."""
        n_p = self.solver.n_past
        self._p[j:j + self._nup] = u - self.solver.past_gain @ self._p[j - n_p:j]

    def _grow_p(self, n: int) -> None:
        need = self._J + self._pad - self._poff + n + self._m + 1
        if need > self._p.size:
            self._p = np.concatenate([self._p, np.zeros(max(need - self._p.size, self._p.size))])

    def _drop_coefficients(self, cut: int) -> None:
        self._p = self._p[cut:]
        self._poff += cut

    # -- internals -------------------------------------------------------------------------
    def _solve_available(self) -> None:
        L, LC, nup, r0 = self._L, self._LC, self._nup, self.solver.row0
        # window J needs rows up to J L + r0 + L_C - 1 < n_in
        j_max = (self._n_in - r0 - LC) // L
        if j_max < self._J:
            return
        n_win = (j_max - self._J) // nup + 1
        self._grow_p(n_win * nup)
        starts = (self._J + np.arange(n_win) * nup) * L + r0 - self._x0
        bx = self._window_inputs(starts)  # K x_C for every window at once
        j = self._J + self._pad - self._poff
        fir = self.solver.recursion_fir
        if fir is not None:
            # p_w = u_w - M p_past unrolled: p_w = sum_k R_k u_(w-k) (Eq. B.3 for all windows at once)
            k_len = fir.shape[0]
            u = np.concatenate([self._u_hist, bx])
            # rows u_(w-K+1) .. u_w side by side, times [R_(K-1); ...; R_0] stacked: one matrix product
            stacked = np.lib.stride_tricks.sliding_window_view(u, (k_len, u.shape[1]))[:, 0].reshape(n_win, -1)
            pw = stacked @ self.solver.recursion_stack
            self._u_hist = u[u.shape[0] - (k_len - 1):] if k_len > 1 else u[:0]
            self._p[j:j + n_win * nup] = pw.ravel()
        else:
            for w in range(n_win):  # the recursion through the past coefficients (Eq. B.3)
                self._loop_step(bx[w], j)
                j += nup
        self._J += n_win * nup

    def _emit(self, limit: int | None = None) -> np.ndarray:
        # samples q L + r are final for q <= J - 1
        L, m = self._L, self._m
        q0 = self._n_out // L
        q1 = self._J
        base = q0 - m + self._pad - self._poff  # index of coefficient q0 - m in _p
        out = evaluate_uniform(self._p[base:], m, L, 0, q1 - q0, self._phase)
        out = out[self._n_out - q0 * L:]
        if limit is not None:
            out = out[: max(0, limit - self._n_out)]
        self._n_out += out.size
        # drop desired samples and coefficients no later window or sample needs
        keep_from = self._J * L + self.solver.row0 - self._x0
        if keep_from > 4096:
            self._x = self._x[keep_from:]
            self._x0 += keep_from
        keep_j = min(self._J - self.solver.n_past, self._n_out // L - m) - 1
        cut = keep_j + self._pad - self._poff
        if cut > 8192:
            self._drop_coefficients(cut)
        return out

    # -- public ----------------------------------------------------------------------------
    @property
    def latency(self) -> int:
        """Samples of preview needed beyond an emitted sample (at most)."""
        return self.solver.row0 + self._LC + self._nup * self._L

    def push(self, target: np.ndarray) -> np.ndarray:
        """Append desired samples (deviation from rest); return the command samples now final."""
        if self._finished:
            raise RuntimeError("push after finish")
        target = np.asarray(target, dtype=float)
        target = target.ravel() if self._columns is None else target.reshape(-1, self._columns)
        self._x = np.concatenate([self._x, target])
        self._n_in += target.shape[0]
        self._solve_available()
        return self._emit(limit=self._n_in)

    def finish(self, tail: np.ndarray | None = None) -> np.ndarray:
        """Solve the last windows with ``tail`` (or the last value held) past the end; return the rest."""
        if self._finished:
            return np.empty(0)
        self._finished = True
        n = self._n_in
        L = self._L
        need_j = -(-n // L) + 1
        need_rows = need_j * L + self.solver.row0 + self._LC + self._nup * L
        extra = max(0, need_rows - n)
        last = self._x[-1] if self._x.shape[0] else np.zeros(self._x.shape[1:])
        pad = np.repeat(np.asarray(last, dtype=float)[None], extra, axis=0)
        if tail is not None:
            tail = np.asarray(tail, dtype=float).reshape((-1,) + pad.shape[1:])[:extra]
            pad[: tail.shape[0]] = tail
            if tail.shape[0]:
                pad[tail.shape[0]:] = tail[-1]
        self._x = np.concatenate([self._x, pad])
        self._n_in += extra
        self._solve_available()
        return self._emit(limit=n)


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


def planned_samples(xyz_mm: np.ndarray, done: bool) -> np.ndarray:
    """The samples a compensator's ``push`` takes, as a float (n, 3) array, checked.

    Raises :class:`~gcode_fbs.errors.CompensationError` after ``finish`` or on a
    non-finite sample.
    """
    if done:
        raise CompensationError("push() after finish()")
    xyz = np.asarray(xyz_mm, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(xyz)):
        raise CompensationError("non-finite sample in the planned trajectory")
    return xyz


def fade_into_final_rest(values: np.ndarray, planned: np.ndarray, target: np.ndarray, max_samples: int) -> np.ndarray:
    """Fade ``values`` onto ``target`` over the trailing samples where ``planned`` rests at its end.

    The last windows leave a residual correction on the final rest; a raised-cosine
    fade over at most ``max_samples`` of that rest (a window) makes the command end
    exactly at ``target``, the final rest position.  ``values`` is changed in place
    and returned.
    """
    same = np.all(planned == planned[-1], axis=1)
    run = planned.shape[0] if same.all() else int(np.argmin(same[::-1]))
    t = min(run, int(max_samples))
    if t > 0:
        w = 0.5 * (1.0 + np.cos(np.pi * np.arange(1, t + 1) / t))
        values[-t:] = target + (values[-t:] - target) * w[:, None]
    return values
