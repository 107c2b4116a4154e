"""The firmwares' per-move rules in the planner models (issue 15): exact cases and a seeded sweep.

Each test names the firmware source it checks:

- Marlin 2.1 ``Marlin/src/module/planner.cpp``, ``Planner::_populate_block`` (steps,
  ``MIN_STEPS_PER_SEGMENT``, ``millimeters``, ``speed_factor``, acceleration) and
  ``Planner::_buffer_steps`` (a block that fails to populate is "queued and done":
  dropped, the position not advanced);
- Klipper ``klippy/kinematics/extruder.py``, ``PrinterExtruder.check_move`` and
  ``calc_junction``; ``klippy/toolhead.py``, ``Move.__init__`` / ``Move.limit_speed``.
"""

from __future__ import annotations

import io
import math

import numpy as np
import pytest

from gcode_fbs.firmware import FirmwareRefusal, plan_moves, run_timed_gcode, timed_moves
from gcode_fbs.firmware.klipper import KlipperModel, KlipperSettings, extrusion_refusals
from gcode_fbs.firmware.marlin import MarlinModel, MarlinSettings, marlin_blocks
from gcode_fbs.limits import MotionLimits

LIM = MotionLimits(velocity_mm_s=200.0, accel_mm_s2=1000.0, junction_deviation_mm=0.05,
                   square_corner_velocity_mm_s=5.0)
#: Marlin without buffer effects: every line is queued at once, no slow-down, no first-move delay.
FREE = dict(max_segments_per_s=math.inf, slowdown=False, first_move_delay_s=0.0)
FILAMENT_AREA = math.pi * 0.875**2  # 1.75 mm filament


# ------------------------------------------------------------------ Marlin: _populate_block


def test_marlin_tiny_xy_move_with_retraction_is_timed_by_e():
    """planner.cpp _populate_block: no XYZ motor reaches MIN_STEPS_PER_SEGMENT -> millimeters = |E|.

    ``G1 X133.7949 E-0.32 F0.750`` after X133.7947: 0.0002 mm of X is no step at 80 steps/mm,
    E -0.32 is 160 steps, so the block lasts 0.32 mm / (0.75/60 mm/s) = 25.6 s, at the
    retract acceleration (no XYZ steps at all).
    """
    moves = [((133.7947, 50.0, 0.2), 50.0, 0.0), ((133.7949, 50.0, 0.2), 0.75 / 60.0, -0.32)]
    p = MarlinModel(MarlinSettings(**FREE)).plan(moves, LIM.with_values(retract_accel_mm_s2=1500.0))
    assert p.info["e_timed"].tolist() == [False, True]
    assert p.geometry.length_mm[1] == pytest.approx(0.32, rel=1e-12)
    assert p.accel_mm_s2[1] == 1500.0
    v, a = 0.0125, 1500.0
    assert 0.32 / v <= p.duration_s[1] <= 0.32 / v + v / a + 1e-12  # 25.6 s + at most the ramps
    assert p.duration_s[1] == pytest.approx(25.6, abs=1e-4)
    # The XY motion is still made (over the whole 25.6 s): the block ends at the commanded point.
    np.testing.assert_allclose(p.geometry.end_mm[1], moves[1][0])


def test_marlin_e_timed_block_with_a_few_xy_steps_uses_print_accel_limited_by_e():
    """_populate_block: 3 X steps (< 6) with 10 E steps: timed by |E|; XYZ_HAS_STEPS -> M204 P, capped by M201 E."""
    cfg = MarlinSettings(**FREE)
    moves = [((3 / 80, 0.0, 0.0), 10.0, 10 / 500)]
    p = MarlinModel(cfg).plan(moves, LIM.with_values(accel_mm_s2=50000.0, accel_e_mm_s2=4000.0))
    assert p.info["e_timed"].tolist() == [True]
    assert p.geometry.length_mm[0] == pytest.approx(0.02)
    # per mm of the block E moves 1 mm: a <= M201 E / 1
    assert p.accel_mm_s2[0] == pytest.approx(4000.0)
    # ... and E's M203 (default 25 mm/s) does not bind at 10 mm/s
    assert p.nominal_mm_s[0] == pytest.approx(10.0)


