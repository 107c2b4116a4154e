"""End to end: synthetic accelerometer recordings of the shipped machines through ``gcode-fbs identify``.

Recordings are simulated from the shipped profiles' models (profiles/*.toml, read
here with tomllib, independently of the loader) at the ADXL345's 3.2 kHz with
white noise (200 mm/s^2 RMS), quantisation (3.9 mg/LSB), gravity, a bias, time
stamps on the printer clock rounded to 1 us as Klipper writes them, and a
recording that starts a few hundred ms before the test.
"""

from __future__ import annotations

import json
import tomllib
import warnings

import numpy as np
import pytest
from _identify_helpers import (
    LSB_MM_S2,
    NOISE_MM_S2,
    REPO,
    cli_error as _error,
    resting_sensor,
    run_cli,
    write_recording,
)

from gcode_fbs.identify.excitation import KlipperSweep, duration_s
from gcode_fbs.identify.fit import Mode
from gcode_fbs.identify.synthetic import GRAVITY_MM_S2, klipper_csv_text, quantise, simulate_response

FS_HZ = 3200.0
SWEEP = KlipperSweep(min_freq_hz=5.0, max_freq_hz=150.0, accel_per_hz=60.0, hz_per_sec=2.0)
SWEEP_ARGS = ["--sweep-min-hz", "5", "--sweep-max-hz", "150", "--accel-per-hz", "60", "--hz-per-sec", "2"]


def _profile(name):
    doc = tomllib.loads((REPO / "profiles" / f"{name}.toml").read_text())
    dyn = doc["dynamics"]
    axes = {a: [Mode(m["freq_hz"], m["damping"], m["gain"]) for m in dyn[a]["modes"]] for a in ("x", "y")}
    return axes, dyn.get("racking")


def _write_klipper(path, response, column, rng, *, lead_s, n, truncate_to=None, clip_mm_s2=None):
    acc = resting_sensor(rng, n)
    acc[:, "xyz".index(column)] += response
    return write_recording(path, acc, FS_HZ, truncate_to=truncate_to, clip_mm_s2=clip_mm_s2)


def _simulate(modes, lead_s, n, racking=None, delay_s=0.0):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate_response(modes, SWEEP, FS_HZ, n, lead_s=lead_s, racking=racking, delay_s=delay_s)


@pytest.fixture(scope="module")
def hframe_files(tmp_path_factory):
    axes, rack = _profile("hframe_ender5")
    d = tmp_path_factory.mktemp("hframe")
    rng = np.random.default_rng(10)
    n = int((duration_s(SWEEP) + 1.2) * FS_HZ)
    files = {}
    for axis, lead in (("x", 0.4123), ("y", 0.2871)):
        _, y = _simulate(axes[axis], lead, n)
        files[axis] = _write_klipper(d / f"raw_data_{axis}.csv", y, axis, rng, lead_s=lead, n=n)
        files[axis + "_lead"] = lead
    p1, p2 = 275.0, 5.0
    for name, xi, lead in (("p1", p1, 0.3311), ("p2", p2, 0.5007)):
        gain = rack["gain_rad_per_mm_s2"] * (xi - rack["pivot_x_mm"])
        _, y = _simulate(axes["x"], lead, n, racking=(rack["freq_hz"], rack["damping"], gain))
        files[name] = _write_klipper(d / f"raw_data_{name}.csv", y, "y", rng, lead_s=lead, n=n)
    files["p_x"] = (p1, p2)
    files["dir"] = d
    files["n"] = n
    return files


def _close(got, exp, freq_rel=0.02, damping_rel=0.20):
    assert got["freq_hz"] == pytest.approx(exp.freq_hz, rel=freq_rel)
    assert got["damping"] == pytest.approx(exp.damping, rel=damping_rel)


