"""Peak actuator effort (metrics.peak_effort) of commands and of the written G1s."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from gcode_fbs.cli import cli
from gcode_fbs.metrics import PeakEffortTracker, peak_effort
from gcode_fbs.profiles import load_profile
from gcode_fbs.simulation import plan_file
from gcode_fbs.simulation.plant import actuator_positions

from conftest import SAMPLE_GCODE

RECT = SAMPLE_GCODE / "hframe_rectangle_highspeed.gcode"


def test_peak_of_a_planned_s_curve_equals_its_limits(tmp_path):
    """A long jerk-limited move reaches its acceleration and cruise speed: the peaks are those limits."""
    prof = load_profile("cartesian_generic")
    src = tmp_path / "move.gcode"
    src.write_text("G28\nG90\nM204 S2500\nG1 X150 F6000\nG4 P0\nG1 Y150 F3000\n")  # along x, stop, along y
    _, planned, _ = plan_file(prof, src, 0.25)
    assert prof.home_mm[1] == 0.0 and prof.home_mm[0] < 100.0
    pe = peak_effort(planned, prof.sample_period_s, "xyz")
    assert pe.accel_mm_s2[0] == pytest.approx(2500.0, rel=1e-9)
    assert pe.accel_mm_s2[1] == pytest.approx(2500.0, rel=1e-9)
    assert pe.velocity_mm_s[0] == pytest.approx(100.0, rel=1e-9)
    assert pe.velocity_mm_s[1] == pytest.approx(50.0, rel=1e-9)
    assert pe.max_accel_mm_s2 == pytest.approx(2500.0, rel=1e-9)


def test_hframe_actuators_are_the_belts():
    prof = load_profile("hframe_ender5")
    rng = np.random.default_rng(3)
    xyz = rng.uniform(0, 200, (50, 3))
    names, q = actuator_positions(prof, xyz)
    assert names == ("A", "B", "z")
    np.testing.assert_allclose(q[:, 0], xyz[:, 0] + xyz[:, 1], atol=1e-12)
    np.testing.assert_allclose(q[:, 1], xyz[:, 0] - xyz[:, 1], atol=1e-12)
    np.testing.assert_array_equal(q[:, 2], xyz[:, 2])


def test_delta_actuators_are_the_carriages():
    prof = load_profile("delta_mp_pro")
    xyz = np.array([[0.0, 0.0, 30.0], [50.0, -20.0, 10.0]])
    names, q = actuator_positions(prof, xyz)
    assert names == ("A", "B", "C")
    np.testing.assert_allclose(q, prof.kinematics.to_joints(xyz))


@pytest.mark.parametrize("seed", range(3))
def test_tracker_in_chunks_equals_whole(seed):
    rng = np.random.default_rng(seed)
    q = np.cumsum(rng.normal(size=(777, 3)), axis=0)
    whole = peak_effort(q, 0.001)
    tr = PeakEffortTracker(["q0", "q1", "q2"], 0.001)
    cuts = np.sort(rng.integers(0, 777, 6))
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, 777]):
        tr.push(q[a:b])
    assert tr.result() == whole
    d1 = np.abs(np.diff(q, axis=0)).max(axis=0) / 0.001
    d2 = np.abs(np.diff(q, 2, axis=0)).max(axis=0) / 1e-6
    np.testing.assert_allclose(whole.velocity_mm_s, d1, rtol=1e-12)
    np.testing.assert_allclose(whole.accel_mm_s2, d2, rtol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_tracker_fed_one_and_two_samples_at_a_time_is_exact(seed):
    """Chunks of 1..3 samples (the join's differences come from the carried tail) give exactly the
    peaks numpy's diff/abs/max give on the whole, a zero motion +0.0 and a NaN a NaN."""
    rng = np.random.default_rng(10 + seed)
    q = np.cumsum(rng.normal(size=(300, 3)), axis=0)
    q[:, 2] = 7.0  # an actuator that never moves
    tr = PeakEffortTracker(["q0", "q1", "q2"], 0.001)
    i = 0
    while i < q.shape[0]:
        k = int(rng.integers(1, 4))
        tr.push_columns([q[i:i + k, 0], q[i:i + k, 1], q[i:i + k, 2]]) if k == 3 else tr.push(q[i:i + k])
        i += k
    got = tr.result()
    assert got.velocity_mm_s == tuple((np.abs(np.diff(q, axis=0)).max(axis=0) / 0.001).tolist())
    assert got.accel_mm_s2 == tuple((np.abs(np.diff(q, 2, axis=0)).max(axis=0) / 0.001**2).tolist())
    assert str(got.velocity_mm_s[2]) == "0.0" and str(got.accel_mm_s2[2]) == "0.0"
    tr.push(np.array([[np.nan, q[-1, 1], 7.0]]))
    assert np.isnan(tr.result().velocity_mm_s[0]) and tr.result().velocity_mm_s[1] == got.velocity_mm_s[1]


def test_simulate_reports_command_and_written_effort():
    res = CliRunner().invoke(cli, ["simulate", str(RECT), "--profile", "hframe_ender5", "--compensation", "none",
                                   "--json"], catch_exceptions=False)
    m = json.loads(res.output)["modes"][0]
    cmd, g1 = m["command_effort"], m["written_effort"]
    # the rectangle's sides run along x or y at 150 mm/s: each belt moves at 150 mm/s; the diagonal travel
    # to the start moves one belt faster (|dx| + |dy| combined)
    assert cmd["max_velocity_mm_s"] >= 150.0 - 1e-6
    assert set(cmd["accel_mm_s2"]) == {"A", "B", "z"}
    # the firmware runs the written G1s at their F: the same cruise speed within a few percent
    assert g1["firmware"] == "marlin" and g1["max_velocity_mm_s"] == pytest.approx(cmd["max_velocity_mm_s"], rel=0.05)


def test_effort_meter_takes_no_difference_across_a_reposition():
    from gcode_fbs.metrics import EffortMeter

    prof = load_profile("cartesian_generic")
    t = np.arange(400) * 0.001
    a = np.column_stack([10 + 5 * np.sin(2 * np.pi * 3 * t), np.full_like(t, 20.0), np.zeros_like(t)])
    b = a + [100.0, 50.0, 0.0]  # after a G28-like jump of 100 mm
    meter = EffortMeter(prof, 0.001)
    meter.push(np.concatenate([a, b[:150]]), cuts=[400])
    meter.push(b[150:], cuts=[])
    ref = peak_effort(a, 0.001, "xyz")
    got = meter.result()
    np.testing.assert_allclose(got.velocity_mm_s, ref.velocity_mm_s, rtol=1e-12)
    np.testing.assert_allclose(got.accel_mm_s2, ref.accel_mm_s2, rtol=1e-12)
    cut_at_chunk_start = EffortMeter(prof, 0.001)
    cut_at_chunk_start.push(a)
    cut_at_chunk_start.push(b, cuts=[0])
    assert cut_at_chunk_start.result() == got


def test_process_summary_has_the_command_peaks(tmp_path):
    from gcode_fbs.pipeline import process_file

    prof = load_profile("hframe_ender5")
    s = process_file(RECT, tmp_path / "o.gcode", profile=prof, compensation="none")
    _, planned, _ = plan_file(prof, RECT, 0.25)
    names, q = actuator_positions(prof, planned)
    ref = peak_effort(q, prof.sample_period_s, names)
    assert s["command_peak_accel_mm_s2"] == pytest.approx(ref.max_accel_mm_s2, rel=1e-9)
    assert s["command_peak_velocity_mm_s"] == pytest.approx(ref.max_velocity_mm_s, rel=1e-9)
    assert s["command_effort"]["accel_mm_s2"]["B"] == pytest.approx(10000.0, rel=1e-9)  # the sides: |x| or |y| alone
