"""Marlin's Z acceleration limit on the timed segments (the raised / normal ``M201 Z``).

Marlin ``Marlin/src/module/planner.cpp`` ``Planner::_populate_block``: a block's acceleration starts at
``M204 P`` (``T`` without E steps) and, for every axis with steps, ``LIMIT_ACCEL_LONG(AXIS)`` caps it at
``max_acceleration_steps_per_s2[AXIS] * step_event_count / steps[AXIS]``: along the path,
``M201 Z * length / |dZ|`` for a block with Z steps.  A layer change written sample by sample is a
staircase of speeds; at the printer's M201 Z (the profile's planned Z limit) every step lags, so the
written lines must raise M201 Z before the timed G1s and restore it for the moves Marlin plans itself.
The checks read the written file with their own parser.
"""

from __future__ import annotations

import pathlib
import re

import numpy as np
import pytest

from gcode_fbs.errors import ProfileError
from gcode_fbs.pipeline import process_file
from gcode_fbs.profiles import load_profile
from gcode_fbs.simulation.firmware_check import execute_timed, timed_profile

_WORD = re.compile(r"([XYZEF])(-?[0-9.]+)")


def _layers(n: int) -> str:
    lines = ["G90", "M83", "G92 E0"]
    for k in range(n):
        x0, x1 = (40, 100) if k % 2 == 0 else (100, 40)
        lines += [f"G1 Z{0.2 * (k + 1):.1f} F1200", f"G1 X{x1} Y60 E2 F6000", "G1 Y80 E0.7", f"G1 X{x0} E2"]
    return "\n".join(["G28", "G1 X40 Y60 F6000"] + lines) + "\n"


def _m201_z_in_force(lines: list[str]) -> list[float | None]:
    """Per line, the M201 Z value in force (None: never set in the file)."""
    z, out = None, []
    for ln in lines:
        m = re.match(r"M201\b[^;]*\bZ([0-9.eE+]+)", ln)
        if m:
            z = float(m.group(1))
        out.append(z)
    return out


def _implied_z_accel(lines: list[str], start) -> list[tuple[int, float]]:
    """(line index, |dvz| / dt) at each junction of two consecutive timed G1s that both move Z."""
    pos = np.array(start, float)
    prev = None  # (vz, duration) of the previous G1 if it moved Z
    out = []
    for i, ln in enumerate(lines):
        if not ln.startswith("G1 "):
            if ln.strip() and not ln.startswith(";"):
                prev = None
            continue
        w = dict(_WORD.findall(ln.split(";")[0]))
        new = pos.copy()
        for j, a in enumerate("XYZ"):
            if a in w:
                new[j] = float(w[a])
        d = new - pos
        length = float(np.linalg.norm(d))
        pos = new
        if "F" not in w or length == 0.0 or d[2] == 0.0:
            prev = None
            continue
        v = float(w["F"]) / 60.0
        vz, dur = v * d[2] / length, length / v
        if prev is not None:
            out.append((i, abs(vz - prev[0]) / (0.5 * (dur + prev[1]))))
        prev = (vz, dur)
    return out


