"""The window-stream base every FBS family shares (App. B's limited preview, streamed).

A window stream takes desired samples (rows of ``columns`` values, deviations from
the starting rest) and commits ``n_up`` B-spline coefficients per window; the window
of the first still-free coefficient ``J`` holds the rows ``J L + row0 .. J L + row0 + L_C - 1``
and then advances ``n_up L`` samples.  This base owns what does not depend on the solve:

* the coefficient buffer, an ``(n, width)`` array (one column per coefficient
  sequence: an axis, a carriage, or a solve's internal shadow sequence) read and
  written by **absolute** coefficient index (``j >= -pad``: before ``t = 0`` the
  coefficients are at rest, zero);
* the input buffer, rows by absolute sample index;
* the counts (``J``, samples in and out), trimming of both buffers, and the end
  padding of :meth:`finish` (the last row held, or a given tail, over as many
  rows as the windows reaching the last sample need).

A subclass implements :meth:`_solve` (windows ``J, J + n_up, ...``: set their
coefficients, advance ``J``) and, unless its output is the spline of its
coefficients (:meth:`_emit_spline`), :meth:`_emit`.
"""

from __future__ import annotations

import numpy as np

from .bspline import evaluate_uniform, phase_matrix
from .settings import WindowSettings

#: rows / coefficients a buffer may hold before its consumed front is dropped (memory only)
TRIM = 4096


