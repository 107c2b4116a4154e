"""Object labels: which lines start and end an object the firmware may be told to skip.

Three spellings are read (``ObjectMark`` events follow the line's ``Passthrough``):

- Klipper ``EXCLUDE_OBJECT_DEFINE NAME=..``, ``EXCLUDE_OBJECT_START NAME=..``,
  ``EXCLUDE_OBJECT_END [NAME=..]``; ``EXCLUDE_OBJECT NAME=..`` cancels one.
- Marlin / RepRapFirmware ``M486 T<count>`` (define), ``M486 S<id> [A<name>]`` (start; it
  also ends the object before), ``M486 S-1`` (end); ``M486 P<id>``, ``M486 C`` cancel.
- PrusaSlicer's ``; printing object NAME id:N copy M`` / ``; stop printing object ...``
  comments (what OctoPrint's Cancel Objects plugin reads).

A cancelled object's moves are skipped by the firmware; the head then goes from where the
last kept move left it to where the next kept *XY* move goes (Klipper's
``exclude_object.py`` keeps an offset until the first XY move away from the excluded
object's last position; Marlin simply resumes at the next kept move).  The reader makes
that jump a line the firmware plans at its normal limits: the first travel (XY motion,
no extrusion) after an object's end is passed through verbatim as firmware motion
(``Passthrough(firmware_moves=True)`` + ``Stop("travel")`` carrying its length and feed), and
the position continues from its end.
"""

from __future__ import annotations

import re

from ..errors import GcodeError
from .model import Event, Move, MoveKind, ObjectMark, Passthrough, Stop, Warning_

_PRUSA_START = re.compile(r";\s*printing object\s+(.*?)\s*$")
_PRUSA_END = re.compile(r";\s*stop printing object\s*(.*?)\s*$")
_NAME_ARG = re.compile(r'NAME=("[^"]*"|\S+)', re.IGNORECASE)
_M486_WORD = re.compile(r"([A-Za-z])\s*(\"[^\"]*\"|[^\sA-Za-z;]*)")


def _boundary(n: int, raw: bytes) -> Passthrough:
    """An object's start or end: the firmware may stop and skip from here, so it runs at the normal limits."""
    return Passthrough(n, raw, firmware_moves=True)


def is_object_comment(stripped: str) -> bool:
    """Cheap test: could this comment-only line be a PrusaSlicer object label?"""
    return "printing object" in stripped