def test_marlin_drops_a_block_below_min_steps_on_every_axis_and_joins_it_to_the_next():
    """_populate_block returns false (step_event_count < MIN_STEPS_PER_SEGMENT); _buffer_steps keeps the position."""
    cfg = MarlinSettings(**FREE)
    first = ((5 / 80, 5 / 80, 5 / 400), 20.0, 5 / 500)  # 5 steps on X, Y, Z and E
    second = ((10.0, 0.0, 0.0), 20.0, 0.5)
    blocks = marlin_blocks([first, second], cfg)
    assert blocks.dropped.tolist() == [0]
    g = blocks.geometry
    assert g.source.tolist() == [1]
    np.testing.assert_allclose(g.start_mm[0], (0.0, 0.0, 0.0))  # the dropped distance joins this block
    # steps from the origin: X 800, Y 0, Z 0, E 255
    assert blocks.motor_steps.tolist() == [[800, 0, 0, 255]]
    assert g.length_mm[0] == pytest.approx(10.0)
    assert g.e_mm[0] == pytest.approx(255 / 500)
    # six steps on one axis is enough: nothing dropped
    kept = marlin_blocks([((6 / 80, 0.0, 0.0), 20.0, 0.0), second], cfg)
    assert kept.dropped.size == 0 and kept.e_timed.tolist() == [False, False]


def test_marlin_corexy_counts_motor_steps_not_axis_steps():
    """_populate_block, CORE_IS_XY: block->steps A = |dX + dY|, B = |dX - dY| (steps)."""
    spm = 100.0
    core = MarlinSettings(kinematics="corexy", steps_per_mm=(spm, spm, 400.0), **FREE)
    cart = MarlinSettings(kinematics="cartesian", steps_per_mm=(spm, spm, 400.0), **FREE)
    diag = [((0.03, 0.03, 0.0), 10.0, 0.0)]  # 3 X steps and 3 Y steps
    b = marlin_blocks(diag, core)
    assert b.motor_steps.tolist() == [[6, 0, 0, 0]] and b.dropped.size == 0
    assert b.geometry.length_mm[0] == pytest.approx(math.hypot(0.03, 0.03))  # XY length, not motor length
    assert marlin_blocks(diag, cart).dropped.tolist() == [0]  # 3 and 3 steps on a Cartesian: dropped
    along_x = [((0.03, 0.0, 0.0), 10.0, 0.0)]  # 3 steps on A and 3 on B
    assert marlin_blocks(along_x, core).dropped.tolist() == [0]
    with_e = [((0.03, 0.0, 0.0), 10.0, 0.02)]  # ... with 10 E steps: timed by E
    b = marlin_blocks(with_e, core)
    assert b.motor_steps.tolist() == [[3, 3, 0, 10]] and b.e_timed.tolist() == [True]
    assert b.geometry.length_mm[0] == pytest.approx(0.02)
    # per-axis limits act on the motors: M203 X caps motor A = X + Y
    p = MarlinModel(core).plan([((10.0, 10.0, 0.0), 100.0)], LIM.with_values(velocity_x_mm_s=50.0))
    assert p.nominal_mm_s[0] == pytest.approx(50.0 / math.sqrt(2.0))  # A moves 20 mm per 14.14 mm of path


def test_marlin_rounds_targets_not_distances():
    """_populate_block: steps_dist = target - position, target = LROUND(pos * steps_per_mm)."""
    cfg = MarlinSettings(**FREE)
    # 0.05 mm steps of X at 80 steps/mm: 4 steps each (< 6) without E: all dropped until 6+ accumulate
    moves = [((0.05 * (k + 1), 0.0, 0.0), 10.0, 0.0) for k in range(4)]
    b = marlin_blocks(moves, cfg)
    assert b.dropped.tolist() == [0, 2]
    assert b.motor_steps[:, 0].tolist() == [8, 8]
    # halves round away from zero, as C's lround
    b = marlin_blocks([((-6.5 / 80, 0.0, 0.0), 10.0, 0.0)], cfg)
    assert b.motor_steps[0, 0] == 7


