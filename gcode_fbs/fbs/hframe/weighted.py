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
``sum_c w_c K_c`` (``K_c = sum_m A_mc^T A_mc`` over a chunk of ``CHUNK_ROWS`` rows, the
weights held constant over a chunk: the window operator is the same in every window, so
the blocks are summed once), built from the chunks where the weight changes
(:meth:`WeightedWindowLS.gram`), and a Cholesky factor cached by weight pattern (straight
stretches and rests repeat theirs).  The past coefficients' effect on the rows (Eq. B.2's
``N_PC p_P``) is a running free response (:class:`RunningPast`: a block of coefficients adds
its responses once, when a window first sees it as past) and is projected onto the current
columns by correlation (:class:`_CurrentKernels`, the racking x solve's stack): the models'
past and current columns (7904 x 840 and 7904 x 218 on ``hframe_ender5``) are no longer read
per window.  Still a weighted solve per window, where the fixed-gain (uniform) solve costs
two small products: ~4.8x its streaming cost on the tiled high-speed rectangle,
and most of a cut PrusaSlicer cube's windows need a Gram and factor of their own (their
weights rarely repeat): the rows are an option, not ``auto``.
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.fft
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
#: distinct weight patterns kept (their Cholesky factors; 380 kB each for the racking x solve)
CACHE_SIZE = 512
#: of them, the inverse factors kept (the bounded solve's whitening)
WHITE_CACHE_SIZE = 32
#: entries of the models' current columns from which a window's projection runs by FFT (:class:`_CurrentKernels`)
PROJECT_FFT_SIZE = 500_000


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
    seqs : int
        Coefficient sequences in the columns (2 for the racking x solve: x, then the shadow y).
    knot_spacing : int, optional
        ``L``: given, a large stack's projections run by FFT (:class:`_CurrentKernels`; the
        columns checked to be one response per sequence shifted by ``L``).
    """

    def __init__(self, model_rows: np.ndarray, past_rows: np.ndarray, model_weights, parts: int = 1,
                 chunk: int = CHUNK_ROWS, seqs: int = 1, knot_spacing: int | None = None):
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
        scale = float(np.trace(self.blocks.sum(axis=0))) / n
        self._ridge = 1e-12 * scale
        # the Gram from the weights' changes: sum_c w_c K_c = sum_c (w_c - w_(c-1)) T_c with T_c the sum of a
        # part's blocks from c on (w_(c-1) = 0 at a part's first chunk): a window's weights change at few
        # chunks (on a straight move at speed: none within a part), so a Gram costs a few blocks, not all
        first = np.zeros(len(edges), bool)
        starts = [int(self.chunk_of_row[k * self.per_part]) for k in range(parts)]
        first[starts] = True
        self._first = first
        self._upper = np.triu_indices(n)  # the Cholesky factor reads the upper triangle only: half the reads
        tail = np.empty((len(edges), self._upper[0].size))
        for c0, c1 in zip(starts, starts[1:] + [len(edges)]):
            tail[c0:c1] = self.blocks[c0:c1][::-1][:, self._upper[0], self._upper[1]].cumsum(axis=0)[::-1]
        self._tails = tail
        self.blocks = None  # in the tails
        self._cache: dict = {}
        self._white: dict = {}
        # a large stack projected by FFT (the racking x solve's; a small one's product is as cheap)
        self._proj = (None if knot_spacing is None or model_rows.size < PROJECT_FFT_SIZE else
                      _CurrentKernels.of(model_rows, m * parts, seqs, int(knot_spacing)))

    def project(self, v: np.ndarray) -> np.ndarray:
        """``A^T v`` (n,) of a vector ``v`` over every model's rows (M R,): as correlations with the current
        columns' responses (an FFT per row part) if the operator is LTI, else the product."""
        if self._proj is None:
            return self.a.T @ v
        return self._proj.project(v)

    def chunk_weights(self, row_weights: np.ndarray) -> np.ndarray:
        """The weight of each chunk: the mean of its rows' (a pattern, rounded for the cache)."""
        cw = np.add.reduceat(row_weights, [e[0] for e in self.edges]) / np.array([e[1] - e[0] for e in self.edges])
        return np.round(cw, 3)

    def gram(self, cw: np.ndarray) -> np.ndarray:
        """The upper triangle of ``sum_c cw_c K_c`` (n, n; zeros below), from the chunks where the weight changes
        (and a ridge on the diagonal)."""
        step = np.diff(cw, prepend=0.0)
        step[self._first] = cw[self._first]
        nz = np.flatnonzero(step)
        # few changes: those chunks' sums gathered; many: every chunk's read in place (the gather copies)
        vals = step[nz] @ self._tails[nz] if 3 * nz.size < step.size else step @ self._tails
        g = np.zeros((self.n, self.n))
        g[self._upper] = vals
        g[np.diag_indices(self.n)] += self._ridge
        return g  # the upper triangle

    def factor(self, cw: np.ndarray, whiten: bool = False):
        """The Cholesky factor (upper) of the Gram at chunk weights ``cw`` (cached by pattern), and ``U^-1``
        if ``whiten`` (the last :data:`WHITE_CACHE_SIZE` kept: a window the effort ladder steps back to
        asks it again), else None."""
        key = cw.tobytes()
        u = self._cache.get(key)
        if u is None:
            u = scipy.linalg.cholesky(self.gram(cw), lower=False, check_finite=False)
            if len(self._cache) >= CACHE_SIZE:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = u
        if not whiten:
            return u, None
        white = self._white.get(key)
        if white is None:
            white = scipy.linalg.solve_triangular(u, np.eye(self.n), lower=False, check_finite=False)
            if len(self._white) >= WHITE_CACHE_SIZE:
                self._white.pop(next(iter(self._white)))
            self._white[key] = white
        return u, white

    def solve(self, row_weights: np.ndarray, target: np.ndarray, past: np.ndarray, whiten: bool = False):
        """The window's weighted least-squares solution ``p`` (n,) (and ``U^-1``, ``G = U^T U``, if ``whiten``:
        ``p + U^-1 z`` costs ``|z|^2`` more, as :func:`~..core.effort.bounded_solve` needs it).

        ``row_weights`` (R,): per-row weights (averaged per chunk); ``target`` (R,); ``past`` (n_p,):
        the past coefficients in the past columns' order."""
        pe = self.p @ past if past.size else np.zeros(self.m * self.rows)
        return self.solve_rows(row_weights, target, pe, whiten)

    def solve_rows(self, row_weights: np.ndarray, target: np.ndarray, past_rows: np.ndarray, whiten: bool = False):
        """:meth:`solve` with the past's effect on every model's rows given, ``P_m p_P`` stacked (M R,)
        (:class:`RunningPast` keeps it as a running free response)."""
        cw = self.chunk_weights(row_weights)
        rw = cw[self.chunk_of_row]
        u, white = self.factor(cw, whiten)
        rhs = self.abar.T @ (rw * target)
        pe = past_rows.reshape(self.m, self.rows) * rw
        rhs -= self.project(pe.ravel())
        p = scipy.linalg.cho_solve((u, False), rhs, check_finite=False)
        return (p, white) if whiten else p


