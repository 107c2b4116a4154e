"""Piecewise-cubic trajectory pieces and their vectorised evaluation at sample instants.

A *piece* is a stretch of time over which the path parameter ``s`` along one
straight segment is a cubic: ``s(tau) = s0 + v0 tau + a0 tau^2/2 + j tau^3/6`` and the
position is ``p0 + d * s`` with ``p0, d`` four-vectors (x, y, z, e).  For an XYZ move
``d`` is the unit XYZ direction with the E rate per mm of path as its fourth entry;
for an E-only move ``d = (0, 0, 0, +-1)``; at rest ``d = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(slots=True)
class Pieces:
    """A time-ordered table of trajectory pieces (all arrays share the first dimension).

    Attributes
    ----------
    t0_s, dur_s : ndarray (n,)
        Start time and duration of each piece (contiguous: ``t0[i+1] == t0[i] + dur[i]``).
    s0_mm, v0_mm_s, a0_mm_s2, jerk_mm_s3 : ndarray (n,)
        Path-parameter state at the piece's start and its constant jerk.
    p0_mm, d : ndarray (n, 4)
        Segment start point and direction (see module docs).
    line : ndarray (n,) int64
        Source line of the move or stop.
    kind : ndarray (n,) int8
        :class:`gcode_fbs.gcode.model.MoveKind` value; -1 at rest.
    """

    t0_s: np.ndarray
    dur_s: np.ndarray
    s0_mm: np.ndarray
    v0_mm_s: np.ndarray
    a0_mm_s2: np.ndarray
    jerk_mm_s3: np.ndarray
    p0_mm: np.ndarray
    d: np.ndarray
    line: np.ndarray
    kind: np.ndarray

    @property
    def n(self) -> int:
        return int(self.t0_s.shape[0])

    @property
    def t_end_s(self) -> float:
        return float(self.t0_s[-1] + self.dur_s[-1]) if self.n else 0.0

    @staticmethod
    def concat(parts: list[Pieces]) -> Pieces:
        if len(parts) == 1:
            return parts[0]
        return Pieces(*(np.concatenate([getattr(p, f) for p in parts]) for f in Pieces.__slots__))

    def tail_from(self, t_s: float) -> Pieces:
        """The pieces that end after ``t_s`` (the rest can be dropped)."""
        keep = np.searchsorted(self.t0_s + self.dur_s, t_s, side="right")
        keep = min(int(keep), self.n - 1)
        return Pieces(*(getattr(self, f)[keep:] for f in Pieces.__slots__))

    def _counts(self, t_s: np.ndarray) -> np.ndarray:
        """Samples of ``t_s`` (sorted) in each piece; the samples before the first piece belong to it."""
        # t_s is sorted: count the samples of each piece and repeat (cheaper than a search per sample).
        first = np.searchsorted(t_s, self.t0_s, side="left")
        counts = np.diff(first, append=t_s.shape[0])
        counts[0] += first[0]
        return counts

    def _path_s(self, t_s: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``tau`` (time into each sample's piece) and the path parameter ``s`` at the samples."""
        # np.repeat per piece rather than gathering by a sample->piece index: much cheaper,
        # above all for the (n, 4) arrays (a row gather costs ~20x a repeat there).
        tau = t_s - np.repeat(self.t0_s, counts)
        np.clip(tau, 0.0, np.repeat(self.dur_s, counts), out=tau)
        # s = s0 + tau (v0 + tau (a0/2 + tau j/6)), in place; a0/2 and j/6 per piece (the same numbers).
        s = np.repeat(self.jerk_mm_s3 / 6, counts)
        s *= tau
        s += np.repeat(self.a0_mm_s2 / 2, counts)
        s *= tau
        s += np.repeat(self.v0_mm_s, counts)
        s *= tau
        s += np.repeat(self.s0_mm, counts)
        return tau, s

    def sample(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(xyz_mm (m, 3), e_mm (m,), line (m,), kind (m,))`` at the instants ``t_s`` (sorted, within
        the table): the numbers of :meth:`evaluate`'s ``pos_mm``, each column computed on its own
        (contiguous 1-D passes, no (m, 4) temporaries)."""
        counts = self._counts(t_s)
        _, s = self._path_s(t_s, counts)
        d, p0 = self.d, self.p0_mm
        xyz = np.empty((t_s.shape[0], 3))
        for k in range(3):
            col = np.repeat(d[:, k], counts)
            col *= s
            col += np.repeat(p0[:, k], counts)
            xyz[:, k] = col
        e = np.repeat(d[:, 3], counts)
        e *= s
        e += np.repeat(p0[:, 3], counts)
        return xyz, e, np.repeat(self.line, counts), np.repeat(self.kind, counts)

    def evaluate(self, t_s: np.ndarray, derivatives: bool = False) -> dict[str, np.ndarray]:
        """Positions (and optionally derivatives) at the instants ``t_s`` (sorted, within the table).

        Returns
        -------
        dict
            ``pos_mm`` (m, 4) x, y, z, e; ``line`` (m,); ``kind`` (m,); with
            ``derivatives``: ``speed_mm_s``, ``accel_mm_s2``, ``jerk_mm_s3`` (m,) along
            the path parameter and ``vel_mm_s``, ``acc_mm_s2``, ``jrk_mm_s3`` (m, 4) per axis.
        """
        counts = self._counts(t_s)
        tau, s = self._path_s(t_s, counts)
        d = np.repeat(self.d, counts, axis=0)
        out = {"pos_mm": np.repeat(self.p0_mm, counts, axis=0) + d * s[:, None],
               "line": np.repeat(self.line, counts), "kind": np.repeat(self.kind, counts)}
        if derivatives:
            v0 = np.repeat(self.v0_mm_s, counts)
            a0 = np.repeat(self.a0_mm_s2, counts)
            jk = np.repeat(self.jerk_mm_s3, counts)
            sp = v0 + tau * (a0 + tau * jk / 2)
            ac = a0 + tau * jk
            out.update(
                speed_mm_s=sp,
                accel_mm_s2=ac,
                jerk_mm_s3=jk,
                vel_mm_s=d * sp[:, None],
                acc_mm_s2=d * ac[:, None],
                jrk_mm_s3=d * jk[:, None],
            )
        return out