@pytest.mark.parametrize("name", ["hframe_ender5", "cartesian_generic"])
def test_marlin_runs_the_layer_changes_as_planned(tmp_path, name):
    """planner.cpp LIMIT_ACCEL_LONG(Z): with M201 Z at the profile's 100 mm/s^2 the layer changes' staircase lagged
    (main before this: the lines left M201 Z alone).  Now every Z step the G1s imply is under the M201 Z in force,
    the Marlin model re-times no G1 by > 5 ms and the whole motion runs within 0.5 % of its planned time; the
    normal lines restore the profile's M201 Z (its planned Z limit)."""
    prof = timed_profile(load_profile(name), "marlin")
    src = tmp_path / "layers.gcode"
    src.write_text(_layers(8))
    out = tmp_path / "timed.gcode"
    process_file(src, out, profile=prof, compensation="none")
    text = out.read_text()
    lines = text.splitlines()
    az = float(prof.limits.accel_z_mm_s2)
    assert az == 100.0
    implied = _implied_z_accel(lines, prof.home_mm)
    assert len(implied) > 20 and max(a for _, a in implied) > 1.1 * az  # the staircase needs more than M201 Z100
    in_force = _m201_z_in_force(lines)
    for i, a in implied:
        assert in_force[i] is not None and in_force[i] >= a, (i + 1, lines[i], a, in_force[i])
    assert re.search(rf"^M201 X[0-9.]+ Y[0-9.]+ Z{az:g} ; gcode-fbs: normal limits$", text, flags=re.M)
    assert in_force[-1] == az  # the end: Marlin's own moves at the normal Z limit

    from gcode_fbs.firmware import timed_moves
    from gcode_fbs.gcode.reader import read_events
    from gcode_fbs.output.step_rules import StepRules
    from gcode_fbs.simulation.firmware_check import own_times_s

    events = list(read_events(out, path=str(out), home_mm=tuple(prof.home_mm)))
    _, plan = execute_timed(prof, events, "marlin", rest_before_s=0.0)
    assert plan.info["rules"]["retimed"] == 0
    moves, start, _ = timed_moves(events)
    own = own_times_s(moves, start, rules=StepRules.from_profile(prof))
    assert plan.duration_s.sum() == pytest.approx(own.sum(), rel=5e-3)


def test_normal_z_acceleration_from_the_firmware_section(tmp_path):
    """``[firmware] axis_accel_z_mm_s2`` is the restored M201 Z; without it a profile with no Z limit (the delta:
    M201 Z is its third tower) restores its X/Y value; a bad value names the file and line."""
    base = load_profile("hframe_ender5")
    assert base.firmware.resolved(base.limits).axis_accel_z_mm_s2 == 100.0
    delta = load_profile("delta_mp_pro")
    res = delta.firmware.resolved(delta.limits)
    assert res.axis_accel_z_mm_s2 == res.axis_accel_mm_s2 == 20000.0
    shipped = pathlib.Path(__file__).resolve().parents[2] / "profiles" / "hframe_ender5.toml"
    body = shipped.read_text()
    good = tmp_path / "z80.toml"
    good.write_text(body + "\n[firmware]\naxis_accel_z_mm_s2 = 80.0\n")
    prof = timed_profile(load_profile(str(good)), "marlin")
    assert prof.firmware.resolved(prof.limits).axis_accel_z_mm_s2 == 80.0
    src = tmp_path / "layers.gcode"
    src.write_text(_layers(2))
    out = tmp_path / "timed.gcode"
    process_file(src, out, profile=prof, compensation="none")
    lines = out.read_text().splitlines()
    assert "M201 X10000 Y10000 Z80 ; gcode-fbs: normal limits" in lines
    assert "M201 X1000000 Y1000000 Z1000000 ; gcode-fbs: timed segments" in lines
    bad = tmp_path / "bad.toml"
    bad.write_text(body + "\n[firmware]\naxis_accel_z_mm_s2 = -5.0\n")
    with pytest.raises(ProfileError) as exc:
        load_profile(str(bad))
    assert "axis_accel_z_mm_s2" in str(exc.value)
    assert exc.value.line == body.count("\n") + 3


def _two_objects() -> str:
    lines = ["G28", "G90", "M83", "G92 E0", "G1 Z0.2 F1200", "G1 X40 Y60 F9000"]
    for k, (x0, y0) in enumerate(((40, 60), (110, 60), (40, 60))):
        oid = k % 2
        lines += [f"; printing object part{oid}.stl id:{oid} copy 0", f"G1 X{x0} Y{y0} F9000",
                  f"G1 X{x0 + 30} Y{y0} E1.5 F6000", f"G1 X{x0 + 30} Y{y0 + 30} E1.5",
                  f"G1 X{x0} Y{y0 + 30} E1.5", f"G1 X{x0} Y{y0} E1.5", f"; stop printing object part{oid}.stl id:{oid} copy 0"]
    return "\n".join(lines) + "\n"


