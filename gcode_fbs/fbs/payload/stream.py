"""The window stream of a mass-scheduled axis: Eq. (B.3) with the model of each window's level.

Each window ``J`` (rows ``J L + r0 ..``) takes the level of the payload deposited at
its first row and commits ``p = K_k x_C - M_k p_P`` with that level's fixed matrices
(Eq. B.3).  Where the level changes, the coefficients already committed were
computed with the previous model; they enter the next windows through the new
``N_PC`` as they are (a plain switch, as the delta's controller (c) does, Sec. 4.2.2).
At the default steps that is measured negligible (see ``tests/fbs/test_payload_fbs.py``
and the README's table) against the thesis's switching compensation (Eq. 4.10,
4.14-4.19), which is therefore not applied here.

A run of windows on one level is :class:`~..core.lti.LtiFbsStream`'s solve with that
level's solver (and its effort ladder, :mod:`..core.effort`): the recursion unrolled
into its FIR over the windows.  At a switch the FIR's history is rewritten as the new
level's recursion input of the windows already committed, ``u = p + M_k p_P`` (Eq. B.3
solved for ``u``), so the unrolled solve continues exactly the recursion with the new
``M_k`` and the older levels' coefficients as its past.
"""

from __future__ import annotations

import numpy as np

from ..core.lti import LtiFbsStream
from .levels import MassLevels

#: windows an unrolled recursion may span (:func:`~..core.lti.recursion_fir`'s ``max_windows``)
MAX_FIR_WINDOWS = 64


class ScheduledLtiStream(LtiFbsStream):
    """Streaming windowed FBS of one scalar signal through a plant that moves with the payload.

    ``push(target, payload_kg)``: desired samples (deviations from the starting rest) and
    the payload deposited at each of them (kg, same length); returns the command samples
    that are final.  ``finish()`` as :class:`~..core.lti.LtiFbsStream` (the last level held).
    """

    def __init__(self, levels: MassLevels):
        super().__init__(levels.solver(0), effort=levels.limiter(0))
        s = levels.settings
        # a switch reads the committed coefficients of the FIR's windows and the past of each
        # (u = p + M_k p_P): the buffer keeps that much (rest, zero, before the first)
        self._pad = max(levels.n_past_max, s.degree) + MAX_FIR_WINDOWS * s.update
        self._c = np.zeros((self._pad + 1024, 1))
        self.levels = levels
        self._chg_at = np.zeros(1, dtype=np.int64)  # absolute sample where each level starts
        self._chg_lev = np.zeros(1, dtype=np.int64)
        self._lev = 0  # the level of the last pushed sample
        self._level = 0  # the level of the solver in use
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
    def _use(self, level: int) -> None:
        """Solve the next windows with ``level``'s solver and ladder (a plain switch)."""
        if level == self._level:
            return
        solver = self.levels.solver(level)
        self.solver, self.effort = solver, self.levels.limiter(level)
        fir = solver.recursion_fir
        self._stack_all = None if (self.effort is None or fir is None) else self._full_stack()
        k = 0 if fir is None else fir.shape[0] - 1
        # the windows the FIR reads, as the new level's recursion input: u = p + M_k p_P (Eq. B.3)
        n_p, nup = solver.n_past, self._nup
        c = self._coef_seq(self._J - k * nup - n_p, self._J, 0)
        if k and n_p:
            past = np.lib.stride_tricks.sliding_window_view(c[:c.size - nup], n_p)[::nup]  # (k, n_p), oldest first
            self._u_hist = c[n_p:].reshape(k, nup) + past @ solver.past_gain.T
        else:
            self._u_hist = c[n_p:].reshape(k, nup)
        self._level = level
        self.switches += 1

    def _solve(self, n_win: int) -> None:
        L, nup = self._L, self._nup
        starts = (self._J + np.arange(n_win) * nup) * L + self.row0
        lev = self._window_levels(starts)
        cut = np.flatnonzero(np.diff(lev)) + 1
        lo = 0
        for hi in [*cut.tolist(), n_win]:
            self._use(int(lev[lo]))
            super()._solve(hi - lo)
            lo = hi
