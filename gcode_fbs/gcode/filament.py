"""The nozzle and filament a slicer wrote into its file: diameters, density, filament used.

Where they come from, first found wins:

* PrusaSlicer / SuperSlicer / OrcaSlicer / Slic3r: the config block at the end
  (``; nozzle_diameter = 0.4``, ``; filament_diameter = 1.75``, ``; filament_density = 1.24``;
  a density of 0 means unset) and ``; filament used [mm] = ...``;
* Cura: ``;Filament used: 41.6m`` in the header and, where the user changed it, the
  material diameter in the settings it appends (``;SETTING_3 ... material_diameter = 2.85``);
  Griffin headers' ``;EXTRUDER_TRAIN.0.NOZZLE.DIAMETER`` / ``...MATERIAL.DIAMETER``;
* else the profile's ``[extruder]`` (itself 0.4 mm, 1.75 mm PLA at 1.24 g/cm^3 by default).

A density that is not a positive number (other than the 0 that means unset) is an
error naming the file and line; a diameter outside 0.05..5 mm is ignored (the
profile's is kept), as the firmware checks have always done.
"""

from __future__ import annotations

import dataclasses
import os
import re
from typing import Any

from ..errors import GcodeError

__all__ = ["HeaderFilament", "read_header_filament", "file_extruder"]

_TAIL_BYTES = 1 << 18
_HEAD_BYTES = 1 << 16
_SETTING = re.compile(rb"^;[ \t]*([A-Za-z0-9_][A-Za-z0-9_ ]*?(?: \[[a-z0-9]+\])?)[ \t]*=[ \t]*(.*?)[ \t]*$")
_CURA_USED = re.compile(rb"^;Filament used:[ \t]*([^\r\n]*)")
_GRIFFIN = re.compile(rb"^;EXTRUDER_TRAIN\.0\.(NOZZLE|MATERIAL)\.DIAMETER:[ \t]*([^\r\n]*)")
_CURA_DIAMETER = re.compile(rb"material_diameter\s*=\s*([-+0-9.eE]+)")


@dataclasses.dataclass(frozen=True)
class HeaderFilament:
    """What the file's header says (None where it says nothing); ``lines``: 1-based line of each."""

    nozzle_diameter_mm: float | None = None
    filament_diameter_mm: float | None = None
    filament_density_g_cm3: float | None = None
    filament_used_mm: float | None = None
    lines: dict = dataclasses.field(default_factory=dict)


def _first_number(text: bytes) -> float:
    return float(text.split(b",")[0].strip())


def _lines_before(f: Any, offset: int) -> int:
    f.seek(0)
    n, left = 0, offset
    while left > 0:
        buf = f.read(min(left, 1 << 22))
        if not buf:
            break
        n += buf.count(b"\n")
        left -= len(buf)
    return n


def read_header_filament(path: str | os.PathLike) -> HeaderFilament:
    """The nozzle / filament settings in the file at ``path`` (see the module doc).

    Raises
    ------
    GcodeError
        A ``filament_density`` that is not a number >= 0 (with the file and line).
    """
    vals: dict[str, float] = {}
    lines: dict[str, int] = {}
    with open(path, "rb") as f:
        head = f.read(_HEAD_BYTES)
        f.seek(0, os.SEEK_END)
        size = f.tell()
        start = max(0, size - _TAIL_BYTES)
        f.seek(start)
        tail = f.read()
        tail_line0 = None if start == 0 else _lines_before(f, start)
    if start == 0:
        tail_line0 = 0
    # the head: Cura's header lines
    for i, raw in enumerate(head.split(b"\n")[:400]):
        m = _CURA_USED.match(raw)
        if m and "filament_used_mm" not in vals:
            txt = m.group(1).strip()
            try:
                vals["filament_used_mm"] = float(txt[:-1]) * 1e3 if txt.endswith(b"m") else float(txt)
                lines["filament_used_mm"] = i + 1
            except ValueError:
                pass
        m = _GRIFFIN.match(raw)
        if m:
            key = "nozzle_diameter_mm" if m.group(1) == b"NOZZLE" else "filament_diameter_mm"
            try:
                vals.setdefault(key, float(m.group(2)))
                lines.setdefault(key, i + 1)
            except ValueError:
                pass
    # the tail: a PrusaSlicer-family config block (the last value of a key wins), Cura's settings
    tail_lines = tail.split(b"\n")
    skip = 1 if start > 0 else 0  # the first tail line may be cut
    found: dict[str, tuple[bytes, int]] = {}
    for i in range(skip, len(tail_lines)):
        raw = tail_lines[i].rstrip(b"\r")
        if not raw.startswith(b";"):
            continue
        ln = tail_line0 + i + 1
        m = _SETTING.match(raw)
        if m:
            found[m.group(1).decode("ascii")] = (m.group(2), ln)
        elif raw.startswith(b";SETTING_3"):
            d = _CURA_DIAMETER.search(raw)
            if d:
                found.setdefault("material_diameter", (d.group(1), ln))
    for key, field in (("nozzle_diameter", "nozzle_diameter_mm"), ("filament_diameter", "filament_diameter_mm"),
                       ("material_diameter", "filament_diameter_mm"), ("filament used [mm]", "filament_used_mm")):
        if key in found and field not in vals:
            try:
                vals[field] = _first_number(found[key][0])
                lines[field] = found[key][1]
            except ValueError:
                pass
    if "filament_density" in found:
        text, ln = found["filament_density"]
        try:
            rho = _first_number(text)
        except ValueError:
            rho = float("nan")
        if not (rho >= 0 and rho <= 25.0):
            raise GcodeError(f"filament_density = {text.decode('utf-8', 'replace')!r} is not a density in g/cm^3 "
                             "(a number from 0, meaning unset, to 25)", path=str(path), line=ln)
        if rho > 0:
            vals["filament_density_g_cm3"] = rho
            lines["filament_density_g_cm3"] = ln
    return HeaderFilament(**vals, lines=lines)


def file_extruder(path: str | os.PathLike, default: Any, *, strict: bool = False) -> Any:
    """``default`` (the profile's ExtruderSettings) with the nozzle and filament the file's header gives.

    ``strict``: a bad density in the header raises (:func:`read_header_filament`);
    otherwise an unreadable header leaves ``default`` as it is.
    """
    try:
        h = read_header_filament(path)
    except OSError:
        return default
    except GcodeError:
        if strict:
            raise
        return default
    new = {}
    for field in ("nozzle_diameter_mm", "filament_diameter_mm"):
        v = getattr(h, field)
        if v is not None and 0.05 <= v <= 5.0:
            new[field] = v
    if h.filament_density_g_cm3 is not None and hasattr(default, "filament_density_g_cm3"):
        new["filament_density_g_cm3"] = h.filament_density_g_cm3
    return dataclasses.replace(default, **new) if new else default