def test_marlin_e_feed_and_accel_limits():
    """_populate_block: speed_factor over every axis incl. E (M203 E); accel capped by M201 E; M204 R / T."""
    cfg = MarlinSettings(**FREE)
    move = [((10.0, 0.0, 0.0), 50.0, 10.0)]  # E moves as far as X
    p = MarlinModel(cfg).plan(move, LIM.with_values(accel_mm_s2=20000.0))
    assert p.nominal_mm_s[0] == pytest.approx(25.0)  # DEFAULT_MAX_FEEDRATE E = 25
    assert p.accel_mm_s2[0] == pytest.approx(10000.0)  # DEFAULT_MAX_ACCELERATION E = 10000
    p = MarlinModel(cfg).plan(move, LIM.with_values(accel_mm_s2=20000.0, velocity_e_mm_s=40.0, accel_e_mm_s2=8000.0))
    assert p.nominal_mm_s[0] == pytest.approx(40.0) and p.accel_mm_s2[0] == pytest.approx(8000.0)
    # E-only: the retract acceleration (DEFAULT_RETRACT_ACCELERATION 3000), not capped per axis
    p = MarlinModel(cfg).plan([((0.0, 0.0, 0.0), 20.0, -1.0)], LIM.with_values(accel_e_mm_s2=500.0))
    assert p.accel_mm_s2[0] == 3000.0 and p.nominal_mm_s[0] == pytest.approx(20.0)
    # no E steps: the travel acceleration
    lim = LIM.with_values(travel_accel_mm_s2=400.0)
    p = MarlinModel(cfg).plan([((10.0, 0.0, 0.0), 20.0, 0.0), ((20.0, 0.0, 0.0), 20.0, 0.3)], lim)
    assert p.accel_mm_s2.tolist() == [400.0, 1000.0]


def test_marlin_settings_from_profiles():
    """The motor maps from the shipped profiles: H-frame = COREXY, delta carriages through the IK."""
    from gcode_fbs.profiles import load_profile
    from gcode_fbs.simulation.firmware_check import settings_from_profile

    h = settings_from_profile(load_profile("hframe_ender5"), "marlin")
    assert h["kinematics"] == "corexy"
    assert h["steps_per_mm"][0] == pytest.approx(500.0 / 5.15) and h["steps_per_mm"][2] == 800.0
    assert h["steps_per_mm_e"] == 93.0
    d = settings_from_profile(load_profile("delta_mp_pro"), "marlin")
    cfg = MarlinSettings(**d, **FREE)
    # a pure Z move moves every carriage as far as Z: 4 steps at 80 steps/mm is dropped, 8 is not
    assert marlin_blocks([((0.0, 0.0, 10.05), 5.0, 0.0)], cfg, (0.0, 0.0, 10.0)).dropped.tolist() == [0]
    b = marlin_blocks([((0.0, 0.0, 10.1), 5.0, 0.0)], cfg, (0.0, 0.0, 10.0))
    assert b.dropped.size == 0 and b.motor_steps[0, :3].tolist() == [8, 8, 8]
    c = settings_from_profile(load_profile("cartesian_generic"), "marlin")
    assert c["kinematics"] == "cartesian" and c["steps_per_mm"] == (80.0, 80.0, 400.0)
    k = settings_from_profile(load_profile("hframe_ender5"), "klipper")
    assert k["nozzle_diameter_mm"] == 0.4 and k["filament_diameter_mm"] == 1.75
    assert k["printer_velocity_mm_s"] == 150.0 and k["printer_accel_mm_s2"] == 10000.0


# ------------------------------------------------------------------ Klipper: extruder.py check_move


def _overextrusion_message(e_mm: float, d_mm: float) -> str:
    area = e_mm / d_mm * FILAMENT_AREA
    limit = 4 * 0.4**2  # the default max_extrude_cross_section
    return ("Move exceeds maximum extrusion (%.3fmm^2 vs %.3fmm^2)\n"
            "See the 'max_extrude_cross_section' config option for details" % (area, limit))


