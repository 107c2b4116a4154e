"""``identify`` for every kind: Klipper's defaults (sweep end read from the recording), the model
uncertainty keys, a bed-slinger's payload law and a delta from multi-point recordings.

Recordings are simulated as in test_identify_synthetic.py (white noise, ADXL345 quantisation,
gravity, a recording that starts before the test); profiles are read from profiles/*.toml.
"""

from __future__ import annotations

import inspect
import json
import math
import pathlib
import re
import tomllib
import warnings

import numpy as np
import pytest
from _identify_helpers import (
    LSB_MM_S2,
    NOISE_MM_S2,
    cli_error as _error,
    load_text as _load_text,
    profile_text,
    resting_sensor,
    run_cli,
    write_recording,
)

from gcode_fbs.errors import ProfileError
from gcode_fbs.identify.excitation import KlipperSweep, duration_s
from gcode_fbs.identify.fit import Mode, fit_modes, modal_response
from gcode_fbs.identify.recordings import parse_klipper_name
from gcode_fbs.identify.sweep_end import infer_sweep_end
from gcode_fbs.identify.synthetic import quantise, simulate_response


def _record(path, sweep, fs, rng, *, modes=None, state_space=None, lead_s=0.37, tail_s=0.6, column="x",
            oversample=8):
    n = int((duration_s(sweep) + lead_s + tail_s) * fs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, y = simulate_response(modes, sweep, fs, n, lead_s=lead_s, oversample=oversample,
                                 state_space=state_space)
    acc = resting_sensor(rng, n, interleaved=True)
    acc[:, "xyz".index(column)] += y
    return write_recording(path, acc, fs)


# ----------------------------------------------------------------------------- Klipper's names


@pytest.mark.parametrize("name, axis, direction, point", [
    ("raw_data_x_20240101_120000.csv", "x", (1, 0, 0), None),
    ("raw_data_y_-50.000_30.000_20.000_20240101_120000.csv", "y", (0, 1, 0), (-50.0, 30.0, 20.0)),
    ("raw_data_z_adxl345_0.000_0.000_5.125_run.csv", "z", (0, 0, 1), (0.0, 0.0, 5.125)),
    ("raw_data_axis=1.000,-1.000,0.000_adxl345_hotend_10.500_0.000_5.000_n.csv", "axis=1.000,-1.000,0.000",
     (math.sqrt(0.5), -math.sqrt(0.5), 0.0), (10.5, 0.0, 5.0)),
    ("raw_data_x_adxl345_run1.csv", "x", (1, 0, 0), None),
])
def test_klipper_file_names(name, axis, direction, point):
    # ResonanceTester.get_filename: raw_data_<axis>[_<chip>][_<x>_<y>_<z>]_<NAME>.csv, %.3f each
    got = parse_klipper_name(f"/tmp/{name}")
    assert got.axis == axis and got.point_mm == point
    np.testing.assert_allclose(got.direction, direction, atol=1e-12)


def test_non_klipper_names_are_none():
    for name in ("resonances_x_1.csv", "raw_data_q_1.csv", "raw_data_axis=0,0,0_1.csv", "mine.csv"):
        assert parse_klipper_name(name) is None


# ----------------------------------------------------------------------------- sweep end


@pytest.mark.parametrize("end_hz, tail_s, expect", [(120.0, 0.8, 120.0), (135.0, 0.05, 135.0),
                                                    (97.0, 1.5, 97.0)])
def test_sweep_end_is_read_from_the_recording(end_hz, tail_s, expect):
    rng = np.random.default_rng(int(end_hz))
    sweep = KlipperSweep(min_freq_hz=5.0, max_freq_hz=end_hz, hz_per_sec=2.0)
    fs = 1600.0
    n = int((duration_s(sweep) + 0.4 + tail_s) * fs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, y = simulate_response([Mode(46.0, 0.1, 1.0)], sweep, fs, n, lead_s=0.4, oversample=4)
    y = quantise(y + rng.normal(0, NOISE_MM_S2, n), LSB_MM_S2)
    # the end the caller guesses does not matter
    found = infer_sweep_end(y, fs, KlipperSweep(min_freq_hz=5.0, max_freq_hz=200.0, hz_per_sec=2.0))
    assert found.freq_hz == expect and abs(found.raw_hz - end_hz) < 1.0
    # a recording cut in the middle of the test says nothing (the caller's check reports it)
    cut = infer_sweep_end(y[: int(0.6 * n)], fs, sweep)
    assert cut.until_end and cut.freq_hz is None


def test_klipper_defaults_need_no_flags(tmp_path, capsys):
    """Klipper's [resonance_tester] defaults: 5-135 Hz, 60 mm/s^2/Hz, 1 Hz/s, sweeping 400 mm/s^2 / 1.2 s."""
    rng = np.random.default_rng(5)
    true = Mode(52.8, 0.07, 1.0)
    rec = _record(tmp_path / "raw_data_x_20260101_120000.csv", KlipperSweep(max_freq_hz=135.0), 3200.0, rng,
                  modes=[true], tail_s=0.3)
    code, out, err = run_cli(["identify", str(rec), "--json"], capsys)  # --axis from the name
    assert code == 0, err
    res = json.loads(out)
    assert res["axis"] == "x" and res["sweep_max_hz"] == 135.0 and res["sweep_max_from"] == "inferred"
    assert res["band_hz"] == [7.5, 130.0]
    m = res["fit"]["modes"][0]
    assert m["freq_hz"] == pytest.approx(true.freq_hz, rel=2e-3)
    assert m["damping"] == pytest.approx(true.damping, rel=0.03)
    # the written band covers the truth and is not the 10 % / x2 default
    assert abs(true.freq_hz / m["freq_hz"] - 1) <= m["freq_tolerance"] < 0.05
    lo, hi = m["damping_scale"]
    assert lo * m["damping"] <= true.damping <= hi * m["damping"] and 0.5 < lo < 1 < hi < 2
    code, out2, err = run_cli(["identify", str(rec), "--axis", "x", "--sweep-max-hz", "135", "--json"], capsys)
    assert code == 0, err
    assert json.loads(out2)["fit"]["modes"] == res["fit"]["modes"]


# ----------------------------------------------------------------------------- uncertainty


def test_fit_covariance_matches_the_scatter():
    """The fit's reported standard deviations match the scatter of seeded noisy fits (factor < 1.6)."""
    true = [Mode(46.0, 0.08, 1.0), Mode(95.0, 0.04, 0.15)]
    f = np.arange(10.0, 140.0, 0.5)
    h0 = modal_response(true, f)
    rng = np.random.default_rng(11)
    logs, stds = [], []
    for _ in range(40):
        noise = 0.03 * np.abs(h0) * (rng.normal(size=f.size) + 1j * rng.normal(size=f.size)) / math.sqrt(2)
        fit = fit_modes(f, h0 + noise, n_modes=2, coherence=np.full(f.size, 0.9))
        logs.append([math.log(m.freq_hz) for m in fit.modes] + [math.log(m.damping) for m in fit.modes])
        stds.append(list(fit.freq_rel_std) + list(fit.damping_log_std))
    ratio = np.std(logs, axis=0) / np.mean(stds, axis=0)
    assert np.all((ratio > 1 / 1.6) & (ratio < 1.6)), ratio


def _profile_text(name):
    return profile_text(name, without=("payload",))


def test_uncertainty_keys_load_and_default(tmp_path):
    text = _profile_text("hframe_ender5")
    text = text.replace("modes = [{ freq_hz = 52.8, damping = 0.10, gain = 1.0 }]",
                        "modes = [{ freq_hz = 52.8, damping = 0.10, gain = 1.0, freq_tolerance = 0.02, "
                        "damping_scale = [0.8, 1.3] }]")
    text = re.sub(r"^(\[dynamics\.racking\].*)$", r"\1\nfreq_tolerance = 0.05", text, flags=re.M)
    p, _ = _load_text(text, tmp_path)
    x = p.uncertainty["x"][0]
    assert (x.freq_tolerance, x.damping_scale) == (0.02, (0.8, 1.3))
    assert p.uncertainty["y"][0].freq_tolerance == 0.10 and p.uncertainty["y"][0].damping_scale == (0.5, 2.0)
    assert p.uncertainty["racking"][0].freq_tolerance == 0.05
    delta = _profile_text("delta_mp_pro").replace("de_mm = 39.91", "de_mm = 39.91\ndamping_scale = [0.7, 1.5]")
    d, _ = _load_text(delta, tmp_path, "d.toml")
    assert d.uncertainty["delta"][0].damping_scale == (0.7, 1.5)


@pytest.mark.parametrize("insert, message", [
    ("freq_tolerance = 0.7", "dynamics.delta.freq_tolerance = 0.7 is out of range; allowed: >= 0 and <= 0.5"),
    ("freq_tolerance = -0.1", "dynamics.delta.freq_tolerance = -0.1 is out of range"),
    ("damping_scale = [1.2, 2.0]", "dynamics.delta.damping_scale = [1.2, 2.0] must be [low, high] with low <= 1 <= high"),
    ("damping_scale = [0.5]", "dynamics.delta.damping_scale = [0.5] must have exactly 2 numbers"),
    ("damping_scale = [0, 2]", "dynamics.delta.damping_scale[0] = 0 is out of range"),
    ("freq_tolerence = 0.1", "unknown key (did you mean 'freq_tolerance'?)"),
])
def test_bad_uncertainty_values_name_file_line_and_range(tmp_path, insert, message):
    text = re.sub(r"^(de_mm = .*)$", lambda m: f"{m.group(1)}\n{insert}", _profile_text("delta_mp_pro"), flags=re.M)
    line = text.splitlines().index(insert) + 1
    with pytest.raises(ProfileError) as err:
        _load_text(text, tmp_path)
    assert f"p.toml:{line}: " in str(err.value) and message in str(err.value)


def test_bad_mode_uncertainty_is_named(tmp_path):
    text = _profile_text("cartesian_generic")
    text = text.replace("modes = [{ freq_hz = 42.5, damping = 0.10, gain = 1.0 }]",
                        "modes = [{ freq_hz = 42.5, damping = 0.10, gain = 1.0, damping_scale = [0.9, 0.95] }]")
    with pytest.raises(ProfileError, match=r"dynamics\.y\.modes\[0\]\.damping_scale = \[0\.9, 0\.95\] must be"):
        _load_text(text, tmp_path)


def test_profiles_show_prints_the_uncertainty(capsys):
    code, out, err = run_cli(["profiles", "show", "hframe_ender5"], capsys)
    assert code == 0, err
    assert re.search(r"uncert\. x mode 1 +frequency \+-10 %, damping x0\.5 \.\. x2", out)
    assert "uncert. racking (all modes)" in out


# ----------------------------------------------------------------------------- payload

PAYLOAD_SWEEP = KlipperSweep(min_freq_hz=10.0, max_freq_hz=120.0, hz_per_sec=2.0)
PAYLOAD_ARGS = ["--sweep-min-hz", "10", "--sweep-max-hz", "120", "--hz-per-sec", "2"]
EMPTY = Mode(40.0, 0.06, 1.0)
EMPTY_KG = 1.1


def _payload_mode(p_kg, law="fixed-k-c"):
    r = math.sqrt(EMPTY_KG / (EMPTY_KG + p_kg))  # k fixed; c fixed -> zeta ~ 1/sqrt(m)
    return Mode(EMPTY.freq_hz * r, EMPTY.damping * (r if law == "fixed-k-c" else 1.0), 1.0)


def test_payload_law_exact():
    from gcode_fbs.identify.fit import ModalFit
    from gcode_fbs.identify.payload import fit_payload_law

    def fit_at(p):
        return p, ModalFit((_payload_mode(p),), 0.0, 100.0, 100.0, 100.0, np.zeros(1), (1e-4,), (1e-3,))

    law = fit_payload_law([fit_at(0.3), fit_at(2.0)])
    assert law.empty_mass_kg == pytest.approx(EMPTY_KG, rel=1e-12)
    assert law.modes[0].freq_hz == pytest.approx(EMPTY.freq_hz, rel=1e-12)
    assert law.modes[0].damping == pytest.approx(EMPTY.damping, rel=1e-12)
    assert law.bands[0].freq_tolerance == 0.01  # exact data: the floor


def test_payload_law_refuses_what_no_mass_explains():
    from gcode_fbs.identify.fit import ModalFit
    from gcode_fbs.identify.payload import PayloadError, fit_payload_law

    def fit(p, f):
        return p, ModalFit((Mode(f, 0.05, 1.0),), 0.0, 100.0, 100.0, 100.0, np.zeros(1), (1e-4,), (1e-3,))

    with pytest.raises(PayloadError, match="does not fall with the payload"):
        fit_payload_law([fit(0.0, 40.0), fit(1.0, 42.0)])  # heavier and higher: swapped masses?
    with pytest.raises(PayloadError, match="two or more different payloads"):
        fit_payload_law([fit(1.0, 40.0), fit(1.0, 40.0)])


def test_payload_from_two_masses_predicts_a_third(tmp_path, capsys):
    from gcode_fbs.profiles import load_profile

    rng = np.random.default_rng(21)
    recs = [_record(tmp_path / f"raw_data_y_{kg}.csv", PAYLOAD_SWEEP, 1600.0, rng, modes=[_payload_mode(kg)],
                    column="y", oversample=4) for kg in (0.2, 2.0)]
    out = tmp_path / "bed.toml"
    code, _, err = run_cli(["identify", *map(str, recs), "--payload-kg", "0.2", "--payload-kg", "2.0",
                            *PAYLOAD_ARGS, "--profile", "cartesian_generic", "-o", str(out)], capsys)
    assert code == 0, err
    p = load_profile(out)
    assert p.payload.axis == "y" and p.payload.law == "fixed-k-c"
    assert p.payload.empty_mass_kg == pytest.approx(EMPTY_KG, rel=0.05)
    written = tomllib.loads(out.read_text())["dynamics"]["y"]["modes"][0]
    f0, z0 = written["freq_hz"], written["damping"]
    for third in (0.9, 3.0):
        f, z = p.payload.mode_at(f0, z0, third)
        assert f == pytest.approx(_payload_mode(third).freq_hz, rel=0.03)
        assert z == pytest.approx(_payload_mode(third).damping, rel=0.15)
    band = p.uncertainty["y"][0]
    assert 0.01 <= band.freq_tolerance < 0.05
    with pytest.raises(ProfileError, match="must be > 0"):
        p.payload.mode_at(f0, z0, -2 * EMPTY_KG)
    err = _error(["identify", *map(str, recs), "--payload-kg", "2.0", "--payload-kg", "0.2", *PAYLOAD_ARGS],
                 capsys)
    assert "does not fall with the payload" in err and "--payload-kg" in err
    code, _, err = run_cli(["identify", *map(str, recs), "--payload-kg", "2.0", *PAYLOAD_ARGS], capsys)
    assert code == 2 and "give one mass per recording" in err


@pytest.mark.parametrize("section, message", [
    ('axis = "y"\nempty_mass_kg = -0.5', "payload.empty_mass_kg = -0.5 is out of range; allowed: > 0"),
    ('axis = "y"\nempty_mass_kg = 0', "payload.empty_mass_kg = 0 is out of range"),
    ('axis = "y"\nempty_mass_kg = 1.0\nlaw = "linear"', "payload.law = 'linear' is not allowed"),
    ('axis = "z"\nempty_mass_kg = 1.0', "payload.axis = 'z' needs [dynamics.z] as modes"),
    ('empty_mass_kg = 1.0', "payload.axis is missing"),
    ('axis = "y"\nempty_mass_kg = 1.0\nmass = 2', "payload.mass: unknown key"),
])
def test_bad_payload_sections(tmp_path, section, message):
    text = _profile_text("cartesian_generic") + "\n[payload]\n" + section + "\n"
    with pytest.raises(ProfileError) as err:
        _load_text(text, tmp_path)
    assert message in str(err.value) and "p.toml:" in str(err.value)


def test_payload_is_refused_on_a_delta(tmp_path):
    text = _profile_text("delta_mp_pro") + '\n[payload]\naxis = "x"\nempty_mass_kg = 1.0\n'
    with pytest.raises(ProfileError, match="payload is not used by a delta"):
        _load_text(text, tmp_path)


# ----------------------------------------------------------------------------- delta

DELTA_SWEEP = KlipperSweep(min_freq_hz=5.0, max_freq_hz=130.0, hz_per_sec=2.0)
DELTA_ARGS = ["--sweep-min-hz", "5", "--sweep-max-hz", "130", "--hz-per-sec", "2"]
DELTA_POINTS = [((0, 0, 50), "x"), ((80, 0, 50), "y"), ((-40, 69, 100), "x"), ((-40, -69, 150), "y"),
                ((0, 0, 250), "x"), ((60, 60, 200), "y")]
#: the base the fit starts from: the shipped delta with its stiffness, damping and electrical values off
PERTURBED = {"k_n_m": 1.3, "c_n_s_m": 0.8, "b_n_s_m": 1.4, "d0_per_s2": 0.9, "d2_per_s": 1.2}


@pytest.fixture(scope="module")
def delta_files(tmp_path_factory):
    from gcode_fbs.identify.delta_fit import task_state_space
    from gcode_fbs.profiles import load_profile

    d = tmp_path_factory.mktemp("delta")
    true = load_profile("delta_mp_pro").dynamics
    rng = np.random.default_rng(3)
    files = []
    for pt, axis in DELTA_POINTS:
        direction = tuple(float(axis == a) for a in "xyz")
        name = "raw_data_%s_%.3f_%.3f_%.3f_20260101_120000.csv" % (axis, *pt)
        files.append(_record(d / name, DELTA_SWEEP, 1600.0, rng, lead_s=0.3 + 0.2 * rng.random(), tail_s=0.5,
                             column=axis, oversample=4, state_space=task_state_space(true, pt, direction)))
    text = _profile_text("delta_mp_pro")
    for key, factor in PERTURBED.items():
        text = re.sub(rf"^{key} = ([-\d.e+]+)", lambda m, key=key, factor=factor: f"{key} = {float(m.group(1)) * factor:g}", text,
                      flags=re.M)
    text = text.replace("be_n_s_m = [20.4, 40.5, 19.6]", "be_n_s_m = [30.0, 55.0, 19.6]")
    text = text.replace("ke_n_m = [3.31e3, 7.04e3, 1.29e5]", "ke_n_m = [2.5e3, 9.0e3, 1.29e5]")
    (d / "base.toml").write_text(text)
    return {"files": [str(f) for f in files], "base": d / "base.toml", "dir": d}


def test_task_frf_matches_the_joint_model():
    """d^T J G J^-1 d from the batched evaluation equals the direct joint_frf (Eq. 3.38)."""
    from gcode_fbs.identify.delta_fit import point_geometry, task_frf
    from gcode_fbs.profiles import load_profile

    model = load_profile("delta_mp_pro").dynamics
    f = np.linspace(5.0, 150.0, 37)
    for pt, d in (((30.0, -20.0, 100.0), (1.0, 0.0, 0.0)), ((-60.0, 40.0, 200.0), (0.6, 0.0, 0.8))):
        jac, _ = model.coupling(np.array(pt))
        g = model.joint_frf(np.array(pt), f)
        d = np.asarray(d)
        direct = np.einsum("i,ij,fjk,k->f", d, jac, g, np.linalg.solve(jac, d))
        np.testing.assert_allclose(task_frf(model.params, point_geometry(model, pt, d), f), direct, rtol=1e-9)


def test_delta_from_multi_point_recordings(delta_files, capsys):
    from gcode_fbs.identify.delta_fit import point_geometry, task_frf
    from gcode_fbs.profiles import load_profile

    out = delta_files["dir"] / "identified.toml"
    code, stdout, err = run_cli(["identify", *delta_files["files"], "--profile", str(delta_files["base"]),
                                 *DELTA_ARGS, "-o", str(out), "--json"], capsys)
    assert code == 0, err
    res = json.loads(stdout)
    assert [r["point_mm"] for r in res["recordings"]] == [list(map(float, p)) for p, _ in DELTA_POINTS]
    true, base, ident = (load_profile(p).dynamics for p in ("delta_mp_pro", delta_files["base"], out))
    f = np.arange(8.0, 125.0, 1.0)
    # between the measured points: the identified model's nozzle FRF within 5 % of the true one
    for pt in ((40.0, -30.0, 100.0), (-60.0, 20.0, 120.0), (20.0, 50.0, 180.0)):
        for d in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)):
            g = point_geometry(true, pt, d)
            h_true = task_frf(true.params, g, f)
            scale = np.abs(h_true).max()
            assert np.max(np.abs(task_frf(ident.params, g, f) - h_true)) / scale < 0.05
            assert np.max(np.abs(task_frf(base.params, g, f) - h_true)) / scale > 0.3  # the start was far off
    assert ident.params.m1_kg == true.params.m1_kg and ident.kinematics == true.kinematics
    band = load_profile(out).uncertainty["delta"][0]
    assert 0.01 <= band.freq_tolerance < 0.1 and band.damping_scale[0] < 1 < band.damping_scale[1]
    assert res["uncertainty"]["freq_tolerance"] == band.freq_tolerance


