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

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ...safety import check_window_gain
from .bspline import evaluate_uniform, uniform_basis_matrix, uniform_kernel
from .cache import shared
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


class BoundedParts:
    """One window's whole least-squares solve, for the bounded solve (:func:`~.effort.bounded_solve`).

    ``p = gain x_C - past_gain p_P`` (every unknown of Eq. B.3 / C.3, ``past_gain`` oldest first, as
    the committed rows' ``K`` and ``M``) minimises ``|A p - b|^2``; ``whiten`` is ``V S^-1`` of
    ``A = U S V^T`` (the singular values the pseudo-inverse keeps): ``p + whiten z`` costs ``|z|^2``
    more.  ``committed``: the unknowns a window commits; the command's coefficients are the first
    ``n_cur`` unknowns.  ``past_gain_x`` / ``past_gain_y``: the past split by sequence (the racking x solve's).
    """

    reference_gain = None

    def __init__(self, *, gain, n_past, whiten, committed, n_cur, past_gain=None, past_gain_x=None, past_gain_y=None):
        self.gain, self.n_past, self.whiten = gain, int(n_past), whiten
        self.committed, self.n_cur = committed, int(n_cur)
        self.past_gain, self.past_gain_x, self.past_gain_y = past_gain, past_gain_x, past_gain_y
        self.rate_rows: dict = {}  # (n_samples) -> the command's rate rows (effort.rate_rows), cached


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