def test_klipper_refuses_a_tiny_move_with_a_deretraction():
    """check_move: axis_r > max_extrude_ratio and E > nozzle * ratio -> command_error (the print stops)."""
    moves = [((10.0, 0.0, 0.2), 50.0, 0.4), ((10.0, 0.0, 0.2), 35.0, -0.8),  # print, retract
             ((10.0, 0.0003, 0.2), 30.0, 0.16), ((20.0, 0.0003, 0.2), 50.0, 0.4)]  # G1 Y+0.0003 E0.16
    with pytest.raises(FirmwareRefusal) as err:
        KlipperModel().plan(moves, LIM)
    assert err.value.index == 2
    assert err.value.message == _overextrusion_message(0.16, 0.0003)
    assert err.value.message.startswith("Move exceeds maximum extrusion (1282.")
    assert len(err.value.plan.geometry) == 2  # what ran before the printer stopped
    plan, ref = plan_moves("klipper", moves, LIM)
    assert ref.index == 2 and plan.t_end_s == pytest.approx(err.value.plan.t_end_s)
    assert extrusion_refusals(moves, LIM) == [(2, err.value.message)]


def test_klipper_accepts_the_same_e_as_an_extrude_only_move():
    """check_move: no X/Y motion -> limited to max_extrude_only_velocity / accel (defaults: max_velocity, max_accel
    times 4 nozzle^2 / filament_area), not refused; toolhead.Move: its speed is the feed, not capped by max_velocity."""
    p = KlipperModel().plan([((10.0, 0.0, 0.2), 30.0, 0.16)], LIM, start_mm=(10.0, 0.0, 0.2))
    ratio = 4 * 0.4**2 / FILAMENT_AREA
    a = 1000.0 * ratio
    assert p.accel_mm_s2[0] == pytest.approx(a)
    assert p.geometry.length_mm[0] == pytest.approx(0.16)
    # a triangle: 0.16 mm at 266 mm/s^2 never reaches 30 mm/s
    assert p.duration_s[0] == pytest.approx(2 * math.sqrt(0.16 / a), rel=1e-9)
    assert p.info["extrude_limited"].tolist() == [True]
    fast = KlipperModel().plan([((0.0, 0.0, 0.0), 100.0, 20.0)], LIM)
    assert fast.nominal_mm_s[0] == pytest.approx(200.0 * ratio)  # max_extrude_only_velocity


def test_klipper_permits_a_tiny_amount_extruded():
    """check_move: 'Permit extrusion if amount extruded is tiny' (E <= nozzle_diameter * max_extrude_ratio)."""
    ratio = 4 * 0.4**2 / FILAMENT_AREA
    tiny = 0.4 * ratio * 0.999
    p = KlipperModel().plan([((0.0, 0.0003, 0.0), 30.0, tiny)], LIM)
    assert len(p.geometry) == 1
    with pytest.raises(FirmwareRefusal):
        KlipperModel().plan([((0.0, 0.0003, 0.0), 30.0, 0.4 * ratio * 1.001)], LIM)
    # a larger cross-section setting accepts it
    KlipperModel(KlipperSettings(max_extrude_cross_section_mm2=2000.0)).plan([((0.0, 0.0003, 0.0), 30.0, 0.16)], LIM)


def test_klipper_retraction_with_xy_and_extrude_only_distance():
    """check_move: axis_r < 0 -> max_extrude_only_velocity / |axis_r|; |E| > max_extrude_only_distance -> refused."""
    cfg = KlipperSettings(max_extrude_only_velocity_mm_s=40.0, max_extrude_only_accel_mm_s2=800.0)
    p = KlipperModel(cfg).plan([((1.0, 0.0, 0.0), 100.0, -2.0)], LIM)  # wipe while retracting, axis_r = -2
    assert p.nominal_mm_s[0] == pytest.approx(20.0) and p.accel_mm_s2[0] == pytest.approx(400.0)
    with pytest.raises(FirmwareRefusal) as err:
        KlipperModel().plan([((0.0, 0.0, 0.0), 10.0, 60.0)], LIM)
    assert err.value.message == ("Extrude only move too long (60.000mm vs 50.000mm)\n"
                                 "See the 'max_extrude_only_distance' config option for details")


