"""``gcode-fbs simulate``: the report's numbers against direct computation."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from gcode_fbs.cli import cli
from gcode_fbs.profiles import load_profile
from gcode_fbs.simulation import compare_modes

from conftest import SAMPLE_GCODE

RECT = SAMPLE_GCODE / "hframe_rectangle_highspeed.gcode"
PRINT = SAMPLE_GCODE / "hframe_rectangle_print.gcode"


def invoke(*args):
    res = CliRunner().invoke(cli, list(args), catch_exceptions=False)
    return res


@pytest.fixture(scope="module")
def rect_json():
    res = invoke("simulate", str(RECT), "--profile", "hframe_ender5", "--compensation", "none,fbs,fbs-racking", "--json",
                 "--no-written")
    assert res.exit_code == 0, res.output
    return json.loads(res.output)


def test_json_report_has_every_mode_and_the_racking_gain(rect_json):
    by = {m["mode"]: m for m in rect_json["modes"]}
    assert list(by) == ["none", "fbs", "fbs-racking"]
    none, fbs, rack = by["none"], by["fbs"], by["fbs-racking"]
    assert none["max_correction_um"] == 0.0 and none["realtime_factor"] is None
    assert rack["contour_all_um"]["max_um"] < 0.06 * fbs["contour_all_um"]["max_um"]
    assert rack["contour_all_um"]["rms_um"] < 5.0 and rack["contour_all_um"]["max_um"] < 30.0
    assert fbs["tracking_um"]["rms_um"] < none["tracking_um"]["rms_um"]
    assert rack["compute_s"] > 0 and rack["realtime_factor"] > 0
    assert 0 < rack["max_correction_um"] < 1000.0


def test_none_mode_errors_equal_a_direct_simulation(rect_json):
    from gcode_fbs.dynamics.simulate import simulate_plant
    from gcode_fbs.gcode.model import Move
    from gcode_fbs.gcode.reader import read_events
    from gcode_fbs.planning import plan_trajectory

    prof = load_profile("hframe_ender5")
    evs = list(read_events(str(RECT), home_mm=tuple(prof.home_mm)))
    traj = plan_trajectory(evs, prof.limits, junction=prof.junction, sample_period_s=prof.sample_period_s,
                           pad_start_s=0.25, pad_end_s=0.25, initial_position_mm=(*prof.home_mm, 0.0))
    out = simulate_plant(prof, traj.xyz_mm)
    track = np.linalg.norm(out - traj.xyz_mm, axis=1)
    by = {m["mode"]: m for m in rect_json["modes"]}
    assert by["none"]["tracking_um"]["max_um"] == pytest.approx(track.max() * 1e3, rel=1e-9)
    # contour error never exceeds tracking error (the planned point lies on the path)
    segs = [(m.start[:3], m.end[:3]) for m in evs if isinstance(m, Move) and m.start[:3] != m.end[:3]]
    assert segs and by["none"]["contour_all_um"]["max_um"] <= by["none"]["tracking_um"]["max_um"] + 1e-9


def test_printing_moves_are_measured_separately():
    res = invoke("simulate", str(PRINT), "--profile", "hframe_ender5", "--compensation", "none", "--json", "--no-written")
    assert res.exit_code == 0, res.output
    none = json.loads(res.output)["modes"][0]
    assert 0 < none["contour_printing_um"]["samples"] < none["contour_all_um"]["samples"]
    assert none["contour_printing_um"]["max_um"] <= none["contour_all_um"]["max_um"] + 1e-9


def test_text_table_and_compare_modes():
    res = invoke("simulate", str(RECT), "--profile", "hframe_ender5", "--compensation", "auto")
    assert res.exit_code == 0 and "fbs-racking" in res.output and "x real time" in res.output
    assert "peak actuator effort (actuators A, B, z)" in res.output and "marlin" in res.output
    modes = compare_modes(load_profile("hframe_ender5"))
    # the coupled reference is slow on whole prints: --compare leaves it to --compensation
    assert modes[0] == "none" and {"fbs", "fbs-racking"} <= set(modes) and "fbs-racking-coupled" not in modes
    assert "fbs-racking" not in compare_modes(load_profile("cartesian_generic"))


def test_bad_mode_is_a_one_line_error():
    from gcode_fbs.cli import main

    with pytest.raises(SystemExit) as ei:
        main(["simulate", str(RECT), "--profile", "cartesian_generic", "--compensation", "fbs-racking"])
    assert ei.value.code == 1


def test_plot_written_or_clear_message(tmp_path):
    png = tmp_path / "sim.png"
    res = CliRunner().invoke(cli, ["simulate", str(RECT), "--profile", "hframe_ender5", "--compensation", "none,fbs",
                                   "--plot", str(png), "--no-written"])
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        assert res.exit_code != 0 and "matplotlib" in str(res.exception)
    else:
        assert res.exit_code == 0 and png.stat().st_size > 1000


def test_racking_fbs_on_real_slicer_layers(tmp_path, slicer_gcode):
    """Cura's 120 x 20 mm prism (its start and the first 300 lines of layer 0) on the H-frame: fbs-racking
    cuts the printing-move contour error at least 5x (max) and 10x (RMS) against none."""
    src = next(p for p in slicer_gcode if p.name.startswith("cura_prism"))
    lines = src.read_bytes().splitlines(keepends=True)
    cut = next(i for i, ln in enumerate(lines) if ln.startswith(b";LAYER:0")) + 300
    part = tmp_path / "prism_part.gcode"
    part.write_bytes(b"".join(lines[:cut]))
    res = invoke("simulate", str(part), "--profile", "hframe_ender5", "--compensation", "none,fbs-racking", "--json",
                 "--no-written")
    assert res.exit_code == 0, res.output
    none, rack = (m["contour_printing_um"] for m in json.loads(res.output)["modes"])
    assert none["samples"] > 1000
    assert rack["max_um"] * 5 <= none["max_um"] and rack["rms_um"] * 10 <= none["rms_um"]
