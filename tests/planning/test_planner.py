"""The streaming planner: limits hold, vertices are passed, E and the clock are exact, analytic cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcode_fbs.gcode.model import LimitChange, Move, MoveKind, Passthrough, Stop
from gcode_fbs.limits import MotionLimits
from gcode_fbs.planning import Planner, plan_trajectory
from gcode_fbs.planning.scurve import ramp_distance_mm

SEED = 31337
REL = 1e-6  # the tolerance on limits


def random_moves(rng, n=300, z=0.2, e_rate=0.04, travel_every=7, retract=True):
    """A random printing-like path: short and long XY moves, travels, retracts, Z steps."""
    moves = []
    p = np.array([100.0, 100.0, z, 0.0])
    line = 1
    for i in range(n):
        q = p.copy()
        r = rng.random()
        if retract and r < 0.05:
            q[3] -= 1.0  # retract
            kind = MoveKind.RETRACT
        elif r < 0.08:
            q[2] += 0.2
            kind = MoveKind.ZHOP
        else:
            step = rng.choice([0.05, 0.3, 2.0, 20.0]) * rng.random()
            ang = rng.uniform(-math.pi, math.pi)
            q[0] += step * math.cos(ang) + 1e-3
            q[1] += step * math.sin(ang)
            if i % travel_every:
                q[3] += e_rate * np.hypot(*(q[:2] - p[:2]))
                kind = MoveKind.EXTRUDE
            else:
                kind = MoveKind.TRAVEL
        moves.append(Move(line, tuple(p.tolist()), tuple(q.tolist()), float(rng.uniform(5, 250)), kind))
        p = q
        line += 1
    return moves


def limits_zoo():
    return [
        MotionLimits(velocity_mm_s=200, accel_mm_s2=3000, jerk_mm_s3=1e6),
        MotionLimits(velocity_mm_s=150, accel_mm_s2=1e4, jerk_mm_s3=5e7, velocity_x_mm_s=120, accel_y_mm_s2=2000,
                     velocity_z_mm_s=5, accel_z_mm_s2=100, velocity_e_mm_s=40, accel_e_mm_s2=3000),
        MotionLimits(velocity_mm_s=60, accel_mm_s2=1e3, jerk_mm_s3=5e7, travel_accel_mm_s2=2000, retract_accel_mm_s2=800),
    ]


def applicable_limits(lim: MotionLimits, mv: Move):
    """Independent per-move limits: (speed cap, accel cap, jerk, per-axis v, per-axis a)."""
    d = np.subtract(mv.end, mv.start)
    lxyz = np.linalg.norm(d[:3])
    vax = np.array([lim.velocity_x_mm_s, lim.velocity_y_mm_s, lim.velocity_z_mm_s, lim.velocity_e_mm_s])
    aax = np.array([lim.accel_x_mm_s2, lim.accel_y_mm_s2, lim.accel_z_mm_s2, lim.accel_e_mm_s2])
    if lxyz == 0:
        a = lim.retract_accel_mm_s2 if math.isfinite(lim.retract_accel_mm_s2) else lim.accel_mm_s2
        return min(mv.feed_mm_s, vax[3]), min(a, aax[3]), lim.jerk_mm_s3, vax, aax
    a = lim.accel_mm_s2 if d[3] != 0 else (lim.travel_accel_mm_s2 if math.isfinite(lim.travel_accel_mm_s2) else lim.accel_mm_s2)
    return min(mv.feed_mm_s, lim.velocity_mm_s), a, lim.jerk_mm_s3, vax, aax


def check_trajectory(tr, moves, lim, policy):
    ts = tr.sample_period_s
    # The clock: t = k Ts exactly, no gaps, never backwards.
    np.testing.assert_array_equal(tr.t_s, np.arange(len(tr)) * ts)
    der = tr.derivatives
    pcs = tr.pieces
    # Every move's samples, with analytic derivatives.
    by_line = {mv.line: mv for mv in moves}
    moving = tr.kind >= 0
    for line in np.unique(tr.line[moving]):
        mv = by_line[int(line)]
        sel = moving & (tr.line == line)
        vcap, acap, jcap, vax, aax = applicable_limits(lim, mv)
        assert der["speed_mm_s"][sel].max() <= vcap * (1 + REL)
        assert np.abs(der["accel_mm_s2"][sel]).max() <= acap * (1 + REL)
        assert np.abs(der["jerk_mm_s3"][sel]).max() <= jcap * (1 + REL)
        assert np.all(np.abs(der["vel_mm_s"][sel]) <= vax * (1 + REL))
        assert np.all(np.abs(der["acc_mm_s2"][sel]) <= aax * (1 + REL))
    # The same on the analytic pieces' own start states (extrema of v lie at phase boundaries).
    for i in range(pcs.n):
        if pcs.kind[i] < 0:
            assert pcs.v0_mm_s[i] == 0 and pcs.a0_mm_s2[i] == 0
    assert np.all(pcs.v0_mm_s >= -1e-9)
    # Continuity of the analytic trajectory at piece boundaries (position, speed).
    t_end = pcs.t0_s + pcs.dur_s
    np.testing.assert_allclose(t_end[:-1], pcs.t0_s[1:], rtol=0, atol=1e-9)
    T = pcs.dur_s[:-1]
    s_end = pcs.s0_mm[:-1] + T * (pcs.v0_mm_s[:-1] + T * (pcs.a0_mm_s2[:-1] / 2 + T * pcs.jerk_mm_s3[:-1] / 6))
    v_end = pcs.v0_mm_s[:-1] + T * (pcs.a0_mm_s2[:-1] + T * pcs.jerk_mm_s3[:-1] / 2)
    ends = pcs.p0_mm[:-1] + pcs.d[:-1] * s_end[:, None]
    starts = pcs.p0_mm[1:] + pcs.d[1:] * pcs.s0_mm[1:, None]
    np.testing.assert_allclose(ends, starts, atol=1e-7)
    # Speed continuity along the path (vector velocity may turn at a vertex, as in Marlin and Klipper).
    np.testing.assert_allclose(v_end, pcs.v0_mm_s[1:], atol=1e-6)
    # Vertices: the analytic trajectory passes through every move end; samples lie on the path.
    for mv in moves:
        assert np.min(np.abs(starts - np.array(mv.end)).max(axis=1)) < 1e-7 or np.allclose(tr.xyz_mm[-1], mv.end[:3])
    if policy == "exact-stop":
        for mv in moves:  # at rest exactly on a sample
            assert np.min(np.abs(np.c_[tr.xyz_mm, tr.e_mm] - np.array(mv.end)).max(axis=1)) < 1e-9
    # E: total positive extrusion preserved.
    e_pos_moves = sum(max(mv.end[3] - mv.start[3], 0.0) for mv in moves)
    de = np.diff(tr.e_mm)
    assert de[de > 0].sum() == pytest.approx(e_pos_moves, rel=1e-9)
    assert tr.e_mm[-1] == pytest.approx(moves[-1].end[3], abs=1e-9)


@pytest.mark.parametrize("policy", ["deviation", "square-corner", "exact-stop"])
@pytest.mark.parametrize("which", range(3))
def test_random_sequences_respect_limits(policy, which):
    rng = np.random.default_rng(SEED + which)
    lim = limits_zoo()[which]
    moves = random_moves(rng, n=250)
    tr = plan_trajectory(moves, lim, junction=policy, derivatives=True, chunk_samples=4096, block_segments=64)
    check_trajectory(tr, moves, lim, policy)


def test_samples_lie_on_the_path():
    rng = np.random.default_rng(SEED + 10)
    moves = random_moves(rng, n=120, retract=False)
    tr = plan_trajectory(moves, MotionLimits(), junction="deviation")
    mv_by_line = {m.line: m for m in moves}
    for k in range(0, len(tr), 7):
        if tr.kind[k] < 0:
            continue
        mv = mv_by_line[int(tr.line[k])]
        a, b = np.array(mv.start), np.array(mv.end)
        p = np.r_[tr.xyz_mm[k], tr.e_mm[k]]
        d = b - a
        u = np.dot(p - a, d) / np.dot(d, d)
        assert -1e-9 <= u <= 1 + 1e-9
        np.testing.assert_allclose(p, a + u * d, atol=1e-9)


def test_streaming_blocks_do_not_change_the_plan():
    rng = np.random.default_rng(SEED + 20)
    moves = random_moves(rng, n=400)
    lim = MotionLimits(velocity_mm_s=200, accel_mm_s2=3000, jerk_mm_s3=1e6)
    big = plan_trajectory(moves, lim, block_segments=100000, chunk_samples=1 << 20)
    small = plan_trajectory(moves, lim, block_segments=32, chunk_samples=1000)
    assert len(big) == len(small)
    np.testing.assert_allclose(small.xyz_mm, big.xyz_mm, atol=1e-9)
    np.testing.assert_allclose(small.e_mm, big.e_mm, atol=1e-9)


def test_long_move_reaches_and_holds_feed():
    lim = MotionLimits(velocity_mm_s=300, accel_mm_s2=2000, jerk_mm_s3=1e6)
    L, F = 200.0, 80.0
    tr = plan_trajectory([Move(1, (0, 0, 0, 0), (L, 0, 0, 0), F, MoveKind.TRAVEL)], lim, derivatives=True)
    sp = tr.derivatives["speed_mm_s"]
    assert sp.max() == pytest.approx(F, rel=1e-12)
    d_ramp = ramp_distance_mm(0.0, F, 2000.0, 1e6)
    cruise_s = (L - 2 * d_ramp) / F
    held = np.count_nonzero(np.abs(sp - F) < 1e-9) * tr.sample_period_s
    assert held == pytest.approx(cruise_s, abs=2 * tr.sample_period_s)
    total = 2 * (F / 2000 + 2000 / 1e6) + cruise_s
    assert tr.duration_s == pytest.approx(math.ceil(total / 1e-3 - 1e-6) * 1e-3, abs=1e-12)


def test_short_move_has_analytic_peak_speed():
    lim = MotionLimits(velocity_mm_s=300, accel_mm_s2=20000, jerk_mm_s3=1e6)
    L = 2.0
    tr = plan_trajectory([Move(1, (0, 0, 0, 0), (0, L, 0, 0), 300.0, MoveKind.TRAVEL)], lim, derivatives=True)
    peak_analytic = (L * L * 1e6 / 4) ** (1 / 3)  # 2 vp sqrt(vp/J) = L (acceleration limit not reached)
    assert 1e6 * math.sqrt(peak_analytic / 1e6) < 20000
    peak = max(tr.pieces.v0_mm_s.max(), tr.derivatives["speed_mm_s"].max())
    assert peak == pytest.approx(peak_analytic, rel=1e-9)
    # Duration 4 sqrt(vp/J).
    assert tr.pieces.dur_s.sum() == pytest.approx(math.ceil(4 * math.sqrt(peak_analytic / 1e6) / 1e-3 - 1e-6) * 1e-3, abs=1e-12)


def rectangle(v):
    pts = [(0, 0), (120, 0), (120, 20), (0, 20), (0, 0)]
    return [Move(i + 1, (*pts[i], 0.0, 0.0), (*pts[i + 1], 0.0, 0.0), v, MoveKind.TRAVEL) for i in range(4)]


@pytest.mark.parametrize("v,a,expected", [(60.0, 1e3, 4911), (150.0, 1e4, 1931)])
def test_thesis_rectangle_sample_count(v, a, expected):
    """Table 2.3 limits; the thesis reports E+1 = 4970 and 1944 points (see the report).

    Independent count: each side takes L/v + v/a + a/j (the cruise speed is reached),
    rounded up to whole samples at each stop, plus the sample at t = 0.
    """
    j = 5e7
    lim = MotionLimits(velocity_mm_s=v, accel_mm_s2=a, jerk_mm_s3=j)
    tr = plan_trajectory(rectangle(v), lim, junction="exact-stop", derivatives=True)
    sides = [120, 20, 120, 20]
    k = sum(math.ceil((L / v + v / a + a / j) / 1e-3 - 1e-6) for L in sides) + 1
    assert len(tr) == k == expected
    # Exact stop at every corner, sampled exactly.
    for corner in [(120, 0), (120, 20), (0, 20), (0, 0)]:
        at = np.nonzero(np.all(np.abs(tr.xyz_mm[:, :2] - corner) < 1e-12, axis=1))[0]
        assert at.size and np.all(tr.derivatives["speed_mm_s"][at] == 0)


def test_stop_dwell_and_markers():
    lim = MotionLimits(velocity_mm_s=100, accel_mm_s2=1000, jerk_mm_s3=1e6)
    evs = [
        Passthrough(1, b"M117 start\n"),
        Move(2, (0, 0, 0, 0), (10, 0, 0, 0), 50, MoveKind.TRAVEL),
        Passthrough(3, b"M106 S255\n"),
        Move(4, (10, 0, 0, 0), (20, 0, 0, 0), 50, MoveKind.TRAVEL),
        Passthrough(5, b"G4 P500\n"),
        Stop(5, dwell_s=0.5, reason="dwell"),
        Move(6, (20, 0, 0, 0), (30, 0, 0, 0), 50, MoveKind.TRAVEL),
    ]
    tr = plan_trajectory(evs, lim, derivatives=True)
    idx = {m.event.raw: m.index for m in tr.markers}
    assert idx[b"M117 start\n"] == 0
    # M106 comes at the junction between the two moves: x = 10 there.
    k = idx[b"M106 S255\n"]
    assert abs(tr.xyz_mm[k, 0] - 10.0) < 50 * 1e-3  # within one sample of travel at <= 50 mm/s
    mk = [m for m in tr.markers if m.event.raw == b"M106 S255\n"][0]
    assert (k - 1) * 1e-3 < mk.t_s <= k * 1e-3
    assert mk.position_mm == (10, 0, 0, 0)
    # The exact instant: the pieces put the trajectory at the vertex then.
    np.testing.assert_allclose(tr.pieces.evaluate(np.array([mk.t_s]))["pos_mm"][0], [10, 0, 0, 0], atol=1e-9)
    # The dwell: at rest at x = 20 for 0.5 s from the G4's sample.
    k = idx[b"G4 P500\n"]
    assert tr.xyz_mm[k, 0] == 20.0
    rest = np.nonzero(tr.xyz_mm[:, 0] == 20.0)[0]
    assert (rest[-1] - rest[0]) * 1e-3 == pytest.approx(0.5, abs=1e-9)
    assert np.all(tr.derivatives["speed_mm_s"][rest] == 0)


def test_limit_changes_apply_from_their_position():
    base = MotionLimits(velocity_mm_s=300, accel_mm_s2=5000, jerk_mm_s3=1e7)
    m1 = Move(1, (0, 0, 0, 0), (100, 0, 0, 0), 200, MoveKind.TRAVEL)
    m2 = Move(3, (100, 0, 0, 0), (200, 0, 0, 0), 200, MoveKind.TRAVEL)
    evs = [m1, LimitChange(2, "M204", {"accel_mm_s2": 500.0, "travel_accel_mm_s2": 500.0}), Stop(2), m2]
    for mode, a2 in [("min", 500.0), ("gcode", 500.0), ("profile", 5000.0)]:
        tr = plan_trajectory(evs, base, limits_mode=mode, derivatives=True)
        acc = np.abs(tr.derivatives["accel_mm_s2"])
        assert acc[tr.line == 1].max() == pytest.approx(5000.0, rel=1e-9)
        assert acc[tr.line == 3].max() == pytest.approx(a2, rel=1e-9)
    # min never exceeds the profile even when the file asks for more.
    evs_hi = [LimitChange(0, "M204", {"accel_mm_s2": 20000.0}), m1]
    tr = plan_trajectory(evs_hi, base, limits_mode="min", derivatives=True)
    assert np.abs(tr.derivatives["accel_mm_s2"]).max() == pytest.approx(5000.0, rel=1e-9)
    tr = plan_trajectory(evs_hi, base, limits_mode="gcode", derivatives=True)
    assert np.abs(tr.derivatives["accel_mm_s2"]).max() > 5000.0


def test_junction_speed_matches_marlin_formula():
    """A 90 degree corner under junction deviation: v^2 = a delta s/(1-s), s = sin(45 deg)."""
    lim = MotionLimits(velocity_mm_s=300, accel_mm_s2=3000, jerk_mm_s3=1e9, junction_deviation_mm=0.05)
    evs = [Move(1, (0, 0, 0, 0), (50, 0, 0, 0), 200, MoveKind.TRAVEL), Move(2, (50, 0, 0, 0), (50, 50, 0, 0), 200, MoveKind.TRAVEL)]
    tr = plan_trajectory(evs, lim)
    s = math.sin(math.pi / 4)
    expect = math.sqrt(3000 * 0.05 * s / (1 - s))
    pcs = tr.pieces
    first_of_2 = np.nonzero(pcs.line == 2)[0][0]
    assert pcs.v0_mm_s[first_of_2] == pytest.approx(expect, rel=1e-12)
    # Klipper: a 90 degree corner at the square-corner velocity.
    lim2 = MotionLimits(velocity_mm_s=300, accel_mm_s2=3000, jerk_mm_s3=1e9, square_corner_velocity_mm_s=7.0)
    tr2 = plan_trajectory(evs, lim2, junction="square-corner")
    first_of_2 = np.nonzero(tr2.pieces.line == 2)[0][0]
    assert tr2.pieces.v0_mm_s[first_of_2] == pytest.approx(7.0, rel=1e-12)


def test_repositioning_after_homing_is_marked():
    evs = [
        Move(1, (0, 0, 0, 0), (10, 0, 0, 0), 50, MoveKind.TRAVEL),
        Passthrough(2, b"G28\n"),
        Stop(2, reason="home"),
        Move(3, (0, 0, 5, 0), (0, 10, 5, 0), 50, MoveKind.TRAVEL),
    ]
    tr = plan_trajectory(evs, MotionLimits())
    kinds = [type(m.event).__name__ for m in tr.markers]
    assert kinds == ["Passthrough", "Reposition"]
    k = tr.markers[1][0]
    np.testing.assert_array_equal(tr.xyz_mm[k - 1], [10, 0, 0])
    np.testing.assert_array_equal(tr.xyz_mm[k], [0, 0, 5])


def test_padding_and_chunks_are_contiguous():
    rng = np.random.default_rng(SEED + 30)
    moves = random_moves(rng, n=80)
    p = Planner(MotionLimits(), pad_start_s=0.25, pad_end_s=0.25, chunk_samples=777)
    chunks = [c for m in moves for c in p.feed(m)] + p.finish()
    starts = [c.start_index for c in chunks]
    lens = [len(c) for c in chunks]
    assert starts == list(np.cumsum([0] + lens[:-1]))
    assert all(n == 777 for n in lens[:-1])
    xyz = np.concatenate([c.xyz_mm for c in chunks])
    assert np.all(xyz[:250] == xyz[0]) and np.all(xyz[-250:] == xyz[-1])
    np.testing.assert_array_equal(xyz[0], moves[0].start[:3])


def test_core_imports_no_io_modules():
    import subprocess
    import sys

    code = "import sys, gcode_fbs.planning; bad = [m for m in ('click', 'gcodeparser') if m in sys.modules]; print(bad)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"


def test_stricter_reads_an_unset_travel_accel_as_the_print_accel():
    """--limits min: a file's M204 T4500 must not lift travel above a profile whose travel
    acceleration is unset (inf = its print acceleration, 3000)."""
    from gcode_fbs.limits import MotionLimits

    prof = MotionLimits(accel_mm_s2=3000.0)
    filed = MotionLimits(accel_mm_s2=4500.0, travel_accel_mm_s2=4500.0, retract_accel_mm_s2=2000.0)
    s = prof.stricter(filed)
    assert s.accel_mm_s2 == 3000.0 and s.travel_accel_mm_s2 == 3000.0 and s.retract_accel_mm_s2 == 2000.0
    assert filed.stricter(prof) == s  # symmetric
    both_unset = MotionLimits(accel_mm_s2=2500.0).stricter(prof)
    assert math.isinf(both_unset.travel_accel_mm_s2) and both_unset.accel_mm_s2 == 2500.0