def _by_offset(cols: np.ndarray, offset: np.ndarray, span: int) -> np.ndarray:
    """An LTI operator's columns as one response per row part and sequence: ``cols`` (K, LC, seqs, n) with
    entry ``[k, r, s, i]`` at offset ``offset[r, i]`` of response ``(k, s)``; returns ``(K, seqs, span)``
    (equal entries on one offset, as an LTI operator has them: any of them is kept)."""
    kp, _, seqs, _ = cols.shape
    h = np.zeros((kp, seqs, span))
    for k in range(kp):
        for sq in range(seqs):
            h[k, sq, offset] = cols[k, :, sq, :]
    return h


class _CurrentKernels:
    """``A^T v`` for an LTI window operator: column ``i`` of row part ``k``, sequence ``s`` is one response
    ``h_ks`` at rows ``r`` by offset ``e = r + (n_C - 1 - i) L`` (Eq. B.2's ``N_C``), so
    ``(A^T v)_si = sum_k sum_r h_ks[r + (n_C - 1 - i) L] v_k[r]``: a correlation, summed over the row parts in
    the frequency domain (one inverse transform per sequence instead of reading ``A``: 7904 x 218 for
    the racking x solve's model set)."""

    def __init__(self, h: np.ndarray, lc: int, n_c: int, knot_spacing: int):
        self.kp, self.seqs, span = h.shape
        self.lc, self.n_c, self.L = lc, n_c, knot_spacing
        self.nfft = scipy.fft.next_fast_len(span, real=True)  # c[tau], tau + r < span: no wrap
        self.hf = scipy.fft.rfft(h, self.nfft, axis=-1)  # (K, seqs, F)
        self.idx = (n_c - 1 - np.arange(n_c)) * knot_spacing

    @classmethod
    def of(cls, model_rows: np.ndarray, kp: int, seqs: int, knot_spacing: int):
        """From the current columns (rows: ``kp`` row parts of equal length), or None if they are not LTI."""
        r_all, n = model_rows.shape
        lc, n_c, L = r_all // kp, n // seqs, knot_spacing
        if lc * kp != r_all or n_c * seqs != n:
            return None
        e = np.add.outer(np.arange(lc), (n_c - 1 - np.arange(n_c)) * L)  # (LC, n_C)
        cur = model_rows.reshape(kp, lc, seqs, n_c)
        h = _by_offset(cur, e, lc + (n_c - 1) * L)
        if not np.array_equal(np.moveaxis(h[:, :, e], 1, 2), cur):
            return None  # not one response per column shifted by L: the plain product
        return cls(h, lc, n_c, L)

    def project(self, v: np.ndarray) -> np.ndarray:
        vf = scipy.fft.rfft(v.reshape(self.kp, self.lc), self.nfft, axis=-1)
        acc = np.einsum("kf,ksf->sf", vf.conj(), self.hf)
        return scipy.fft.irfft(acc, self.nfft, axis=-1)[:, self.idx].ravel()


