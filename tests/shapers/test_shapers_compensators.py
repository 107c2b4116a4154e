"""Shaper compensators from profiles, mode detection, Klipper-style calibration, CLI."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner

from gcode_fbs import compensation
from gcode_fbs.cli import cli
from gcode_fbs.dynamics.lti import DiscreteLTI
from gcode_fbs.errors import CompensationError
from gcode_fbs.shapers import calibrate as cal, shaper_options_from_cli
from gcode_fbs.shapers.compensators import (
    ShaperCompensator,
    build_shaper,
    dominant_mode,
    mode_from_frf,
    profile_modes,
)
from gcode_fbs.shapers.defs import SHAPER_NAMES, get_shaper
from gcode_fbs.shapers.smoothing import shaper_figures


def _cartesian(fx=46.0, zx=0.1, fy=61.0, zy=0.07, dt=0.001):
    axes = {
        "x": DiscreteLTI.from_modes([{"freq_hz": fx, "damping": zx, "gain": 1.0}], dt),
        "y": DiscreteLTI.from_modes([{"freq_hz": fy, "damping": zy, "gain": 1.0}], dt),
    }
    return SimpleNamespace(kind="cartesian", dynamics=SimpleNamespace(axes=axes), sample_period_s=dt)


def test_dominant_mode_from_poles_recovers_the_modes_exactly():
    rng = np.random.default_rng(2)
    for _ in range(10):
        f, z = rng.uniform(20.0, 150.0), rng.uniform(0.01, 0.5)
        got = dominant_mode(DiscreteLTI.from_modes([(f, z, 1.0)], 0.001))
        assert got[0] == pytest.approx(f, rel=1e-9) and got[1] == pytest.approx(z, rel=1e-8)


def test_dominant_mode_picks_the_highest_resonance():
    lti = DiscreteLTI.from_modes([(40.0, 0.3, 1.0), (90.0, 0.03, 0.5)], 0.001)
    assert dominant_mode(lti)[0] == pytest.approx(90.0, rel=1e-6)
    lti = DiscreteLTI.from_modes([(40.0, 0.05, 1.0), (90.0, 0.3, 0.5)], 0.001)
    assert dominant_mode(lti)[0] == pytest.approx(40.0, rel=1e-6)
    with pytest.raises(CompensationError):
        dominant_mode(DiscreteLTI.from_continuous([100.0], [1.0, 100.0], 0.001))


def test_mode_from_frf_half_power():
    f = np.arange(5.0, 200.0, 0.01)
    for f0, z in [(50.0, 0.05), (70.0, 0.02), (33.0, 0.1)]:
        r = f / f0
        mag = 1.0 / np.sqrt((1 - r * r) ** 2 + (2 * z * r) ** 2)
        fn, zn = mode_from_frf(f, mag)
        assert fn == pytest.approx(f0, rel=2e-3) and zn == pytest.approx(z, rel=0.03)


def test_hframe_profile_defaults_to_its_x_and_y_modes(hframe):
    assert profile_modes(hframe)["x"] == pytest.approx((52.8, 0.10), rel=1e-9)
    assert profile_modes(hframe)["y"] == pytest.approx((78.9, 0.10), rel=1e-9)
    comp = compensation.build("mzv", hframe)
    assert isinstance(comp, ShaperCompensator) and comp.name == "mzv"
    for axis, f in ((0, 52.8), (1, 78.9)):
        a, t = get_shaper("mzv", f, 0.1)
        np.testing.assert_allclose(comp.shapers[axis][0], a, rtol=1e-9)
        np.testing.assert_allclose(comp.shapers[axis][1], t, rtol=1e-9)
    assert 2 not in comp.shapers


def test_delta_modes_from_its_cartesian_response():
    from gcode_fbs.dynamics.delta import DeltaModel

    profile = SimpleNamespace(kind="delta", dynamics=DeltaModel(), sample_period_s=0.001)
    modes = profile_modes(profile)
    for axis in ("x", "y"):  # the reference delta (REFERENCE.md 1.2): peak near 60.5 Hz, damping ~0.05
        assert modes[axis][0] == pytest.approx(60.5, abs=0.5)
        assert modes[axis][1] == pytest.approx(0.05, abs=0.01)
    assert isinstance(build_shaper(profile, {"shaper": "zv"}), ShaperCompensator)


def test_options_override_the_profile():
    p = _cartesian()
    comp = build_shaper(p, {"shaper": "ZVD", "shaper_freq_x_hz": 33.0, "shaper_freq_y_hz": 0.0, "shaper_damping": 0.2})
    np.testing.assert_allclose(comp.shapers[0][1], get_shaper("zvd", 33.0, 0.2)[1])
    assert 1 not in comp.shapers  # 0 Hz: that axis is not shaped
    comp = build_shaper(p, {"shaper": "ei"})
    np.testing.assert_allclose(comp.shapers[1][1], get_shaper("ei", 61.0, 0.07)[1], rtol=1e-8)
    # frequencies and damping given: the profile's dynamics are not needed
    bare = SimpleNamespace(kind="cartesian", dynamics=None, sample_period_s=0.001)
    build_shaper(bare, {"shaper": "zv", "shaper_freq_x_hz": 40.0, "shaper_freq_y_hz": 50.0, "shaper_damping": 0.1})
    with pytest.raises(CompensationError):
        build_shaper(bare, {"shaper": "zv"})
    with pytest.raises(CompensationError):
        build_shaper(p, {})
    with pytest.raises(CompensationError):
        build_shaper(_cartesian(zx=0.3), {"shaper": "3hump_ei"})  # beyond the fit: asks for --shaper-damping
    build_shaper(_cartesian(zx=0.3), {"shaper": "3hump_ei", "shaper_damping": 0.1})


def test_table_has_every_shaper_for_every_kind():
    for name in SHAPER_NAMES:
        s = compensation.spec(name)
        assert s.kinds == compensation.ALL_KINDS
        for kind in ("cartesian", "hframe", "delta"):
            assert compensation.resolve(name, kind) == name
        comp = compensation.build(name, _cartesian())
        out = np.concatenate([comp.push(np.ones((300, 3))), comp.finish()])
        np.testing.assert_allclose(out, 1.0, atol=1e-14)


def test_cli_options():
    assert shaper_options_from_cli(None, None) == {}
    assert shaper_options_from_cli("52.8,78.9", 0.12) == {
        "shaper_freq_x_hz": 52.8,
        "shaper_freq_y_hz": 78.9,
        "shaper_damping": 0.12,
    }
    assert shaper_options_from_cli("40", None) == {"shaper_freq_x_hz": 40.0, "shaper_freq_y_hz": 40.0}
    for bad in ("a,b", "1,2,3", "-5,3", ",", "nan"):
        with pytest.raises(CompensationError):
            shaper_options_from_cli(bad, None)
    for bad in (-0.1, 1.0, math.inf):
        with pytest.raises(CompensationError):
            shaper_options_from_cli(None, bad)


# -- Klipper-style calibration -------------------------------------------------------------


def test_remaining_vibration_of_no_shaper_is_all():
    bins = np.arange(1, 128) * cal.BIN_HZ
    psd = cal.axis_psd(bins, 1.0 / np.sqrt((1 - (bins / 50) ** 2) ** 2 + (0.2 * bins / 50) ** 2))
    v = cal._remaining_vibrations(np.array([1.0]), np.array([0.0]), np.array([50.0]), bins, psd)
    assert v[0] == pytest.approx(1.0, abs=1e-12)


def test_calibration_fits_near_the_mode_and_picks_a_real_shaper(hframe):
    fits = cal.calibrate_profile(hframe)
    for axis, f0 in (("x", 52.8), ("y", 78.9)):
        assert fits[axis].name in cal.AUTOTUNE_SHAPERS
        assert fits[axis].freq_hz == pytest.approx(f0, rel=0.05)
        assert fits[axis].vibrations < 0.05
        a, t = get_shaper(fits[axis].name, fits[axis].freq_hz, 0.1)
        assert fits[axis].smoothing_mm == pytest.approx(shaper_figures(fits[axis].freq_hz, 0.1, names=(fits[axis].name,))[0]["smoothing_mm"])
    assert cal.best_shaper_mode(hframe) in SHAPER_NAMES


def test_best_shaper_mode_takes_the_more_robust_when_axes_differ(monkeypatch):
    fake = {
        "x": cal.FitResult("mzv", 50.0, 0.0, 0.08, 0.001, 7000.0),
        "y": cal.FitResult("ei", 70.0, 0.0, 0.07, 0.001, 7000.0),
    }
    monkeypatch.setattr(cal, "calibrate_profile", lambda profile, scv_mm_s=None: fake)
    assert cal.best_shaper_mode(None) == "ei"


# -- the shaper-smoothing command ----------------------------------------------------------


def test_shaper_smoothing_table():
    res = CliRunner().invoke(cli, ["shaper-smoothing"])
    assert res.exit_code == 0, res.output
    lines = {ln.split()[0]: ln.split() for ln in res.output.splitlines() if ln.split() and ln.split()[0] in SHAPER_NAMES}
    published = {"zv": "0.068", "zvd": "0.123", "ei": "0.132", "2hump_ei": "0.227", "3hump_ei": "0.362"}
    for name, value in published.items():
        assert lines[name][1] == value
    assert lines["mzv"][1] == "0.081"


def test_shaper_smoothing_json_and_profile(hframe):
    res = CliRunner().invoke(cli, ["shaper-smoothing", "--freq", "40", "--damping", "0.05", "--accel", "3000", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    assert [r["shaper"] for r in data["shapers"]] == list(SHAPER_NAMES)
    ref = shaper_figures(40.0, 0.05, 3000.0, 5.0)
    for got, want in zip(data["shapers"], ref):
        assert got["smoothing_mm"] == pytest.approx(want["smoothing_mm"], rel=1e-12)
        assert got["max_accel_mm_s2"] == pytest.approx(want["max_accel_mm_s2"], rel=1e-12)
    res = CliRunner().invoke(cli, ["shaper-smoothing", "--profile", "hframe_ender5", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    assert [b["axis"] for b in data] == ["x", "y"]
    assert data[0]["freq_hz"] == pytest.approx(52.8) and data[1]["freq_hz"] == pytest.approx(78.9)


def test_shaper_smoothing_reports_damping_out_of_range_and_bad_input():
    res = CliRunner().invoke(cli, ["shaper-smoothing", "--damping", "0.3"])
    assert res.exit_code == 0
    assert "3hump_ei  damping 0.3 beyond" in res.output
    res = CliRunner().invoke(cli, ["shaper-smoothing", "--freq", "0"])
    assert res.exit_code != 0 and isinstance(res.exception, CompensationError)


def test_shaper_core_imports_no_io_libraries():
    import subprocess
    import sys

    code = (
        "import sys; import gcode_fbs.shapers.defs, gcode_fbs.shapers.smoothing, gcode_fbs.shapers.apply, "
        "gcode_fbs.shapers.compensators, gcode_fbs.shapers.calibrate; "
        "print(','.join(m for m in ('click', 'gcodeparser') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_option_values_from_the_command_line_and_unknown_keys():
    p = _cartesian()
    comp = build_shaper(p, {"shaper": "zv", "shaper_freq_x_hz": "50", "shaper_damping": "0.05"})
    np.testing.assert_allclose(comp.shapers[0][1], get_shaper("zv", 50.0, 0.05)[1])
    for bad in ({"shaper_freq_x_hz": "fast"}, {"shaper_damping": "-1"}, {"bogus": 1}):
        with pytest.raises(CompensationError):
            build_shaper(p, {"shaper": "zv", **bad})
    assert comp.pad_s >= max(comp.lead_samples, comp.settle_samples) * p.sample_period_s