def test_klipper_extrude_only_moves_start_and_end_at_rest_and_e_ratio_corners():
    """toolhead.Move.calc_junction: no junction with a non-kinematic move; extruder.calc_junction:
    v <= instantaneous_corner_velocity / |delta axis_r|."""
    moves = [((10.0, 0.0, 0.0), 50.0, 0.0), ((10.0, 0.0, 0.0), 20.0, -0.5), ((20.0, 0.0, 0.0), 50.0, 0.0)]
    p = KlipperModel(KlipperSettings(minimum_cruise_ratio=0.0)).plan(moves, LIM)
    assert p.v_exit_mm_s[0] == 0.0 and p.v_entry_mm_s[2] == 0.0
    # straight on, E per mm changes 0 -> 0.05: the corner speed is 1 / 0.05 = 20 mm/s
    straight = [((10.0, 0.0, 0.0), 50.0, 0.0), ((20.0, 0.0, 0.0), 50.0, 0.5)]
    p = KlipperModel(KlipperSettings(minimum_cruise_ratio=0.0)).plan(straight, LIM)
    assert p.v_exit_mm_s[0] == pytest.approx(20.0)
    p = KlipperModel(KlipperSettings(minimum_cruise_ratio=0.0, instantaneous_corner_velocity_mm_s=2.0)).plan(straight, LIM)
    assert p.v_exit_mm_s[0] == pytest.approx(40.0)


def test_run_timed_gcode_reports_the_refused_line(tmp_path):
    """A refusal stops the run at that line; run_timed_gcode reports it (line, Klipper's message)."""
    from gcode_fbs.gcode.reader import read_events

    text = b"G21\nG90\nM83\nG1 X10 Y0 Z0.2 E0.4 F3000\nG1 E-0.8 F2100\nG1 Y0.0003 E0.16 F1800\nG1 X20 E0.4\n"
    events = list(read_events(io.BytesIO(text)))
    moves, start, lines = timed_moves(events)
    assert [m[2] for m in moves] == pytest.approx([0.4, -0.8, 0.16, 0.4]) and lines == [4, 5, 6, 7]
    t, xyz, plan = run_timed_gcode(events, "klipper", LIM)
    assert plan.info["refused"] == {"index": 2, "line": 6, "message": _overextrusion_message(0.16, 0.0003)}
    np.testing.assert_allclose(xyz[-1], (10.0, 0.0, 0.2))  # stopped before the refused line
    _, _, mplan = run_timed_gcode(events, "marlin", LIM)  # Marlin executes it: 0.0003 mm is no step
    assert "refused" not in mplan.info and len(mplan.geometry) == 4


def test_rule_report_counts_retimed_lines():
    """firmware_check.rule_report: a G1 whose firmware time differs from its own by > 5 ms is counted."""
    from gcode_fbs.simulation.firmware_check import rule_report

    moves = [((10.0, 0.0, 0.0), 100.0, 0.0), ((10.0002, 0.0, 0.0), 0.0125, -0.32), ((20.0, 0.0, 0.0), 100.0, 0.0)]
    lim = LIM.with_values(accel_mm_s2=1e7, accel_x_mm_s2=1e7)
    plan = MarlinModel(MarlinSettings(**FREE)).plan(moves, lim)
    rep = rule_report(plan, moves, (0.0, 0.0, 0.0), [11, 12, 13], line_text=lambda ln: f"line {ln}")
    assert rep["g1s"] == 3 and rep["retimed"] == 1 and rep["e_timed"] == 1 and rep["e_timed_moving"] == 1
    w = rep["worst"]
    assert w["line"] == 12 and w["text"] == "line 12"
    assert w["planned_s"] == pytest.approx(0.0002 / 0.0125) and w["firmware_s"] == pytest.approx(25.6, abs=1e-3)
    assert rep["planned_total_s"] == pytest.approx(0.1 + 0.016 + 9.9998 / 100.0) and rep["firmware_total_s"] > 25.6


# ------------------------------------------------------------------ seeded sweep against a per-move computation


