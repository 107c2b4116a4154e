"""Motion lines (G0-G3) for the reader's interpreter: targets, feed, move kinds, arcs as chords.

Coordinates are machine coordinates (see :mod:`gcode_fbs.gcode.model`); the
interpreter that mixes this in holds the position ``x, y, z, e``, the offsets
``off``, the modes ``abs_xyz``, ``rel_e``, ``unit``, ``plane`` and the sticky
``feed_mm_s``.
"""

from __future__ import annotations

import math
import re

from ..errors import GcodeError
from .arcs import arc_chords, center_from_radius
from .model import Event, Move, MoveKind, Passthrough, Warning_

#: Feed used before the file sets one (Marlin's and Klipper's default, 25 mm/s).
DEFAULT_FEED_MM_MIN = 1500.0
#: Axis changes smaller than this (mm) are floating-point round-off of G92 offsets, not motion.
_SNAP_MM = 1e-9
#: Largest magnitude of a coordinate word (X Y Z E I J K R, mm) and of a machine X/Y/Z
#: position: 1 km.  Beyond it a number is a corrupt file, not a print (1e308 would make
#: the planner sample a move for longer than the universe has existed).
MAX_COORD_MM = 1.0e6
#: A single move feeding more filament than this (mm) gets a warning: typically a file
#: that starts mid-print with absolute E and no ``G92 E`` (E would run from 0).
MAX_E_STEP_MM = 500.0
#: Most extra full circles an arc's P word may ask for.
MAX_ARC_CIRCLES = 1000
# NaN / infinity spelled out after a word letter: Marlin's strtod would read them.
_NONFINITE = re.compile(r"([XYZEFIJKRP])[ \t]*([-+]?(?:nan|inf(?:inity)?))", re.IGNORECASE)
# A G0/G1 line the hot path may read with str.split and float.
_FAST_MOTION = re.compile(r"G[01](?:[ \t]+[XYZEF][-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+))+")



def _e_step_message(de: float) -> str:
    return (
        f"this move feeds {de:.1f} mm of filament at once: if the file starts mid-print with absolute E, "
        "add 'G92 E<position>' before it (E counts from 0 otherwise)"
    )


def _short(num: str) -> str:
    """A number's text for a message (a corrupt file may hold hundreds of digits)."""
    return num if len(num) <= 24 else f"{num[:12]}...({len(num)} characters)"


_TRAVEL, _EXTRUDE, _RETRACT, _UNRETRACT, _ZHOP = (
    MoveKind.TRAVEL,
    MoveKind.EXTRUDE,
    MoveKind.RETRACT,
    MoveKind.UNRETRACT,
    MoveKind.ZHOP,
)