class PastKernels:
    """Every model's response to one past coefficient, read off the past columns (read-only, shared).

    The window operator is LTI: past column ``q`` of a model's row part ``o`` and coefficient sequence ``s``,
    at window row ``r``, is one response ``g_mos`` at the offset ``d = r + q L`` (``L`` samples after the
    coefficient's own first window row; Eq. B.2's ``N_PC``).  ``g`` holds them ``(M parts, seqs, D)`` and
    their spectra at the FFT size of a block of ``block`` coefficients."""

    def __init__(self, past_rows: np.ndarray, m: int, parts: int, seqs: int, knot_spacing: int, block: int):
        r_all, n_p_all = past_rows.shape
        L = int(knot_spacing)
        lc = r_all // (m * parts)
        n_p = n_p_all // seqs
        self.m, self.parts, self.seqs, self.L, self.lc, self.n_p = m, parts, seqs, L, lc, n_p
        d = np.add.outer(np.arange(lc), np.arange(n_p) * L)  # (LC, n_P): the offset of row r, column q
        g = _by_offset(past_rows.reshape(m * parts, lc, seqs, n_p), d, max(lc + (n_p - 1) * L, 1))
        # n_P past columns (:func:`~..core.lti.past_count`): coefficient J - 1 - n_P does not reach row 0, so
        # every response ends before the offset n_P L (the columns count only then as a truncated LTI operator)
        self.span = span = max(min(g.shape[-1], n_p * L), 1)
        if np.any(g[..., span:] != 0.0):
            raise ValueError("past columns whose responses outlast n_past knots are not a running free response")
        self.g = g = np.ascontiguousarray(g[..., :span])
        self.block = int(block)
        self.nfft = scipy.fft.next_fast_len(self.block * L + g.shape[-1], real=True)
        self.gf = scipy.fft.rfft(g, self.nfft, axis=-1)