def model_qr(model_rows: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The economic QR of a tall model part ``M`` (:func:`stacked_pinv`), None if ``M`` is not tall.

    It depends on the models alone: an effort ladder's rungs (the same ``M``, other ``E``) share it."""
    if model_rows.shape[0] <= 2 * model_rows.shape[1]:
        return None
    return scipy.linalg.qr(model_rows, mode="economic", check_finite=False)


def stacked_pinv(model_rows: np.ndarray, extra_rows: np.ndarray | None, rcond: float,
                 qr: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``pinv([M; E])`` split by its columns, ``(P_M, P_E)``, via the QR of the tall model part ``M``.

    ``M = Q R`` gives ``[M; E] = diag(Q, I) [R; E]``, so ``pinv([M; E]) = pinv([R; E]) diag(Q^T, I)``:
    one SVD of the small ``[R; E]`` instead of the whole stack (the same singular values, so the
    same ``rcond`` cut).  ``E`` may be None; ``qr``: :func:`model_qr` of ``M`` computed before."""
    if extra_rows is None:
        extra_rows = np.zeros((0, model_rows.shape[1]))
    if model_rows.shape[0] <= 2 * model_rows.shape[1]:
        a = np.vstack([model_rows, extra_rows])
        u, sv, vt = scipy.linalg.svd(a, full_matrices=False)
        keep = sv > rcond * sv[0]
        p = (vt[keep].T / sv[keep]) @ u[:, keep].T
        return p[:, :model_rows.shape[0]], p[:, model_rows.shape[0]:]
    q, r = model_qr(model_rows) if qr is None else qr
    small = np.vstack([r, extra_rows])
    u, sv, vt = scipy.linalg.svd(small, full_matrices=False)
    keep = sv > rcond * sv[0]
    p = (vt[keep].T / sv[keep]) @ u[:, keep].T
    n = r.shape[0]
    return p[:, :n] @ q.T, p[:, n:]


def whitened_pinv(model_rows: np.ndarray, rcond: float, qr: tuple[np.ndarray, np.ndarray] | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``pinv(M)`` and ``V S^-1`` of ``M = U S V^T`` (singular values below ``rcond s_max`` dropped), through
    the QR of a tall ``M`` (:func:`model_qr`) if given: ``M = Q R``, ``R = U' S V^T``."""
    u, sv, vt = scipy.linalg.svd(model_rows if qr is None else qr[1], full_matrices=False)
    keep = sv > rcond * sv[0]
    white = vt[keep].T / sv[keep]
    pinv = white @ u[:, keep].T
    return (pinv if qr is None else pinv @ qr[0].T), white


def _model_stack(mats: Sequence[WindowMatrices], weights: Sequence[float]):
    """The weighted window matrices of several models stacked, current and past, and the QR of the current."""
    a = np.vstack([wi * m.current for wi, m in zip(weights, mats)])
    pm = np.vstack([wi * m.past for wi, m in zip(weights, mats)])
    return a, pm, model_qr(a)


def effort_matrices(kernel: np.ndarray, settings: WindowSettings, row0: int, n_past: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The command's second difference at the window's interior rows, as effort rows of the solve.

    Returns ``(A_C, A_P, D2)``: ``A_C p_C + A_P p_P`` is the second difference of the
    (unfiltered) spline ``N p`` at rows ``row0 + 1 .. row0 + L_C - 2`` (past columns as
    :func:`window_matrices`'s, coefficient ``J - 1 - q`` in column ``q``), ``D2 x_C`` that of the
    desired samples; the rows ``sqrt(lambda) (A p - D2 x_C)`` hold the command's acceleration
    near the planned one, and a large ``lambda`` gives the plan's own acceleration.
    In mm per sample squared: at 1 kHz a row of 1e-3 is 1000 mm/s^2, weighed like 1 um of
    position error at ``lambda = 1``.
    """
    L, LC = settings.knot_spacing, settings.window_points
    rows = row0 + np.arange(LC)
    cur = np.diff(shifted_columns(kernel, rows, np.arange(settings.coefficients) * L), 2, axis=0)
    past = np.diff(shifted_columns(kernel, rows, -(np.arange(n_past) + 1) * L), 2, axis=0)
    d2 = np.zeros((LC - 2, LC))
    i = np.arange(LC - 2)
    d2[i, i] = 1.0
    d2[i, i + 1] = -2.0
    d2[i, i + 2] = 1.0
    return cur, past, d2


class LtiWindowSolver:
    """The fixed linear window update of an LTI plant: ``p_up = K x_C - M p_P`` (Eq. B.3).

    Parameters
    ----------
    impulse : TruncatedImpulse or sequence of TruncatedImpulse
        The plant's truncated impulse response; several: the models of a robust
        (multi-model) solve, whose windows are stacked into one least-squares problem
        (still one fixed matrix; the first model is the nominal one).
    settings : WindowSettings
    row0 : int, optional
        First window row relative to ``J L``; default ``1 + min(delay)``.
    rcond : float
        Relative singular-value cut-off of the pseudo-inverse.
    weights : sequence of float, optional
        Row weight of each model (default 1 each).
    effort_weight : float
        ``lambda`` of the effort rows ``sqrt(lambda) D2 (N p - x_C)`` (:func:`effort_matrices`):
        the command's acceleration held near the planned one; 0 (default) adds none.
    """

    def __init__(self, impulse: TruncatedImpulse | Sequence[TruncatedImpulse], settings: WindowSettings,
                 row0: int | None = None, rcond: float = 1e-10, *, weights: Sequence[float] | None = None,
                 effort_weight: float = 0.0):
        impulses = [impulse] if isinstance(impulse, TruncatedImpulse) else list(impulse)
        if not impulses:
            raise ValueError("LtiWindowSolver needs at least one model")
        w = np.ones(len(impulses)) if weights is None else np.asarray(weights, dtype=float)
        if w.shape != (len(impulses),) or not np.all(w > 0):
            raise ValueError("weights must be one positive number per model")
        self.settings = settings
        self.impulses = impulses
        self.impulse = impulses[0]
        self.weights = w
        self.effort_weight = float(effort_weight)
        self.reference_gain = None  # set with effort rows: the part of `gain` that acts through them
        self.kernel = uniform_kernel(settings.degree, settings.knot_spacing)
        fkernels = [filtered_kernel(self.kernel, i) for i in impulses]
        self.fkernel = fkernels[0]
        self.row0 = 1 + min(i.delay for i in impulses) if row0 is None else int(row0)
        n_past = None if len(impulses) == 1 else max(past_count(f.size, self.row0, settings.knot_spacing)
                                                     for f in fkernels)
        all_mats = [window_matrices(f, settings, self.row0, n_past) for f in fkernels]
        mats = all_mats[0]
        self.matrices = mats
        self._all_mats, self._rcond, self._bounded = all_mats, rcond, None  # for bounded_parts()
        if len(impulses) == 1 and w[0] == 1.0 and self.effort_weight == 0.0:
            self.gain = pinv_rows(mats.current, settings.update, rcond)  # K, (n_up, L_C)
            past = mats.past
        else:
            # stacked rows: every model's window (multi-model LS), then the effort rows; the models'
            # part and its QR are the same for every rung of an effort ladder: built once, shared
            LC, nup = settings.window_points, settings.update
            a, pm, qr = shared(_model_stack, all_mats, tuple(float(v) for v in w))
            extra = None
            if self.effort_weight > 0.0:
                ac, ap, d2 = effort_matrices(self.kernel, settings, self.row0, mats.past.shape[1])
                sq = np.sqrt(self.effort_weight)
                extra = sq * ac
            k_m, k_e = stacked_pinv(a, extra, rcond, qr)
            k_m, k_e = k_m[:nup], k_e[:nup]
            # K acting on x_C (n_up, L_C): each model's rows target x_C itself (weight w_i)
            self.gain = sum(wi * k_m[:, i * LC:(i + 1) * LC] for i, wi in enumerate(w))
            past = None
            self._past_full = k_m @ pm
            if self.effort_weight > 0.0:
                # the effort rows' part alone: a stream whose planned path differs from its target
                # (the racking y: target = y_d - lever theta) applies it to the planned rows instead
                self.reference_gain = k_e @ (sq * d2)
                self.gain = self.gain + self.reference_gain
                self._past_full = self._past_full + k_e @ (sq * ap)
        # A plant zero near a knot frequency makes a combination of basis functions
        # nearly invisible at the output and Eq. B.3's solve amplifies it: refuse.
        check_window_gain(self.gain, what="FBS window (Eq. B.3)")
        # past coefficients ordered oldest first, so the update reads p[J - n_P : J] directly
        mp = (self.gain @ past) if past is not None else self._past_full
        self.past_gain = mp[:, ::-1].copy()  # M, (n_up, n_P)
        self.n_past = mats.past.shape[1]
        self.recursion_fir = self._recursion_fir()
        # [R_(K-1)^T; ...; R_0^T]: applied to [u_(w-K+1), ..., u_w] in one product
        self.recursion_stack = (None if self.recursion_fir is None else
                                np.concatenate([r.T for r in self.recursion_fir[::-1]], axis=0).copy())

    def bounded_parts(self) -> BoundedParts:
        """The whole window's solve (all ``n_C`` coefficients) and its whitening, for the bounded solve
        of :mod:`.effort` (built when a window first needs it; effort rows not included)."""
        if self._bounded is None:
            mats, w, s = self._all_mats, self.weights, self.settings
            LC = s.window_points
            if len(mats) == 1 and w[0] == 1.0:
                a, pm, qr = mats[0].current, mats[0].past, model_qr(mats[0].current)
            else:
                a, pm, qr = shared(_model_stack, mats, tuple(float(v) for v in w))
            pinv, white = whitened_pinv(a, self._rcond, qr)
            gain = sum(wi * pinv[:, i * LC:(i + 1) * LC] for i, wi in enumerate(w))
            self._bounded = BoundedParts(gain=gain, past_gain=(pinv @ pm)[:, ::-1].copy(), n_past=self.n_past,
                                         whiten=white, committed=np.arange(s.update), n_cur=s.coefficients)
        return self._bounded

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
        cached = getattr(self, "_radius", None)
        if cached is None:
            cached = self._radius = self._recursion_radius()
        return cached

    def _recursion_radius(self) -> float:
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

    ``effort``: an :class:`~.effort.EffortLimiter` whose first solver is ``solver``; each
    window whose committed samples break its bound is solved again along its ladder
    (see :mod:`.effort`).

    A solver with several desired signals per sample or further (internal)
    coefficient sequences overrides :meth:`_window_inputs`, :meth:`_past_effect` and
    :meth:`_store` and passes ``width`` / ``columns`` / ``parts``.
    """

    #: coefficient sequences a window commits (sequence 0 is the command)
    parts = 1

    def __init__(self, solver: LtiWindowSolver, width: int = 1, columns: int = 1, effort=None):
        super().__init__(solver.settings, solver.row0, max(solver.n_past, solver.settings.degree), width, columns)
        self.solver = solver
        self.effort = effort
        if effort is not None and effort.solvers[0] is not solver:
            raise ValueError("the effort ladder's first solver must be the stream's")
        fir = solver.recursion_fir
        self._u_hist = np.zeros((0 if fir is None else fir.shape[0] - 1, width * self._nup))
        self._stack_all = None if (effort is None or fir is None) else self._full_stack()
        # the bounded solve may step back one window (see _solve_bounded): its samples stay open, and
        # what it needs of the window before is kept across batches and pushes, so that the command
        # does not depend on how the input was cut into chunks
        self._hold = self._nup if effort is not None else 0
        self._prev = None

    def _full_stack(self) -> np.ndarray:
        """``[R_(K-1)^T; ...; R_0^T]`` with every committed sequence's rows (the effort path stores them all)."""
        return np.concatenate([r.T for r in self.solver.recursion_fir[::-1]], axis=0).copy()

    def _window_inputs(self, starts: np.ndarray, solver=None) -> np.ndarray:
        """``u = K x_C`` of every window starting at the absolute rows ``starts``, (n_win, n_up).

        With a reference column (``columns == 2``: target, planned) the effort rows' part of
        ``K`` acts on the planned rows, the rest on the target."""
        solver = self.solver if solver is None else solver
        if starts.size == 1:  # one window (the effort ladder): a plain slice
            i = int(starts[0]) - self._x0
            view = self._x[i:i + self._LC, 0][None]
        else:
            view = np.lib.stride_tricks.sliding_window_view(self._x[:, 0], self._LC)[starts - self._x0]
        if self.columns == 1 or solver.reference_gain is None:
            return view @ solver.gain.T
        if starts.size == 1:
            ref = self._x[i:i + self._LC, 1][None]
        else:
            ref = np.lib.stride_tricks.sliding_window_view(self._x[:, 1], self._LC)[starts - self._x0]
        return view @ (solver.gain - solver.reference_gain).T + ref @ solver.reference_gain.T

    def _past_effect(self, solver, j: int) -> np.ndarray:
        """``M p_P`` of the window at coefficient ``j`` (Eq. B.3), from the committed coefficients."""
        n_p = solver.n_past
        return solver.past_gain @ self._coef_seq(j - n_p, j, 0)

    def _store(self, j0: int, pw: np.ndarray) -> None:
        """Commit the rows ``pw`` (windows x ``parts * n_up``) from coefficient ``j0`` on."""
        self._set_coef(j0, pw.ravel(), 0)

    def _loop_step(self, u: np.ndarray, j: int) -> None:
        """One window of Eq. B.3 (when the recursion is not unrolled): ``p = u - M p_past``."""
        self._store(j, (u - self._past_effect(self.solver, j))[None])

    def _solve(self, n_win: int) -> None:
        if self.effort is not None:
            self._solve_bounded(n_win)
            return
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

    # -- bounded effort (issue 16) ----------------------------------------------------------
    def _command(self, q0: int, q1: int) -> np.ndarray:
        """The spline (sequence 0) at the samples of knot spans ``q0 .. q1 - 1``."""
        return evaluate_uniform(self._coef_seq(q0 - self._m, q1, 0), self._m, self._L, 0, q1 - q0, self._phase)

    def _violation(self, j0: int, j1: int):
        """The first sample the coefficients ``j0 .. j1 - 1`` commit that breaks the bound (or None).

        They make final the samples up to ``j1 L - 1``; acceleration and velocity at sample ``i``
        need sample ``i + 1``: checked ``j0 L - 1 .. j1 L - 2``."""
        L = self._L
        q0 = j0 - 2
        c = self._command(q0, j1)  # samples q0 L .. j1 L - 1
        i0 = j0 * L - 1
        return self.effort.violation(c[i0 - 1 - q0 * L:], i0, lambda: self._plan(i0, j1 * L - 1))

    #: the input column holding the planned samples (the reference of the effort rows)
    @property
    def _plan_column(self) -> int:
        return 1 if (self.columns == 2 and self.parts == 1) else 0

    def _plan(self, i0: int, i1: int) -> np.ndarray:
        """The planned samples ``i0 - 1 - W .. i1 + W`` (rest before 0; ``W``: effort.PLAN_WINDOW)."""
        from .effort import PLAN_WINDOW  # noqa: PLC0415

        lo, hi = i0 - 1 - PLAN_WINDOW, i1 + 1 + PLAN_WINDOW
        col = self._x[:, self._plan_column]
        if lo >= 0 and lo >= self._x0 and hi - self._x0 <= col.size:  # all inside the buffer: a slice
            return col[lo - self._x0:hi - self._x0].copy()
        idx = np.arange(lo, hi) - self._x0
        if col.size == 0:
            return np.zeros(idx.size)
        out = col[np.clip(idx, 0, col.size - 1)]
        return np.where(idx + self._x0 < 0, 0.0, out)

    def _rate_parts(self):
        """The solver's :class:`BoundedParts` and the command's rates over a window's samples with a known
        plan (``J L - 1 ..``, ``n_s`` of them: :func:`~.effort.rate_rows`), and ``C`` of :func:`~.effort.bounded_solve`."""
        from .effort import HORIZON_UPDATES, PLAN_WINDOW, rate_rows  # noqa: PLC0415

        bp = self.solver.bounded_parts()
        L = self._L
        # the samples the window commits and those the next window commits (a state it must leave
        # recoverable); not further: the end of a window's solve is barely determined (its last
        # coefficients are hardly seen in its rows) and asks any rate there.  The plan (and an
        # H-frame's other axis) is known to the window's last row, and the bound's check of sample s
        # reads it to s + 1 + W: at most row0 + L_C - 2 - W
        n_s = min(self.row0 + self._LC - PLAN_WINDOW, bp.n_cur * L, HORIZON_UPDATES * self._nup * L + 1)
        rows = bp.rate_rows.get(n_s)
        if rows is None:
            n_back = self._m + 2
            e_c, e_p = rate_rows(uniform_kernel(self._m, L), L, bp.n_cur, n_back, n_s)
            rows = bp.rate_rows[n_s] = (e_c, e_p, e_c @ bp.whiten[:bp.n_cur], n_back, n_s)
        return (bp, *rows)

    def _rate_limits(self, i0: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)`` of the rates :meth:`_rate_parts` takes at samples ``i0 .. i0 + n - 1`` (per sample)."""
        eff = self.effort
        dt = eff.dt_s
        a_lo, a_hi, v_lo, v_hi = eff.limits(i0, n, self._plan(i0, i0 + n))
        return np.concatenate([a_lo * (dt * dt), v_lo * dt]), np.concatenate([a_hi * (dt * dt), v_hi * dt])

    def _constrained(self, j: int) -> None:
        """Store window ``j``'s coefficients from the bounded solve (:func:`~.effort.bounded_solve`): the
        stream's own least squares with the command's acceleration and velocity held within the bound
        at every sample of the window whose plan is known (the committed ones and the preview after)."""
        from .effort import bounded_solve  # noqa: PLC0415

        bp, e_c, e_p, c_w, n_back, n_s = self._rate_parts()
        p0 = self._window_inputs(np.array([j * self._L + self.row0]), bp)[0] - self._past_effect(bp, j)
        f0 = e_c @ p0[:bp.n_cur] + e_p @ self._coef_seq(j - n_back, j, 0)
        lo, hi = self._rate_limits(j * self._L - 1, n_s)
        z, _ = bounded_solve(c_w, f0, lo, hi)
        self._store(j, (p0[bp.committed] + bp.whiten[bp.committed] @ z)[None])

    def _rung(self, j: int, k: int) -> None:
        """Store window ``j``'s coefficients at rung ``k``: 0 the plain solve, 1 the bounded solve
        (:meth:`_constrained`), ``k >= 2`` the effort ladder's solver ``k - 1``."""
        if k == 1:
            self._constrained(j)
            return
        sol = self.effort.solver(0 if k == 0 else k - 1)
        p = self._window_inputs(np.array([j * self._L + self.row0]), sol)[0] - self._past_effect(sol, j)
        self._store(j, p[None])

    @property
    def _top(self) -> int:
        """The last rung (:meth:`_rung`)."""
        return len(self.effort.solvers)

    def _bounded_window(self, j: int, first: int = 1, record: bool = True) -> tuple[np.ndarray, bool, int]:
        """Window ``j`` along the rungs ``first``, ``first + 1``, ... (:meth:`_rung`): the first whose samples
        meet the bound, else the last (recorded if ``record``).  Returns its ``u`` for the nominal
        recursion (``p + M_0 p_P``), whether it met the bound and the rung used."""
        eff, L, nup = self.effort, self._L, self._nup
        ok = False
        k = first
        for k in range(first, self._top + 1):
            self._rung(j, k)
            if self._violation(j, j + nup) is None:
                ok = True
                break
        if not ok and record:
            q0 = j - 2
            c = self._command(q0, j + nup)
            i0 = j * L - 1
            eff.failures.append(eff.worst(c[i0 - 1 - q0 * L:], i0, self._plan(i0, (j + nup) * L - 1)))
        eff.rungs[k] = eff.rungs.get(k, 0) + 1
        return self._u_stored(j), ok, k

    def _u_stored(self, j: int) -> np.ndarray:
        """The ``u`` of window ``j``'s stored coefficients for the nominal recursion (``p + M_0 p_P``)."""
        stored = np.concatenate([self._coef_seq(j, j + self._nup, s) for s in range(self.parts)])
        return stored + self._past_effect(self.solver, j)

    def _push_u(self, u_eff: np.ndarray) -> None:
        k_len = self.solver.recursion_fir.shape[0] if self.solver.recursion_fir is not None else 0
        if k_len > 1:
            self._u_hist = np.concatenate([self._u_hist, u_eff[None]])[1:]

    def _solve_bounded(self, n_win: int) -> None:
        L, nup = self._L, self._nup
        fir = self.solver.recursion_fir
        done = 0
        batch = n_win
        prev = self._prev  # (j, u_hist before it, rung) of the window solved just before, for one step back
        while done < n_win:
            # after a window that broke the bound, solve short batches (its neighbours often do too),
            # doubling while they pass: the unrolled solve of what follows is redone at every break
            n = min(n_win - done, batch)
            batch = 2 * batch
            j0 = self._J
            starts = (j0 + np.arange(n) * nup) * L + self.row0
            bx = self._window_inputs(starts)
            if fir is not None:
                k_len = fir.shape[0]
                u = np.concatenate([self._u_hist, bx])
                stacked = np.lib.stride_tricks.sliding_window_view(u, (k_len, u.shape[1]))[:, 0].reshape(n, -1)
                self._store(j0, stacked @ self._stack_all)
            else:
                u = None
                for w in range(n):
                    self._loop_step(bx[w], j0 + w * nup)
            bad = self._violation(j0, j0 + n * nup)
            keep = n if bad is None else (bad[0] + 1 - j0 * L) // (nup * L)  # windows before the first that breaks it
            if keep == n:
                if u is not None:
                    h = self._u_hist.shape[0]
                    prev = (j0 + (n - 1) * nup, u[h + n - 1 - (k_len - 1):h + n - 1] if k_len > 1 else u[:0], 0)
                    self._u_hist = u[u.shape[0] - (k_len - 1):] if k_len > 1 else u[:0]
                else:
                    prev = (j0 + (n - 1) * nup, self._u_hist, 0)
                self._J = j0 + n * nup
                done += n
                continue
            batch = 8
            if u is not None:
                h = self._u_hist.shape[0]
                if keep >= 1 and k_len > 1:
                    prev = (j0 + (keep - 1) * nup, u[h + keep - 1 - (k_len - 1):h + keep - 1], 0)
                elif keep >= 1:
                    prev = (j0 + (keep - 1) * nup, u[:0], 0)
                self._u_hist = u[h + keep - (k_len - 1):h + keep] if k_len > 1 else u[:0]
            elif keep >= 1:
                prev = (j0 + (keep - 1) * nup, self._u_hist, 0)  # the loop path keeps no u history
            j = j0 + keep * nup
            u_eff, hist_j, rung = self._window_over_bound(j, prev)
            self._push_u(u_eff)
            prev = (j, hist_j, rung)
            self._J = j + nup
            done += keep + 1
        self._prev = prev

    def _window_over_bound(self, j: int, prev) -> tuple[np.ndarray, np.ndarray, int]:
        """Window ``j``, whose free solve breaks the bound, along the rungs (``prev``: the window before,
        ``(j, u history before it, rung)``, or None).  Returns its ``u`` for the nominal recursion, the u
        history before it and its rung."""
        nup, top = self._nup, self._top
        hist_j = self._u_hist
        step = prev is not None and prev[0] == j - nup
        if step and prev[2] == 0:
            # the first window of a stretch that needs the bound: the window before (free) may have
            # left it a state it cannot recover from within the bound (a command ahead of the plan
            # that must stop at a corner); that window's bounded solve sees this one's samples
            ok = False
        else:
            u_eff, ok, rung = self._bounded_window(j, record=False)
        if not ok and step and prev[2] < top:
            # one step back: the window before one rung higher (not at once the last: each rung
            # costs compensation), then this one again, until this one meets the bound
            r = prev[2] + 1
            while True:
                self._u_hist = prev[1]
                u_prev, _, r = self._bounded_window(j - nup, first=r, record=False)
                self._push_u(u_prev)
                hist_j = self._u_hist
                u_eff, ok, rung = self._bounded_window(j, record=r >= top)
                if ok or r >= top:
                    break
                r += 1
        elif not ok:
            self._u_hist = hist_j
            u_eff, ok, rung = self._bounded_window(j, first=top)
        return u_eff, hist_j, rung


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