def test_a_kept_g1_marlin_drops_after_its_g4_counts_no_time_twice(tmp_path):
    """At an object boundary the compensated command comes to rest: the writer writes the dropped creep's
    time as ``G4 P<ms>`` and keeps one sub-step G1 to the exact point the boundary needs, its time in that G4
    (``TimedGcodeWriter._marlin_drops``); Marlin drops it (planner.cpp: under MIN_STEPS_PER_SEGMENT steps on
    every motor and E).  The rule check must not count its time again: no re-timed G1, total within 0.5 %."""
    from gcode_fbs.gcode.reader import read_events

    prof = load_profile("hframe_ender5")
    src = tmp_path / "two.gcode"
    src.write_text(_two_objects())
    out = tmp_path / "timed.gcode"
    process_file(src, out, profile=prof, compensation="fbs-racking")
    lines = out.read_text().splitlines()
    pairs = [i for i in range(len(lines) - 1) if lines[i].startswith("G4 P") and lines[i + 1].startswith("G1 ")]
    assert pairs, "no G4 followed by a kept G1: the case is not exercised"
    events = list(read_events(out, path=str(out), home_mm=tuple(prof.home_mm)))
    _, plan = execute_timed(prof, events, "marlin", rest_before_s=0.0)
    rules = plan.info["rules"]
    assert rules["dropped"] >= 1
    # and the writer gives every G1 Marlin drops its G4 (a kept one with no other drop before it too)
    from gcode_fbs.firmware import timed_dwells  # noqa: PLC0415

    after_g4 = {m for m, _ in timed_dwells(events)}
    assert set(np.asarray(plan.info["dropped"]).tolist()) <= after_g4
    assert rules["retimed"] == 0, rules["worst"]
    # moving time and G4s (the model's serial-link stall of this short file aside)
    assert rules["firmware_moving_s"] + rules["dwell_s"] == pytest.approx(rules["planned_total_s"], rel=5e-3)


def test_the_labelled_plate_runs_as_timed_under_marlin(tmp_path):
    """The committed PrusaSlicer plate (two labelled objects, M600; its first 8 object boundaries): at each
    boundary the compensated command rests and the kept G1 to the boundary's point is sub-step; with no other
    drop before it, it had no G4 (its ~0.24 s lost under Marlin, 20 times on the whole plate).  Every G1 Marlin drops has its G4; no G1 is re-timed
    by more than 5 ms; the total within 0.5 % (issue 15)."""
    import gzip  # noqa: PLC0415

    from gcode_fbs.firmware import timed_dwells  # noqa: PLC0415
    from gcode_fbs.gcode.reader import read_events  # noqa: PLC0415

    data = pathlib.Path(__file__).resolve().parents[1] / "data" / "gcode" / "prusaslicer_plate2_hframe_labels_m600.gcode.gz"
    src = tmp_path / "plate.gcode"
    lines = gzip.decompress(data.read_bytes()).splitlines(keepends=True)
    cut = [i for i, ln in enumerate(lines) if ln.startswith(b"; stop printing object")][7]  # 8 boundaries
    src.write_bytes(b"".join(lines[: cut + 1]))
    prof = load_profile("hframe_ender5")
    out = tmp_path / "timed.gcode"
    process_file(src, out, profile=prof, compensation="fbs-racking")
    events = list(read_events(out, path=str(out), home_mm=tuple(prof.home_mm)))
    _, plan = execute_timed(prof, events, "marlin", rest_before_s=0.0)
    rules = plan.info["rules"]
    assert rules["dropped"] >= 4
    assert set(np.asarray(plan.info["dropped"]).tolist()) <= {m for m, _ in timed_dwells(events)}
    assert rules["retimed"] == 0, rules["worst"]
    assert rules["firmware_total_s"] == pytest.approx(rules["planned_total_s"], rel=5e-3)