def test_delta_recording_without_a_point_is_named(delta_files, capsys, tmp_path):
    plain = tmp_path / "raw_data_x_20260101_120000.csv"
    plain.write_text(pathlib.Path(delta_files["files"][0]).read_text())
    err = _error(["identify", delta_files["files"][1], str(plain), "--profile", "delta_mp_pro", *DELTA_ARGS],
                 capsys)
    assert f"{plain}: the file name carries no test point" in err and "raw_data_<axis>_<x>_<y>_<z>" in err
    far = tmp_path / "raw_data_x_400.000_0.000_50.000_n.csv"
    far.write_text(plain.read_text())
    err = _error(["identify", str(far), "--profile", "delta_mp_pro", *DELTA_ARGS], capsys)
    assert "point (400.0, 0.0, 50.0) mm" in err


def test_command_stays_short():
    from gcode_fbs.cli import cmd_identify

    assert len(inspect.getsource(cmd_identify._identify).splitlines()) < 100


def test_sweep_end_is_not_guessed_from_a_wrong_rate():
    """A test run at 2 Hz/s read as 1 Hz/s: the ridge fades at once, no end is claimed."""
    rng = np.random.default_rng(8)
    sweep = KlipperSweep(min_freq_hz=5.0, max_freq_hz=100.0, hz_per_sec=2.0)
    fs = 1600.0
    n = int((duration_s(sweep) + 0.9) * fs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, y = simulate_response([Mode(46.0, 0.1, 1.0)], sweep, fs, n, lead_s=0.4, oversample=4)
    y = y + rng.normal(0, NOISE_MM_S2, n)
    assert infer_sweep_end(y, fs, KlipperSweep(min_freq_hz=5.0, max_freq_hz=100.0, hz_per_sec=1.0)).freq_hz is None


def test_written_bands_round_trip_through_the_loader(tmp_path):
    """axis_table / racking_table / delta_table / payload_table with bands load back as written."""
    from gcode_fbs.identify.fit import ModalFit
    from gcode_fbs.identify.racking import RackingFit
    from gcode_fbs.identify.toml_out import axis_table, delta_table, merge_into_profile, payload_table, racking_table
    from gcode_fbs.identify.uncertainty import band
    from gcode_fbs.profiles import load_profile

    fit = ModalFit((Mode(50.0, 0.08, 0.9), Mode(120.0, 0.05, 0.1)), 0.0, 99.0, 99.0, 99.0, np.zeros(1))
    bands = (band(0.0123, math.log(1.3)), band(0.2, math.log(3.0)))
    rack = RackingFit(110.0, 0.2, 4e-7, 140.0, 99.0, 99.0, 99.0)
    text = merge_into_profile(_profile_text("hframe_ender5"), {
        "x": axis_table("x", fit, bands=bands), "racking": racking_table(rack, band=band(0.03, math.log(1.2))),
        "payload": payload_table("x", 0.8, "fixed-k-zeta")})
    p, _ = _load_text(text, tmp_path)
    assert [b.freq_tolerance for b in p.uncertainty["x"]] == [0.0123, 0.2]
    assert p.uncertainty["x"][1].damping_scale[0] <= 1 / 3.0 and p.uncertainty["x"][1].damping_scale[1] >= 3.0
    assert p.uncertainty["racking"][0].freq_tolerance == 0.03
    assert (p.payload.axis, p.payload.empty_mass_kg, p.payload.law) == ("x", 0.8, "fixed-k-zeta")
    assert p.payload.mode_at(50.0, 0.08, 0.8) == pytest.approx((50.0 / math.sqrt(2.0), 0.08))
    true = load_profile("delta_mp_pro")
    d, _ = _load_text(merge_into_profile(_profile_text("delta_mp_pro"), {
        "delta": delta_table(true.dynamics.params, band=band(0.05, math.log(1.5)))}), tmp_path, "d.toml")
    assert d.dynamics.params == true.dynamics.params and d.uncertainty["delta"][0].freq_tolerance == 0.05