class MotionMixin:
    """G0/G1/G2/G3 handling of :class:`gcode_fbs.gcode.reader._Interpreter`."""

    def _fast_linear(self, n: int, raw: bytes, code: str) -> list[Event] | None:
        """The hot path: a well-formed ``G0``/``G1`` line of X/Y/Z/E/F words (None: take the full path).

        Same arithmetic as :meth:`_linear` (with :meth:`_snap` and :meth:`_kind` written out);
        the line was checked by ``_FAST_MOTION``.
        """
        feed = self.feed_mm_s
        x0, y0, z0, e0 = x, y, z, e = self.x, self.y, self.z, self.e
        off = self.off
        unit = self.unit
        absolute = self.abs_xyz
        for w in code.split()[1:]:
            c = w[0]
            v = float(w[1:]) * unit
            if not -MAX_COORD_MM < v < MAX_COORD_MM:
                return None  # the full path reports it
            if c == "X":
                x = v + off[0] if absolute else x + v
            elif c == "Y":
                y = v + off[1] if absolute else y + v
            elif c == "E":
                e = e + v if self.rel_e else v + off[3]
            elif c == "Z":
                z = v + off[2] if absolute else z + v
            elif v > 0.0:
                feed = v / 60.0
            else:
                return None
        # _snap: round-off of the G92 offsets onto the current position
        if -_SNAP_MM < x - x0 < _SNAP_MM:
            x = x0
        if -_SNAP_MM < y - y0 < _SNAP_MM:
            y = y0
        if -_SNAP_MM < z - z0 < _SNAP_MM:
            z = z0
        if -_SNAP_MM < e - e0 < _SNAP_MM:
            e = e0
        if x == x0 and y == y0 and z == z0 and e == e0:
            self.feed_mm_s = feed
            return [Passthrough(n, raw)]
        if feed is None:
            return None
        if not (-MAX_COORD_MM < x < MAX_COORD_MM and -MAX_COORD_MM < y < MAX_COORD_MM
                and -MAX_COORD_MM < z < MAX_COORD_MM and -math.inf < e < math.inf):
            return None  # the full path reports it
        self.feed_mm_s = feed
        # _kind, from the differences of the snapped coordinates
        dx, dy, de = x - x0, y - y0, e - e0
        if de < 0.0:
            kind = _RETRACT
        elif dx != 0.0 or dy != 0.0:
            kind = _EXTRUDE if de > 0.0 else _TRAVEL
        else:
            kind = _UNRETRACT if de > 0.0 else _ZHOP
        self.x, self.y, self.z, self.e = x, y, z, e
        end = (x, y, z, e)
        if -MAX_E_STEP_MM < de < MAX_E_STEP_MM:
            return [Move(n, (x0, y0, z0, e0), end, feed, kind)]
        return [Move(n, (x0, y0, z0, e0), end, feed, kind), Warning_(n, _e_step_message(de))]

    def _feed_word(self, num: str, warn: list[str]) -> None:
        if not num:
            warn.append("F without a value ignored")
            return
        f = float(num) * self.unit / 60.0
        if f > 0.0 and math.isfinite(f):
            self.feed_mm_s = f
        else:
            warn.append(f"F{_short(num)} is not a positive feed rate; ignored")

    def _feed_now(self, warn: list[str]) -> float:
        if self.feed_mm_s is None:
            self.feed_mm_s = DEFAULT_FEED_MM_MIN / 60.0
            warn.append(f"motion before any F word: feed rate taken as F{DEFAULT_FEED_MM_MIN:g} (25 mm/s)")
        return self.feed_mm_s

    def _target(self, words: list[tuple[str, str, str]], warn: list[str], allowed: str) -> tuple | None:
        """Machine target (x, y, z, e) of the axis words, the F word applied; extra words returned."""
        x, y, z, e = self.x, self.y, self.z, self.e
        unit = self.unit
        off = self.off
        extra = {}
        absolute = self.abs_xyz
        for w, num, qs in words:
            if not num:
                if qs or w not in extra:
                    if w in "XYZEF":
                        warn.append(f"word {w} without a number ignored")
                        continue
                extra[w] = qs or True
                continue
            if w in "XYZEIJKR" and not abs(float(num) * unit) < MAX_COORD_MM:
                raise GcodeError(
                    f"{w}{_short(num)} is not a usable coordinate (|{w}| must be below {MAX_COORD_MM:g} mm)",
                    path=self.path, line=self._n,
                )
            if w == "X":
                x = float(num) * unit + off[0] if absolute else x + float(num) * unit
            elif w == "Y":
                y = float(num) * unit + off[1] if absolute else y + float(num) * unit
            elif w == "Z":
                z = float(num) * unit + off[2] if absolute else z + float(num) * unit
            elif w == "E":
                e = e + float(num) * unit if self.rel_e else float(num) * unit + off[3]
            elif w == "F":
                self._feed_word(num, warn)
            elif w in allowed:
                extra[w] = float(num)
            else:
                warn.append(f"unknown word {w}{num} ignored")
        for a, v in (("X", x), ("Y", y), ("Z", z)):
            if not -MAX_COORD_MM < v < MAX_COORD_MM:
                raise GcodeError(
                    f"the target {a} is {v:g} mm in machine coordinates (|{a}| must be below {MAX_COORD_MM:g}; "
                    "check the G92 offsets and relative moves before this line)",
                    path=self.path, line=self._n,
                )
        if not math.isfinite(e):
            raise GcodeError("the E position is not a finite number (check E words and G92 E before this line)",
                             path=self.path, line=self._n)
        x, y, z, e = self._snap(x, y, z, e)
        return x, y, z, e, extra

    def _snap(self, x: float, y: float, z: float, e: float) -> tuple[float, float, float, float]:
        """Snap round-off (G92 offsets) onto the current position, so "no motion" stays exactly no motion."""
        return (self.x if -_SNAP_MM < x - self.x < _SNAP_MM else x,
                self.y if -_SNAP_MM < y - self.y < _SNAP_MM else y,
                self.z if -_SNAP_MM < z - self.z < _SNAP_MM else z,
                self.e if -_SNAP_MM < e - self.e < _SNAP_MM else e)

    @staticmethod
    def _kind(dx: float, dy: float, dz: float, de: float) -> MoveKind:
        if de < 0.0:
            return _RETRACT
        if dx != 0.0 or dy != 0.0:
            return _EXTRUDE if de > 0.0 else _TRAVEL
        if de > 0.0:
            return _UNRETRACT
        return _ZHOP

    def _linear(self, n: int, raw: bytes, words: list, warn: list[str]) -> list[Event]:
        x, y, z, e, extra = self._target(words, warn, "SH")
        if "H" in extra and extra["H"] not in (0, 0.0):
            # RRF G1 H1/H2/H3: endstop-checking or raw motor moves.
            return self._barrier(n, raw, "G0/G1 with H (endstop or raw motor move) kept opaque")
        if "S" in extra:
            warn.append("S word of G0/G1 (laser power or Marlin endstop check) ignored")
        dx, dy, dz, de = x - self.x, y - self.y, z - self.z, e - self.e
        if dx == 0.0 and dy == 0.0 and dz == 0.0 and de == 0.0:
            return [Passthrough(n, raw)]
        f = self._feed_now(warn)
        start = (self.x, self.y, self.z, self.e)
        self.x, self.y, self.z, self.e = x, y, z, e
        if not -MAX_E_STEP_MM < de < MAX_E_STEP_MM:
            warn.append(_e_step_message(de))
        return [Move(n, start, (x, y, z, e), f, self._kind(dx, dy, dz, de))]

    def _arc(self, n: int, raw: bytes, clockwise: bool, words: list, warn: list[str]) -> list[Event]:
        x, y, z, e, extra = self._target(words, warn, "IJKRP")
        for k in "IJKRP":
            if k in extra and not isinstance(extra[k], float):
                return self._barrier(n, raw, f"G{3 - clockwise} word {k} has no number; kept opaque")
        unit = self.unit
        plane = self.plane
        start = (self.x, self.y, self.z, self.e)
        end = (x, y, z, e)
        # Axis indices (p, q, linear) and the offset letters for p and q.
        if plane == 17:
            ip, iq, il, lp, lq = 0, 1, 2, "I", "J"
        elif plane == 18:
            ip, iq, il, lp, lq = 2, 0, 1, "K", "I"
        else:
            ip, iq, il, lp, lq = 1, 2, 0, "J", "K"
        sp, sq = start[ip], start[iq]
        ep, eq = end[ip], end[iq]
        turns = 1
        if "P" in extra:
            # Marlin (ARC_P_CIRCLES): P = extra complete circles (LinuxCNC's P counts turns, P1 = none).
            if not 0 <= extra["P"] <= MAX_ARC_CIRCLES:
                raise GcodeError(f"arc P{extra['P']:g}: at most {MAX_ARC_CIRCLES} extra circles", path=self.path, line=n)
            circles = int(extra["P"])
            if circles != extra["P"]:
                return self._barrier(n, raw, f"arc P{extra['P']} must be a whole number of extra circles >= 0")
            turns = 1 + circles
        name = "G2" if clockwise else "G3"
        if "R" in extra:
            if lp in extra or lq in extra:
                warn.append(f"{name} has both R and I/J/K: R is used (as Marlin does)")
            try:
                center, clamped = center_from_radius((sp, sq), (ep, eq), extra["R"] * unit, clockwise)
            except ValueError as exc:
                return self._barrier(n, raw, f"{name}: {exc}; firmware ignores such an arc")
            if clamped:
                warn.append(f"{name} R is smaller than half the chord: drawn as a semicircle")
        elif lp in extra or lq in extra:
            center = (sp + extra.get(lp, 0.0) * unit, sq + extra.get(lq, 0.0) * unit)
        else:
            return self._barrier(n, raw, f"{name} without I/J/K or R for plane G{plane}; firmware ignores it")
        r0 = math.hypot(sp - center[0], sq - center[1])
        r1 = math.hypot(ep - center[0], eq - center[1])
        if r0 <= 1e-9:
            return self._barrier(n, raw, f"{name} with zero radius; firmware ignores it")
        if abs(r1 - r0) > max(0.005, 1e-3 * r0):
            warn.append(
                f"{name} end point is {abs(r1 - r0):.4g} mm off the circle (radius {r0:.4g} at the start,"
                f" {r1:.4g} at the end): drawn as a spiral"
            )
        f = self._feed_now(warn)
        points, fracs, lengths = arc_chords((sp, sq), (ep, eq), center, clockwise, self.tol_mm, turns)
        sl, el = start[il], end[il]
        dlin = el - sl
        de = e - start[3]
        out: list[Event] = []
        prev = start
        k = len(points)
        for i in range(k):
            pt = [0.0, 0.0, 0.0, 0.0]
            pt[ip], pt[iq] = points[i]
            fr = fracs[i]
            if i == k - 1:
                cur = end
            else:
                pt[il] = sl + dlin * fr
                pt[3] = start[3] + de * fr
                cur = (pt[0], pt[1], pt[2], pt[3])
            kind = self._kind(cur[0] - prev[0], cur[1] - prev[1], cur[2] - prev[2], cur[3] - prev[3])
            out.append(Move(n, prev, cur, f, kind, True, math.hypot(lengths[i], dlin / k)))
            prev = cur
        self.x, self.y, self.z, self.e = end
        return out

