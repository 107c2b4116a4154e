"""Decimation and the timed G-code / samples writers, checked by reading the output back."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from gcode_fbs.errors import OutputError
from gcode_fbs.gcode.model import ModalState, Move, MoveKind, Passthrough, StateChange, Stop
from gcode_fbs.gcode.reader import read_events
from gcode_fbs.limits import MotionLimits
from gcode_fbs.output.decimate import decimate, interpolation_error
from gcode_fbs.output.writer import SamplesWriter, TimedGcodeWriter
from gcode_fbs.planning import Planner

SEED = 4242


# ----------------------------------------------------------------------------- decimation
def _brute_error(pos, keep):
    err = 0.0
    for a, b in zip(keep[:-1], keep[1:]):
        for i in range(a, b + 1):
            w = (i - a) / (b - a)
            err = max(err, float(np.linalg.norm(pos[i, :3] - (pos[a, :3] + w * (pos[b, :3] - pos[a, :3])))))
    return err


@pytest.mark.parametrize("tol", [1e-3, 5e-3, 2e-2])
def test_decimation_within_tolerance_and_keeps_forced(tol):
    rng = np.random.default_rng(SEED)
    n = 3001
    t = np.arange(n) * 1e-3
    pos = np.c_[20 * np.sin(3 * t) + np.cumsum(rng.normal(0, 1e-6, n)), 10 * np.cos(5 * t), 0.1 * t, 0.5 * t]
    forced = np.zeros(n, dtype=bool)
    forced[rng.choice(n, 25, replace=False)] = True
    keep = decimate(pos, tol, base_samples=1, forced=forced)
    assert keep[0] == 0 and keep[-1] == n - 1
    assert np.all(np.diff(keep) > 0)
    assert set(np.nonzero(forced)[0]) <= set(keep.tolist())
    err = _brute_error(pos, keep)
    assert err <= tol
    e = interpolation_error(pos, keep)
    assert np.sqrt((e[:, :3] ** 2).sum(1)).max() == pytest.approx(err, rel=1e-9, abs=1e-15)
    assert np.abs(e[:, 3]).max() <= tol
    # It decimates: no more than twice the segments of the longest blocks the bound allows.
    d2 = np.linalg.norm(pos[2:, :3] - 2 * pos[1:-1, :3] + pos[:-2, :3], axis=1).max()
    b_star = math.floor(math.sqrt(8 * tol / d2))
    assert len(keep) <= 2 * n / b_star + 2 * forced.sum() + 2


def test_decimation_respects_the_segment_rate_cap():
    rng = np.random.default_rng(SEED + 1)
    pos = np.cumsum(rng.normal(0, 0.01, (5000, 4)), axis=0)  # rough: the tolerance alone wants every sample
    keep = decimate(pos, 1e-4, base_samples=4)
    gaps = np.diff(keep)
    assert np.all(gaps[:-1] >= 4)  # only the very last block may be shorter
    assert decimate(pos[:2], 1e-4).tolist() == [0, 1]


def test_rate_cap_holds_over_every_window():
    from gcode_fbs.output.decimate import decimate_rate_capped

    rng = np.random.default_rng(SEED + 6)
    smooth = np.cumsum(np.cumsum(rng.normal(0, 2e-5, (6000, 4)), axis=0), axis=0)
    rough = smooth + np.where(np.arange(6000)[:, None] // 500 % 4 == 0, rng.normal(0, 3e-3, (6000, 4)), 0.0)
    for pos in (smooth, rough):
        for mean in (2.5, 4.0):
            keep = decimate_rate_capped(pos, 1e-3, min_mean_samples=mean, window=16)
            assert keep[0] == 0 and keep[-1] == len(pos) - 1
            assert np.all(keep[16:] - keep[:-16] >= 16 * mean - 1e-9)
    # Where the cap is not binding the result is the one-sample-resolution split.
    assert np.array_equal(decimate_rate_capped(smooth, 1e-2, min_mean_samples=1.0), decimate(smooth, 1e-2))


def test_straight_constant_speed_is_one_segment():
    pos = np.c_[np.linspace(0, 100, 2049), np.zeros(2049), np.zeros(2049), np.linspace(0, 3, 2049)]
    assert decimate(pos, 1e-6, base_samples=3).tolist() == [0, 2048]


# ----------------------------------------------------------------------------- timed G-code
def _plan_and_write(path, events, limits, *, tol=0.005, rate=1000.0, chunk=1500, **kw):
    planner = Planner(limits, chunk_samples=chunk, **kw)
    writer = TimedGcodeWriter(path, sample_period_s=1e-3, tolerance_mm=tol, max_segments_per_s=rate, header=["test"], record=True)
    chunks = []
    for ev in events:
        for c in planner.feed(ev):
            chunks.append(c)
            writer.write_chunk(c)
    for c in planner.finish():
        chunks.append(c)
        writer.write_chunk(c)
    writer.close()
    pos = np.concatenate([np.c_[c.xyz_mm, c.e_mm] for c in chunks])
    return pos, writer


def _read_back_moves(path):
    return [ev for ev in read_events(str(path)) if isinstance(ev, Move)]


def _on_grid(t):
    k = round(t / 1e-3)
    return k if abs(k * 1e-3 - t) < 1e-9 else None


def _check_timed(path, pos, writer, tol, rounding=6e-5):
    """Read the output back; every G1 must reproduce its planned interval's duration and
    stay within the tolerance of the samples it spans (constant speed in between)."""
    moves = _read_back_moves(path)
    assert len(moves) == len(writer.record)
    t_samples = np.arange(len(pos)) * 1e-3
    for i, (mv, (t0, t1)) in enumerate(zip(moves, writer.record)):
        k1 = _on_grid(t1)
        if k1 is not None:
            np.testing.assert_allclose(mv.end, pos[k1], atol=rounding)
        else:  # split at an event's instant: between the two neighbouring samples
            ka = int(t1 // 1e-3)
            lo, hi = np.minimum(pos[ka], pos[ka + 1]), np.maximum(pos[ka], pos[ka + 1])
            assert np.all(np.asarray(mv.end) >= lo - tol - rounding) and np.all(np.asarray(mv.end) <= hi + tol + rounding)
        if i == 0:
            continue  # the reader starts at its origin, not where the synthetic path starts
        d = np.subtract(mv.end, mv.start)
        lxyz = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
        dist = lxyz if lxyz > 0 else abs(d[3])
        planned = t1 - t0
        implied = dist / mv.feed_mm_s
        # F has 3 decimals of mm/min: relative error <= 0.0005 / F; the coordinates' rounding
        # (<= `rounding` mm) shifts a segment's length, hence its time by <= rounding / speed.
        assert implied == pytest.approx(planned, rel=0.0006 / (mv.feed_mm_s * 60) + 1e-9, abs=rounding / mv.feed_mm_s)
        # Constant speed between the two ends stays within the tolerance of every sample spanned.
        inside = (t_samples >= t0 - 1e-9) & (t_samples <= t1 + 1e-9)
        if inside.any():
            w = (t_samples[inside] - t0) / (t1 - t0)
            lin = np.asarray(mv.start) + w[:, None] * d
            dev = np.linalg.norm(lin[:, :3] - pos[inside, :3], axis=1).max()
            assert dev <= tol + rounding
    return moves


def _random_events(rng, n=150):
    evs = []
    p = np.array([50.0, 50.0, 0.3, 0.0])
    for i in range(n):
        q = p.copy()
        step = rng.choice([0.2, 1.0, 10.0]) * rng.random() + 0.01
        ang = rng.uniform(-np.pi, np.pi)
        q[:2] += step * np.array([np.cos(ang), np.sin(ang)])
        kind = MoveKind.TRAVEL
        if i % 5:
            q[3] += 0.05 * step
            kind = MoveKind.EXTRUDE
        evs.append(Move(i + 1, tuple(p.tolist()), tuple(q.tolist()), float(rng.uniform(10, 150)), kind))
        if i % 17 == 0:
            evs.append(Passthrough(i + 1, f";marker {i}\n".encode()))
        p = q
    return evs


@pytest.mark.parametrize("policy", ["deviation", "exact-stop"])
def test_timed_gcode_reproduces_the_planned_trajectory(tmp_path, policy):
    rng = np.random.default_rng(SEED + 2)
    evs = _random_events(rng)
    out = tmp_path / "out.gcode"
    pos, writer = _plan_and_write(out, evs, MotionLimits(velocity_mm_s=150, accel_mm_s2=3000, jerk_mm_s3=1e6), junction=policy)
    _check_timed(out, pos, writer, 0.005)
    # Every passthrough line verbatim, in order.
    text = out.read_bytes()
    markers = [ev.raw for ev in evs if isinstance(ev, Passthrough)]
    idx = [text.index(m) for m in markers]
    assert idx == sorted(idx)
    assert writer.max_deviation_mm <= 0.005 + 1e-12


def test_modal_terms_relative_offsets_inches(tmp_path):
    """G91 / M83 / G92 / G20 in the middle of the file: the reader must find the same machine positions."""
    lim = MotionLimits(velocity_mm_s=100, accel_mm_s2=2000, jerk_mm_s3=1e6)
    m = [
        Move(1, (0, 0, 0, 0), (10, 0, 0, 1), 50, MoveKind.EXTRUDE),
        Move(2, (10, 0, 0, 1), (10, 10, 0, 2), 50, MoveKind.EXTRUDE),
        Move(6, (10, 10, 0, 2), (20, 15, 1, 2.5), 50, MoveKind.EXTRUDE),
        Move(9, (20, 15, 1, 2.5), (30, 5, 1, 3.5), 40, MoveKind.EXTRUDE),
        Move(12, (30, 5, 1, 3.5), (0, 0, 1, 3.0), 40, MoveKind.RETRACT),
    ]
    evs = [
        m[0], m[1],
        Passthrough(3, b"G92 X0 Y0 E0\n"), StateChange(3, ModalState(offset_mm=(10.0, 10.0, 0.0, 2.0))),
        Passthrough(4, b"G91\n"), StateChange(4, ModalState(absolute_xyz=False, absolute_e=False, offset_mm=(10.0, 10.0, 0.0, 2.0))),
        Passthrough(5, b"M83\n"),
        m[2],
        Passthrough(7, b"G90\n"), StateChange(7, ModalState(absolute_xyz=True, absolute_e=False, offset_mm=(10.0, 10.0, 0.0, 2.0))),
        Passthrough(8, b"G20\n"), StateChange(8, ModalState(absolute_e=False, inches=True, offset_mm=(10.0, 10.0, 0.0, 2.0))),
        m[3],
        Passthrough(10, b"G21\n"), StateChange(10, ModalState(absolute_e=False, offset_mm=(10.0, 10.0, 0.0, 2.0))),
        Passthrough(11, b"M82\n"), StateChange(11, ModalState(offset_mm=(10.0, 10.0, 0.0, 2.0))),
        m[4],
    ]
    out = tmp_path / "modal.gcode"
    pos, writer = _plan_and_write(out, evs, lim, chunk=400)
    moves = _check_timed(out, pos, writer, 0.005, rounding=2e-4)
    for target in m[1:]:  # each is followed by a line that must execute exactly at that vertex
        assert any(np.allclose(mv.end, target.end, atol=2e-4) for mv in moves)


def test_dwell_is_not_written_as_motion(tmp_path):
    lim = MotionLimits(velocity_mm_s=100, accel_mm_s2=2000, jerk_mm_s3=1e6)
    evs = [
        Move(1, (0, 0, 0, 0), (10, 0, 0, 0), 50, MoveKind.TRAVEL),
        Passthrough(2, b"G4 P300\n"), Stop(2, 0.3, "dwell"),
        Move(3, (10, 0, 0, 0), (10, 10, 0, 0), 50, MoveKind.TRAVEL),
    ]
    out = tmp_path / "dwell.gcode"
    pos, writer = _plan_and_write(out, evs, lim)
    _check_timed(out, pos, writer, 0.005)
    lines = out.read_text().splitlines()
    g4 = lines.index("G4 P300")
    assert any(ln.startswith("G1") for ln in lines[:g4]) and any(ln.startswith("G1") for ln in lines[g4:])
    # The written motion time excludes the 0.3 s dwell the G4 itself makes.
    assert writer.moving_time_s == pytest.approx(len(pos) * 1e-3 - 1e-3 - 0.3, abs=0.01)


# ----------------------------------------------------------------------------- samples
@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_samples_writer_roundtrip(tmp_path, suffix):
    rng = np.random.default_rng(SEED + 3)
    planner = Planner(MotionLimits(), chunk_samples=700)
    out = tmp_path / f"s{suffix}"
    w = SamplesWriter(out)
    chunks = [c for ev in _random_events(rng, 40) for c in planner.feed(ev)] + planner.finish()
    for c in chunks:
        w.write_chunk(c)
    w.close()
    t = np.concatenate([c.t_s for c in chunks])
    xyz = np.concatenate([c.xyz_mm for c in chunks])
    e = np.concatenate([c.e_mm for c in chunks])
    if suffix == ".csv":
        assert out.read_text().splitlines()[0] == "t_s,x_mm,y_mm,z_mm,e_mm"
        data = np.loadtxt(out, delimiter=",", skiprows=1)
        np.testing.assert_allclose(data[:, 0], t, atol=1e-9)
        np.testing.assert_allclose(data[:, 1:4], xyz, atol=6e-6)
        np.testing.assert_allclose(data[:, 4], e, atol=6e-6)
    else:
        with np.load(out) as z:
            assert sorted(z.files) == sorted(SamplesWriter.COLUMNS)
            np.testing.assert_array_equal(z["t_s"], t)
            np.testing.assert_array_equal(z["x_mm"], xyz[:, 0])
            np.testing.assert_array_equal(z["e_mm"], e)


def test_atomic_write_leaves_nothing_on_abort(tmp_path):
    dst = tmp_path / "keep.gcode"
    dst.write_bytes(b"old\n")
    w = TimedGcodeWriter(dst, sample_period_s=1e-3, tolerance_mm=0.005, max_segments_per_s=400, header=["x"])
    w.abort()
    assert dst.read_bytes() == b"old\n"
    assert os.listdir(tmp_path) == ["keep.gcode"]


def test_unwritable_destination_is_an_output_error(tmp_path):
    with pytest.raises(OutputError):
        TimedGcodeWriter(tmp_path / "nope" / "x.gcode", sample_period_s=1e-3, tolerance_mm=0.005, max_segments_per_s=400, header=[])


def test_max_deviation_matches_the_exact_error_where_it_matters():
    rng = np.random.default_rng(SEED + 5)
    pos = np.cumsum(np.cumsum(rng.normal(0, 1e-4, (4000, 3)), axis=0), axis=0)
    for base, tol in [(1, 1e-3), (6, 1e-4), (3, 5e-3)]:
        keep = decimate(pos, tol, base_samples=base)
        e = interpolation_error(pos, keep)
        exact = float(np.sqrt((e**2).sum(1)).max())
        from gcode_fbs.output.decimate import max_deviation

        got = max_deviation(pos, keep, tol)
        assert got >= exact - 1e-15  # never under-reports
        if exact > tol:
            assert got == pytest.approx(exact, rel=1e-12)
        else:
            assert got <= tol


def test_the_fine_and_coarse_decimation_from_one_descent_are_the_two_decimations():
    """decimate_rate_capped's shortest blocks of 2 samples: both kept sets from one dyadic descent
    (_decimate_pair) equal the two decimations run apart, index for index, on seeded random paths
    of the lengths that take each branch (a higher top level, the same padding or not, tiny ones)."""
    from gcode_fbs.output.decimate import _decimate_pair, second_difference

    rng = np.random.default_rng(SEED + 9)
    shared = 0
    for trial in range(240):
        n = int(rng.choice([3, 4, 5, 50, 301, 4097, 8193, 9000, 12289, 16385]))
        t = np.arange(n)
        kind = trial % 4
        if kind == 0:  # smooth: long blocks pass
            pos = np.cumsum(np.cumsum(rng.normal(size=(n, 4)) * 1e-5, axis=0), axis=0)
        elif kind == 1:  # straight at constant speed, a few kinks: the top level passes
            pos = np.outer(t, rng.normal(size=4)) * 0.01
            pos[rng.integers(0, n, 3)] += rng.normal(size=(3, 4)) * 1e-3
        elif kind == 2:
            pos = np.column_stack([np.sin(t / rng.uniform(5, 500)), np.cos(t / 300), t * 1e-3, np.floor(t / 97) * 0.01])
        else:  # rough: pairs fail the bound
            pos = rng.normal(size=(n, 4)) * 10 ** rng.uniform(-6, -2)
        forced = None if trial % 3 == 0 else rng.random(n) < rng.choice([0.001, 0.05, 0.3])
        tol = 10 ** rng.uniform(-4, -2)
        curv = second_difference(pos)
        fine, coarse = _decimate_pair(pos, tol, forced, curv)
        assert np.array_equal(fine, decimate(pos, tol, base_samples=1, forced=forced, curvature=curv))
        assert np.array_equal(coarse, decimate(pos, tol, base_samples=2, forced=forced, curvature=curv))
        shared += fine is coarse
    assert 0 < shared < 240  # both outcomes occur: equal kept sets (one merge) and different ones


def _wipe_print(path, n=120, seed=SEED):
    """Printing moves each followed by a wipe that retracts while it keeps going (PrusaSlicer's
    wipe on retract): the junction is passed at speed while E turns from feeding to retracting."""
    rng = np.random.default_rng(seed)
    lines = ["G28", "G90", "M83", "G1 Z0.2 F3000", "G1 X10 Y10 F6000"]
    for i in range(n):
        x = 60.0 if i % 2 == 0 else 10.0
        y = 10 + i * 0.4
        lines.append(f"G1 X{x:.3f} Y{y:.3f} E{rng.uniform(0.5, 2):.5f} F3000")
        lines.append(f"G1 X{x + (5 if i % 2 == 0 else -5):.3f} Y{y + 0.2:.3f} E-{rng.uniform(0.2, 0.8):.5f} F6000")
    path.write_text("\n".join(lines) + "\n")


def test_e_turning_points_passed_at_speed_are_written(tmp_path):
    from gcode_fbs.gcode.inspect import summarize
    from gcode_fbs.pipeline import process_file
    from gcode_fbs.planning import ETurn, plan_trajectory
    from gcode_fbs.profiles import load_profile

    src, dst = tmp_path / "wipe.gcode", tmp_path / "out.gcode"
    _wipe_print(src)
    prof = load_profile("cartesian_generic")  # junction deviation: the wipes are entered at speed
    tr = plan_trajectory(read_events(str(src), home_mm=prof.home_mm), prof.limits, junction=prof.junction)
    turns = [m for m in tr.markers if isinstance(m.event, ETurn)]
    assert len(turns) == 2 * 120 - 1  # into each wipe and out of it into the next line; a stop needs none
    process_file(src, dst, profile=prof, compensation="none")
    a = summarize(read_events(str(src)))
    b = summarize(read_events(str(dst)))
    # Every turning point is a written point: the filament fed and retracted are both kept
    # (measured: 1e-12 mm of 263 mm; without the turning points 0.25 mm of each went missing).
    assert b["e_positive_mm"] == pytest.approx(a["e_positive_mm"], abs=1e-6)
    assert b["e_negative_mm"] == pytest.approx(a["e_negative_mm"], abs=1e-6)