def _random_moves(rng, n):
    """Moves of every kind a timed file has: normal, tiny (a few steps), E-only, retractions."""
    pos = np.array([100.0, 100.0, 0.2])
    moves = []
    for _ in range(n):
        kind = rng.integers(0, 4)
        if kind == 0:
            d = rng.normal(size=3) * [5.0, 5.0, 0.0]
        elif kind == 1:
            d = rng.normal(size=3) * [0.04, 0.04, 0.0]  # a few steps
        elif kind == 2:
            d = np.zeros(3)
        else:
            d = rng.normal(size=3) * [0.5, 0.5, 0.01]
        e = float(rng.choice([0.0, rng.normal() * 0.05, -abs(rng.normal()) * 0.8]))
        if not d.any() and e == 0.0:
            e = 0.1
        pos = np.round(pos + d, 4)
        moves.append((tuple(float(v) for v in pos), float(rng.uniform(0.5, 150.0)), e))
    return moves, (100.0, 100.0, 0.2)


def _marlin_by_hand(moves, start, spm, spm_e, vmax, min_steps=6):
    """Marlin's _populate_block, one move at a time in plain Python ints: (millimeters, nominal speed) of each
    queued block, assuming no path speed limit and an acceleration too high to matter."""
    def lround(x):
        return int(math.floor(abs(x) + 0.5)) * (1 if x >= 0 else -1)

    pos = [lround(c * s) for c, s in zip(start, spm)]
    pos_e = 0
    e_abs = 0.0
    out = []
    for end, feed, e in moves:
        e_abs += e
        tgt = [lround(c * s) for c, s in zip(end, spm)]
        tgt_e = lround(e_abs * spm_e)
        d = [t - p for t, p in zip(tgt, pos)]
        de = tgt_e - pos_e
        if max(max(abs(v) for v in d), abs(de)) < min_steps:
            continue  # dropped: the position stays
        dist = [v / s for v, s in zip(d, spm)] + [de / spm_e]
        if all(abs(v) < min_steps for v in d):
            mm = abs(dist[3])
        else:
            mm = math.sqrt(sum(v * v for v in dist[:3]))
        factor = 1.0
        for v, m in zip(dist, vmax):
            speed = abs(v) / mm * feed
            if speed > m:
                factor = min(factor, m / speed)
        out.append((mm, feed * factor))
        pos, pos_e = tgt, tgt_e
    return out


@pytest.mark.parametrize("seed", range(8))
def test_marlin_block_times_match_a_per_move_computation(seed):
    rng = np.random.default_rng(1500 + seed)
    moves, start = _random_moves(rng, 60)
    vmax = (float(rng.uniform(50, 300)), float(rng.uniform(50, 300)), 10.0, float(rng.uniform(10, 60)))
    lim = MotionLimits(velocity_mm_s=1e9, accel_mm_s2=1e9, velocity_x_mm_s=vmax[0], velocity_y_mm_s=vmax[1],
                       velocity_z_mm_s=vmax[2], velocity_e_mm_s=vmax[3], retract_accel_mm_s2=1e9, accel_e_mm_s2=1e9,
                       junction_deviation_mm=0.05)
    p = MarlinModel(MarlinSettings(block_buffer_size=1000, **FREE)).plan(moves, lim, start_mm=start)
    ref = _marlin_by_hand(moves, start, (80.0, 80.0, 400.0), 500.0, vmax)
    assert len(p.geometry) == len(ref)
    mm = np.array([r[0] for r in ref])
    v = np.array([r[1] for r in ref])
    np.testing.assert_allclose(p.geometry.length_mm, mm, rtol=1e-12)
    np.testing.assert_allclose(p.nominal_mm_s, v, rtol=1e-12)
    # at 1e9 mm/s^2 each block lasts its length over its nominal speed (to well under a microsecond)
    np.testing.assert_allclose(p.duration_s, mm / v, rtol=1e-6, atol=1e-6)


def _klipper_by_hand(moves, start, max_v, max_e_v, ratio, nozzle):
    """Klipper's Move + check_move one move at a time: ('refused', i) or the cruise-speed cap of every move."""
    out = []
    pos = start
    for i, (end, feed, e) in enumerate(moves):
        d = math.dist(pos, end)
        if d < 1e-9:  # toolhead.Move.__init__: an extrude-only move
            d, v = abs(e), feed
            extrude_only = True
        else:
            v = min(feed, max_v)
            extrude_only = False
        if d == 0:
            continue
        r = e / d
        if e and (extrude_only or (end[0] == pos[0] and end[1] == pos[1]) or r < 0):
            if abs(e) > 50.0:
                return ("refused", i)
            v = min(v, max_e_v / abs(r))
        elif e and r > ratio and e > nozzle * ratio:
            return ("refused", i)
        out.append((d, v))
        if not extrude_only:
            pos = end
    return out


