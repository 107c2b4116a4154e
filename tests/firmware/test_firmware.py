"""Firmware planner models: analytic cases and a seeded random sweep of invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcode_fbs.firmware import evaluate_plan, execute, get_model, moves_from_events
from gcode_fbs.firmware.base import peak_speed
from gcode_fbs.firmware.klipper import KlipperModel, KlipperSettings, junction_speed_sq as klipper_junction_sq
from gcode_fbs.firmware.marlin import MarlinModel, MarlinSettings, slowdown_segment_time_s
from gcode_fbs.limits import MotionLimits

LIM = MotionLimits(velocity_mm_s=200.0, accel_mm_s2=1000.0, junction_deviation_mm=0.05,
                   square_corner_velocity_mm_s=5.0)
#: Marlin's step rules off (exact XYZ lengths and directions): the tests here check the planner's
#: continuous formulas; tests/firmware/test_firmware_rules.py checks the step rules themselves.
NO_STEPS = {"min_steps_per_segment": 0}


def _trap_time(L, v0, vp, v1, a):
    ta, td = (vp - v0) / a, (vp - v1) / a
    return ta + td + (L - (vp**2 - v0**2) / (2 * a) - (vp**2 - v1**2) / (2 * a)) / vp


# ------------------------------------------------------------------ single moves


def test_marlin_single_long_move_trapezoid_time():
    p = MarlinModel().plan([((100.0, 0.0, 0.0), 50.0)], LIM)
    # alone in the buffer it waits BLOCK_DELAY_FOR_1ST_MOVE, starts from rest, ends at 0.05 mm/s
    assert p.t_start_s[0] == pytest.approx(0.1, abs=1e-12)
    assert p.v_entry_mm_s[0] == 0.0 and p.v_peak_mm_s[0] == 50.0
    assert p.v_exit_mm_s[0] == pytest.approx(0.05)
    assert p.t_end_s == pytest.approx(0.1 + _trap_time(100.0, 0.0, 50.0, 0.05, 1000.0), rel=1e-12)
    t, xyz = MarlinModel().execute([((100.0, 0.0, 0.0), 50.0)], LIM)
    assert np.allclose(np.diff(t), 0.001) and np.allclose(xyz[-1], (100, 0, 0))
    # half-way through the cruise the nozzle is where constant speed puts it
    i = int(round((0.1 + 1.0) / 0.001))
    assert xyz[i, 0] == pytest.approx(50.0 * 1.0 - 50.0**2 / 2000.0, abs=1e-9)


def test_klipper_single_long_move_trapezoid_time():
    p = KlipperModel().plan([((0.0, 100.0, 0.0), 50.0)], LIM)
    assert p.t_start_s[0] == 0.0
    assert p.t_end_s == pytest.approx(100.0 / 50.0 + 50.0 / 1000.0, rel=1e-12)


@pytest.mark.parametrize("ratio", [0.0, 0.25, 0.5, 0.9])
def test_klipper_short_move_peak_follows_minimum_cruise_ratio(ratio):
    L, a = 2.0, 1000.0
    p = KlipperModel(KlipperSettings(minimum_cruise_ratio=ratio)).plan([((L, 0, 0), 500.0)], LIM)
    # the smoothed (reduced-acceleration) triangle caps the peak: v^2 = a (1 - ratio) L
    vp = math.sqrt(a * (1 - ratio) * L)
    assert p.v_peak_mm_s[0] == pytest.approx(vp, rel=1e-12)
    assert p.t_end_s == pytest.approx(_trap_time(L, 0, vp, 0, a), rel=1e-12)


def test_marlin_short_move_triangle():
    L = 2.0
    p = MarlinModel().plan([((L, 0, 0), 500.0)], LIM)
    v1 = 0.05
    assert p.v_peak_mm_s[0] == pytest.approx(math.sqrt((2 * 1000 * L + v1**2) / 2), rel=1e-12)


# ------------------------------------------------------------------ junctions


@pytest.mark.parametrize("turn_deg", [30.0, 60.0, 90.0, 120.0, 150.0])
def test_marlin_junction_deviation_formula(turn_deg):
    th = math.radians(turn_deg)
    moves = [((50.0, 0, 0), 150.0), ((50.0 + 50 * math.cos(th), 50 * math.sin(th), 0), 150.0)]
    p = MarlinModel(MarlinSettings(**NO_STEPS)).plan(moves, LIM)  # both queued during the first-move delay
    cos_theta = -math.cos(th)  # Marlin's junction cosine: -prev . next
    sin_h = math.sqrt(0.5 * (1 - cos_theta))
    v = math.sqrt(1000.0 * 0.05 * sin_h / (1 - sin_h))
    assert p.v_exit_mm_s[0] == pytest.approx(min(v, 150.0), rel=1e-9)
    assert p.v_entry_mm_s[1] == p.v_exit_mm_s[0]


def test_marlin_junction_uses_axis_limited_acceleration():
    lim = LIM.with_values(accel_x_mm_s2=300.0)
    p = MarlinModel().plan([((50.0, 0, 0), 150.0), ((50.0, 50.0, 0), 150.0)], lim)
    # junction vector (-1, 1)/sqrt(2): x may take 300 => a_j = 300 * sqrt(2)
    a_j = 300.0 * math.sqrt(2)
    sin_h = math.sqrt(0.5)
    assert p.v_exit_mm_s[0] == pytest.approx(math.sqrt(a_j * 0.05 * sin_h / (1 - sin_h)), rel=1e-9)
    assert p.accel_mm_s2[0] == 300.0 and p.accel_mm_s2[1] == 1000.0


def test_marlin_reversal_and_small_segment_arc_rule():
    p = MarlinModel(MarlinSettings(**NO_STEPS)).plan([((10.0, 0, 0), 100.0), ((0.0, 0, 0), 100.0)], LIM)
    assert p.v_exit_mm_s[0] == pytest.approx(0.05)  # 180 degrees: minimum planner speed
    # L < 1 mm, turn of 30 degrees (> 135-degree junction): v^2 <= L a / theta
    lim = LIM.with_values(junction_deviation_mm=10.0)
    th = math.radians(30)
    moves = [((5.0, 0, 0), 200.0), ((5.0 + 0.5 * math.cos(th), 0.5 * math.sin(th), 0), 200.0),
             ((100.0, 0.5 * math.sin(th), 0), 200.0)]
    p = MarlinModel(MarlinSettings(**NO_STEPS)).plan(moves, lim)
    assert p.v_exit_mm_s[0] == pytest.approx(math.sqrt(0.5 * 1000.0 / th), rel=1e-9)


@pytest.mark.parametrize("turn_deg", [20.0, 45.0, 90.0, 135.0])
def test_klipper_square_corner_velocity(turn_deg):
    th = math.radians(turn_deg)
    moves = [((100.0, 0, 0), 150.0), ((100.0 + 100 * math.cos(th), 100 * math.sin(th), 0), 150.0)]
    p = KlipperModel().plan(moves, LIM)
    cos_theta = -math.cos(th)
    sin_h = math.sqrt(0.5 * (1 - cos_theta))
    r = sin_h / (1 - sin_h)
    v2 = r * 5.0**2 * (math.sqrt(2) - 1)  # = R * JD * a with JD = scv^2 (sqrt2 - 1) / a
    assert p.v_exit_mm_s[0] == pytest.approx(math.sqrt(v2), rel=1e-9)
    if turn_deg == 90.0:
        assert p.v_exit_mm_s[0] == pytest.approx(5.0, rel=1e-12)  # by definition of scv


def test_klipper_centripetal_limit_on_short_moves():
    th = math.radians(90)
    L = 0.1
    v2 = klipper_junction_sq(np.array([1.0, 0, 0]), np.array([0.0, 1.0, 0]), 1000.0, 1000.0, L, L, 50.0, 1000.0)
    sin_h = cos_h = math.sqrt(0.5)
    assert v2 == pytest.approx(2 * 1000.0 * L * 0.25 * sin_h / cos_h)
    assert th > 0


# ------------------------------------------------------------------ Marlin buffer effects


def test_slowdown_formula_window():
    cfg = MarlinSettings()
    assert slowdown_segment_time_s(0.005, 2, cfg) == pytest.approx(0.005 + 2 * 0.015 / 2)
    assert slowdown_segment_time_s(0.005, 7, cfg) == pytest.approx(0.005 + 2 * 0.015 / 7)
    for q in (0, 1, 8, 15):
        assert slowdown_segment_time_s(0.005, q, cfg) == 0.005
    assert slowdown_segment_time_s(0.030, 3, cfg) == 0.030  # long enough: untouched
    assert slowdown_segment_time_s(0.005, 3, MarlinSettings(slowdown=False)) == 0.005


def test_marlin_slows_exactly_the_blocks_added_to_a_draining_buffer():
    # 0.5 mm at 100 mm/s = 5 ms < 20 ms; lines arrive instantly (SD), so the buffer fills
    moves = [((0.5 * (k + 1), 0.0, 0.0), 100.0) for k in range(40)]
    p = MarlinModel(MarlinSettings(max_segments_per_s=math.inf)).plan(moves, LIM)
    q = p.info["moves_queued"]
    for k in range(40):
        expect_t = slowdown_segment_time_s(0.005, int(q[k]), MarlinSettings())
        assert p.nominal_mm_s[k] == pytest.approx(0.5 / expect_t, rel=1e-12)
    slowed = p.info["slowed"]
    assert slowed.sum() >= 4 and np.all((q[slowed] >= 2) & (q[slowed] <= 7))
    assert not slowed[q > 7].any()


def test_marlin_starved_buffer_stops_between_blocks():
    # each block takes 20 ms (1 mm from rest to rest at 1e4 mm/s^2); lines arrive every 50 ms:
    # the buffer runs dry after every block
    lim = LIM.with_values(accel_mm_s2=10000.0)
    moves = [((1.0 * (k + 1), 0.0, 0.0), 100.0) for k in range(10)]
    p = MarlinModel(MarlinSettings(max_segments_per_s=20.0, first_move_delay_s=0.0)).plan(moves, lim)
    assert np.all(p.v_entry_mm_s == 0.0)
    # every block starts the moment its line arrives, and stands still until then
    np.testing.assert_allclose(p.t_start_s, np.arange(10) / 20.0, atol=1e-12)
    assert p.stall_s == pytest.approx(0.5 - p.duration_s[:-1].sum() - (0.05 - p.duration_s[-1]) * 0, abs=0.05)
    assert p.stall_s == pytest.approx(p.t_start_s[-1] - p.duration_s[:-1].sum(), rel=1e-12)
    # a fast link and a deep buffer keep the speed through the same straight line
    fast = MarlinModel(MarlinSettings(max_segments_per_s=math.inf, slowdown=False)).plan(moves, lim)
    assert fast.t_end_s < p.t_end_s and fast.v_entry_mm_s[5] > 50.0


def _global_passes(L, a, vmax, vjunc):
    """Independent textbook planner: full look-ahead, rest at both ends (speeds^2)."""
    n = L.size
    entry = np.zeros(n + 1)
    lim = np.concatenate(([0.0], vjunc, [0.0]))
    entry[:] = lim
    for k in range(n - 1, -1, -1):
        entry[k] = min(entry[k], entry[k + 1] + 2 * a[k] * L[k])
    for k in range(n):
        entry[k + 1] = min(entry[k + 1], entry[k] + 2 * a[k] * L[k])
    return entry


def _random_polyline(rng, n):
    steps = rng.normal(0, 1, (n, 3)) * np.array([1, 1, 0.05]) * rng.uniform(0.05, 8.0, (n, 1))
    pts = np.cumsum(steps, axis=0)
    feeds = rng.uniform(5.0, 250.0, n)
    return [(tuple(p), float(f)) for p, f in zip(pts, feeds)]


@pytest.mark.parametrize("seed", range(6))
def test_klipper_with_zero_cruise_ratio_equals_textbook_lookahead(seed):
    rng = np.random.default_rng(seed)
    moves = _random_polyline(rng, 60)
    lim = LIM.with_values(accel_mm_s2=float(rng.uniform(300, 5000)))
    p = KlipperModel(KlipperSettings(minimum_cruise_ratio=0.0)).plan(moves, lim)
    g = p.geometry
    vj = np.array([
        min(klipper_junction_sq(g.unit[k - 1], g.unit[k], p.accel_mm_s2[k - 1], p.accel_mm_s2[k],
                                g.length_mm[k - 1], g.length_mm[k], 5.0, lim.accel_mm_s2),
            p.nominal_mm_s[k] ** 2, p.nominal_mm_s[k - 1] ** 2)
        for k in range(1, len(g))
    ])
    e2 = _global_passes(g.length_mm, p.accel_mm_s2, p.nominal_mm_s, vj)
    np.testing.assert_allclose(p.v_entry_mm_s, np.sqrt(e2[:-1]), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(p.v_exit_mm_s, np.sqrt(e2[1:]), rtol=1e-9, atol=1e-9)
    vp = peak_speed(g.length_mm, p.v_entry_mm_s, p.nominal_mm_s, p.v_exit_mm_s, p.accel_mm_s2)
    np.testing.assert_allclose(p.v_peak_mm_s, vp, rtol=1e-9)


@pytest.mark.parametrize("ratio", [0.0, 0.5, 0.8])
def test_klipper_zigzag_peak(ratio):
    """Equal 90-degree zig-zag moves: every corner at scv, every peak v^2 = scv^2 + a (1 - ratio) L."""
    L, n = 3.0, 12
    pts, x, y = [], 0.0, 0.0
    for k in range(n):
        if k % 2 == 0:
            x += L
        else:
            y += L if (k // 2) % 2 == 0 else -L
        pts.append(((x, y, 0.0), 300.0))
    p = KlipperModel(KlipperSettings(minimum_cruise_ratio=ratio)).plan(pts, LIM)
    inner = slice(1, n - 1)
    np.testing.assert_allclose(p.v_entry_mm_s[inner], 5.0, rtol=1e-9)
    np.testing.assert_allclose(p.v_peak_mm_s[inner], np.sqrt(25.0 + 1000.0 * (1 - ratio) * L), rtol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_marlin_limited_lookahead_never_faster_than_full(seed):
    rng = np.random.default_rng(80 + seed)
    moves = _random_polyline(rng, 60)
    cfg = MarlinSettings(max_segments_per_s=math.inf, slowdown=False, small_segments=False, **NO_STEPS)
    p = MarlinModel(cfg).plan(moves, LIM)
    g = p.geometry
    from gcode_fbs.firmware.marlin import junction_speed_sq as marlin_junction_sq

    vj = np.array([
        min(marlin_junction_sq(g.unit[k - 1], g.unit[k], p.accel_mm_s2[k], g.length_mm[k], 0.05,
                               np.full(3, np.inf), small_segments=False),
            p.nominal_mm_s[k] ** 2, p.nominal_mm_s[k - 1] ** 2)
        for k in range(1, len(g))
    ])
    e2 = _global_passes(g.length_mm, p.accel_mm_s2, p.nominal_mm_s, vj)
    assert np.all(p.v_entry_mm_s <= np.sqrt(e2[:-1]) + 1e-9)
    deep = MarlinModel(MarlinSettings(max_segments_per_s=math.inf, slowdown=False, small_segments=False,
                                      block_buffer_size=10_000, **NO_STEPS)).plan(moves, LIM)
    assert deep.t_end_s <= p.t_end_s + 1e-12


# ------------------------------------------------------------------ random sweep of invariants


def _check_invariants(p, moves, lim, start):
    g = p.geometry
    L, a = g.length_mm, p.accel_mm_s2
    v0, vp, v1 = p.v_entry_mm_s, p.v_peak_mm_s, p.v_exit_mm_s
    tol = 1e-9
    # speeds within the feed, the path limit and every axis's limit
    assert np.all(vp <= g.feed_mm_s * (1 + tol)) and np.all(vp <= lim.velocity_mm_s * (1 + tol))
    vaxes = np.array([lim.velocity_x_mm_s, lim.velocity_y_mm_s, lim.velocity_z_mm_s])
    assert np.all(np.abs(g.unit) * vp[:, None] <= vaxes * (1 + tol) + tol)
    aaxes = np.array([lim.accel_x_mm_s2, lim.accel_y_mm_s2, lim.accel_z_mm_s2])
    assert np.all(a <= lim.accel_mm_s2 * (1 + tol))
    assert np.all(np.abs(g.unit) * a[:, None] <= aaxes * (1 + tol) + tol)
    # each trapezoid is feasible
    assert np.all(np.abs(v1**2 - v0**2) <= 2 * a * L * (1 + 1e-9) + 1e-9)
    assert np.all(vp + tol >= np.maximum(v0, v1))
    # speed is continuous where one block follows the next without a stall
    ends = p.t_start_s + p.duration_s
    seamless = np.isclose(p.t_start_s[1:], ends[:-1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(v1[:-1][seamless], v0[1:][seamless], rtol=1e-12, atol=1e-12)
    assert np.all(v1[:-1][~seamless] <= 0.05 + 1e-12) and np.all(v0[1:][~seamless] == 0.0)
    assert np.all(p.t_start_s[1:] >= ends[:-1] - 1e-12)
    # the path passes through every given point, in order, at the end of its block
    pts = np.array([m[0] for m in moves])
    np.testing.assert_allclose(evaluate_plan(p, ends), pts[g.source], atol=1e-9)
    # sampled at 1 kHz: speed and tangential acceleration within limits, on the polyline
    t = np.arange(0.0, p.t_end_s + 0.001, 0.001)
    xyz = evaluate_plan(p, t)
    step = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    assert step.max() / 0.001 <= min(lim.velocity_mm_s, g.feed_mm_s.max()) * (1 + 1e-6)
    poly = np.vstack([np.asarray(start)[None, :], pts])
    seg_a, seg_b = poly[:-1], poly[1:]
    d = seg_b - seg_a
    w = np.clip(np.einsum("nkd,kd->nk", xyz[:, None, :] - seg_a[None], d) / np.maximum((d * d).sum(1), 1e-30), 0, 1)
    dist = np.linalg.norm(xyz[:, None, :] - (seg_a[None] + w[..., None] * d[None]), axis=2).min(axis=1)
    assert dist.max() < 1e-9
    # arc length along the path: |second difference| / dt^2 <= the largest block acceleration
    s = np.concatenate(([0.0], np.cumsum(step)))
    acc_t = np.abs(np.diff(s, 2)) / 1e-6
    # at corners the chord is shorter than the arc; judge the tangential part only away from them
    corner_t = ends[:-1]
    near = np.any(np.abs(t[1:-1, None] - corner_t[None, :]) <= 0.0011, axis=1)
    assert np.all(acc_t[~near] <= a.max() * (1 + 1e-6) + 1e-6)


@pytest.mark.parametrize("firmware", ["marlin", "klipper"])
@pytest.mark.parametrize("seed", range(10))
def test_random_sweep_invariants(firmware, seed):
    rng = np.random.default_rng(1000 + seed)
    moves = _random_polyline(rng, int(rng.integers(5, 40)))
    lim = MotionLimits(
        velocity_mm_s=float(rng.uniform(30, 300)),
        accel_mm_s2=float(rng.uniform(200, 8000)),
        velocity_x_mm_s=float(rng.choice([np.inf, rng.uniform(40, 200)])),
        velocity_z_mm_s=float(rng.uniform(5, 30)),
        accel_y_mm_s2=float(rng.choice([np.inf, rng.uniform(300, 3000)])),
        accel_z_mm_s2=float(rng.uniform(50, 500)),
        junction_deviation_mm=float(rng.uniform(0.005, 0.1)),
        square_corner_velocity_mm_s=float(rng.uniform(1, 10)),
    )
    settings = {}
    if firmware == "marlin":
        settings = {"max_segments_per_s": float(rng.choice([np.inf, rng.uniform(20, 500)])), **NO_STEPS}
    model = get_model(firmware, **settings)
    start = (0.0, 0.0, 0.0)
    p = model.plan(moves, lim, start_mm=start)
    _check_invariants(p, moves, lim, start)
    t, xyz = execute(firmware, moves, lim, start_mm=start, **settings)
    assert t[0] == 0.0 and np.allclose(np.diff(t), 0.001)
    np.testing.assert_allclose(xyz[-1], moves[-1][0], atol=1e-9)


def test_inputs_validated():
    with pytest.raises(ValueError):
        get_model("reprap")
    with pytest.raises(ValueError):
        get_model("marlin", nonsense=1)
    with pytest.raises(ValueError):
        MarlinModel().plan([((1, 0, 0), 0.0)], LIM)
    with pytest.raises(ValueError):
        KlipperModel().plan([((1, 0, float("nan")), 10.0)], LIM)
    with pytest.raises(ValueError):
        KlipperSettings(minimum_cruise_ratio=1.0)
    p = KlipperModel().plan([], LIM)
    assert p.t_end_s == 0.0
    # zero-length moves are dropped without a jump
    p = MarlinModel().plan([((1, 0, 0), 10.0), ((1, 0, 0), 10.0), ((1, 1, 0), 10.0)], LIM)
    assert len(p.geometry) == 2 and list(p.geometry.source) == [0, 2]


def test_moves_from_events():
    from gcode_fbs.gcode.model import Move, MoveKind, Passthrough

    ev = [
        Passthrough(1, b"M83\n"),
        Move(2, (0, 0, 0.2, 0), (10, 0, 0.2, 0.5), 30.0, MoveKind.EXTRUDE),
        Move(3, (10, 0, 0.2, 0.5), (10, 0, 0.2, -0.3), 40.0, MoveKind.RETRACT),
        Move(4, (10, 0, 0.2, -0.3), (10, 5, 0.2, -0.3), 100.0, MoveKind.TRAVEL),
    ]
    moves, start = moves_from_events(ev)
    assert start == (0.0, 0.0, 0.2)
    assert moves == [((10.0, 0.0, 0.2), 30.0), ((10.0, 5.0, 0.2), 100.0)]


def test_run_timed_gcode_and_file_limits():
    from gcode_fbs.firmware import firmware_limits, run_timed_gcode
    from gcode_fbs.gcode.model import LimitChange, Move, MoveKind

    events = [
        LimitChange(1, "M204", {"accel_mm_s2": 500.0}),
        Move(2, (0, 0, 0, 0), (50, 0, 0, 0), 100.0, MoveKind.TRAVEL),
        LimitChange(3, "M204", {"accel_mm_s2": 9000.0}),  # after the first move: not modelled
        Move(4, (50, 0, 0, 0), (50, 50, 0, 0), 100.0, MoveKind.TRAVEL),
    ]
    lim = firmware_limits(LIM, events, accel_mm_s2=20000.0)
    assert lim.accel_mm_s2 == 500.0 and lim.accel_x_mm_s2 == 20000.0
    assert firmware_limits(LIM, events, accel_mm_s2=20000.0, keep_file_limits=False).accel_mm_s2 == 20000.0
    t, xyz, plan = run_timed_gcode(events, "klipper", lim, rest_before_s=0.2)
    assert np.allclose(xyz[:200], 0.0) and np.allclose(xyz[-1], (50, 50, 0))
    assert t.size == xyz.shape[0] and np.allclose(np.diff(t), 0.001)
    assert plan.t_end_s == pytest.approx(KlipperModel().plan([((50, 0, 0), 100.0), ((50, 50, 0), 100.0)], lim).t_end_s)


def test_written_plan_runs_each_move_at_its_own_time():
    """firmware.base.written_plan: the file's own timing (bench_firmware's "file" columns): each move at one speed
    for its own time, one after the other, a G4 a rest, an E-only move its time at rest; exact at every sample."""
    from gcode_fbs.firmware.base import sample_plan, written_plan

    moves = [((10.0, 0.0, 0.0), 100.0, 0.0), ((10.0, 0.0, 0.0), 5.0, -1.0), ((10.0, 5.0, 0.0), 50.0, 0.0)]
    plan = written_plan(moves, np.array([0.1, 0.2, 0.1]), (0.0, 0.0, 0.0), [(2, 0.05), (3, 0.02)])
    assert plan.t_end_s == pytest.approx(0.47)
    t, xyz = sample_plan(plan, 0.001)
    x = np.clip(t / 0.1, 0.0, 1.0) * 10.0  # 100 mm/s for 0.1 s
    y = np.clip((t - 0.35) / 0.1, 0.0, 1.0) * 5.0  # after the E-only move's 0.2 s and the 50 ms G4
    np.testing.assert_allclose(xyz[:, 0], x, atol=1e-9)
    np.testing.assert_allclose(xyz[:, 1], y, atol=1e-9)
    assert t[-1] == pytest.approx(0.47) and np.all(xyz[:, 2] == 0.0)