class ObjectTracker:
    """Object state across lines: open object, defined names, the pending jump after an end.

    Slicers that write firmware labels often keep their comments too (PrusaSlicer 2.6+
    writes both), so comments and firmware labels are tracked as two channels: each is
    checked for pairing on its own.  With ``jumps`` the first travel after an object's end
    becomes firmware motion (the pipeline's reading; ``inspect`` and the firmware models
    read it as the move it is).
    """

    def __init__(self, path: str | None, jumps: bool = False):
        self.path = path
        self.jumps = jumps
        self.defined: set[str] = set()
        self.open: dict[str, tuple[str, int]] = {}  # channel ('comment' | 'firmware') -> (name, line)
        #: after an object's end: the next XY travel becomes firmware motion
        self.pending_jump = False
        self.seen = False

    @property
    def current(self) -> str | None:
        cur = self.open.get("firmware") or self.open.get("comment")
        return cur[0] if cur else None

    # ---- label lines

    def comment(self, n: int, raw: bytes, text: str) -> list[Event] | None:
        m = _PRUSA_END.match(text)
        if m is not None:
            return self._end(n, raw, m.group(1) or self._open_name("comment"), "comment")
        m = _PRUSA_START.match(text)
        if m is not None:
            return self._start(n, raw, m.group(1), "comment")
        return None

    def _open_name(self, channel: str) -> str:
        cur = self.open.get(channel)
        return cur[0] if cur else ""

    def klipper(self, n: int, raw: bytes, name: str, args: str) -> list[Event]:
        m = _NAME_ARG.search(args)
        label = m.group(1).strip('"') if m else None
        if name == "EXCLUDE_OBJECT_DEFINE":
            if label is None:
                return [Passthrough(n, raw), Warning_(n, "EXCLUDE_OBJECT_DEFINE without NAME=")]
            self.defined.add(label.upper())
            return [Passthrough(n, raw), ObjectMark(n, label, "define")]  # before the first move: plain
        if name == "EXCLUDE_OBJECT_START":
            if label is None:
                return [Passthrough(n, raw), Warning_(n, "EXCLUDE_OBJECT_START without NAME=: Klipper cannot skip it")]
            out = self._start(n, raw, label, "firmware")
            if self.defined and label.upper() not in self.defined:
                out.append(Warning_(n, f"object {label!r} was never defined by EXCLUDE_OBJECT_DEFINE"))
            return out
        if name == "EXCLUDE_OBJECT_END":
            return self._end(n, raw, label if label is not None else self._open_name("firmware"), "firmware")
        # EXCLUDE_OBJECT: with NAME= (or CURRENT=1) it cancels an object; alone it lists them
        if label is not None or re.search(r"CURRENT\s*=\s*1", args, re.IGNORECASE):
            raise self._cancel_error(n, raw)
        return [Passthrough(n, raw)]

    def m486(self, n: int, raw: bytes, code: str) -> list[Event]:
        words = {k.upper(): v for k, v in _M486_WORD.findall(code[4:])}
        if "P" in words or "C" in words or "U" in words:
            raise self._cancel_error(n, raw)
        if "T" in words:
            return [Passthrough(n, raw), ObjectMark(n, f"count {words['T']}", "define")]
        if "S" in words:
            try:
                ident = int(float(words["S"]))
            except ValueError:
                return [Passthrough(n, raw), Warning_(n, f"M486 S{words['S']}: not an object number")]
            if ident < 0:
                return self._end(n, raw, self._open_name("firmware"), "firmware")
            name = words.get("A", "").strip('"') or str(ident)
            out: list[Event] = [_boundary(n, raw)]
            if "firmware" in self.open:  # M486 S<id> ends the object before
                out.append(ObjectMark(n, self.open.pop("firmware")[0], "end"))
                self.pending_jump = self.jumps
            rest = self._start(n, raw, name, "firmware")
            return out + rest[1:]
        return [Passthrough(n, raw)]

    def _start(self, n: int, raw: bytes, name: str, channel: str) -> list[Event]:
        self.seen = True
        out: list[Event] = [_boundary(n, raw), ObjectMark(n, name, "start")]
        cur = self.open.get(channel)
        if cur is not None:
            out.append(Warning_(n, f"object {name!r} starts while {cur[0]!r} (line {cur[1]}) "
                                   "has not ended: a firmware skipping one would skip the other's moves too"))
        self.open[channel] = (name, n)
        return out

    def _end(self, n: int, raw: bytes, name: str, channel: str) -> list[Event]:
        out: list[Event] = [_boundary(n, raw), ObjectMark(n, name, "end")]
        cur = self.open.pop(channel, None)
        if cur is None:
            out.append(Warning_(n, f"object {name!r} ends here but never started"))
        elif name and name.upper() != cur[0].upper():
            out.append(Warning_(n, f"object {name!r} ends here but the open object is {cur[0]!r} (line {cur[1]})"))
        self.pending_jump = self.jumps
        return out

    def _cancel_error(self, n: int, raw: bytes) -> GcodeError:
        text = raw.decode("utf-8", "replace").strip()
        return GcodeError(f"{text!r} cancels an object inside the file: the firmware would skip moves whose timing "
                          "the compensation depends on; remove the line (cancel objects on the printer instead)",
                          path=self.path, line=n)

    # ---- the jump after an object's end

    def after_end(self, n: int, raw: bytes, out: list[Event]) -> list[Event]:
        """The events of a motion line while a jump is pending: the first XY travel becomes firmware motion."""
        moves = [ev for ev in out if type(ev) is Move]
        if not moves:
            return out
        xy = any(mv.end[0] != mv.start[0] or mv.end[1] != mv.start[1] for mv in moves)
        if not xy:
            return out  # a lift or a retraction: the jump is still to come
        self.pending_jump = False
        if any(mv.kind is not MoveKind.TRAVEL for mv in moves) or any(mv.arc for mv in moves):
            return out + [Warning_(n, "the first XY move after an object's end is not a straight travel: if that "
                                      "object is cancelled, the firmware's jump to here runs at our raised limits")]
        a, b = moves[0].start, moves[-1].end
        dist = sum((q - p) ** 2 for p, q in zip(a[:3], b[:3])) ** 0.5
        rest = [ev for ev in out if type(ev) is not Move]
        return [Passthrough(n, raw, firmware_moves=True), Stop(n, 0.0, "travel", dist, moves[-1].feed_mm_s), *rest]

    def finish(self, n: int) -> list[Event]:
        return [Warning_(line, f"object {name!r} starts here and never ends") for name, line in self.open.values()]
