"""FBS modes on the shipped profiles, checked with the independent plant simulator."""

from __future__ import annotations

import numpy as np
import pytest

from gcode_fbs import compensation
from gcode_fbs.dynamics.simulate import simulate_plant
from gcode_fbs.errors import CompensationError
from gcode_fbs.metrics import contour_error_mm, polyline_segments, summarize_um
from gcode_fbs.paths import thesis_rectangle
from gcode_fbs.profiles import load_profile

# the thesis's controllers as published: unbounded effort (the bounded modes: tests/fbs/test_effort.py)
AUTO = {"knot_spacing": "auto", "window_points": "auto", "coefficients": "auto", "update": "auto", "effort": "off"}


def run(comp, traj, chunks=5):
    out = [comp.push(c) for c in np.array_split(traj, chunks)]
    out.append(comp.finish())
    return np.concatenate(out)


def contour(profile, cmd, verts):
    a, b = polyline_segments(verts)
    return summarize_um(contour_error_mm(simulate_plant(profile, cmd)[:, :2], a, b))


@pytest.fixture(scope="module")
def high_speed_results(hframe, high_speed):
    traj, verts = high_speed
    res = {}
    for mode in ("none", "fbs", "fbs-racking", "fbs-racking-coupled"):
        comp = compensation.build(mode, hframe, {} if mode == "none" else AUTO)
        cmd = run(comp, traj)
        res[mode] = (cmd, contour(hframe, cmd, verts))
    return res


def test_output_length_start_and_end_exact(high_speed, high_speed_results):
    traj, _ = high_speed
    for mode, (cmd, _) in high_speed_results.items():
        assert cmd.shape == traj.shape, mode
        assert np.array_equal(cmd[0], traj[0]) and np.array_equal(cmd[-1], traj[-1]), mode
        assert np.array_equal(cmd[:, 2], traj[:, 2])  # z not modelled: passed through


def test_racking_fbs_meets_the_thesis_accuracy_on_the_high_speed_rectangle(high_speed_results):
    none = high_speed_results["none"][1]
    fbs = high_speed_results["fbs"][1]
    rack = high_speed_results["fbs-racking"][1]
    assert rack.max_um <= 30.0 and rack.rms_um <= 5.0  # thesis 28.21 / 3.24
    assert rack.max_um <= 0.06 * fbs.max_um  # thesis 5.5 %
    assert fbs.max_um < none.max_um


def test_coupled_and_decoupled_agree(high_speed_results):
    dec = high_speed_results["fbs-racking"][1]
    cou = high_speed_results["fbs-racking-coupled"][1]
    # measured: decoupled 0.039 / 0.597 um, coupled 0.042 / 0.586 um (the coupled's Gxθ cut at
    # 1e-7; at 1e-6 its RMS was 0.057).  The band: within 20 % of each other.
    assert 1 / 1.2 <= dec.max_um / cou.max_um <= 1.2
    assert 1 / 1.2 <= dec.rms_um / cou.rms_um <= 1.2


def test_command_is_continuous_across_stops(high_speed, high_speed_results):
    traj, _ = high_speed
    cmd = high_speed_results["fbs-racking"][0]
    # the planned motion stops at each corner; the command's steps stay of the planned order
    assert np.abs(np.diff(cmd[:, :2], axis=0)).max() < 2 * np.abs(np.diff(traj[:, :2], axis=0)).max()


def test_lever_desired_option_and_unknown_option(hframe, high_speed):
    traj, verts = high_speed
    cmd = run(compensation.build("fbs-racking", hframe, dict(AUTO, lever="desired")), traj)
    assert contour(hframe, cmd, verts).max_um <= 30.0
    with pytest.raises(CompensationError, match="unknown FBS option"):
        compensation.build("fbs", hframe, {"knots": 3})


def test_thesis_literal_window_is_refused_with_a_reason(hframe):
    with pytest.raises(CompensationError, match="unstable"):
        compensation.build("fbs", hframe, {"knot_spacing": 20, "window_points": 220, "coefficients": 22, "update": 11})


def test_thesis_settings_with_a_window_that_sees_its_coefficients_work(hframe, high_speed):
    traj, verts = high_speed
    opts = {"knot_spacing": 20, "window_points": 440, "coefficients": 22, "update": 11}
    none = contour(hframe, traj, verts)
    rack = contour(hframe, run(compensation.build("fbs-racking", hframe, opts), traj), verts)
    assert rack.max_um < 0.5 * none.max_um


def test_auto_modes_and_kinds():
    assert compensation.resolve("auto", "hframe") == "fbs-racking-robust"
    assert compensation.resolve("auto", "cartesian") == "fbs-robust"
    with pytest.raises(CompensationError):
        compensation.resolve("fbs-racking", "cartesian")


def test_cartesian_fbs_reduces_tracking_error():
    prof = load_profile("cartesian_generic")
    traj, _ = thesis_rectangle(150.0, 1e4, 5e7, corner_mm=(50.0, 50.0))
    cmd = run(compensation.build("fbs", prof, AUTO), traj)
    assert cmd.shape == traj.shape and np.array_equal(cmd[-1], traj[-1])
    e_none = np.abs(simulate_plant(prof, traj) - traj)[:, :2].max()
    e_fbs = np.abs(simulate_plant(prof, cmd) - traj)[:, :2].max()
    assert e_fbs < 0.05 * e_none


def test_empty_and_tiny_inputs(hframe):
    comp = compensation.build("fbs-racking", hframe, AUTO)
    assert comp.finish().shape == (0, 3)
    comp = compensation.build("fbs", hframe, AUTO)
    pt = np.array([[10.0, 20.0, 0.3]])
    out = np.concatenate([comp.push(pt), comp.push(pt), comp.finish()])
    assert np.array_equal(out, np.vstack([pt, pt]))


@pytest.mark.parametrize("mode", ["fbs-racking", "fbs-racking-coupled"])
def test_racking_streams_do_not_depend_on_chunking(hframe, high_speed, mode):
    traj, _ = high_speed
    opts = {"knot_spacing": 10, "window_points": 300, "coefficients": 35, "update": 10}
    one = run(compensation.build(mode, hframe, opts), traj, chunks=1)
    many = run(compensation.build(mode, hframe, opts), traj, chunks=37)
    assert np.allclose(one, many, atol=1e-12)