def test_hframe_axes_and_racking_come_back(hframe_files, capsys, tmp_path):
    axes, rack = _profile("hframe_ender5")
    out_toml = tmp_path / "dyn.toml"
    p1, p2 = hframe_files["p_x"]
    code, out, err = run_cli(["identify", str(hframe_files["x"]), "--axis", "x", *SWEEP_ARGS,
                              "--racking", str(hframe_files["p1"]), str(hframe_files["p2"]),
                              "--p1-x-mm", str(p1), "--p2-x-mm", str(p2), "-o", str(out_toml), "--json"],
                             capsys)
    assert code == 0, err
    res = json.loads(out)
    _close(res["fit"]["modes"][0], axes["x"][0])
    assert res["fit"]["modes"][0]["gain"] == pytest.approx(1.0, rel=0.02)
    # the test's start is found to a fraction of a sample (recording started lead_s before)
    assert res["recordings"][0]["offset_s"] == pytest.approx(hframe_files["x_lead"], abs=2e-4)
    r = res["racking"]
    assert r["freq_hz"] == pytest.approx(rack["freq_hz"], rel=0.02)
    assert r["damping"] == pytest.approx(rack["damping"], rel=0.20)
    assert r["gain_rad_per_mm_s2"] == pytest.approx(rack["gain_rad_per_mm_s2"], rel=0.05)
    assert r["pivot_x_mm"] == pytest.approx(rack["pivot_x_mm"], abs=2.0)
    assert res["fit"]["accuracy_pct"]["magnitude"] > 95.0
    doc = tomllib.loads(out_toml.read_text())["dynamics"]
    assert doc["x"]["modes"][0]["freq_hz"] == pytest.approx(res["fit"]["modes"][0]["freq_hz"], rel=1e-5)
    assert doc["racking"]["pivot_x_mm"] == pytest.approx(r["pivot_x_mm"], rel=1e-5)

    code, out, err = run_cli(["identify", str(hframe_files["y"]), "--axis", "y", *SWEEP_ARGS, "--json"],
                             capsys)
    assert code == 0, err
    _close(json.loads(out)["fit"]["modes"][0], axes["y"][0])


def test_hframe_whole_profile_loads_and_matches(hframe_files, capsys, tmp_path):
    from gcode_fbs.profiles import load_profile

    out = tmp_path / "identified.toml"
    p1, p2 = hframe_files["p_x"]
    code, _, err = run_cli(["identify", str(hframe_files["x"]), "--axis", "x", *SWEEP_ARGS,
                            "--racking", str(hframe_files["p1"]), str(hframe_files["p2"]),
                            "--p1-x-mm", str(p1), "--p2-x-mm", str(p2),
                            "--profile", "hframe_ender5", "-o", str(out)], capsys)
    assert code == 0, err
    ident = load_profile(out)
    true = load_profile("hframe_ender5")
    assert ident.kind == "hframe" and ident.limits == true.limits
    f = np.linspace(5.0, 150.0, 200)
    for name in ("gxx", "gyy", "gxtheta"):
        h_i = getattr(ident.dynamics, name).freqresp(f)
        h_t = getattr(true.dynamics, name).freqresp(f)
        # y is untouched (not identified in this run); x and racking agree within a few %
        assert np.max(np.abs(h_i - h_t) / np.abs(h_t).max()) < 0.05, name
    # a profile that would not load is not written: racking on a Cartesian base
    bad = tmp_path / "bad.toml"
    err = _error(["identify", str(hframe_files["x"]), "--axis", "x", *SWEEP_ARGS,
                  "--racking", str(hframe_files["p1"]), str(hframe_files["p2"]),
                  "--p1-x-mm", str(p1), "--p2-x-mm", str(p2), "--profile", "cartesian_generic",
                  "-o", str(bad)], capsys)
    assert "dynamics.racking: unknown key" in err and not bad.exists()


@pytest.mark.parametrize("axis, lead", [("x", 0.25), ("y", 0.61)])
def test_cartesian_axes_come_back(axis, lead, tmp_path, capsys):
    axes, _ = _profile("cartesian_generic")
    rng = np.random.default_rng(20 + ord(axis))
    n = int((duration_s(SWEEP) + 1.0) * FS_HZ)
    _, y = _simulate(axes[axis], lead, n)
    f = _write_klipper(tmp_path / "raw.csv", y, axis, rng, lead_s=lead, n=n)
    code, out, err = run_cli(["identify", str(f), "--axis", axis, *SWEEP_ARGS, "--json"], capsys)
    assert code == 0, err
    _close(json.loads(out)["fit"]["modes"][0], axes[axis][0])


