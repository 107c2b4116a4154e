"""The limit lines the timed writer inserts: raised for our segments, normal for the firmware's own moves.

Our G1 segments carry the planned timing in their F; the firmware keeps it only if its
own acceleration, feed and minimum-segment-time rules do not re-plan them, so the
writer *raises* those limits right before the first timed G1 of every stretch
(:data:`RAISE_LINES`).  Every move the firmware plans by itself (homing, probing,
parking, a pause, a filament change, a macro, a cancelled object's jump, and every
move after the file ends) must run at the printer's *normal* limits, so the writer
*restores* them before each such line and at the end of the motion
(:meth:`LimitSwitcher.restore`).

Normal limits are the profile's ``[firmware]`` values (by default its planned limits),
overridden by the source file's own limit lines as they come (the last ``M201``,
``M203``, ``M204``, ``M205``, ``SET_VELOCITY_LIMIT`` ... line of each command is
replayed verbatim after the profile's values).  With ``restore = "m501"`` (Marlin)
the restore is ``M501``: the EEPROM's settings.
"""

from __future__ import annotations

import re
from typing import Any

from ..errors import OutputError

#: Lines that make the firmware execute the timed segments as written.  Units are each
#: firmware's own (Marlin M203 mm/s, RepRapFirmware M203 mm/min).  Marlin's ``M204 R`` (retract
#: acceleration) is raised too: ``planner.cpp`` ``_populate_block`` gives a block without XYZ steps
#: ``settings.retract_acceleration``, and our E-only G1s (a retraction written sample by sample) at a
#: slicer's R1500 ran 11 % slower than planned (+5 s of 841 s on the PrusaSlicer cube); the E axis's own
#: ``M201 E`` still caps them.  ``M201 Z`` is raised too: ``_populate_block`` caps the acceleration of every
#: block with Z steps at ``max_acceleration_mm_per_s2[Z]`` (``LIMIT_ACCEL_LONG(C_AXIS)``, scaled by the block's
#: Z share), so a layer change written sample by sample (its speed a staircase of its S-curve) at the printer's
#: M201 Z (the profile's planned Z limit) lagged each step: +0.79 % total time on the printable rectangle.  On
#: a delta M201 Z is the third tower's limit.  The normal lines restore it (``[firmware] axis_accel_z_mm_s2``).
RAISE_LINES = {
    "marlin": ("M201 X1000000 Y1000000 Z1000000", "M204 P1000000 R1000000 T1000000", "M203 X1000 Y1000", "M205 B0"),
    "klipper": (
        "SET_VELOCITY_LIMIT VELOCITY=1000 ACCEL=1000000 MINIMUM_CRUISE_RATIO=0 SQUARE_CORNER_VELOCITY=300",
        "SET_INPUT_SHAPER SHAPER_FREQ_X=0 SHAPER_FREQ_Y=0",
    ),
    "reprapfirmware": ("M201 X1000000 Y1000000 Z1000000", "M204 P1000000 T1000000", "M203 X60000 Y60000", 'M593 P"none"'),
}
#: Klipper, around a Z-only G1 written as one trapezoid (output/trapezoids.py): the G1 made under a square corner
#: velocity of 0.001 mm/s (a junction deviation of 4e-13 mm at 1e6 mm/s^2) meets both neighbours at under
#: 0.02 mm/s (toolhead.Move.calc_junction takes both moves' terms; straight on, its clipped cosine gives
#: R_jd = 4e6), then the raised value again.  Not 0: our reader keeps positive limit values only.
CORNER_STOP_LINE = b"SET_VELOCITY_LIMIT SQUARE_CORNER_VELOCITY=0.001 ; gcode-fbs: timed segments\n"
CORNER_RAISE_LINE = b"SET_VELOCITY_LIMIT SQUARE_CORNER_VELOCITY=300 ; gcode-fbs: timed segments\n"
#: Marlin's ``DEFAULT_RETRACT_ACCELERATION`` (Configuration.h): the ``M204 R`` the normal lines restore (a
#: source's own M204 R, replayed after them, wins).
MARLIN_RETRACT_ACCEL_MM_S2 = 3000.0
#: The acceleration (mm/s^2) and feed (mm/s) the raised lines allow.
INSERTED_ACCEL_MM_S2 = 1.0e6
INSERTED_VELOCITY_MM_S = 1000.0
#: Every line the writer inserts ends with this comment and a word saying why.
TAG_PREFIX = " ; gcode-fbs: "
#: ... a line that raises the limits for the timed segments
INSERTED_TAG = TAG_PREFIX + "timed segments"
#: ... a line that restores the normal limits
NORMAL_TAG = TAG_PREFIX + "normal limits"
#: ... a line of the header (M220 S100)
HEADER_TAG = TAG_PREFIX + "our timing is the compensation"
#: Inserted once after the header: the timing is the compensation, a speed override detunes it.
HEADER_LINES = ("M220 S100",)

#: A source line that sets a limit the raised lines set (kept verbatim; raised again after it).
LIMIT_LINE = re.compile(
    rb"^[ \t]*(?:N[0-9]+[ \t]*)?(M20[1345]|SET_VELOCITY_LIMIT|SET_INPUT_SHAPER|M593|M493)(?![0-9A-Za-z_.])",
    re.IGNORECASE,
)
LIMIT_LINE_ANYWHERE = re.compile(LIMIT_LINE.pattern, re.IGNORECASE | re.MULTILINE)
_WORD = re.compile(rb"([A-Z_]+)(?==|[-+.0-9])")  # parameter letters (Marlin) or names (Klipper NAME=)


