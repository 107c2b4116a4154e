"""The stages ``process_file`` puts around the planner and the compensator (pure: no I/O).

- :func:`at_boundaries` -- settles the command on the path wherever the firmware may
  move by itself, and times the travels it plans itself (:func:`firmware_travel_s`);
- :func:`refuse_feed_override` -- an ``M220`` other than 100 % is refused (it would
  change the timing the compensation depends on);
- :class:`Realigner` -- pairs the compensator's delayed output with the planner's
  chunks, restarting the compensator at every mid-file ``G28``.
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from typing import Any

import numpy as np

from .compensation import Identity
from .errors import CompensationError, GcodeError, GcodeFbsError
from .gcode.model import FeedOverride, ModalState, Move, ObjectMark, Passthrough, StateChange, Stop
from .planning import Chunk, Reposition

__all__ = ["Realigner", "aligned", "at_boundaries", "firmware_travel_s", "refuse_feed_override"]


def aligned(align: Realigner, ch: Chunk, path: str) -> list[Chunk]:
    """``align.push(ch)``; a compensation error names the file and the chunk's first line, or for a bed's
    mass past its schedule (an error with ``payload_kg``) the line where the deposited mass got there."""
    try:
        return align.push(ch)
    except GcodeFbsError as exc:
        k = 0
        at_kg, pay = getattr(exc, "payload_kg", None), align.last_payload_kg
        if at_kg is not None and pay is not None and pay.size and pay[-1] >= at_kg:
            k = int(np.argmax(pay >= at_kg))
        raise exc.located(path, int(ch.line[k]) or None) from None


class Realigner:
    """Pairs the compensator's delayed output with the chunks it belongs to."""

    def __init__(self, compensator: Any, rebuild: Callable[[], Any] | None = None, deposit: Any = None):
        self.c = compensator
        #: with ``deposit`` (a :class:`~gcode_fbs.planning.deposition.DepositedMass`), a compensator that
        #: ``takes_payload`` gets the mass deposited at each sample beside the samples
        self.deposit = deposit
        self.last_payload_kg: np.ndarray | None = None  # the deposited mass of the last chunk pushed
        #: with ``rebuild``, a fresh compensator takes over at every Reposition (a G28 in the
        #: middle of the file): the machine homes there, so no correction may stream across
        #: the jump of the planned position (the old one finishes first).
        self.rebuild = rebuild
        self.n_in_c = 0  # samples pushed into the current compensator
        self.pending: collections.deque[Chunk] = collections.deque()
        self.buf: list[np.ndarray] = []
        self.nbuf = 0
        self.n_in = 0
        self.n_out = 0
        self.c_start = 0  # absolute index of the current compensator's first sample
        self._old_failures: list[tuple[int, str, Any]] = []

    def effort_failures(self) -> list[tuple[int, str, Any]]:
        """``(absolute sample, axis, EffortFailure)`` of the windows whose command could not meet the
        actuator bounds (issue 16), from every compensator so far."""
        cur = getattr(self.c, "effort_failures", None)
        now = [(self.c_start + f.sample, axis, f) for axis, f in cur()] if cur else []
        return self._old_failures + now

    def _take(self, out: np.ndarray) -> list[Chunk]:
        out = np.asarray(out, dtype=float).reshape(-1, 3)
        if out.shape[0]:
            self.buf.append(out)
            self.nbuf += out.shape[0]
        ready = []
        while self.pending and self.nbuf >= len(self.pending[0]):
            ch = self.pending.popleft()
            cat = np.concatenate(self.buf) if len(self.buf) > 1 else self.buf[0]
            cmd = cat[: len(ch)]
            if cmd is not ch.xyz_mm:
                ch.planned_xyz_mm = ch.xyz_mm
                ch.xyz_mm = cmd
            rest = cat[len(ch) :]
            self.buf = [rest] if rest.shape[0] else []
            self.nbuf = rest.shape[0]
            ready.append(ch)
        return ready

    def push(self, ch: Chunk) -> list[Chunk]:
        if isinstance(self.c, Identity):  # --compensation none: the plan is the command, nothing to pair
            self.n_in += len(ch)
            self.n_out += len(ch)
            return [ch]
        self.pending.append(ch)
        self.n_in += len(ch)
        n = len(ch)
        pay = self.deposit.push(ch.e_mm) if self.deposit is not None else None
        self.last_payload_kg = pay
        cuts: list[int] = []
        if self.rebuild is not None and ch.markers:
            cuts = sorted({mk.index - ch.start_index for mk in ch.markers
                           if isinstance(mk.event, Reposition) and 0 <= mk.index - ch.start_index < n})
        if not cuts:
            out = self.c.push(ch.xyz_mm) if pay is None else self.c.push(ch.xyz_mm, pay)
            self.n_out += len(out)
            self.n_in_c += n
            return self._take(out)
        ready: list[Chunk] = []
        lo = 0
        for k in [*cuts, n]:
            if k > lo:
                out = self.c.push(ch.xyz_mm[lo:k]) if pay is None else self.c.push(ch.xyz_mm[lo:k], pay[lo:k])
                self.n_out += len(out)
                self.n_in_c += k - lo
                ready += self._take(out)
            if k < n and self.n_in_c:
                out = self.c.finish()  # the sample at k is the first at the new position
                self.n_out += len(out)
                ready += self._take(out)
                self._old_failures = self.effort_failures()
                self.c = self.rebuild()
                self.c_start = self.n_in - n + k
                self.n_in_c = 0
            lo = k
        return ready

    def finish(self) -> list[Chunk]:
        if isinstance(self.c, Identity):
            return []
        out = self.c.finish()
        self.n_out += len(out)
        ready = self._take(out)
        if self.n_out != self.n_in:
            raise CompensationError(f"the compensator returned {self.n_out} samples for {self.n_in}; they must match")
        return ready


