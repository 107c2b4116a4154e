"""Profile loading: shipped profiles, validation messages, forms of the dynamics, the CLI."""

from __future__ import annotations

import math
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from gcode_fbs.cli import cli, main
from gcode_fbs.errors import ProfileError
from gcode_fbs.profiles import FbsSettings, Profile, list_profiles, load_profile, schema

REPO = pathlib.Path(__file__).resolve().parents[2]
HFRAME = (REPO / "profiles" / "hframe_ender5.toml").read_text()
CARTESIAN = (REPO / "profiles" / "cartesian_generic.toml").read_text()


def _load_text(tmp_path: pathlib.Path, text: str, name: str = "test.toml") -> Profile:
    path = tmp_path / name
    path.write_text(text)
    return load_profile(path)


def _error(tmp_path: pathlib.Path, text: str) -> str:
    with pytest.raises(ProfileError) as exc:
        _load_text(tmp_path, text)
    return str(exc.value)


def _line_of(text: str, needle: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if needle in line)


def _sub(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


# ---- shipped profiles ------------------------------------------------------------------
def test_shipped_profiles_are_listed():
    names = list_profiles()
    assert {"cartesian_generic", "hframe_ender5"} <= set(names)
    assert names == sorted(names)


@pytest.mark.parametrize("name", list_profiles())
def test_every_shipped_profile_loads(name):
    p = load_profile(name)
    assert p.name == name
    assert p.kind in ("cartesian", "hframe", "delta")
    assert p.sample_period_s == 0.001
    assert p.assumptions.strip() and p.description.strip()
    assert p.junction in ("deviation", "square-corner", "exact-stop")
    assert all(lo < hi for lo, hi in zip(p.travel_min_mm, p.travel_max_mm))
    assert bool(p.kinematics.reachable(np.asarray(p.home_mm)))
    assert len(p.kinematics.joint_names) == 3 and len(p.kinematics.steps_per_unit) == 3
    assert isinstance(p.fbs, FbsSettings)
    p.limits.validate()


def test_load_by_name_and_path_agree_and_cache():
    a = load_profile("hframe_ender5")
    b = load_profile(REPO / "profiles" / "hframe_ender5.toml")
    assert a is load_profile("hframe_ender5")  # cached while the file is unchanged
    assert load_profile("hframe_ender5.toml").path == a.path
    np.testing.assert_array_equal(a.dynamics.gxtheta.b, b.dynamics.gxtheta.b)


def test_profile_is_frozen_and_hashable():
    for name in list_profiles():
        p = load_profile(name)
        with pytest.raises(AttributeError):
            p.kind = "delta"  # type: ignore[misc]
        assert {p: 1}[p] == 1  # usable as a cache key


# ---- one clear message per problem ----------------------------------------------------
def test_typo_key_names_file_line_key_and_suggestion(tmp_path):
    text = _sub(HFRAME, "pulley_radius_mm = 5.15", "pulley_radus_mm = 5.15")
    msg = _error(tmp_path, text)
    line = _line_of(text, "pulley_radus_mm")
    assert msg.startswith(f"{tmp_path / 'test.toml'}:{line}: kinematics.pulley_radus_mm: unknown key "
                          "(did you mean 'pulley_radius_mm'?); allowed in [kinematics]: pulley_radius_mm,")


def test_unknown_section(tmp_path):
    text = HFRAME + "\n[dynamcs.z]\nmodes = []\n"
    msg = _error(tmp_path, text)
    assert msg.startswith(f"{tmp_path / 'test.toml'}:{_line_of(text, '[dynamcs.z]')}: dynamcs: unknown key "
                          "(did you mean 'dynamics'?)")
    text = "\n".join(line for line in CARTESIAN.splitlines() if not line.startswith(("[travel]", "x_mm", "y_mm", "z_mm")))
    assert "travel is missing: a cartesian or hframe profile needs [travel] x_mm, y_mm, z_mm" in _error(tmp_path, text)


def test_value_out_of_range_names_value_and_range(tmp_path):
    text = _sub(HFRAME, "freq_hz = 52.8", "freq_hz = -52.8")
    msg = _error(tmp_path, text)
    line = _line_of(text, "freq_hz = -52.8")
    assert msg == (f"{tmp_path / 'test.toml'}:{line}: dynamics.x.modes[0].freq_hz = -52.8 is out of range; "
                   "allowed: > 0 and <= 100000 (Hz)")


def test_limit_must_be_positive(tmp_path):
    msg = _error(tmp_path, _sub(HFRAME, "accel_mm_s2 = 10000.0", "accel_mm_s2 = -1.0"))
    assert "limits.accel_mm_s2 = -1.0 is out of range; allowed: > 0 (mm/s^2, inf for unlimited)" in msg


def test_pole_outside_unit_circle_is_named(tmp_path):
    # a discrete model with a real pole at 1.27 (like the literal Table 2.1 fit)
    text = _sub(HFRAME, "modes = [{ freq_hz = 52.8, damping = 0.10, gain = 1.0 }]",
                "discrete = { b = [0.0, 0.1], a = [1.0, -1.27] }")
    msg = _error(tmp_path, text)
    assert "dynamics.x.discrete: unstable model: pole at z = 1.27+0j (|z| = 1.27)" in msg
    assert "is not inside the unit circle" in msg


def test_unstable_continuous_is_named(tmp_path):
    text = _sub(CARTESIAN, "modes = [{ freq_hz = 42.5, damping = 0.10, gain = 1.0 }]",
                "continuous = { num = [100.0], den = [1.0, -2.0, 100.0] }")
    msg = _error(tmp_path, text)
    assert "dynamics.y.continuous: unstable continuous model: pole at s = 1+9.94987j rad/s" in msg


def test_home_outside_the_bed(tmp_path):
    msg = _error(tmp_path, _sub(HFRAME, "home_mm = [0.0, 0.0, 0.0]", "home_mm = [0.0, 300.0, 0.0]"))
    assert "machine.home_mm = [0.0, 300.0, 0.0] is outside the travel [0.0, 0.0, 0.0]..[280.0, 295.0, 300.0] (mm)" in msg


def test_inverted_travel(tmp_path):
    msg = _error(tmp_path, _sub(HFRAME, "x_mm = [0.0, 280.0]", "x_mm = [280.0, 0.0]"))
    assert "travel.x_mm = [280.0, 0.0] must be [low, high] with low < high (mm)" in msg


def test_wrong_type_and_choice(tmp_path):
    text = re.sub(r"(?m)^update = \d+", "update = 1.5", HFRAME)
    assert "fbs.update = 1.5 must be an integer" in _error(tmp_path, text)
    assert "machine.kind = 'corexy' is not allowed; choose from: cartesian, hframe, delta" in _error(
        tmp_path, _sub(HFRAME, 'kind = "hframe"', 'kind = "corexy"'))
    assert "writer.firmware = 'smoothie' is not allowed" in _error(
        tmp_path, _sub(HFRAME, 'firmware = "marlin"', 'firmware = "smoothie"'))


def test_invalid_toml_gives_line(tmp_path):
    text = _sub(HFRAME, "\n[fbs]", "\n[fbs")
    msg = _error(tmp_path, text)
    line = next(i for i, t in enumerate(text.splitlines(), 1) if t.startswith("[fbs"))
    assert msg.startswith(f"{tmp_path / 'test.toml'}:{line}: invalid TOML:")


def test_missing_sections(tmp_path):
    text = HFRAME.split("[dynamics.racking]")[0] + "[fbs]\n"
    assert "dynamics.racking is missing: an hframe profile needs" in _error(tmp_path, text)
    text = _sub(CARTESIAN, "[travel]\n", "[travelx]\n")
    assert "travelx: unknown key (did you mean 'travel'?)" in _error(tmp_path, text)


def test_exactly_one_dynamics_form(tmp_path):
    text = _sub(CARTESIAN, "[dynamics.x]\n", "[dynamics.x]\ndiscrete = { b = [0.0, 0.1], a = [1.0, -0.9] }\n")
    assert "dynamics.x: give exactly one of modes, continuous, discrete (found: modes, discrete)" in _error(tmp_path, text)


def test_unknown_profile_name():
    with pytest.raises(ProfileError, match=r"unknown profile 'hframe_ender6'; shipped profiles: .*hframe_ender5"):
        load_profile("hframe_ender6")
    with pytest.raises(ProfileError, match="profile file not found"):
        load_profile("/nonexistent/x.toml")


# ---- forms that load ---------------------------------------------------------------
def test_continuous_and_discrete_forms_equal_the_modal_form(tmp_path):
    w = 2 * math.pi * 46.0
    text = _sub(CARTESIAN, "modes = [{ freq_hz = 46.0, damping = 0.10, gain = 1.0 }]",
                f"continuous = {{ num = [{w * w!r}], den = [1.0, {0.2 * w!r}, {w * w!r}] }}")
    p = _load_text(tmp_path, text, "c.toml")
    ref = load_profile("cartesian_generic").dynamics.axes["x"]
    np.testing.assert_allclose(p.dynamics.axes["x"].b, ref.b, rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(p.dynamics.axes["x"].a, ref.a, rtol=1e-12)
    b = ", ".join(repr(float(v)) for v in ref.b[1:])  # descending powers of z, shorter b padded on the left
    a = ", ".join(repr(float(v)) for v in ref.a)
    text = _sub(CARTESIAN, "modes = [{ freq_hz = 46.0, damping = 0.10, gain = 1.0 }]",
                f"discrete = {{ b = [{b}], a = [{a}] }}\ndelay_s = 0.002")
    p = _load_text(tmp_path, text, "d.toml")
    g = p.dynamics.axes["x"]
    assert g.delay_samples == 2
    np.testing.assert_allclose(g.impulse(50)[2:], ref.impulse(48), atol=1e-15)


def test_racking_as_discrete_transfer_function(tmp_path):
    ref = load_profile("hframe_ender5").dynamics.gxtheta
    b = ", ".join(repr(float(v)) for v in ref.b)
    a = ", ".join(repr(float(v)) for v in ref.a)
    block = ("[dynamics.racking]            # theta(s) = c_th wth^2/(s^2 + 2 zth wth s + wth^2) s^2 Gxx(s) x_d(s)\n"
             "freq_hz = 113.8\ndamping = 0.25\ngain_rad_per_mm_s2 = 4.5e-7   # c_th: 0.45 mrad per m/s^2\n")
    text = _sub(HFRAME, block, f"[dynamics.racking]\ndiscrete = {{ b = [{b}], a = [{a}] }}\n")
    p = _load_text(tmp_path, text)
    np.testing.assert_allclose(p.dynamics.gxtheta.impulse(100), ref.impulse(100), rtol=1e-12, atol=1e-18)
    assert p.dynamics.racking_mode is None
    mixed = _sub(HFRAME, "pivot_x_mm = 140.0", "pivot_x_mm = 140.0\ndiscrete = { b = [0.0, 1.0], a = [1.0, -0.5] }")
    assert "give either freq_hz/damping/gain_rad_per_mm_s2 or a continuous/discrete" in _error(tmp_path, mixed)


def test_modal_racking_needs_continuous_x(tmp_path):
    text = _sub(HFRAME, "modes = [{ freq_hz = 52.8, damping = 0.10, gain = 1.0 }]",
                "discrete = { b = [0.0, 0.1], a = [1.0, -0.9] }")
    assert "dynamics.racking: the modal racking model needs [dynamics.x] as modes or continuous" in _error(tmp_path, text)


def test_fbs_auto_and_omitted_mean_derive(tmp_path):
    p = load_profile("cartesian_generic")
    assert p.fbs.knot_spacing is None and p.fbs.window_points is None and p.fbs.degree == 5
    text = re.sub(r"(?m)^knot_spacing = \d+", 'knot_spacing = "auto"', HFRAME)
    assert _load_text(tmp_path, text).fbs.knot_spacing is None
    text = re.sub(r"(?m)^update = \d+", "update = 30", re.sub(r"(?m)^coefficients = \d+", "coefficients = 22", HFRAME))
    assert "fbs.update = 30 must not exceed coefficients = 22" in _error(tmp_path, text)


def test_defaults_for_optional_sections(tmp_path):
    text = "\n".join(line for line in CARTESIAN.split("[fbs]")[0].splitlines())
    p = _load_text(tmp_path, text)
    assert p.writer.firmware == "marlin" and p.writer.tolerance_mm == 0.005
    assert p.safety.max_correction_mm == 0.3
    assert p.fbs == FbsSettings()


# ---- schema getters ---------------------------------------------------------------------
def test_schema_getters():
    sec = {"a": 1, "b": True, "c": [1.0, 2.0], "d": "x", "e": float("inf")}
    assert schema.get_float(sec, "a", "t", min=0) == 1.0
    assert schema.get_float(sec, "missing", "t", default=None) is None
    with pytest.raises(ProfileError, match=r"^t\.missing is missing \(required\)$"):
        schema.get_float(sec, "missing", "t")
    with pytest.raises(ProfileError, match=r"t\.b = True must be a number"):
        schema.get_float(sec, "b", "t")
    with pytest.raises(ProfileError, match=r"t\.a = 1 is out of range; allowed: > 1 \(kg\)"):
        schema.get_float(sec, "a", "t", min=1, min_inclusive=False, unit="kg")
    with pytest.raises(ProfileError, match=r"t\.e = inf must be finite"):
        schema.get_float(sec, "e", "t")
    assert schema.get_float(sec, "e", "t", allow_inf=True) == math.inf
    assert schema.get_float_list(sec, "c", "t", length=2) == (1.0, 2.0)
    with pytest.raises(ProfileError, match=r"t\.c\[1\] = 2.0 is out of range; allowed: <= 1"):
        schema.get_float_list(sec, "c", "t", max=1)
    with pytest.raises(ProfileError, match=r"t\.a = 1 must be a string"):
        schema.get_str(sec, "a", "t")
    with pytest.raises(ProfileError, match=r"t\.b = True must be an integer"):
        schema.get_int(sec, "b", "t")
    with pytest.raises(ProfileError) as exc:
        schema.check_keys(sec, {"a", "b", "c", "d"}, "t")
    assert exc.value.key_path == "t.e"


def test_core_imports_neither_click_nor_toml():
    code = ("import sys, gcode_fbs.machines, gcode_fbs.dynamics, gcode_fbs.dynamics.frf;"
            "bad = [m for m in ('click', 'tomllib', 'gcodeparser') if m in sys.modules];"
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


# ---- CLI ----------------------------------------------------------------------------
def test_cli_profiles_lists_shipped():
    for args in (["profiles"], ["profiles", "list"]):
        r = CliRunner().invoke(cli, args)
        assert r.exit_code == 0, r.output
        lines = r.output.splitlines()
        assert [line.split()[0] for line in lines] == list_profiles()
        assert any(line.split()[1] == "hframe" for line in lines)


def test_cli_profiles_show_prints_units():
    r = CliRunner().invoke(cli, ["profiles", "show", "hframe_ender5"])
    assert r.exit_code == 0, r.output
    out = " ".join(r.output.split())  # collapse the column padding
    for needle in ("sample period 0.001 s (1000 Hz)", "velocity_mm_s 150 mm/s", "accel_mm_s2 10000 mm/s^2",
                   "jerk_mm_s3 5e+07 mm/s^3", "x 0 .. 280 mm", "pulley_radius_mm 5.15 mm",
                   "52.8 Hz (damping 0.1)", "113.8 Hz, damping 0.25, gain c_th 4.5e-07 rad per mm/s^2",
                   "pivot_x_mm 140 mm", f"knot_spacing {load_profile('hframe_ender5').fbs.knot_spacing} samples", "accel_x_mm_s2 unlimited",
                   "max_correction_mm 1 mm", "junction exact-stop", "static gain 0 rad/mm"):
        assert needle in out, needle
    r = CliRunner().invoke(cli, ["profiles", "show", "cartesian_generic"])
    out = " ".join(r.output.split())
    assert "window_points derived from the plant" in out
    assert "junction_deviation_mm 0.013 mm" in out


def test_cli_profiles_show_error_is_one_line(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(_sub(HFRAME, "damping = 0.25", "damping = 0.0"))
    with pytest.raises(SystemExit) as exc:
        main(["profiles", "show", str(bad)])
    assert exc.value.code == 1
    err = capsys.readouterr().err
    line = _line_of(bad.read_text(), "damping = 0.0")
    assert err == (f"gcode-fbs: error: {bad}:{line}: dynamics.racking.damping = 0.0 is out of range; "
                   "allowed: > 0 and <= 10\n")


# ---- delta profiles (parsers by the delta engineer, loaded through this loader) -------
DELTA_PATH = REPO / "profiles" / "delta_mp_pro.toml"


@pytest.fixture(scope="module")
def delta_text() -> str:
    if not DELTA_PATH.is_file():
        pytest.skip("no delta profile shipped yet")
    return DELTA_PATH.read_text()


def test_delta_profile_travel_from_kinematics(delta_text):
    p = load_profile("delta_mp_pro")
    r = p.kinematics.printable_radius_mm
    assert p.travel_min_mm == (-r, -r, p.kinematics.z_range_mm[0])
    assert p.travel_max_mm == (r, r, p.kinematics.z_range_mm[1])
    assert p.dynamics.kinematics is p.kinematics  # the model uses the profile's geometry


def test_delta_negative_mass_is_named(tmp_path, delta_text):
    text = _sub(delta_text, "m1_kg = 0.542", "m1_kg = -0.542")
    msg = _error(tmp_path, text)
    line = _line_of(text, "m1_kg = -0.542")
    assert msg.startswith(f"{tmp_path / 'test.toml'}:{line}: dynamics.delta.m1_kg = -0.542 is out of range; allowed: >= 0")
    assert "(kg)" in msg


def test_delta_unreachable_bed_is_named(tmp_path, delta_text):
    text = _sub(delta_text, "printable_radius_mm = 130.0", "printable_radius_mm = 260.0")
    msg = _error(tmp_path, text)
    line = _line_of(text, "printable_radius_mm = 260.0")
    assert msg.startswith(f"{tmp_path / 'test.toml'}:{line}: kinematics.printable_radius_mm = 260 is out of reach")
    assert "allowed: printable_radius_mm <=" in msg


def test_delta_rejects_travel_table(tmp_path, delta_text):
    msg = _error(tmp_path, delta_text + "\n[travel]\nz_mm = [0.0, 300.0]\n")
    assert "travel is not used by a delta profile: give printable_radius_mm and z_mm in [kinematics]" in msg


@pytest.mark.parametrize("name", list_profiles())
def test_cli_profiles_show_every_shipped_profile(name):
    r = CliRunner().invoke(cli, ["profiles", "show", name])
    assert r.exit_code == 0, r.output
    out = " ".join(r.output.split())
    assert out.startswith(f"{name} ({load_profile(name).kind})")
    for needle in ("sample period 0.001 s", "mm/s^2", "steps/mm", "max_correction_mm", "assumptions"):
        assert needle in out, needle


def test_profile_dir_from_environment(tmp_path, monkeypatch):
    (tmp_path / "my_printer.toml").write_text(CARTESIAN.replace('name = "cartesian_generic"', 'name = "my_printer"'))
    monkeypatch.setenv("GCODE_FBS_PROFILE_DIR", str(tmp_path))
    assert list_profiles() == ["my_printer"]
    assert load_profile("my_printer").name == "my_printer"
    with pytest.raises(ProfileError, match="unknown profile 'cartesian_generic'; shipped profiles: my_printer"):
        load_profile("cartesian_generic")
