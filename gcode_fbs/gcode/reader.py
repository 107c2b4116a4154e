"""The lossless, streaming G-code reader: bytes in, :mod:`gcode_fbs.gcode.model` events out.

Every source line is kept byte for byte: a line that commands no motion comes
out as one ``Passthrough`` carrying its raw bytes (terminator included); a
motion line as one or more ``Move`` records (an arc as its chords), all with
the line's 1-based number.  Records the line implies follow it, in this order:
``Stop`` / ``LimitChange``, then ``StateChange`` (only when the modal state
changed), then ``Warning_``.

Interpretation rules (the choices where firmware differs are marked *flavour*):

- Motion: G0 and G1 share the sticky F (as in Marlin and Klipper).  Before the
  first F the feed is :data:`DEFAULT_FEED_MM_MIN` (Marlin's and Klipper's
  default) with a warning.  A motion line that moves no axis (``G1 F1200``,
  ``G1 X10`` at X10) is a ``Passthrough``.
- Arcs G2/G3 in the plane of G17/G18/G19 (points ``(x, y)``, ``(z, x)``,
  ``(y, z)``), I/J/K relative to the start, or R (> 0: at most 180 degrees;
  < 0: more), coinciding end points with I/J/K = a full circle, P = extra full
  circles (Marlin's ARC_P_CIRCLES; LinuxCNC counts P differently); the
  third axis and E move linearly with the angle.  Chords are within
  ``arc_tolerance_mm`` of the arc (:mod:`gcode_fbs.gcode.arcs`).
- G90/G91, M82/M83.  *Flavour*: in Marlin and Klipper G91 also makes E
  relative (and G90 returns E to the M82/M83 mode); in RepRapFirmware only
  M82/M83 set the E mode.  ``ModalState.absolute_e`` is the *effective* E mode.
- G92 sets the logical position of the named axes (``G92`` alone: all axes to
  0 in Klipper, nothing elsewhere, with a warning); G92.1 clears the offsets.
- G20/G21: inches are converted to mm (F in inch/min too).
- G28: ``Passthrough`` + ``Stop("home")``; the homed axes (all when none is
  named) are then at ``home_mm`` in machine coordinates and their G92 offset is
  cleared (as Marlin and Klipper do), so a ``StateChange`` follows when an
  offset was set.
- G4 P<ms> / S<s>: ``Stop(dwell_s, "dwell")`` (S wins, as in Marlin).
- G10/G11 without P/L words: firmware retraction.  The firmware moves only the
  extruder, by an amount its own settings hold, so the XYZ position and the
  file's E coordinate do not change: ``Passthrough`` + ``Stop("sync")`` (XYZ
  motion comes to rest while it retracts).  G10 with P or L sets tool offsets
  or temperatures (RRF): a plain ``Passthrough``.
- T<n>: ``Passthrough`` + ``Stop("tool")`` + ``StateChange(tool=n)``.
- M400, heating waits (M109/M190/M116/TEMPERATURE_WAIT), M0/M1, M18/M84:
  ``Stop("sync")``; M2/M30 ``Stop("end")``.
- Limit lines M201/M203/M204/M205 (and RRF M566), Klipper
  ``SET_VELOCITY_LIMIT``: ``Passthrough`` + ``LimitChange`` (see
  :func:`gcode_fbs.gcode._commands.limit_values` for the mapping).  *Flavour*:
  M203 is mm/min in RepRapFirmware, mm/s elsewhere.
- Commands with which the firmware moves the head itself (G29 probing, G27,
  M600 ...) and every line the reader cannot interpret are kept opaque:
  ``Passthrough(barrier=True)`` + ``Stop("barrier")`` (plus a warning when
  unknown).  The position afterwards is taken as unchanged.
- Only the first command of a line is interpreted (as Marlin and Klipper do),
  with a warning when there are more.

The flavour is ``"marlin"``, ``"klipper"`` or ``"rrf"``; ``"auto"`` (the
default) reads it from the header (Cura ``;FLAVOR:``) or from the PrusaSlicer /
SuperSlicer / OrcaSlicer config block at the end of the file
(``; gcode_flavor = ...``), and falls back to Marlin.

Lexical rules (comments ``;`` and ``( )``, ``N`` numbers, ``*`` checksums,
quoted strings, ``X1e-3``, ``Y1.``, words without spaces) are those of
:mod:`gcode_fbs.gcode._lexer`.  Bytes that are not UTF-8 are kept verbatim and
read as unknown characters, with a warning; a UTF-8 BOM on line 1 is ignored
for interpretation.  :class:`~gcode_fbs.errors.GcodeError` is raised only for
input that is not text G-code (a NUL byte, binary ``.bgcode``, a line over
:data:`MAX_LINE_BYTES`) or cannot be opened, and for a motion line no machine
could execute: a coordinate spelled ``nan``/``inf``, a coordinate word or a
machine X/Y/Z position of magnitude :data:`~gcode_fbs.gcode._motion.MAX_COORD_MM`
(1 km) or more, an arc asking for more than 1000 extra circles; everything
else is a warning.

Parsing: plain ``G0``/``G1`` lines of X/Y/Z/E/F words take a ``str.split``
hot path; other G0-G3 lines the tokenizer of :mod:`gcode_fbs.gcode._lexer`
(a property test checks that both give the same events).  The parameters of
the other G/M/T commands are interpreted by ``gcodeparser`` on a cleaned line
(comment, line number, checksum, sub-code and quoted strings removed, numbers
in plain decimal), which sidesteps its known losses; results are cached per
distinct line, so its cost stays off the hot path.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Iterator
from typing import BinaryIO

import gcodeparser

from ..errors import GcodeError
from . import _commands as C, _lexer as L
from ._motion import _FAST_MOTION, _NONFINITE, DEFAULT_FEED_MM_MIN, MotionMixin
from ._objects import ObjectTracker
from ._source import FLAVORS, MAX_LINE_BYTES, _source_name, detect_flavor, iter_raw_lines, slicer_config
from .model import (
    Event,
    FeedOverride,
    LimitChange,
    ModalState,
    Move,
    Passthrough,
    StateChange,
    Stop,
    Warning_,
)

__all__ = [
    "iter_raw_lines",
    "read_events",
    "detect_flavor",
    "slicer_config",
    "DEFAULT_FEED_MM_MIN",
    "FLAVORS",
    "MAX_LINE_BYTES",
]

INCH_MM = 25.4
_BOM = "\ufeff"
_NUL = b"\0"


# --------------------------------------------------------------------------- gcodeparser


def _plain_number(num: str) -> str:
    """Decimal text gcodeparser reads as we do (no exponent, no trailing point)."""
    if "e" in num or num.endswith(".") or num in ("+", "-", ".", "+.", "-."):
        return repr(float(num)) if "e" not in num else f"{float(num):.12f}"
    return num


@functools.lru_cache(maxsize=4096)
def _gp_params(cleaned: str) -> tuple[tuple[str, object], ...]:
    """Parameters of one cleaned G/M/T line, as gcodeparser reads them."""
    parsed = list(gcodeparser.parse_gcode_lines(cleaned))
    if len(parsed) != 1:
        return ()
    return tuple(parsed[0].params.items())


def _params(letter: str, number: str, words: list[tuple[str, str, str]]) -> dict[str, object]:
    """Word values of a non-motion command: numbers via gcodeparser, strings kept."""
    parts = [f"{letter}{number}"]
    strings: dict[str, object] = {}
    for w, num, qs in words:
        if qs:
            strings[w] = qs[1:-1].replace('""', '"')
        elif num:
            parts.append(f"{w}{_plain_number(num)}")
        else:
            parts.append(w)
    params = dict(_gp_params(" ".join(parts)))
    params.update(strings)
    return params


# --------------------------------------------------------------------------- interpreter


class _Interpreter(MotionMixin):
    """Modal state and position; :meth:`feed` turns one raw line into its events."""

    def __init__(self, path: str | None, home_mm: tuple[float, float, float], tol_mm: float, flavor: str,
                 firmware_travel: bool = False):
        if len(home_mm) != 3 or not all(math.isfinite(float(h)) for h in home_mm):
            raise ValueError(f"home_mm must be three finite numbers, got {home_mm!r}")
        if not (tol_mm > 0.0 and math.isfinite(tol_mm)):
            raise ValueError(f"arc_tolerance_mm must be > 0, got {tol_mm!r}")
        self.path = path
        self.home_mm = tuple(float(h) for h in home_mm)
        self.tol_mm = float(tol_mm)
        self.flavor = flavor
        # Machine position (x, y, z, cumulative e) before any homing: the origin.
        self.x = self.y = self.z = self.e = 0.0
        self.off = [0.0, 0.0, 0.0, 0.0]
        self.abs_xyz = True
        self.abs_e_mode = True  # M82 / M83
        self.inches = False
        self.plane = 17
        self.tool = 0
        self.feed_mm_s: float | None = None
        self.state = ModalState()
        self.rel_e = False  # effective
        # (M number, words) -> limit_values(...): slicers repeat the same few limit lines.
        self._limit_cache: dict[tuple, tuple[dict[str, float], list[str]]] = {}
        self.unit = 1.0
        self._n = 0  # line being interpreted on the full path
        self.objects = ObjectTracker(path, jumps=firmware_travel)

    # ---- helpers

    def _update_modes(self) -> None:
        if self.flavor == "rrf":
            self.rel_e = not self.abs_e_mode
        else:
            self.rel_e = (not self.abs_e_mode) or (not self.abs_xyz)
        self.unit = INCH_MM if self.inches else 1.0

    def _state_events(self, n: int, out: list) -> None:
        st = ModalState(
            absolute_xyz=self.abs_xyz,
            absolute_e=not self.rel_e,
            inches=self.inches,
            offset_mm=(self.off[0], self.off[1], self.off[2], self.off[3]),
            plane=self.plane,
            tool=self.tool,
        )
        if st != self.state:
            self.state = st
            out.append(StateChange(n, st))

    def _barrier(self, n: int, raw: bytes, message: str | None) -> list[Event]:
        out: list[Event] = [Passthrough(n, raw, True), Stop(n, 0.0, "barrier")]
        if message:
            out.append(Warning_(n, message))
        return out

    def _decode(self, n: int, raw: bytes, warn: list[str]) -> str:
        try:
            s = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            s = raw.decode("utf-8", "surrogateescape")
            warn.append(
                f"byte 0x{raw[exc.start]:02x} at column {exc.start + 1} is not valid UTF-8 "
                "(kept verbatim; read as an unknown character)"
            )
        return s

    # ---- one line

    def _refuse_compressed(self, n: int, raw: bytes) -> None:
        """A gzip file (``.gcode.gz``: magic bytes 1f 8b) is refused by name, not as a corrupt text file;
        called only for a line that is not plain ASCII, so the check costs nothing on G-code text."""
        if n == 1 and raw.startswith(b"\x1f\x8b"):
            raise GcodeError(
                "this is a gzip-compressed file (.gz), not G-code text: decompress it first "
                "(gunzip FILE.gz, or gzip -dk FILE.gz to keep the archive) and give gcode-fbs the .gcode",
                path=self.path, line=n,
            )

    def feed(self, n: int, raw: bytes) -> list[Event]:
        """Events of source line ``n`` (1-based) with raw bytes ``raw``."""
        if b"\0" in raw:
            self._refuse_compressed(n, raw)
            if n == 1 and raw.startswith(b"GCDE"):
                raise GcodeError(
                    "this is binary G-code (.bgcode), which gcode-fbs cannot read: switch it off in the slicer "
                    "(PrusaSlicer: Printer Settings > General > Firmware > Binary G-code) and export again",
                    path=self.path, line=n,
                )
            raise GcodeError(
                f"NUL byte at column {raw.index(_NUL) + 1}: this is not a text G-code file (corrupt or binary)",
                path=self.path,
                line=n,
            )
        warn: list[str] = []
        try:
            s = raw.decode("ascii")
        except UnicodeDecodeError:
            self._refuse_compressed(n, raw)
            s = self._decode(n, raw, warn)
            if n == 1 and s.startswith(_BOM):
                s = s[1:]
        if not raw.endswith(b"\n") and s.strip():
            warn.append("last line has no line terminator: the file may be truncated")
        if "\r" in s and "\r" in s.rstrip("\r\n"):
            after = s.rstrip("\r\n").split("\r")[1:]
            if any(L.strip_comments(part)[0].strip() for part in after):
                # Firmware ends a line at CR as well: these are several commands we would plan as one.
                raise GcodeError(
                    "carriage return inside the line followed by more commands (CR-only line ends?): "
                    "the firmware would run them as separate lines; convert the file to LF or CRLF line ends",
                    path=self.path,
                    line=n,
                )
            warn.append("carriage return inside the line (kept verbatim)")
        # Fast comment strip for the common case.
        if '"' in s or "(" in s:
            code, problem = L.strip_comments(s.rstrip("\r\n"))
            if problem:
                warn.append(problem)
        else:
            i = s.find(";")
            code = s[:i] if i >= 0 else s
        code = code.strip()
        if not code:
            out: list[Event] | None = None
            if "printing object" in s:
                out = self.objects.comment(n, raw, s.strip())
            if out is None:
                out = [Passthrough(n, raw)]
        else:
            fast = None
            if code[0] == "G" and _FAST_MOTION.fullmatch(code) is not None:
                fast = self._fast_linear(n, raw, code)
            if fast is None:
                out = self._code(n, raw, code, warn)
                if len(out) > 1 and type(out[0]) is Passthrough and not out[0].firmware_moves:
                    out = _mark_firmware_moves(out)
            else:
                out = fast
            if self.objects.pending_jump and type(out[0]) is Move:
                out = self.objects.after_end(n, raw, out)
        if warn:
            out.extend(Warning_(n, w) for w in warn)
        return out

    def _code(self, n: int, raw: bytes, code: str, warn: list[str]) -> list[Event]:
        self._n = n  # for errors raised while interpreting the words
        c0 = code[0]
        if c0 == "N" or c0 == "n":
            m = L.LINE_NUMBER_RE.match(code)
            if m:
                code = code[m.end() :].strip()
                if not code:
                    return [Passthrough(n, raw)]
        if "*" in code:
            code = self._checksum(n, raw, code, warn)
            if not code:
                return [Passthrough(n, raw)]
        m = L.COMMAND_RE.match(code)
        if m is None:
            if code[0] in "Tt" and code[1:2] in ("?", "x", "c", "X", "C", "-"):
                # Prusa MMU T? / Tx / Tc, RRF T-1 (deselect): a tool change, number unknown.
                return [Passthrough(n, raw), Stop(n, 0.0, "tool")]
            return self._extended(n, raw, code, warn)
        letter = m.group(1).upper()
        number = m.group(2)
        sub = m.group(3)
        rest = code[m.end() :]
        num = int(number)
        if letter == "M" and num == 486 and sub is None:
            return self.objects.m486(n, raw, code)
        if letter == "M" and num in C.M_TEXT:
            return self._m_command(n, raw, num, sub, [], warn)
        if letter == "G" and sub is None and num <= 5:
            bad = _NONFINITE.search(rest)
            if bad is not None:
                raise GcodeError(
                    f"{bad.group(1).upper()}{bad.group(2)} is not a number a move can go to", path=self.path, line=n
                )
        words, junk, exponent = L.tokenize(rest)
        if exponent:
            warn.append(
                "a number uses exponent notation (read as such; Marlin and Klipper would read 'e' as the E word)"
            )
        for i, w in enumerate(words):
            if w[0] in "GM":
                warn.append(f"more than one command on the line: only {letter}{number} is interpreted")
                words = words[:i]
                break
        if junk:
            text = "".join(junk)
            if letter == "G" and num <= 3 and sub is None:
                return self._barrier(n, raw, f"cannot read the words of this motion line (stray {text!r})")
            warn.append(f"stray characters {text!r} ignored")
        if letter == "G":
            if sub is None and num <= 1:
                return self._linear(n, raw, words, warn)
            if sub is None and num <= 3:
                return self._arc(n, raw, num == 2, words, warn)
            return self._g_command(n, raw, num, sub, words, warn)
        if letter == "M":
            return self._m_command(n, raw, num, sub, words, warn)
        # T<n>
        out: list[Event] = [Passthrough(n, raw), Stop(n, 0.0, "tool")]
        if sub is None:
            self.tool = num
            self._state_events(n, out)
        else:
            warn.append(f"tool T{number}.{sub} not understood; tool number unchanged")
        return out

    def _checksum(self, n: int, raw: bytes, code: str, warn: list[str]) -> str:
        star = code.rfind("*")
        digits = code[star + 1 :].strip()
        text = raw.decode("utf-8", "surrogateescape")
        before = text[: text.rfind("*")]
        if not digits.isdigit():
            warn.append("'*' is not followed by a checksum")
        elif not L.checksum_ok(before.lstrip(), digits):
            warn.append(f"checksum *{digits} does not match the line (firmware would ask for a resend)")
        return code[:star].strip()

    # ---- motion

    # ---- other G codes

    def _g_command(self, n: int, raw: bytes, num: int, sub: str | None, words: list, warn: list[str]) -> list[Event]:
        out: list[Event] = [Passthrough(n, raw)]
        if sub is not None:
            if num == 92 and sub == "1":
                self.off = [0.0, 0.0, 0.0, 0.0]
                self._state_events(n, out)
                return out
            if num in C.G_FIRMWARE_MOTION:
                return self._barrier(n, raw, None)
            return self._barrier(n, raw, f"G{num}.{sub} not understood; kept opaque")
        p = _params("G", str(num), words)
        if num in (90, 91):
            self.abs_xyz = num == 90
        elif num in (20, 21):
            self.inches = num == 20
        elif num in (17, 18, 19):
            self.plane = num
        elif num == 92:
            self._g92(p, warn)
        elif num == 28:
            return self._g28(n, raw, p)
        elif num == 4:
            return self._dwell(n, raw, p, warn)
        elif num in (10, 11):
            if num == 10 and ("P" in p or "L" in p):
                return out  # RRF tool offsets / temperatures, LinuxCNC G10 L
            out.append(Stop(n, 0.0, "sync"))
            return out
        elif num == 5:
            # Marlin's cubic B-spline: not interpreted, but it ends at its X/Y/Z/E words.
            x, y, z, e, _ = self._target(words, warn, "IJPQ")
            self.x, self.y, self.z, self.e = x, y, z, e
            return self._barrier(n, raw, "G5 spline not interpreted: kept opaque, position taken at its end point")
        elif num in C.G_FIRMWARE_MOTION:
            return self._barrier(n, raw, None)
        elif num in C.G_PLAIN:
            return out
        else:
            return self._barrier(n, raw, f"G{num} not understood; kept opaque")
        self._update_modes()
        self._state_events(n, out)
        return out

    def _g92(self, p: dict, warn: list[str]) -> None:
        pos = (self.x, self.y, self.z, self.e)
        axes = [(i, a) for i, a in enumerate("XYZE") if a in p]
        if not axes:
            if self.flavor == "klipper":
                self.off = [pos[0], pos[1], pos[2], pos[3]]
            else:
                warn.append("G92 without axes changes nothing (Klipper would zero all axes)")
            return
        for i, a in axes:
            v = p[a]
            if v is True:
                v = 0.0  # 'G92 E' : Marlin reads a missing value as 0
            if not isinstance(v, (int, float)):
                warn.append(f"G92 {a}{v!r} is not a number; ignored")
                continue
            self.off[i] = pos[i] - float(v) * self.unit

    def _g28(self, n: int, raw: bytes, p: dict) -> list[Event]:
        out: list[Event] = [Passthrough(n, raw), Stop(n, 0.0, "home")]
        axes = [i for i, a in enumerate("XYZ") if a in p]
        if not axes:
            axes = [0, 1, 2]
        pos = [self.x, self.y, self.z]
        for i in axes:
            pos[i] = self.home_mm[i]
            self.off[i] = 0.0
        self.x, self.y, self.z = pos
        self._state_events(n, out)
        return out

    def _dwell(self, n: int, raw: bytes, p: dict, warn: list[str]) -> list[Event]:
        dwell = 0.0
        for key, scale in (("P", 1e-3), ("S", 1.0)):
            if key in p:
                v = p[key]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                    warn.append(f"G4 {key}{v!s} is not a duration; ignored")
                else:
                    dwell = float(v) * scale
        return [Passthrough(n, raw), Stop(n, dwell, "dwell")]

    # ---- M codes

    def _m_command(self, n: int, raw: bytes, num: int, sub: str | None, words: list, warn: list[str]) -> list[Event]:
        out: list[Event] = [Passthrough(n, raw)]
        if num in (82, 83) and sub is None:
            self.abs_e_mode = num == 82
            self._update_modes()
            self._state_events(n, out)
        elif num in C.LIMIT_M and sub is None:
            key = (num, tuple(words))
            hit = self._limit_cache.get(key)
            if hit is None:
                if len(self._limit_cache) > 4096:
                    self._limit_cache.clear()
                hit = C.limit_values(f"M{num}", _params("M", str(num), words), self.flavor)
                self._limit_cache[key] = hit
            values, problems = hit
            warn.extend(problems)
            if values:
                out.append(LimitChange(n, f"M{num}", dict(values)))
        elif num in C.M_SYNC:
            out.append(Stop(n, 0.0, C.M_SYNC[num]))
        elif num in C.M_FIRMWARE_MOTION:
            return self._barrier(n, raw, None)
        elif num == 220 and sub is None:
            p = _params("M", "220", words)
            s = p.get("S")
            if isinstance(s, (int, float)) and not isinstance(s, bool):
                out.append(FeedOverride(n, float(s)))
        elif num in C.M_PLAIN:
            pass
        else:
            return self._barrier(n, raw, f"M{num}{'.' + sub if sub else ''} not understood; kept opaque")
        return out

    # ---- extended (Klipper) commands

    def _extended(self, n: int, raw: bytes, code: str, warn: list[str]) -> list[Event]:
        m = L.EXTENDED_RE.match(code)
        if m is None or len(m.group(1)) < 2 or m.group(1)[1].isdigit():
            return self._barrier(n, raw, "no command word at the start of the line; kept opaque")
        name = m.group(1).upper()
        if name.startswith("EXCLUDE_OBJECT"):
            return self.objects.klipper(n, raw, name, code[m.end() :])
        if name in C.K_PLAIN:
            return [Passthrough(n, raw)]
        if name in C.K_SYNC:
            return [Passthrough(n, raw), Stop(n, 0.0, "sync")]
        if name == "SET_VELOCITY_LIMIT":
            params: dict[str, object] = {}
            for key, val in L.EXT_ARG_RE.findall(code[m.end() :]):
                try:
                    params[key.upper()] = float(val)
                except ValueError:
                    params[key.upper()] = val
            values, problems = C.limit_values(name, params, self.flavor)
            warn.extend(problems)
            out: list[Event] = [Passthrough(n, raw)]
            if values:
                out.append(LimitChange(n, name, values))
            return out
        if name in C.K_FIRMWARE_MOTION:
            return self._barrier(n, raw, None)
        if name in C.RRF_META:
            return self._barrier(n, raw, f"RepRapFirmware meta command '{m.group(1)}' is not evaluated; kept opaque")
        return self._barrier(n, raw, f"{name} is not a command this reader knows (macro?); kept opaque")


def read_events(
    source: str | os.PathLike | BinaryIO,
    *,
    path: str | None = None,
    home_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
    arc_tolerance_mm: float = 0.01,
    flavor: str = "auto",
    firmware_travel: bool = False,
) -> Iterator[Event]:
    """Stream the events of a G-code file, in file order (see the module notes).

    Parameters
    ----------
    source : str, os.PathLike or binary file object
        The G-code.
    path : str, optional
        The name to put in errors (default: the path, or the file object's name).
    home_mm : (float, float, float)
        Machine position of the nozzle after G28 (from the profile), mm.
    arc_tolerance_mm : float
        Largest distance between an arc and its chords, mm (> 0).
    flavor : {"auto", "marlin", "klipper", "rrf"}
        Firmware whose rules apply where firmware differs.
    firmware_travel : bool
        The first travel after an object's end as firmware motion (``Passthrough`` with
        ``firmware_moves`` and ``Stop("travel")``), as the pipeline writes it; else a move.

    Yields
    ------
    Event
        ``Move``, ``Passthrough``, ``Stop``, ``LimitChange``, ``StateChange``,
        ``Warning_`` records of :mod:`gcode_fbs.gcode.model`.

    Raises
    ------
    GcodeError
        For input that is not text G-code (a NUL byte, binary G-code), that
        cannot be opened, or a motion line with a non-finite or absurd (>= 1 km)
        coordinate; everything else becomes a ``Warning_``.
    """
    if path is None:
        path = _source_name(source)
    if flavor == "auto":
        flavor = detect_flavor(source)
    elif flavor not in FLAVORS:
        raise ValueError(f"flavor must be 'auto' or one of {FLAVORS}, got {flavor!r}")
    interp = _Interpreter(path, home_mm, arc_tolerance_mm, flavor, firmware_travel)
    feed = interp.feed
    n = 0
    for raw in iter_raw_lines(source):
        n += 1
        yield from feed(n, raw)
    yield from interp.objects.finish(n)


#: Stop reasons after which the firmware may move the head by itself (or the person at it may).
_FIRMWARE_MOVES = frozenset({"barrier", "home", "tool", "end"})
#: Commands that pause the print for the person at the printer (who may jog the head).
_PAUSES = (b"M0", b"M1", b"M25")


def _mark_firmware_moves(out: list[Event]) -> list[Event]:
    """Flag the line's ``Passthrough`` when the firmware may move by itself at it (see ``Passthrough``)."""
    for ev in out[1:]:
        if type(ev) is Stop and (ev.reason in _FIRMWARE_MOVES or ev.reason == "sync" and _is_pause(out[0].raw)):
            pt = out[0]
            return [Passthrough(pt.line, pt.raw, pt.barrier, True), *out[1:]]
    if _is_pause(out[0].raw):
        pt = out[0]
        return [Passthrough(pt.line, pt.raw, pt.barrier, True), *out[1:]]
    return out


def _is_pause(raw: bytes) -> bool:
    code = raw.lstrip().split(b";", 1)[0].split()
    if not code:
        return False
    word = code[0].upper()
    return word in _PAUSES