class WindowStream:
    """Coefficient and input buffers, counts, trimming and end padding of a windowed FBS stream.

    Parameters
    ----------
    settings : WindowSettings
    row0 : int
        First window row relative to ``J L``.
    pad : int
        Coefficients before ``j = 0`` a solve may read (at rest, zero).
    width : int
        Coefficient sequences (columns of the coefficient buffer).
    columns : int
        Values per desired row.
    """

    def __init__(self, settings: WindowSettings, row0: int, pad: int, width: int = 1, columns: int = 1):
        s = settings
        self._m, self._L, self._LC, self._nup = s.degree, s.knot_spacing, s.window_points, s.update
        self.row0 = int(row0)
        self.columns = int(columns)
        self._phase = phase_matrix(self._m, self._L)
        self._pad = int(pad)
        self._c = np.zeros((self._pad + 1024, int(width)))  # coefficient j of sequence k: _c[j + pad - _coff, k]
        self._coff = 0  # coefficients dropped from the front of _c
        self._J = 0  # next free coefficient
        self._x = np.zeros((0, self.columns))  # desired rows from absolute sample index _x0
        self._x0 = 0
        self._n_in = 0
        self._n_out = 0
        self._finished = False
        self._hold = 0  # coefficients behind J kept open (not emitted) until finish: a subclass may revise them

    # -- coefficient buffer (absolute indices) ----------------------------------------------
    def _coef(self, j0: int, j1: int) -> np.ndarray:
        """Coefficients ``j0 .. j1 - 1`` of every sequence, ``(j1 - j0, width)`` (a view)."""
        o = self._pad - self._coff
        return self._c[j0 + o:j1 + o]

    def _coef_seq(self, j0: int, j1: int, k: int) -> np.ndarray:
        """Coefficients ``j0 .. j1 - 1`` of sequence ``k`` as a contiguous 1-D array."""
        return np.ascontiguousarray(self._coef(j0, j1)[:, k])

    def _set_coef(self, j0: int, values: np.ndarray, k: int | slice = slice(None)) -> None:
        """Store coefficients from ``j0`` on (rows of ``values``) of sequence(s) ``k``."""
        o = j0 + self._pad - self._coff
        self._c[o:o + np.shape(values)[0], k] = values

    def _reserve(self, n: int) -> None:
        """Room for ``n`` more coefficients beyond ``J`` (and a spline's support after them)."""
        need = self._J + self._pad - self._coff + n + self._m + 2
        if need > self._c.shape[0]:
            grow = max(need - self._c.shape[0], self._c.shape[0])
            self._c = np.concatenate([self._c, np.zeros((grow, self._c.shape[1]))])

    # -- input buffer (absolute sample indices) -------------------------------------------
    def _rows(self, i0: int, i1: int) -> np.ndarray:
        """Desired rows ``i0 .. i1 - 1``, ``(i1 - i0, columns)`` (a view)."""
        return self._x[i0 - self._x0:i1 - self._x0]

    def _windows_ready(self) -> int:
        """Windows ``J, J + n_up, ...`` whose last row has arrived."""
        j_max = (self._n_in - self.row0 - self._LC) // self._L  # window J needs rows up to J L + row0 + L_C - 1
        return 0 if j_max < self._J else (j_max - self._J) // self._nup + 1

    def _trim(self) -> None:
        """Drop desired rows and coefficients no later window or output sample needs (memory only)."""
        # the effort check (issue 16) reads the plan from a few samples before J L
        j_open = self._J - self._hold  # the first coefficient a later solve may revise
        keep_from = j_open * self._L + min(self.row0, 0) - 16 - self._x0
        if keep_from > TRIM:
            self._x = self._x[keep_from:]
            self._x0 += keep_from
        keep_j = min(j_open - self._pad, self._n_out // self._L - self._m) - 1
        cut = keep_j + self._pad - self._coff
        if cut > TRIM:
            self._c = self._c[cut:]
            self._coff += cut

    # -- output -----------------------------------------------------------------------------
    def _emit_spline(self, limit: int, seqs: tuple[int, ...] = (0,)) -> list[np.ndarray]:
        """The final samples of the spline of sequences ``seqs`` up to ``limit`` (samples ``q L + r``
        are final for ``q <= J - 1``, or ``J - 1 - hold`` before finish), one 1-D array per sequence."""
        L, m = self._L, self._m
        q0 = self._n_out // L
        nq = (self._J if self._finished else self._J - self._hold) - q0
        off = self._n_out - q0 * L
        outs = [evaluate_uniform(self._coef_seq(q0 - m, q0 + max(nq, 0), k), m, L, 0, nq, self._phase)[off:]
                for k in seqs]
        n = max(0, min(outs[0].size, limit - self._n_out))
        self._n_out += n
        return [o[:n] for o in outs]

    # -- protocol ---------------------------------------------------------------------------
    @property
    def latency(self) -> int:
        """Samples of preview needed beyond an emitted sample (at most)."""
        return self.row0 + self._LC + (self._nup + self._hold) * self._L

    def _solve(self, n_win: int) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _emit(self, limit: int):
        """The output samples that are final, up to ``limit`` (default: the spline of sequence 0)."""
        return self._emit_spline(limit)[0]

    def _solve_available(self) -> None:
        n_win = self._windows_ready()
        if n_win:
            self._reserve(n_win * self._nup)
            self._solve(n_win)

    def _push_rows(self, rows: np.ndarray):
        if self._finished:
            raise RuntimeError("push after finish")
        rows = np.asarray(rows, dtype=float).reshape(-1, self.columns)
        self._x = np.concatenate([self._x, rows])
        self._n_in += rows.shape[0]
        self._solve_available()
        out = self._emit(self._n_in)
        self._trim()
        return out

    def push(self, rows: np.ndarray):
        """Append desired rows (deviations from rest; 1-D if ``columns == 1``); return the output now final."""
        return self._push_rows(rows)

    def finish(self, tail: np.ndarray | None = None):
        """Solve the last windows with ``tail`` (default: the last row held) past the end; return the rest."""
        if self._finished:
            return self._emit(self._n_out)
        self._finished = True
        n = self._n_in
        if n == 0:
            return self._emit(0)
        reach = self.row0 + self._LC + self._nup * self._L  # a window's rows past its first sample
        need = (-(-n // self._L) + 1) * self._L + reach  # the windows that reach sample n - 1
        extra = max(0, need - n)
        last = self._x[-1] if self._x.shape[0] else np.zeros(self.columns)
        pad = np.repeat(np.asarray(last, dtype=float)[None], extra, axis=0)
        if tail is not None:
            tail = np.asarray(tail, dtype=float).reshape(-1, self.columns)[:extra]
            pad[:tail.shape[0]] = tail
            if tail.shape[0]:
                pad[tail.shape[0]:] = tail[-1]
        self._x = np.concatenate([self._x, pad])
        self._n_in += extra
        self._solve_available()
        return self._emit(n)
