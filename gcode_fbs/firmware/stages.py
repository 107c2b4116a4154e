"""Event stages that keep the timed file inside limits the inserted lines cannot raise.

Klipper limits every move with Z to ``max_z_accel * move_d / |dz|`` (``kinematics/corexy.py``
and ``cartesian.py``, ``check_move``: ``move.limit_speed(max_z_velocity * z_ratio,
max_z_accel * z_ratio)``), and neither ``SET_VELOCITY_LIMIT`` nor any other command changes
``max_z_accel``; Marlin's ``M201`` lines the writer inserts raise X and Y only, so a block with
Z keeps the Z axis's acceleration (``planner.cpp``, ``_populate_block``: the acceleration is
limited per axis by ``max_acceleration_steps_per_s2``).

With compensation the XY command leads the planned path (the filter's preview) and lags
it (its tail): a compensated XY move that follows a Z-only move starts while Z is still
decelerating.  The G1s of that overlap carry a little Z with a fast-reversing XY creep
(two or three micrometres a millisecond), so the firmware limits their acceleration to
``max_z_accel`` times a small ratio and stretches each 2 ms segment to 5-8 ms (measured
through klippy on the printable rectangle: 47 of the 66 ms each Z move ran long, and the
lead of every layer's first move was distorted).  :func:`z_moves_apart` plans a rest of
``rest_s`` between a Z-only move and XY motion on either side, so the compensated XY
motion is at rest while Z moves.  The writer writes no G1 while the command rests, so the
rest costs no printing time; the planned (1 kHz) trajectory is longer by it.

A dwell or a barrier (``G4``, ``M400``) stops the firmware where the line is: Klipper flushes its
look-ahead (``toolhead.dwell`` -> ``_flush_lookahead``; right after an earlier flush, in its
"Priming" state, ``flush_step_generation`` then restarts the steps ``2 * kin_flush_delay`` = 2 ms
later) and Marlin waits for its queue to empty (``gcode/G4.cpp``).  The settle the pipeline plans
before such a line leaves the command at rest up to the line, but the compensated lead of the next
move starts before it, so the line fell inside the lead (the rectangles' ``G4 P0`` at every corner,
at up to 16 mm/s): a 2 ms pause in the lead left 300 um of contour error on the high-speed
rectangle.  :func:`z_moves_apart` also plans ``rest_s`` after each such line, so it runs at rest.

E-only moves (retractions, unretractions) get the same rests: Klipper limits a move that
retracts (``axis_r < 0``) or moves no X/Y to ``max_extrude_only_accel / |axis_r|``
(``PrinterExtruder.check_move``), so the compensated XY creep that went on during a
retraction (a micrometre or so each millisecond, more than the writer's hold takes) was
slowed to the extruder's limit (on the cut PrusaSlicer cube: 981 G1s re-timed, +3.4 s).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

from ..gcode.model import Move, Stop


def _is_z_only(ev: Move) -> bool:
    s, e = ev.start, ev.end
    return s[0] == e[0] and s[1] == e[1] and s[2] != e[2]


def _is_limited(ev: Move) -> bool:
    """A move without XY motion that moves Z or E: Z-only (max_z_accel) or E-only (the extrude-only limits)."""
    s, e = ev.start, ev.end
    return s[0] == e[0] and s[1] == e[1] and (s[2] != e[2] or s[3] != e[3])


def _moves_xy(ev: Move) -> bool:
    s, e = ev.start, ev.end
    return s[0] != e[0] or s[1] != e[1]


def z_moves_apart(events: Iterable[Any], rest_s: float) -> Iterator[Any]:
    """``events`` with a ``Stop(line, rest_s, "sync")`` between every Z-only or E-only move and XY motion
    next to it, and after every dwell or barrier that follows XYZ motion.

    A rest goes before a Z-only or E-only move that follows XY motion, and before XY motion
    that follows one; every other event leaves the state as it was.  ``rest_s <= 0``: the
    events unchanged.
    """
    if rest_s <= 0:
        yield from events
        return
    last = None  # "z": the last move with XYZ motion was Z-only; "xy": it moved XY
    moved = False  # XYZ motion since the last rest after a dwell or barrier
    for ev in events:
        if type(ev) is Stop and ev.reason in ("dwell", "barrier"):
            yield ev
            if moved:
                yield Stop(ev.line, rest_s, "sync")
                moved = False
            continue
        if type(ev) is Move:
            moved = moved or _is_z_only(ev) or _moves_xy(ev)
            if _is_limited(ev):
                if last == "xy":
                    yield Stop(ev.line, rest_s, "sync")
                last = "z"
            elif _moves_xy(ev):
                if last == "z":
                    yield Stop(ev.line, rest_s, "sync")
                last = "xy"
        yield ev