def _csv_text(t, cmd, meas, names=("time_s", "commanded_accel_mm_s2", "measured_accel_mm_s2")):
    rows = "\n".join(f"{a:.7f},{b:.4f},{c:.4f}" for a, b, c in zip(t, cmd, meas))
    return ",".join(names) + "\n" + rows + "\n"


def test_command_csv_with_delay(tmp_path, capsys):
    axes, _ = _profile("cartesian_generic")
    rng = np.random.default_rng(7)
    fs = 1000.0
    n = int((duration_s(SWEEP) + 0.5) * fs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u, y = simulate_response(axes["x"], SWEEP, fs, n, lead_s=0.2, delay_s=0.003)
    p = tmp_path / "cmd.csv"
    p.write_text(_csv_text(np.arange(n) / fs, u, y + rng.normal(0, NOISE_MM_S2, n)))
    code, out, err = run_cli(["identify", str(p), "--axis", "x", "--fit-min-hz", "8", "--fit-max-hz", "140",
                              "--fit-delay", "--command-samples", "mean", "--json"], capsys)
    assert code == 0, err
    res = json.loads(out)
    assert res["kind"] == "csv"
    _close(res["fit"]["modes"][0], axes["x"][0])
    assert res["fit"]["delay_s"] == pytest.approx(0.003, abs=2e-4)
    code, out, err = run_cli(["identify", str(p), "--axis", "x", "--fit-min-hz", "8", "--fit-max-hz", "140",
                              "--fit-delay", "--command-samples", "mean"], capsys)
    assert code == 0 and "delay_s = " in out and "x mode 1:" in err


# ----------------------------------------------------------------------------- bad data


def test_truncated_recording_is_too_short(hframe_files, tmp_path, capsys):
    axes, _ = _profile("hframe_ender5")
    n = hframe_files["n"]
    _, y = _simulate(axes["x"], 0.3, n)
    cut = int(0.6 * n)
    f = _write_klipper(tmp_path / "short.csv", y, "x", np.random.default_rng(1), lead_s=0.3, n=n,
                       truncate_to=cut)
    err = _error(["identify", str(f), "--axis", "x", *SWEEP_ARGS], capsys)
    assert f"{f}: recording too short" in err and "before the sweep does" in err and "Hz" in err
    tiny = tmp_path / "tiny.csv"
    tiny.write_text("#time,accel_x,accel_y,accel_z\n" + "".join(f"{i / 3200:.6f},1,2,3\n" for i in range(50)))
    err = _error(["identify", str(tiny), "--axis", "x"], capsys)
    assert "recording too short: 50 samples" in err


def test_clipped_recording(tmp_path, capsys):
    axes, _ = _profile("cartesian_generic")
    n = int((duration_s(SWEEP) + 1.0) * FS_HZ)
    _, y = _simulate(axes["x"], 0.3, n)
    # the response peaks near 15 000 mm/s^2; gravity (z, 9 807) stays inside the range
    f = _write_klipper(tmp_path / "clip.csv", y, "x", np.random.default_rng(2), lead_s=0.3, n=n,
                       clip_mm_s2=12000.0)
    err = _error(["identify", str(f), "--axis", "x", *SWEEP_ARGS], capsys)
    assert "accel_x is clipped" in err and "12000" in err


def test_wrong_columns(tmp_path, capsys):
    f = tmp_path / "cols.csv"
    f.write_text("#time,ax,ay,az\n" + "".join(f"{i / 3200:.6f},1,2,3\n" for i in range(500)))
    err = _error(["identify", str(f), "--axis", "x", "--kind", "klipper"], capsys)
    assert "wrong columns" in err and "#time,accel_x,accel_y,accel_z" in err and f"{f}:1:" in err
    g = tmp_path / "cmd.csv"
    g.write_text("time_s,commanded_accel_mm_s2\n" + "".join(f"{i / 1000:.6f},1\n" for i in range(500)))
    err = _error(["identify", str(g), "--axis", "x"], capsys)
    assert "missing measured_accel_mm_s2" in err
    h = tmp_path / "bad_row.csv"
    h.write_text("#time,accel_x,accel_y,accel_z\n" + "".join(f"{i / 3200:.6f},1,2,3\n" for i in range(400))
                 + "0.2,abc,1,1\n")
    err = _error(["identify", str(h), "--axis", "x"], capsys)
    assert f"{h}:402: not a number" in err


def test_no_excitation_at_some_frequencies(tmp_path, capsys):
    from scipy import signal

    axes, _ = _profile("cartesian_generic")
    fs = 1000.0
    n = int((duration_s(SWEEP) + 0.5) * fs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u, _ = simulate_response(axes["x"], SWEEP, fs, n)
    u = signal.sosfiltfilt(signal.butter(10, 60.0, fs=fs, output="sos"), u)  # nothing above ~70 Hz
    y = signal.lfilter(*signal.butter(2, 0.1), u)
    p = tmp_path / "narrow.csv"
    p.write_text(_csv_text(np.arange(n) / fs, u, y))
    err = _error(["identify", str(p), "--axis", "x", "--fit-min-hz", "10", "--fit-max-hz", "150"], capsys)
    assert "no excitation at some frequencies" in err and "-150.0 Hz" in err


def test_wrong_sensor_axis_is_named(hframe_files, capsys):
    err = _error(["identify", str(hframe_files["x"]), "--axis", "x", "--sensor-axis", "z", *SWEEP_ARGS], capsys)
    assert "not explained by the command" in err and "sensor axis" in err
    err = _error(["identify", str(hframe_files["x"]), "--axis", "x", "--sensor-axis", "-x", *SWEEP_ARGS], capsys)
    assert "opposite of the command (static gain -1.00)" in err and "--sensor-axis -x" in err


def test_usage_errors(hframe_files, capsys, monkeypatch):
    code, _, err = run_cli(["identify", str(hframe_files["x"]), "--axis", "x", "--fit-delay"], capsys)
    assert code == 2 and "--fit-delay needs csv" in err
    code, _, err = run_cli(["identify", str(hframe_files["x"]), "--axis", "y", "--racking",
                            str(hframe_files["p1"]), str(hframe_files["p2"])], capsys)
    assert code == 2 and "--racking needs --axis x" in err
    monkeypatch.setitem(__import__("sys").modules, "matplotlib", None)  # as if not installed
    code, _, err = run_cli(["identify", str(hframe_files["x"]), "--axis", "x", "--plot", "a.png"], capsys)
    assert code == 2 and "pip install 'gcode-fbs[plot]'" in err


def test_plot_is_written(hframe_files, capsys, tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "frf.png"
    p1, p2 = hframe_files["p_x"]
    code, _, err = run_cli(["identify", str(hframe_files["x"]), "--axis", "x", *SWEEP_ARGS, "--racking",
                            str(hframe_files["p1"]), str(hframe_files["p2"]), "--p1-x-mm", str(p1),
                            "--p2-x-mm", str(p2), "--plot", str(png), "-o", str(tmp_path / "d.toml")], capsys)
    assert code == 0, err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def _write_at(path, modes, fs, lead, rng, axis="x"):
    n = int((duration_s(SWEEP) + 1.0) * fs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, y = simulate_response(modes, SWEEP, fs, n, lead_s=lead)
    acc = np.column_stack((rng.normal(0, NOISE_MM_S2, (n, 2)), GRAVITY_MM_S2 + rng.normal(0, NOISE_MM_S2, n)))
    acc[:, "xyz".index(axis)] += y
    path.write_text(klipper_csv_text(quantise(acc, LSB_MM_S2), fs, start_s=17.0))
    return path


def test_recordings_of_one_axis_are_pooled(tmp_path, capsys):
    axes, _ = _profile("cartesian_generic")
    rng = np.random.default_rng(30)
    a = _write_at(tmp_path / "a.csv", axes["x"], 3200.0, 0.31, rng)
    b = _write_at(tmp_path / "b.csv", axes["x"], 3202.0, 0.47, rng)  # another sensor clock, 0.06% off
    code, out, err = run_cli(["identify", str(a), str(b), "--axis", "x", *SWEEP_ARGS, "--json"], capsys)
    assert code == 0, err
    res = json.loads(out)
    assert [r["offset_s"] for r in res["recordings"]] == [pytest.approx(0.31, abs=3e-4), pytest.approx(0.47, abs=3e-4)]
    _close(res["fit"]["modes"][0], axes["x"][0])
    # a sensor reading 5% high changes the measured level, not the written model
    hot = _write_at(tmp_path / "hot.csv", [Mode(m.freq_hz, m.damping, 1.05 * m.gain) for m in axes["x"]],
                    3200.0, 0.4, rng)
    code, out, err = run_cli(["identify", str(hot), "--axis", "x", *SWEEP_ARGS, "--json"], capsys)
    assert code == 0, err
    res = json.loads(out)
    assert res["static_gain_measured"] == pytest.approx(1.05, rel=2e-3)
    assert res["fit"]["modes"][0]["gain"] == pytest.approx(1.0, abs=1e-12)
    _close(res["fit"]["modes"][0], axes["x"][0], freq_rel=1e-3, damping_rel=0.02)
    c = _write_at(tmp_path / "c.csv", axes["x"], 1600.0, 0.2, rng)
    err = _error(["identify", str(a), str(c), "--axis", "x", *SWEEP_ARGS], capsys)
    assert "different sample rates" in err and "1600.00 Hz" in err


# ----------------------------------------------------------------------------- FBS with the identified profile


def _contour_gain_kept(name, ident_path, mode):
    """Fraction of FBS's contour-error reduction (true profile) kept with the identified one.

    Both commands run on the TRUE plant: the thesis's high-speed rectangle (150 mm/s,
    10 m/s^2); ratio of (error without compensation - error with identified FBS) to
    (error without - error with true FBS), for RMS and max contour error.
    """
    from gcode_fbs import compensation
    from gcode_fbs.dynamics.simulate import simulate_plant
    from gcode_fbs.metrics import contour_error_mm, summarize_um
    from gcode_fbs.paths import thesis_rectangle
    from gcode_fbs.profiles import load_profile

    true = load_profile(name)
    ident = load_profile(ident_path)
    traj, verts = thesis_rectangle(150.0, 10000.0, 5e7, sample_period_s=true.sample_period_s)

    def error(profile, m):
        comp = compensation.build(m, profile)
        cmd = np.concatenate([comp.push(traj), comp.finish()])
        out = simulate_plant(true, cmd)
        return summarize_um(contour_error_mm(out[:, :2], verts[:-1], verts[1:]))

    e0, et, ei = error(true, "none"), error(true, mode), error(ident, mode)
    assert et.rms_um < 0.5 * e0.rms_um  # FBS with the true model helps at all
    return ((e0.rms_um - ei.rms_um) / (e0.rms_um - et.rms_um), (e0.max_um - ei.max_um) / (e0.max_um - et.max_um))


def test_fbs_racking_with_identified_hframe_keeps_the_gain(hframe_files, capsys, tmp_path):
    p1, p2 = hframe_files["p_x"]
    half = tmp_path / "x_racking.toml"
    full = tmp_path / "identified.toml"
    code, _, err = run_cli(["identify", str(hframe_files["x"]), "--axis", "x", *SWEEP_ARGS,
                            "--racking", str(hframe_files["p1"]), str(hframe_files["p2"]),
                            "--p1-x-mm", str(p1), "--p2-x-mm", str(p2),
                            "--profile", "hframe_ender5", "-o", str(half)], capsys)
    assert code == 0, err
    code, _, err = run_cli(["identify", str(hframe_files["y"]), "--axis", "y", *SWEEP_ARGS,
                            "--profile", str(half), "-o", str(full)], capsys)
    assert code == 0, err
    rms_kept, max_kept = _contour_gain_kept("hframe_ender5", full, "fbs-racking")
    assert rms_kept >= 0.8 and max_kept >= 0.8


def test_fbs_with_identified_cartesian_keeps_the_gain(tmp_path, capsys):
    axes, _ = _profile("cartesian_generic")
    rng = np.random.default_rng(40)
    prof = "cartesian_generic"
    for axis, lead in (("x", 0.22), ("y", 0.35)):
        rec = _write_at(tmp_path / f"raw_{axis}.csv", axes[axis], FS_HZ, lead, rng, axis=axis)
        out = tmp_path / f"after_{axis}.toml"
        code, _, err = run_cli(["identify", str(rec), "--axis", axis, *SWEEP_ARGS, "--profile", str(prof),
                                "-o", str(out)], capsys)
        assert code == 0, err
        prof = out
    rms_kept, max_kept = _contour_gain_kept("cartesian_generic", prof, "fbs")
    assert rms_kept >= 0.8 and max_kept >= 0.8


def test_racking_from_command_csvs(tmp_path, capsys):
    axes, rack = _profile("hframe_ender5")
    rng = np.random.default_rng(50)
    fs = 1000.0
    n = int((duration_s(SWEEP) + 0.5) * fs)
    t = np.arange(n) / fs
    files = []
    for name, racking in (("x", None), ("p1", 250.0), ("p2", 30.0)):
        r = None if racking is None else (rack["freq_hz"], rack["damping"],
                                           rack["gain_rad_per_mm_s2"] * (racking - rack["pivot_x_mm"]))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            u, y = simulate_response(axes["x"], SWEEP, fs, n, lead_s=0.1, racking=r)
        p = tmp_path / f"{name}.csv"
        p.write_text(_csv_text(t, u, y + rng.normal(0, NOISE_MM_S2, n)))
        files.append(p)
    code, out, err = run_cli(["identify", str(files[0]), "--axis", "x", "--fit-min-hz", "8", "--fit-max-hz", "140",
                              "--racking", str(files[1]), str(files[2]), "--p1-x-mm", "250", "--p2-x-mm", "30",
                              "--command-samples", "mean", "--json"], capsys)
    assert code == 0, err
    r = json.loads(out)["racking"]
    assert r["freq_hz"] == pytest.approx(rack["freq_hz"], rel=0.02)
    assert r["damping"] == pytest.approx(rack["damping"], rel=0.2)
    assert r["gain_rad_per_mm_s2"] == pytest.approx(rack["gain_rad_per_mm_s2"], rel=0.05)
    assert r["pivot_x_mm"] == pytest.approx(rack["pivot_x_mm"], abs=2.0)


def test_command_csv_of_a_zero_order_hold_controller(tmp_path, capsys):
    """A 1 kHz controller holds each commanded sample: the default --command-samples hold."""
    from scipy import signal

    from gcode_fbs.identify.excitation import command_segments, sample_command
    from gcode_fbs.identify.synthetic import _modal_ss

    axes, _ = _profile("cartesian_generic")
    fs = 1000.0
    n = int((duration_s(SWEEP) + 0.5) * fs)
    u = sample_command(*command_segments(SWEEP), fs, n)  # the controller's held values
    # exact samples of the continuous response to the held command (ZOH discretisation)
    ad, bd, cd, dd, _ = signal.cont2discrete(_modal_ss(axes["x"]), 1.0 / fs, method="zoh")
    b, a = signal.ss2tf(ad, bd, cd, dd)
    y = signal.lfilter(b[0], a, u)
    p = tmp_path / "zoh.csv"
    p.write_text(_csv_text(np.arange(n) / fs, u, y + np.random.default_rng(9).normal(0, NOISE_MM_S2, n)))
    args = ["identify", str(p), "--axis", "x", "--fit-min-hz", "8", "--fit-max-hz", "140", "--json"]
    code, out, err = run_cli(args, capsys)
    assert code == 0, err
    _close(json.loads(out)["fit"]["modes"][0], axes["x"][0], freq_rel=2e-3, damping_rel=0.02)
    # read as instantaneous samples, the half-sample hold lag looks like damping
    code, out, err = run_cli(args + ["--command-samples", "point"], capsys)
    assert code == 0, err
    assert abs(json.loads(out)["fit"]["modes"][0]["damping"] / axes["x"][0].damping - 1) > 0.05
