"""What a firmware does with a timed file when one object is cancelled: the moves it then plans itself.

A firmware skipping a cancelled object (Marlin/RepRapFirmware ``M486``, Klipper
``EXCLUDE_OBJECT``, OctoPrint's Cancel Objects plugin on PrusaSlicer's comments) drops the
G0-G3 moves between that object's start and end; the head then goes from where the last
executed move left it to the target of the first kept move that leaves the object's last
XY position (Klipper's ``exclude_object.py`` keeps an offset until such a move; Marlin
simply runs the next kept move from where it stands).  That jump is planned by the
firmware alone, at whatever limits are in force on its line.

:func:`cancellation_report` drops each object in turn from a written file (text lines)
and reports every such jump with the acceleration limit in force there, read from the
writer's tagged limit lines (:mod:`gcode_fbs.output.firmware_lines`).  Pure: takes lines.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from typing import Any

from .output.firmware_lines import INSERTED_ACCEL_MM_S2, INSERTED_TAG, NORMAL_TAG

_MOTION = re.compile(r"^\s*(?:N\d+\s*)?G[0-3](?![0-9.])", re.IGNORECASE)
_WORD = re.compile(r"([XYZ])\s*(-?[0-9.]+)", re.IGNORECASE)


def object_regions(marks: Iterable[Any]) -> dict[str, list[tuple[int, int]]]:
    """Object name -> [(start line, end line)] from the reader's ``ObjectMark`` events."""
    regions: dict[str, list[tuple[int, int]]] = {}
    open_: tuple[str, int] | None = None
    for m in marks:
        if m.kind == "start":
            open_ = (m.name, m.line)
        elif m.kind == "end" and open_ is not None:
            regions.setdefault(open_[0], []).append((open_[1], m.line))
            open_ = None
    return regions


def limit_accel_by_line(lines: list[str], normal_accel_mm_s2: float) -> list[float]:
    """The acceleration limit in force when each line runs (raised, or the normal one)."""
    out = []
    accel = normal_accel_mm_s2
    for ln in lines:
        out.append(accel)
        s = ln.rstrip()
        if s.endswith(INSERTED_TAG):
            accel = INSERTED_ACCEL_MM_S2
        elif s.endswith(NORMAL_TAG):
            accel = normal_accel_mm_s2
    return out


def _target(line: str, pos: list[float], absolute: bool) -> list[float]:
    new = list(pos)
    for a, v in _WORD.findall(line.split(";", 1)[0]):
        i = "XYZ".index(a.upper())
        new[i] = float(v) if absolute else pos[i] + float(v)
    return new


def cancellation_report(lines: list[str], regions: dict[str, list[tuple[int, int]]],
                        normal_accel_mm_s2: float) -> list[dict]:
    """For each object dropped: the jumps the firmware plans itself and the acceleration limit at them.

    Returns one dict per object: ``object``, ``jumps`` (count), ``longest_jump_mm``,
    ``peak_accel_mm_s2`` (the highest acceleration limit in force at a jump; the
    firmware's trapezoid reaches it on any jump long enough) and ``worst_line``.
    Absolute XYZ (G90) is assumed except after a G91 line.
    """
    accel = limit_accel_by_line(lines, normal_accel_mm_s2)
    report = []
    for name, spans in regions.items():
        skip = [False] * (len(lines) + 2)
        for a, b in spans:
            for k in range(a, b + 1):
                skip[k] = True
        pos = [0.0, 0.0, 0.0]  # where the head is (executed moves only)
        gpos = [0.0, 0.0, 0.0]  # where the G-code says it is (skipped moves included)
        absolute = True
        pending = False
        jumps = []
        for n, ln in enumerate(lines, 1):
            code = ln.split(";", 1)[0].strip().upper()
            if code.startswith("G90"):
                absolute = True
            elif code.startswith("G91"):
                absolute = False
            elif code.startswith("G28"):
                pos = [0.0, 0.0, 0.0]
                gpos = list(pos)
            if not _MOTION.match(ln):
                continue
            new = _target(ln, gpos, absolute)
            moves_xy = new[0] != gpos[0] or new[1] != gpos[1]
            gpos = new
            if skip[n]:
                pending = True
                continue
            if pending and moves_xy:  # the first kept move that leaves the skipped object's last XY
                jumps.append((n, math.dist(pos, new), accel[n - 1]))
                pending = False
            elif pending:  # a lift or a retraction: the firmware applies it where the head stands
                new = [pos[0], pos[1], new[2]]
            pos = new
        worst = max(jumps, key=lambda j: (j[2], j[1]), default=None)
        report.append({
            "object": name,
            "jumps": len(jumps),
            "longest_jump_mm": max((j[1] for j in jumps), default=0.0),
            "peak_accel_mm_s2": max((j[2] for j in jumps), default=0.0),
            "worst_line": worst[0] if worst else None,
        })
    return report