@pytest.mark.parametrize("seed", range(8))
def test_klipper_move_times_match_a_per_move_computation(seed):
    rng = np.random.default_rng(2500 + seed)
    moves, start = _random_moves(rng, 60)
    cross = float(rng.choice([0.64, 4.0, 1e4]))
    cfg = KlipperSettings(minimum_cruise_ratio=0.0, max_extrude_cross_section_mm2=cross,
                          printer_velocity_mm_s=300.0, printer_accel_mm_s2=1e9)
    lim = MotionLimits(velocity_mm_s=300.0, accel_mm_s2=1e9, square_corner_velocity_mm_s=5.0)
    ratio = cross / FILAMENT_AREA
    max_e_v = 300.0 * 4 * 0.4**2 / FILAMENT_AREA
    ref = _klipper_by_hand(moves, start, 300.0, max_e_v, ratio, 0.4)
    if isinstance(ref, tuple):
        with pytest.raises(FirmwareRefusal) as err:
            KlipperModel(cfg).plan(moves, lim, start_mm=start)
        assert err.value.index == ref[1]
        return
    p = KlipperModel(cfg).plan(moves, lim, start_mm=start)
    d = np.array([r[0] for r in ref])
    v = np.array([r[1] for r in ref])
    np.testing.assert_allclose(p.geometry.length_mm, d, rtol=1e-9)
    np.testing.assert_allclose(p.nominal_mm_s, v, rtol=1e-12)
    np.testing.assert_allclose(p.duration_s, d / v, rtol=1e-6, atol=1e-6)


# ------------------------------------------------------------------ Marlin: G4 (gcode/G4.cpp)


def test_marlin_g4_waits_for_the_queue_to_empty_then_the_dwell():
    """Marlin ``gcode/G4.cpp``: ``planner.synchronize()`` then ``dwell(P ms)``; the move after it is
    planned from an empty buffer, so the move before ends at rest and the next starts from rest."""
    moves = [((10.0, 0.0, 0.0), 50.0), ((20.0, 0.0, 0.0), 50.0), ((30.0, 0.0, 0.0), 50.0)]
    model = MarlinModel(MarlinSettings(max_segments_per_s=math.inf, slowdown=False))  # all 3 queued at t = 0
    plain = model.plan(moves, LIM)
    dw = model.plan(moves, LIM, dwells=[(2, 0.25)])
    # without the G4 the blocks run through at speed; with it the second ends at rest, the third starts there
    assert plain.v_exit_mm_s[1] == pytest.approx(50.0)
    assert dw.v_exit_mm_s[1] == pytest.approx(0.05) and dw.v_entry_mm_s[2] == 0.0
    t_end1 = dw.t_start_s[1] + dw.duration_s[1]
    # the third line reaches the planner when the dwell ends: an empty buffer, the first-move delay (100 ms)
    assert dw.t_start_s[2] == pytest.approx(t_end1 + 0.25 + 0.1, abs=1e-12)
    # a lone 10 mm block at 50 mm/s, a = 1000: 0.05 s up, 7.5 mm cruise, 0.05 s down (to 0.05 mm/s)
    assert dw.duration_s[2] == pytest.approx(0.05 + 7.5 / 50.0 + 0.05, abs=1e-4)
    assert dw.info["dwell_s"] == pytest.approx(0.25)


def test_marlin_g4_after_the_last_move_and_several_in_a_row_add_up():
    """Consecutive G4s each wait (the queue is already empty for the second); one after the last move
    lengthens the run."""
    moves = [((10.0, 0.0, 0.0), 50.0), ((20.0, 0.0, 0.0), 50.0)]
    model = MarlinModel(MarlinSettings(**FREE))
    a = model.plan(moves, LIM, dwells=[(1, 0.1), (1, 0.05), (2, 0.2)])
    b = model.plan(moves, LIM, dwells=[(1, 0.15)])
    assert a.t_start_s[1] == pytest.approx(b.t_start_s[1], abs=1e-12)
    assert a.t_end_s == pytest.approx(b.t_end_s + 0.2, abs=1e-12)


