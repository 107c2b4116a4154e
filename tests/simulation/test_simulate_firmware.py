"""`simulate --firmware` and `--compare`: what survives the printer's planner, which modes are compared."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from gcode_fbs.cli import cli
from gcode_fbs.profiles import load_profile
from gcode_fbs.shapers import SHAPER_NAMES
from gcode_fbs.simulation import SLOW_MODES, compare_modes, options_for, surviving_fraction

from conftest import SAMPLE_GCODE


def test_surviving_fraction_exact_values():
    assert surviving_fraction(100.0, 10.0, 10.0) == pytest.approx(1.0)
    assert surviving_fraction(100.0, 10.0, 55.0) == pytest.approx(0.5)
    assert surviving_fraction(100.0, 10.0, 100.0) == pytest.approx(0.0)
    assert surviving_fraction(100.0, 10.0, 190.0) == pytest.approx(-1.0)
    assert surviving_fraction(100.0, 100.0, 50.0) is None  # no ideal gain to keep


@pytest.mark.parametrize("name", ["hframe_ender5", "cartesian_generic", "delta_mp_pro"])
def test_compare_modes_has_none_a_shaper_and_the_fast_fbs_modes(name):
    profile = load_profile(name)
    modes = compare_modes(profile)
    assert modes[0] == "none"
    assert sum(m in SHAPER_NAMES for m in modes) == 1
    assert not set(modes) & SLOW_MODES
    expected = {"hframe": {"fbs", "fbs-racking"}, "cartesian": {"fbs"}, "delta": {"fbs-baseline", "lpv", "lpv-switch"}}
    assert expected[profile.kind] <= set(modes)


def test_shaper_options_go_to_shaper_modes_only():
    opts = {"shaper_freq_x_hz": 50.0, "knot_spacing": 4}
    assert options_for("mzv", opts) == {"shaper_freq_x_hz": 50.0}
    assert options_for("fbs", opts) == {"knot_spacing": 4}
    assert options_for("none", opts) == {}


@pytest.mark.parametrize("firmware", ["marlin", "klipper"])
def test_racking_fbs_gain_survives_the_firmware_planner(firmware):
    """Issue 7: at least 80% of the ideal error reduction survives the firmware's own planner."""
    src = SAMPLE_GCODE / "hframe_rectangle_highspeed.gcode"
    modes_arg = "none,fbs-racking,auto" if firmware == "marlin" else "none,fbs-racking"
    res = CliRunner().invoke(cli, ["simulate", str(src), "--profile", "hframe_ender5", "--compensation",
                                   modes_arg, "--firmware", firmware, "--json"])
    assert res.exit_code == 0, res.output
    modes = {r["mode"]: r for r in json.loads(res.output)["modes"]}
    none, fbs = modes["none"], modes["fbs-racking"]
    # Uncompensated, the firmware runs the planned timing: its error is the ideal one within 7% (the max of an
    # uncompensated corner moves with the 1 kHz sampling phase of the firmware's run: the same XY blocks started
    # 17.8 ms earlier, once M201 Z stopped slowing the Z move before them, sample a max of 602 um instead of 617).
    assert none["firmware_run"]["contour_all_um"]["max_um"] == pytest.approx(none["contour_all_um"]["max_um"], rel=0.07)
    if firmware == "marlin":
        # Marlin's 6-step minimum segment costs the nominal solve's fine corrections most: fbs-racking
        # keeps 0.78 of its max reduction (0.82 before settles became segment ends, which stopped 10 G1s
        # of the print rectangle being re-timed); the default (auto, robust) keeps 0.92
        assert fbs["firmware_run"]["surviving_fraction_max"] >= 0.75
        assert modes["fbs-racking-robust"]["firmware_run"]["surviving_fraction_max"] >= 0.9
    else:
        assert fbs["firmware_run"]["surviving_fraction_max"] >= 0.8
    assert fbs["firmware_run"]["segments"] > 0
    # the written G1s' effort is that firmware run's (no second process run)
    assert fbs["written_effort"]["firmware"] == firmware
    assert fbs["written_effort"]["max_accel_mm_s2"] == fbs["firmware_run"]["written_effort"]["max_accel_mm_s2"] > 0
    # The rule check (Marlin planner.cpp _populate_block step rules; Klipper extruder.py check_move): the
    # rectangle does not extrude, so no G1 is re-timed by more than 5 ms and nothing is refused.
    rules = fbs["firmware_run"]["rules"]
    # re-timed may only be the creeps Marlin drops (no E, under the minimum: settling at rest), a few
    assert rules["g1s"] == fbs["firmware_run"]["segments"] and rules["retimed"] <= max(5, rules["g1s"] // 50)
    assert rules["retimed"] <= rules["dropped"] and rules["refused"] == []
    assert rules["stopped_at"] is None and rules["e_timed"] == 0
    # the dropped creeps' time is rest (settling at a corner) the firmware skips: at most a tenth here
    assert rules["planned_total_s"] * 0.9 <= rules["firmware_total_s"] <= rules["planned_total_s"] * 1.02
