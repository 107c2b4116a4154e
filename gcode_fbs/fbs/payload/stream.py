"""The window stream of a mass-scheduled axis: Eq. (B.3) with the model of each window's level.

Each window ``J`` (rows ``J L + r0 ..``) takes the level of the payload deposited at
its first row and commits ``p = K_k x_C - M_k p_P`` with that level's fixed matrices
(Eq. B.3).  Where the level changes, the coefficients already committed were
computed with the previous model; they enter the next windows through the new
``N_PC`` as they are (a plain switch, as the delta's controller (c) does, Sec. 4.2.2).
At the default step of 0.25 % in frequency that is measured negligible (see
``tests/fbs/test_payload_fbs.py`` and the README's table) against the thesis's
switching compensation (Eq. 4.10, 4.14-4.19), which is therefore not applied here.

Within a run of windows on one level the recursion is applied as :mod:`..core.lti`
does, unrolled into its FIR over the windows (one matrix product for the run);
for the first windows after a switch (as many as the FIR is long) it runs window by
window, so every committed coefficient obeys the recursion with the level's own
``M_k`` and the older levels' coefficients as its past.
"""

from __future__ import annotations

import numpy as np

from ..core.stream import WindowStream
from .levels import MassLevels


class ScheduledLtiStream(WindowStream):
    """Streaming windowed FBS of one scalar signal through a plant that moves with the payload.

    ``push(target, payload_kg)``: desired samples (deviations from the starting rest) and
    the payload deposited at each of them (kg, same length); returns the command samples
    that are final.  ``finish()`` as :class:`~..core.lti.LtiFbsStream` (the last level held).
    """

    def __init__(self, levels: MassLevels):
        s = levels.settings
        super().__init__(s, levels.row0, max(levels.n_past_max, s.degree), 1, 1)
        self.levels = levels
        self._chg_at = np.zeros(1, dtype=np.int64)  # absolute sample where each level starts
        self._chg_lev = np.zeros(1, dtype=np.int64)
        self._lev = 0  # the level of the last pushed sample
        self._run_level = 0  # level of the last solved window
        self._run_len = 0  # windows solved on it since the last switch
        self._u_hist = np.zeros((0, self._nup))
        self.switches = 0

    # -- the level of each sample ------------------------------------------------------------
    def _record_levels(self, payload_kg: np.ndarray, first: int) -> None:
        lev = self.levels.level_of(payload_kg)
        prev = np.concatenate([[self._lev], lev[:-1]])
        at = np.flatnonzero(lev != prev)
        if at.size:
            self._chg_at = np.concatenate([self._chg_at, first + at])
            self._chg_lev = np.concatenate([self._chg_lev, lev[at]])
            self._lev = int(lev[-1])
            if self._chg_at.size > 64:  # keep the changes the windows still to come may read
                keep = max(0, int(np.searchsorted(self._chg_at, self._J * self._L + self.row0, "right")) - 1)
                self._chg_at, self._chg_lev = self._chg_at[keep:], self._chg_lev[keep:]

    def _window_levels(self, starts: np.ndarray) -> np.ndarray:
        return self._chg_lev[np.searchsorted(self._chg_at, starts, "right") - 1]

    def push(self, rows: np.ndarray, payload_kg: np.ndarray | None = None):
        rows = np.asarray(rows, dtype=float).ravel()
        if payload_kg is None:
            pay = np.full(rows.size, self.levels.payload_of(self._lev))
        else:
            pay = np.asarray(payload_kg, dtype=float).ravel()
            if pay.shape != rows.shape:
                raise ValueError(f"payload_kg has {pay.size} samples for {rows.size} targets")
        if rows.size:
            self._record_levels(pay, self._n_in)
        return self._push_rows(rows)

    # -- Eq. B.3 per run of one level ---------------------------------------------------------
    def _solve(self, n_win: int) -> None:
        L, nup = self._L, self._nup
        starts = (self._J + np.arange(n_win) * nup) * L + self.row0
        lev = self._window_levels(starts)
        cut = np.flatnonzero(np.diff(lev)) + 1
        lo = 0
        for hi in [*cut.tolist(), n_win]:
            self._solve_run(starts[lo:hi], int(lev[lo]))
            lo = hi

    def _solve_run(self, starts: np.ndarray, level: int) -> None:
        solver = self.levels.solver(level)
        if level != self._run_level:
            self._run_level, self._run_len = level, 0
            self._u_hist = np.zeros((0, self._nup))
            self.switches += 1
        view = np.lib.stride_tricks.sliding_window_view(self._x[:, 0], self._LC)
        u = view[starts - self._x0] @ solver.gain.T  # K_k x_C of every window of the run
        fir = solver.recursion_fir
        k_len = 0 if fir is None else fir.shape[0]
        n = u.shape[0]
        # window by window until the FIR's history holds this level's windows only
        n_loop = n if fir is None else min(n, max(0, k_len - self._run_len))
        n_p, M = solver.n_past, solver.past_gain
        j = self._J
        for w in range(n_loop):  # p = u - M p_past (Eq. B.3), the past as committed (any level)
            self._set_coef(j, u[w] - M @ self._coef_seq(j - n_p, j, 0), 0)
            j += self._nup
        if n_loop < n:
            # p_w = sum_k R_k u_(w-k): the recursion unrolled, as LtiFbsStream applies it
            uu = np.concatenate([self._u_hist, u])
            start = uu.shape[0] - (n - n_loop) - (k_len - 1)
            stacked = np.lib.stride_tricks.sliding_window_view(uu[start:], (k_len, self._nup))[:, 0]
            pw = stacked.reshape(n - n_loop, -1) @ solver.recursion_stack
            self._set_coef(j, pw.ravel(), 0)
        if k_len > 1:
            self._u_hist = np.concatenate([self._u_hist, u])[-(k_len - 1):]
        self._run_len += n
        self._J += n * self._nup