def _xyz_offset_changes(prev: Any, ev: Any) -> bool:
    return isinstance(ev, StateChange) and tuple(ev.state.offset_mm[:3]) != tuple(prev.offset_mm[:3])


def firmware_travel_s(distance_mm: float, feed_mm_s: float, normal: Any) -> float:
    """How long the firmware takes for a travel it plans itself: a trapezoid at its normal limits, from rest to rest."""
    v = min(feed_mm_s, normal.velocity_mm_s) if feed_mm_s > 0 else normal.velocity_mm_s
    a = normal.travel_accel_mm_s2
    if distance_mm <= 0 or v <= 0 or a <= 0:
        return 0.0
    if distance_mm >= v * v / a:
        return distance_mm / v + v / a
    return 2.0 * (distance_mm / a) ** 0.5


def at_boundaries(events: Any, settle_s: float, normal: Any):
    """Settle the command on the path wherever the firmware may move by itself, and time its own travels.

    With compensation the command leads and lags the planned path; where the firmware
    takes over (a line with ``Passthrough.firmware_moves``: homing, parking, pauses,
    macros, the travel after an object's end), stops the motion itself (a dwell ``G4``,
    ``M400``, a heating wait: any line with a ``Stop``; Klipper flushes its look-ahead
    there) or may skip what follows (an object's start and end), the command must be at
    rest on the path, so a ``Stop`` of ``settle_s`` goes before that line when XYZ moved
    since the last such rest.  A G92
    that changes X, Y or Z is bracketed by rests (the firmware sets the new position
    where its *commanded* position is).  A travel the firmware plans (``Stop('travel')``)
    gets its duration at the normal limits as its dwell (``normal`` is None: leave it).
    """
    state = ModalState()
    held: Any = None
    moved = False  # XYZ motion since the last rest on the path
    for ev in events:
        t = type(ev)
        if t is Move:
            s, e = ev.start, ev.end
            if not moved and (s[0] != e[0] or s[1] != e[1] or s[2] != e[2]):
                moved = True
        elif t is Stop and ev.reason == "travel" and normal is not None:
            ev = Stop(ev.line, firmware_travel_s(ev.travel_mm, ev.feed_mm_s, normal), "travel", ev.travel_mm,
                      ev.feed_mm_s)
        if held is not None:
            if held.firmware_moves or (ev.line == held.line and (t is Stop and ev.reason != "travel"
                                                                 or t is ObjectMark and ev.kind in ("start", "end"))):
                if moved and settle_s > 0:
                    yield Stop(held.line, settle_s, "sync")
                moved = False
                yield held
                yield ev
                held = None
                continue
            if _xyz_offset_changes(state, ev) and ev.line == held.line and settle_s > 0:
                yield Stop(held.line, settle_s, "sync")
                yield held
                yield ev
                yield Stop(held.line, settle_s, "sync")
                state = ev.state
                held = None
                moved = False
                continue
            yield held
            held = None
        if t is Passthrough:
            held = ev
            continue
        if t is StateChange:
            state = ev.state
        yield ev
    if held is not None:
        yield held


def refuse_feed_override(events: Any, path: str):
    for ev in events:
        if type(ev) is FeedOverride and ev.percent != 100:
            raise GcodeError(f"M220 S{ev.percent:g} scales every feed rate by {ev.percent:g} %, which would change the "
                             "timing the compensation depends on: remove the line (the output sets M220 S100)",
                             path=path, line=ev.line)
        yield ev
