"""Z-only / E-only moves written as one trapezoid (gcode_fbs/output/trapezoids.py) and the Z-apart stage."""

from __future__ import annotations

import numpy as np
import pytest

from gcode_fbs.firmware.stages import z_moves_apart
from gcode_fbs.gcode.model import Move, MoveKind, Stop
from gcode_fbs.output.trapezoids import rest_to_rest_stretches, trapezoid_feed_mm_s, trapezoid_time_s


def test_trapezoid_feed_inverts_the_trapezoid_time():
    rng = np.random.default_rng(15)
    for _ in range(500):
        a = float(rng.uniform(50, 1e4))
        L = float(rng.uniform(1e-3, 20))
        t_min = 2 * np.sqrt(L / a)  # the triangle: the fastest rest-to-rest move
        T = t_min * float(rng.uniform(1.0001, 5))
        v = trapezoid_feed_mm_s(L, T, a)
        assert v <= np.sqrt(a * L) * (1 + 1e-12)  # a trapezoid, not past the triangle's peak
        assert abs(float(trapezoid_time_s(L, v, a)) - T) < 1e-9 * T


def test_trapezoid_exact_case_and_triangle():
    # 1 mm at 100 mm/s^2 cruising 5 mm/s: 1/5 + 5/100 = 0.25 s (Klipper: accel_t = cruise_t... = 0.05 + 0.15 + 0.05)
    assert abs(trapezoid_feed_mm_s(1.0, 0.25, 100.0) - 5.0) < 1e-12
    assert abs(float(trapezoid_time_s(1.0, 5.0, 100.0)) - 0.25) < 1e-15
    # too short to reach the feed: a triangle, 2 sqrt(L / a)
    assert abs(float(trapezoid_time_s(0.01, 5.0, 100.0)) - 2 * np.sqrt(0.01 / 100.0)) < 1e-15
    # asked faster than the triangle allows: the triangle's peak
    assert trapezoid_feed_mm_s(1.0, 0.1, 100.0) == np.sqrt(100.0)


def test_stretches_split_by_kind_and_direction_and_skip_edges_and_forced():
    pos = np.zeros((14, 4))
    pos[3:, 2] = [0.1, 0.2, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3]  # Z up: samples 2 .. 5
    pos[7:, 3] = [-0.1, -0.3, -0.3, 0.0, 0.0, 0.0, 0.0]                  # E down 6 .. 8, E up 9 .. 10
    a, b, k = rest_to_rest_stretches(pos, None)
    assert a.tolist() == [2, 6, 9] and b.tolist() == [5, 8, 10] and k.tolist() == [0, 1, 1]
    forced = np.zeros(14, bool)
    forced[4] = True  # a line inside the Z move: left as it is
    a, b, k = rest_to_rest_stretches(pos, forced)
    assert a.tolist() == [6, 9]
    forced[:] = False
    forced[2] = forced[5] = True  # lines at the ends do not matter
    assert rest_to_rest_stretches(pos, forced)[0].tolist() == [2, 6, 9]
    # XY motion in an interval: not Z-only (the Z-only part before it is a stretch of its own: the planner's
    # rest at its ends is assumed); a stretch at the chunk's edge: its rest is unknown
    pos2 = pos.copy()
    pos2[4, 0] = 0.001
    a, b, _ = rest_to_rest_stretches(pos2, None)
    assert a.tolist() == [2, 6, 9] and b.tolist() == [3, 8, 10]
    assert rest_to_rest_stretches(pos[3:], None)[0].tolist() == [3, 6]  # Z from sample 0: left out


def _mv(line, s, e):
    return Move(line, s, e, 10.0, MoveKind.TRAVEL)


def test_z_moves_apart_rests_between_z_only_and_xy():
    evs = [_mv(1, (0, 0, 0, 0), (10, 0, 0, 0)), _mv(2, (10, 0, 0, 0), (10, 0, 0, -1)),  # XY, then E-only
           _mv(3, (10, 0, 0, -1), (10, 0, 1, -1)), _mv(4, (10, 0, 1, -1), (10, 0, 2, -1)),  # two Z-only
           _mv(5, (10, 0, 2, -1), (20, 5, 2, -1))]  # XY
    out = list(z_moves_apart(evs, 0.25))
    kinds = [("stop", e.line, e.dwell_s) if isinstance(e, Stop) else ("move", e.line) for e in out]
    assert kinds == [("move", 1), ("stop", 2, 0.25), ("move", 2), ("move", 3), ("move", 4), ("stop", 5, 0.25),
                     ("move", 5)]
    assert list(z_moves_apart(evs, 0.0)) == evs


def test_klipper_file_writes_one_trapezoid_per_z_and_e_move(tmp_path):
    """process for Klipper: each Z-only and E-only move is one G1 (F its cruise speed), made under a tiny square
    corner velocity for Z; the Klipper model (same limits) times every G1 as the file's own time says."""
    import re

    from gcode_fbs.firmware import timed_moves
    from gcode_fbs.gcode.reader import read_events
    from gcode_fbs.pipeline import process_file
    from gcode_fbs.profiles import load_profile
    from gcode_fbs.simulation.firmware_check import execute_timed, own_times_s, timed_profile

    src = tmp_path / "in.gcode"
    src.write_text("G28\nG90\nM83\nG1 Z2 F600\nG1 X20 Y10 F3000\nG1 E-0.8 F2400\nG1 Z2.4 F600\nG1 X40 F3000\n"
                   "G1 Z2 F600\nG1 E0.8 F2400\nG1 X60 E1.0 F1800\n")
    prof = timed_profile(load_profile("hframe_ender5"), "klipper")
    for mode in ("none", "fbs-racking"):
        out = tmp_path / f"{mode}.gcode"
        process_file(src, out, profile=prof, compensation=mode)
        text = out.read_text()
        z_lines = re.findall(r"^G1 (?:X\S+ Y\S+ )?Z[-0-9.]+ F[0-9.]+$", text, flags=re.M)
        e_lines = re.findall(r"^G1 E[-0-9.]+ F[0-9.]+$", text, flags=re.M)
        assert len(z_lines) == 3 and len(e_lines) == 2, (mode, z_lines, e_lines)
        assert text.count("SQUARE_CORNER_VELOCITY=0.001") == 3
        lim = prof.limits
        for ln in z_lines:  # F is the cruise of the 0.4 mm (or 2 mm) trapezoid at accel_z, within velocity_z
            f = float(ln.rsplit("F", 1)[1]) / 60.0
            assert 0 < f <= lim.velocity_z_mm_s * 1.001
        events = list(read_events(out, path=str(out), home_mm=tuple(prof.home_mm)))
        _, plan = execute_timed(prof, events, "klipper", rest_before_s=0.0)
        assert plan.info["rules"]["retimed"] == 0, plan.info["rules"]["worst"]
        moves, start, _ = timed_moves(events)
        own = own_times_s(moves, start, (lim.accel_z_mm_s2, lim.accel_e_mm_s2))
        assert plan.t_end_s == pytest.approx(float(own.sum()), rel=2e-3)
