"""The event stream between the G-code reader, the planner and the writers.

The reader turns a file into an ordered stream of these records; the planner
consumes ``Move``, ``Stop`` and ``LimitChange``; the writers re-emit every
``Passthrough`` verbatim at the instant it occurred.  Together the records
account for every byte of the input: each source line yields either one
``Passthrough`` (a line that commands no motion, kept verbatim) or one or more
``Move`` records (a motion line; an arc yields several, all with its line
number), possibly followed by ``StateChange`` / ``Stop`` / ``LimitChange``
records that the line implies.

Coordinates
-----------
``Move.start`` / ``Move.end`` are *machine* coordinates ``(x_mm, y_mm, z_mm, e_mm)``:
the logical (G-code) position plus the offset that G92/G28 set, in mm even
under G20.  ``e_mm`` is cumulative filament since the start of the file and is
never reset by ``G92 E0``; only its increments matter.  ``ModalState.offset_mm``
turns machine coordinates back into the file's logical ones:
``logical = machine - offset`` (for E: ``e_logical = e_machine - offset_e``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class MoveKind(enum.IntEnum):
    """What a move does, as a slicer would name it."""

    TRAVEL = 0  #: XY(Z) motion, no extrusion
    EXTRUDE = 1  #: positive E with XY motion (a printing move)
    RETRACT = 2  #: negative E (with or without XY motion: a wipe retracts while moving)
    UNRETRACT = 3  #: positive E without XY motion
    ZHOP = 4  #: Z-only motion without E (lift / lower)


Vec4 = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class Move:
    """One straight segment of commanded motion.

    Parameters
    ----------
    line : int
        1-based number of the source line that commanded it.
    start, end : Vec4
        Machine coordinates ``(x_mm, y_mm, z_mm, e_mm)`` (see module docs).
    feed_mm_s : float
        Requested feed rate, mm/s (F / 60), > 0.
    kind : MoveKind
    arc : bool
        True when the segment is a chord of a G2/G3 arc.
    arc_length_mm : float
        For an arc chord: the length along the true arc (helix included, E
        excluded) of the piece the chord stands for; 0.0 for straight moves.
    """

    line: int
    start: Vec4
    end: Vec4
    feed_mm_s: float
    kind: MoveKind
    arc: bool = False
    arc_length_mm: float = 0.0


@dataclass(frozen=True, slots=True)
class Stop:
    """Motion must come to rest here (dwell, barrier, homing, tool change, M400)."""

    line: int
    dwell_s: float = 0.0
    reason: str = "barrier"  #: 'dwell' | 'barrier' | 'home' | 'tool' | 'sync' | 'end' | 'travel'
    #: reason 'travel' (the firmware plans this line's travel itself): its length and feed
    travel_mm: float = 0.0
    feed_mm_s: float = 0.0


@dataclass(frozen=True, slots=True)
class LimitChange:
    """The file changes a motion limit (M201, M203, M204, M205, SET_VELOCITY_LIMIT).

    ``values`` maps :class:`gcode_fbs.limits.MotionLimits` field names to the new
    value in that field's units (already converted from the firmware's units).
    """

    line: int
    command: str
    values: dict[str, float]


@dataclass(frozen=True, slots=True)
class ModalState:
    """The modal state the writer needs to express machine coordinates in the file's terms."""

    absolute_xyz: bool = True  #: G90 (True) or G91
    absolute_e: bool = True  #: M82 (True) or M83
    inches: bool = False  #: G20 (True) or G21
    offset_mm: Vec4 = (0.0, 0.0, 0.0, 0.0)  #: machine = logical + offset (G92, G28)
    plane: int = 17  #: G17 / G18 / G19
    tool: int = 0


@dataclass(frozen=True, slots=True)
class StateChange:
    """The modal state after ``line`` (emitted only when it changed)."""

    line: int
    state: ModalState


@dataclass(frozen=True, slots=True)
class Passthrough:
    """A source line that commands no motion, kept byte for byte (terminator included)."""

    line: int
    raw: bytes
    barrier: bool = False  #: the reader could not interpret it; motion before it completes first
    #: the firmware may move the head by itself here (homing, probing, parking, a pause, a tool
    #: change, a macro, the travel a cancelled object's skip turns into a jump): the writer restores
    #: the firmware's normal limits before this line
    firmware_moves: bool = False


@dataclass(frozen=True, slots=True)
class ObjectMark:
    """An object label: ``kind`` is 'define', 'start', 'end' or 'cancel'.

    Written by slicers as Klipper ``EXCLUDE_OBJECT_DEFINE/START/END``, Marlin/RepRapFirmware
    ``M486 T/S`` or PrusaSlicer's ``; printing object NAME`` / ``; stop printing object NAME``
    comments; the firmware (or OctoPrint) skips a cancelled object's moves between its
    start and its end.  Follows the line's ``Passthrough``.
    """

    line: int
    name: str
    kind: str


@dataclass(frozen=True, slots=True)
class FeedOverride:
    """``M220 S<percent>``: the firmware scales every feed rate (the timing is then not ours)."""

    line: int
    percent: float


@dataclass(frozen=True, slots=True)
class Warning_:
    """Something a user should know about a line that did not stop reading."""

    line: int
    message: str


Event = Move | Stop | LimitChange | StateChange | Passthrough | ObjectMark | FeedOverride | Warning_