class RunningPast:
    """The past coefficients' effect on a window's rows as a running free response (Eq. B.2's ``N_PC p_P``).

    ``P_m p_P`` read from the models' past columns costs ``M R x n_P`` per window (the racking x solve's
    7904 x 840 on ``hframe_ender5``); instead each coefficient adds its responses (:class:`PastKernels`)
    to a buffer by absolute sample once, when a window first sees it as past (an FFT convolution per
    block of coefficients), and a window reads its rows off the buffer.  The buffer holds exactly the
    coefficients before the window asked for: coefficients revised since they were added (the effort
    ladder's step back) are corrected by their change, and those at or after the window taken out."""

    def __init__(self, kernels: PastKernels):
        self.k = kernels
        self._buf = np.zeros((kernels.g.shape[0], 4096))  # sample u (row u + row0) at column u - _u0
        self._u0 = 0
        self._added = np.zeros((0, kernels.seqs))  # the coefficients the buffer holds, from _k0
        self._k0 = 0
        self._front = 0  # coefficients < _front are in the buffer

    def _add(self, k0: int, c: np.ndarray) -> None:
        """Add the responses of coefficients ``k0 .. k0 + len(c) - 1`` (rows of ``c``, one column per sequence)."""
        kk, L = self.k, self.k.L
        for i0 in range(0, c.shape[0], kk.block):
            blk = c[i0:i0 + kk.block]
            up = np.zeros((kk.seqs, kk.nfft))
            up[:, :blk.shape[0] * L:L] = blk.T
            f = scipy.fft.rfft(up, axis=-1)
            acc = kk.gf[:, 0] * f[0]
            for sq in range(1, kk.seqs):
                acc += kk.gf[:, sq] * f[sq]
            y = scipy.fft.irfft(acc, kk.nfft, axis=-1)
            n = (blk.shape[0] - 1) * L + kk.span
            u = (k0 + i0 + 1) * L - self._u0  # coefficient k's first past row: window k + 1's first
            self._room(u + n)
            self._buf[:, u:u + n] += y[:, :n]

    def restart(self, k: int) -> None:
        """Hold no coefficient before ``k`` (:meth:`rows` of a window ``j = k + n_P`` after windows that did not
        read the buffer: no coefficient before ``j - n_P`` reaches its rows)."""
        self._buf = np.zeros_like(self._buf)
        self._added = np.zeros((0, self.k.seqs))
        self._k0 = self._front = int(k)
        self._u0 = (int(k) + 1) * self.k.L

    def _room(self, end: int) -> None:
        if end > self._buf.shape[1]:
            grow = max(end - self._buf.shape[1], self._buf.shape[1])
            self._buf = np.concatenate([self._buf, np.zeros((self._buf.shape[0], grow))], axis=1)

    def rows(self, j: int, coef) -> np.ndarray:
        """``P_m p_P`` of window ``j`` stacked (M R,): ``coef(k0, k1)`` the stored coefficients ``k0 .. k1 - 1``
        ``(k1 - k0, seqs)``."""
        kk = self.k
        if j - kk.n_p > self._front:  # windows since the last that read it (the adaptive rows' uniform ones)
            self.restart(j - kk.n_p)
        # the coefficients that reach window j's rows (older ones: none) and those held beyond it (taken
        # out); from the front at most (the buffer then holds every coefficient before lo)
        lo = max(min(j - kk.n_p, self._front), self._k0)
        hi = max(self._front, j)
        want = np.zeros((hi - lo, kk.seqs))
        want[:j - lo] = coef(lo, j)
        have = np.zeros_like(want)
        a0, a1 = lo - self._k0, min(hi, self._k0 + self._added.shape[0]) - self._k0
        have[:a1 - a0] = self._added[a0:a1]
        diff = np.flatnonzero(np.any(want != have, axis=1))
        if diff.size:
            self._add(lo + diff[0], want[diff[0]:diff[-1] + 1] - have[diff[0]:diff[-1] + 1])
        self._front = j
        # keep the coefficients a later window may read (a step back: one window) and the buffer from there
        keep = max(lo - 2 * kk.block, self._k0)
        self._added = np.concatenate([self._added[keep - self._k0:lo - self._k0], want[:j - lo]])
        self._k0 = keep
        u = j * kk.L - self._u0
        out = self._buf[:, u:u + kk.lc]
        if out.shape[1] < kk.lc:
            self._room(u + kk.lc)
            out = self._buf[:, u:u + kk.lc]
        res = out.ravel()  # a copy (a strided slice)
        cut = (keep + 1) * kk.L - self._u0 - kk.lc  # rows no window from `keep` on reads
        if cut > 4096:
            self._buf = self._buf[:, cut:].copy()
            self._u0 += cut
        return res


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

    A subclass builds ``_wls`` (:class:`WeightedWindowLS`) and ``_past`` (:class:`RunningPast`) in
    ``_weighted_parts()`` and implements
    :meth:`_window_rows` (targets and row weights of window ``j``) and :meth:`_past_vector` (the past
    coefficients in the past columns' order: the dense form the running past equals, for checks).  Rung 0
    and the bounded solve (rung 1) are the weighted ones; higher rungs are the ladder's fixed solvers."""

    @functools.cached_property
    def _parts(self) -> tuple[WeightedWindowLS, RunningPast]:
        """Built when first needed (the adaptive rows may need none)."""
        return self._weighted_parts()

    @property
    def _wls(self) -> WeightedWindowLS:
        """The weighted window least squares."""
        return self._parts[0]

    @property
    def _past(self) -> RunningPast:
        """The running free response of the past coefficients."""
        return self._parts[1]

    def _weighted(self, j: int, whiten: bool = False):
        target, weights = self._window_rows(j)
        return self._wls.solve_rows(weights, target, self._past.rows(j, self._coef), whiten=whiten)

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

    Input rows: ``(target, w)`` or, with an effort ladder, ``(target, planned, w)`` (and ``extra`` columns after)."""

    def __init__(self, solver, effort=None, unrolled: bool = False, extra: int = 0):
        solver = solver if unrolled else loop_solver(solver)
        super().__init__(solver, columns=(2 if effort is None else 3) + extra, effort=effort)
        self._w_col = self.columns - 1 - extra  # the row weights
        self._committed = np.arange(self._nup)

    def _weighted_parts(self):
        mats, w = self.solver._all_mats, self.solver.weights
        a = np.vstack([wi * m.current for wi, m in zip(w, mats)])
        pm = np.vstack([wi * m.past for wi, m in zip(w, mats)])
        return (WeightedWindowLS(a, pm, w, parts=1, chunk=CHUNK_ROWS, knot_spacing=self._L),
                RunningPast(PastKernels(pm, len(w), 1, 1, self._L, self._nup)))

    @property
    def _plan_column(self) -> int:
        return 0 if self._w_col == 1 else 1

    def _window_rows(self, j: int):
        i = j * self._L + self.row0 - self._x0
        rows = self._x[i:i + self._LC]
        return rows[:, 0], rows[:, self._w_col]

    def _past_vector(self, j: int) -> np.ndarray:
        n_p = self.solver.n_past
        return self._coef_seq(j - n_p, j, 0)[::-1]


class WeightedXStream(_WeightedMixin, FixedLeverXStream):
    """The racking x solve (Eq. C.3 at the design lever over the model set) with per-row weights.

    Input rows ``(x, y, w_x, w_y)`` (and ``extra`` columns after): the x rows weighted by ``w_x``, the shadow y
    rows by ``w_y``."""

    def __init__(self, solver, effort=None, unrolled: bool = False, extra: int = 0):
        solver = solver if unrolled else loop_solver(solver)
        LtiFbsStream.__init__(self, solver, width=2, columns=4 + extra, effort=effort)
        s = solver.settings
        self._committed = np.r_[0:s.update, s.coefficients:s.coefficients + s.update]

    def _weighted_parts(self):
        rows, pasts, _ = shared(_WindowStack, *self.solver._stack_args).stacked()
        w = self.solver._weights
        return (WeightedWindowLS(rows, pasts, w, parts=2, chunk=CHUNK_ROWS, seqs=2, knot_spacing=self._L),
                RunningPast(PastKernels(pasts, len(w), 2, 2, self._L, self._nup)))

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

    #: sample i's limits read the other axis at i - width .. i + width (the shifts), not at i alone
    floor_per_sample = False

    def __init__(self, bound, width: int):
        self._bound, self._width = bound, int(width)

    def __getattr__(self, name):
        inner = getattr(self._bound, name)
        if name != "floor":
            return inner
        w = self._width

        def floor(i0: int, i1: int) -> tuple[float, float]:
            # the inner floor over the range widened by the shifts: within the inner limits at every shift, so
            # within their intersection (over the range alone it missed the other axis's samples past it)
            return inner(i0 - w, i1 + w)

        return floor

    def __call__(self, i0: int, i1: int):
        w = self._width
        parts = [self._bound(i0 + k, i1 + k) for k in range(-w, w + 1)]
        a_lo = np.max([p[0] for p in parts], axis=0)
        a_hi = np.min([p[1] for p in parts], axis=0)
        v_lo = np.max([p[2] for p in parts], axis=0)
        v_hi = np.min([p[3] for p in parts], axis=0)
        return (np.minimum(a_lo, 0.0), np.maximum(a_hi, 0.0), np.minimum(v_lo, 0.0), np.maximum(v_hi, 0.0))


class _AdaptiveMixin:
    """The weighted solve only for the windows with a row marked (input rows end with a mark: ``robust_rows=adaptive``).

    The other windows take the stream's own fixed-gain solve, batched and unrolled, so a stretch without
    weighted rows is solved as the uniform rows solve it.  A weighted window enters the unrolled recursion
    as a bounded one does (its ``u`` for the nominal recursion, :meth:`~..core.lti.LtiFbsStream._bounded_window`);
    its rung 0 is the weighted solve, rung 1 the weighted bounded solve, higher rungs the ladder's."""

    def _weighted_rows(self, i0: int, i1: int) -> np.ndarray:
        """Whether buffer rows ``i0 .. i1 - 1`` (absolute) are marked for the weighted rows (the last input column)."""
        return self._x[i0 - self._x0:i1 - self._x0, -1] != 0.0

    def _special(self, j: int) -> bool:
        i = j * self._L + self.row0
        return bool(self._weighted_rows(i, i + self._LC).any())

    def _first_special(self, j0: int, n: int) -> int:
        L, nup, LC = self._L, self._nup, self._LC
        i0 = j0 * L + self.row0
        flags = self._weighted_rows(i0, i0 + (n - 1) * nup * L + LC)
        if not flags.any():
            return n
        cs = np.concatenate([[0], np.cumsum(flags)])
        starts = np.arange(n) * nup * L
        hit = np.flatnonzero(cs[starts + LC] > cs[starts])
        return int(hit[0]) if hit.size else n

    def _solve(self, n_win: int) -> None:
        done = 0
        while done < n_win:
            j = self._J
            if not self._special(j):
                run = self._first_special(j, n_win - done)  # the uniform windows before the next weighted one
                LtiFbsStream._solve(self, run)
                done += run
                continue
            if self.effort is None:
                self._commit_free(j)
                self._push_u(self._u_stored(j))  # its u for the unrolled recursion
            else:  # its own solve; over the bound, the rungs as the stream takes them (a step back included)
                hist = self._u_hist
                inner = self.effort.bound
                if self._held_bound is not None:
                    self.effort.bound = self._held_bound
                try:
                    self._commit_free(j)
                    if self._violation(j, j + self._nup) is None:
                        self.effort.rungs[0] = self.effort.rungs.get(0, 0) + 1
                        u_eff, rung = self._u_stored(j), 0
                    else:
                        u_eff, hist, rung = self._window_over_bound(j, self._prev)
                finally:
                    self.effort.bound = inner
                self._push_u(u_eff)
                self._prev = (j, hist, rung)  # a window after it may step back to it
            self._J = j + self._nup
            done += 1

    def _loop_step(self, u, j: int) -> None:
        if self._special(j):
            self._commit_free(j)
            return
        LtiFbsStream._loop_step(self, u, j)

    def _rung(self, j: int, k: int) -> None:
        if k == 0 and self._special(j):
            self._commit_free(j)
            return
        LtiFbsStream._rung(self, j, k)

    def _constrained(self, j: int) -> None:
        if self._special(j):
            _WeightedMixin._constrained(self, j)
            return
        LtiFbsStream._constrained(self, j)


class AdaptiveAxisStream(_AdaptiveMixin, WeightedAxisStream):
    """:class:`WeightedAxisStream` solving only its weighted windows by their weights (:class:`_AdaptiveMixin`)."""

    _held_bound = None

    def __init__(self, solver, effort=None):
        super().__init__(solver, effort=effort, unrolled=True, extra=1)


class AdaptiveXStream(_AdaptiveMixin, WeightedXStream):
    """:class:`WeightedXStream` solving only its weighted windows by their weights (:class:`_AdaptiveMixin`);
    ``held_bound``: the bound of those windows (:class:`HeldBeltBound`: y's contour rows may lag its plan)."""

    def __init__(self, solver, effort=None, held_bound=None):
        super().__init__(solver, effort=effort, unrolled=True, extra=1)
        self._held_bound = held_bound