def test_marlin_g4_behind_a_dropped_move_keeps_its_distance():
    """A move Marlin drops (under MIN_STEPS_PER_SEGMENT, planner.cpp) before a G4 joins the block after the
    dwell: no position is lost, and the dwell still waits for the queue."""
    moves = [((10.0, 0.0, 0.0), 50.0), ((10.02, 0.0, 0.0), 1.0), ((20.0, 0.0, 0.0), 50.0)]  # 0.02 mm = 1.6 steps
    plan = MarlinModel(MarlinSettings(**FREE)).plan(moves, LIM, dwells=[(2, 0.02)])
    assert plan.info["dropped"].tolist() == [1] and len(plan.geometry) == 2
    np.testing.assert_allclose(plan.geometry.start_mm[1], (10.0, 0.0, 0.0))
    assert plan.geometry.length_mm[1] == pytest.approx(10.0)
    assert plan.t_start_s[1] == pytest.approx(plan.t_start_s[0] + plan.duration_s[0] + 0.02, abs=1e-12)


def test_run_timed_gcode_executes_g4_lines_on_marlin():
    """A file's ``G4 P<ms>`` / ``G4 S<s>`` reach the Marlin model through run_timed_gcode (S wins, as in Marlin)."""
    from gcode_fbs.firmware import timed_dwells
    from gcode_fbs.gcode.reader import read_events

    text = b"G21\nG90\nG1 X10 F3000\nG4 P250\nG1 X20\nG4 S0.5 P9\n"
    events = list(read_events(io.BytesIO(text)))
    assert timed_dwells(events) == [(1, 0.25), (2, 0.5)]
    _, _, plain = run_timed_gcode([e for e in events if getattr(e, "reason", None) != "dwell"], "marlin", LIM, **FREE)
    _, _, plan = run_timed_gcode(events, "marlin", LIM, **FREE)
    assert plan.t_end_s > plain.t_end_s + 0.75 - 1e-9  # both dwells, plus the stop at the first


def test_klipper_junction_under_a_per_move_corner_velocity():
    """toolhead.Move.calc_junction: a move made under square_corner_velocity ~0 meets its neighbours at ~0."""
    from gcode_fbs.firmware.klipper import KlipperModel, KlipperSettings
    from gcode_fbs.limits import MotionLimits

    lim = MotionLimits(velocity_mm_s=100.0, accel_mm_s2=1000.0, jerk_mm_s3=1e9, square_corner_velocity_mm_s=5.0)
    moves = [((10.0, 0.0, 0.0), 50.0, 0.0), ((10.0, 10.0, 0.0), 50.0, 0.0), ((10.0, 20.0, 0.0), 50.0, 0.0)]
    model = KlipperModel(KlipperSettings(minimum_cruise_ratio=0.0))
    base = model.plan(moves, lim)
    assert base.v_entry_mm_s[1] == pytest.approx(5.0, rel=1e-6)  # a square corner at the corner velocity
    assert base.v_entry_mm_s[2] > 40.0  # straight on: no limit but the feeds
    tiny = model.plan(moves, lim, corner_velocity_mm_s=np.array([np.nan, 0.001, 5.0]))
    assert tiny.v_entry_mm_s[1] == pytest.approx(0.001, rel=1e-6)  # the corner: the smaller corner velocity
    # straight on after a move made under 0.001 mm/s: calc_junction clips cos to -0.999999, R_jd ~4e6 times a tiny JD
    sin_h = math.sqrt(0.5 * (1.0 + 0.999999))
    jd = 0.001**2 * (math.sqrt(2.0) - 1.0) / 1000.0
    assert tiny.v_entry_mm_s[2] == pytest.approx(math.sqrt(sin_h / (1.0 - sin_h) * jd * 1000.0), rel=1e-6)
    assert tiny.duration_s.sum() > base.duration_s.sum()