def raise_lines(firmware: str) -> list[str]:
    """The lines (with :data:`INSERTED_TAG`) that make ``firmware`` follow the timed segments."""
    try:
        lines = RAISE_LINES[firmware]
    except KeyError:
        raise OutputError(f"no firmware lines known for {firmware!r}; known: {', '.join(RAISE_LINES)}") from None
    return [ln + INSERTED_TAG for ln in lines]


def normal_lines(firmware: str, normal: Any) -> list[str]:
    """The profile's normal-limit lines (``normal``: a resolved ``FirmwareSettings``), without tag."""
    a, t, ax, v = normal.accel_mm_s2, normal.travel_accel_mm_s2, normal.axis_accel_mm_s2, normal.velocity_mm_s
    az = normal.axis_accel_z_mm_s2
    if firmware == "klipper":
        return [f"SET_VELOCITY_LIMIT VELOCITY={v:g} ACCEL={a:g} MINIMUM_CRUISE_RATIO="
                f"{normal.minimum_cruise_ratio:g} SQUARE_CORNER_VELOCITY={normal.square_corner_velocity_mm_s:g}"]
    if firmware == "marlin" and normal.restore == "m501":
        return ["M501"]
    if firmware == "reprapfirmware":
        return [f"M201 X{ax:g} Y{ax:g} Z{az:g}", f"M204 P{a:g} T{t:g}", f"M203 X{v * 60:g} Y{v * 60:g}"]
    return [f"M201 X{ax:g} Y{ax:g} Z{az:g}", f"M204 P{a:g} R{MARLIN_RETRACT_ACCEL_MM_S2:g} T{t:g}", f"M203 X{v:g} Y{v:g}",
            f"M205 B{normal.min_segment_time_us:g}"]


def is_inserted(line: bytes | str) -> bool:
    """True for a line the writer inserted (any of the tags above)."""
    if isinstance(line, bytes):
        line = line.decode("utf-8", "replace")
    return TAG_PREFIX in line.rstrip("\r\n") and line.rstrip("\r\n").endswith(
        (INSERTED_TAG, NORMAL_TAG, HEADER_TAG))


def is_limit_line(raw: bytes) -> bool:
    """True when a source line sets a firmware limit the raised lines also set."""
    return LIMIT_LINE.match(raw) is not None


class LimitSwitcher:
    """Which limits are in force in the file being written, and the bytes that switch them.

    The writer asks for :meth:`before_g1` before every timed G1 it writes, for
    :meth:`restore` before every line where the firmware moves by itself and at the end
    of the motion, and passes every source limit line to :meth:`source_limit`.
    """

    def __init__(self, firmware: str, normal: Any):
        self.firmware = firmware
        self._raise = "".join(ln + "\n" for ln in raise_lines(firmware)).encode()
        self._normal = [ln + NORMAL_TAG for ln in normal_lines(firmware, normal)]
        self._m501 = firmware == "marlin" and normal.restore == "m501"
        self._source: dict[str, bytes] = {}  # command -> the source's last line of it
        self._at_g1 = self._source  # ... as it stood when the last G1 was written
        self.raised = False  # the raised lines are in force (a timed G1 may follow)
        self.dirty = False  # a raised value may be in force (the normal limits are owed)
        self.inserted = 0

    def header(self) -> bytes:
        self.inserted += len(HEADER_LINES)
        return "".join(ln + HEADER_TAG + "\n" for ln in HEADER_LINES).encode()

    def before_g1(self) -> bytes:
        self._at_g1 = self._source
        if self.raised:
            return b""
        self.raised = self.dirty = True
        self.inserted += self._raise.count(b"\n")
        return self._raise

    def restore(self, *, at_last_g1: bool = False) -> bytes:
        """The normal limits (``at_last_g1``: with the source's limit lines as they stood at the last G1)."""
        if not self.dirty:
            return b""
        self.raised = self.dirty = False
        lines = list(self._normal)
        if not self._m501:
            source = self._at_g1 if at_last_g1 else self._source
            lines += [raw.rstrip(b"\r\n").decode("utf-8", "replace") + NORMAL_TAG for raw in source.values()]
        self.inserted += len(lines)
        return "".join(ln + "\n" for ln in lines).encode()

    def source_limit(self, line: bytes) -> bytes:
        """Record a source limit line (``line``: one line); the bytes to write after it (none).

        The line changed a limit the timed segments rely on, so the raised lines are written
        again before the next timed G1; the normal limits are still owed (``dirty``).
        """
        m = LIMIT_LINE.match(line)
        if m is not None:
            # one line kept per command and set of parameters (M205 X/Y and M205 S/T both stay)
            words = _WORD.findall(line[m.end() :].split(b";", 1)[0].upper())
            key = m.group(1).decode().upper() + " " + " ".join(sorted({w.decode() for w in words}))
            self._source = {k: v for k, v in self._source.items() if k != key}  # a new dict: _at_g1 keeps the old
            self._source[key] = bytes(line)  # insertion order: the latest last
        self.raised = False
        return b""
