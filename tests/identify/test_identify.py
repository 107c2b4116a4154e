"""Identification numerics: the Klipper sweep, cell sampling, H1, modal and racking fits, TOML."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from scipy import signal

from gcode_fbs.identify.excitation import (
    ExcitationError,
    KlipperSweep,
    command_segments,
    duration_s,
    pulse_segments,
    sample_command,
)
from gcode_fbs.identify.fit import (
    FitError,
    ModalFit,
    Mode,
    fit_accuracy,
    fit_modes,
    mean_absolute_percentage_accuracy,
    modal_response,
)
from gcode_fbs.identify.frf import FrfError, check_excitation, estimate_offset, h1_estimate
from gcode_fbs.identify.racking import RackingFit, racking_acceleration, racking_frf
from gcode_fbs.identify.toml_out import axis_table, merge_into_profile, racking_table

# ----------------------------------------------------------------------------- excitation


def test_pulse_sequence_follows_klipper_definition():
    sw = KlipperSweep(min_freq_hz=5.0, max_freq_hz=20.0, accel_per_hz=60.0, hz_per_sec=1.0,
                      sweeping_period_s=0.0)
    end, accel, freq = pulse_segments(sw)
    # first quarter period at min_freq, positive
    assert end[0] == pytest.approx(0.25 / 5.0) and accel[0] == pytest.approx(300.0)
    # every segment lasts a quarter period of its frequency, amplitude accel_per_hz * f
    dur = np.diff(np.concatenate(([0.0], end)))
    np.testing.assert_allclose(dur, 0.25 / freq, rtol=1e-12)
    np.testing.assert_allclose(np.abs(accel), 60.0 * freq, rtol=1e-12)
    # signs: +, -, -, +, +, -, ... (alternating half periods after the first quarter)
    signs = np.sign(accel)
    np.testing.assert_array_equal(signs[:6], [1, -1, -1, 1, 1, -1])
    # frequency grows by hz_per_sec per second of test: f_{k+1} = f_k + hz_per_sec / (2 f_k)
    f_steps = freq[::2]
    np.testing.assert_allclose(np.diff(f_steps), 1.0 / (2 * f_steps[:-1]), rtol=1e-12)
    assert f_steps[-1] <= 20.0 + 1e-6 and f_steps[-1] + 1.0 / (2 * f_steps[-1]) > 20.0 + 1e-6
    assert duration_s(sw) == pytest.approx(15.0, abs=0.2)  # (max - min) / hz_per_sec


def test_pulse_velocity_stays_within_a_quarter_accel_per_hz():
    # a quarter period at accel_per_hz * f adds accel_per_hz / 4 of velocity at every f
    sw = KlipperSweep(min_freq_hz=10.0, max_freq_hz=100.0, accel_per_hz=80.0, hz_per_sec=2.0,
                      sweeping_period_s=0.0)
    end, accel = command_segments(sw)
    v = np.cumsum(accel * np.diff(np.concatenate(([0.0], end))))
    assert np.max(np.abs(v)) == pytest.approx(20.0, rel=0.02)
    assert abs(v[-1]) < 1.0


def test_sweeping_wave_switches_as_published():
    p, a = 1.2, 400.0
    sw = KlipperSweep(min_freq_hz=5.0, max_freq_hz=12.0, hz_per_sec=1.0,
                      sweeping_accel_mm_s2=a, sweeping_period_s=p)
    end_p, acc_p, _ = pulse_segments(sw)
    end, acc = command_segments(sw)
    # the sweeping part is the total minus the pulses at the same instants
    mid = np.concatenate(([0.0], end[:-1])) + 0.5 * np.diff(np.concatenate(([0.0], end)))
    pulses = acc_p[np.searchsorted(end_p, mid)]
    sweeping = acc - pulses
    np.testing.assert_allclose(np.abs(sweeping), a, rtol=1e-12)
    flips = end[:-1][np.diff(np.sign(sweeping)) != 0]
    c = math.sqrt(2) / 8
    expected = [c * p, c * p + (0.25 + c) * p] + [c * p + (0.25 + c) * p + 0.5 * p * k for k in range(1, 20)]
    expected = [t for t in expected if t < end[-1]]
    np.testing.assert_allclose(flips, expected, rtol=1e-12)
    assert sweeping[0] > 0


def test_sample_command_is_the_exact_cell_mean():
    rng = np.random.default_rng(3)
    end = np.cumsum(rng.uniform(0.001, 0.02, 60))
    acc = rng.normal(0, 1000, 60)
    fs = 400.0
    n = int((end[-1] + 0.0123) * fs) + 5
    got = sample_command(end, acc, fs, n, start_s=-0.0123)
    # brute force: average the piecewise-constant function on a fine grid
    sub = 2000
    t = -0.0123 + (np.arange(n)[:, None] - 0.5 + (np.arange(sub) + 0.5)[None, :] / sub) / fs
    idx = np.searchsorted(end, t, side="right")
    val = np.where((t >= 0) & (idx < end.size), acc[np.minimum(idx, end.size - 1)], 0.0)
    np.testing.assert_allclose(got, val.mean(axis=1), atol=3e-3 * np.abs(acc).max())
    # integral over all cells = the final velocity
    assert got.sum() / fs == pytest.approx(np.sum(acc * np.diff(np.concatenate(([0.0], end)))), rel=1e-9)


@pytest.mark.parametrize("kw", [dict(min_freq_hz=0.0), dict(max_freq_hz=1.0), dict(hz_per_sec=0.0),
                                dict(accel_per_hz=-1.0), dict(sweeping_period_s=-1.0)])
def test_bad_sweep_parameters_are_rejected(kw):
    with pytest.raises(ExcitationError):
        KlipperSweep(**kw)


# ----------------------------------------------------------------------------- FRF


def _lowpass_pair(rng, n, noise=0.0):
    b, a = signal.butter(2, 0.1)
    u = rng.normal(0, 1, n)
    return (b, a), u, signal.lfilter(b, a, u) + rng.normal(0, noise, n)


def test_h1_matches_the_filter_response_and_coherence():
    rng = np.random.default_rng(0)
    (b, a), u, y = _lowpass_pair(rng, 200_000)
    frf = h1_estimate([(u, y)], 1000.0, nperseg=1000, input_samples="point")
    _, h_true = signal.freqz(b, a, worN=frf.freq_hz, fs=1000.0)
    band = (frf.freq_hz > 0) & (frf.freq_hz < 150)
    np.testing.assert_allclose(frf.h[band], h_true[band], atol=0.01)
    assert frf.coherence[band].min() > 0.99
    # output noise: H1 stays unbiased, coherence drops where the output is weak
    (b, a), u, y = _lowpass_pair(rng, 200_000, noise=0.05)
    frf2 = h1_estimate([(u, y)], 1000.0, nperseg=1000, input_samples="point")
    np.testing.assert_allclose(frf2.h[band], h_true[band], atol=0.03)
    assert frf2.coherence[(frf2.freq_hz > 300)].mean() < 0.5


def test_h1_pools_recordings():
    rng = np.random.default_rng(1)
    (b, a), u1, y1 = _lowpass_pair(rng, 50_000, noise=0.05)
    _, u2, y2 = _lowpass_pair(rng, 80_000, noise=0.05)
    pooled = h1_estimate([(u1, y1), (u2, y2)], 1000.0, nperseg=500, input_samples="point")
    joined = h1_estimate([(np.concatenate((u1, u2)), np.concatenate((y1, y2)))], 1000.0, nperseg=500,
                         input_samples="point")
    band = pooled.freq_hz < 100
    np.testing.assert_allclose(pooled.h[band], joined.h[band], atol=0.02)


def test_estimate_offset_finds_a_known_shift():
    rng = np.random.default_rng(2)
    u = rng.normal(0, 1, 5000)
    y = np.concatenate((np.zeros(123), 0.7 * u, rng.normal(0, 0.1, 300)))
    lag, corr = estimate_offset(u, y)
    assert lag == 123 and 0.9 < corr <= 1.0
    lag, corr = estimate_offset(u, -y)  # the peak of |r|; its sign is reported
    assert lag == 123 and -1.0 <= corr < -0.9
    lag, _ = estimate_offset(u[50:], u)  # recording starts 50 samples before the command
    assert lag == 50
    lag, _ = estimate_offset(u, u[50:])  # recording starts 50 samples late: negative lag
    assert lag == -50
    lag, _ = estimate_offset(u, y, min_lag=0, max_lag=100)  # search range respected
    assert 0 <= lag <= 100


def test_missing_excitation_is_named():
    rng = np.random.default_rng(4)
    b, a = signal.butter(8, 40.0, fs=1000.0)
    u = signal.lfilter(b, a, rng.normal(0, 1, 100_000))  # nothing above ~60 Hz
    y = signal.lfilter(*signal.butter(2, 0.2), u)
    frf = h1_estimate([(u, y)], 1000.0)
    check_excitation(frf, 5.0, 35.0)
    with pytest.raises(FrfError, match=r"no excitation at some frequencies.*Hz"):
        check_excitation(frf, 5.0, 150.0)
    with pytest.raises(FrfError, match="not explained by the command"):
        frf_noise = h1_estimate([(u, rng.normal(0, 1, u.size))], 1000.0)
        check_excitation(frf_noise, 5.0, 35.0)


# ----------------------------------------------------------------------------- fitting


def test_mean_absolute_percentage_accuracy_exact():
    # Eq. 3.80: 100 - mean(|M-P|/|M|)*100
    assert mean_absolute_percentage_accuracy([1.0, 2.0], [1.1, 1.8]) == pytest.approx(90.0)
    assert mean_absolute_percentage_accuracy([1 + 1j, 2.0], [1 + 1j, 2.0]) == pytest.approx(100.0)
    mag, phase, cplx = fit_accuracy(np.array([1j, 2j]), np.array([1j, 2j]))
    assert (mag, phase, cplx) == (pytest.approx(100.0), pytest.approx(100.0), pytest.approx(100.0))


def test_fit_recovers_exact_two_mode_model_and_delay():
    true = [Mode(46.0, 0.08, 0.7), Mode(91.0, 0.04, 0.3)]
    f = np.arange(5.0, 150.0, 0.5)
    h = modal_response(true, f, 0.0021)
    fit = fit_modes(f, h, n_modes=2, fit_delay=True)
    for got, exp in zip(fit.modes, true):
        assert got.freq_hz == pytest.approx(exp.freq_hz, rel=1e-6)
        assert got.damping == pytest.approx(exp.damping, rel=1e-5)
        assert got.gain == pytest.approx(exp.gain, rel=1e-5)
    assert fit.delay_s == pytest.approx(0.0021, abs=1e-8)
    assert fit.accuracy_mag_pct > 99.999 and fit.accuracy_phase_pct > 99.99


def test_fit_with_noise_seeded_sweep():
    rng = np.random.default_rng(5)
    f = np.arange(5.0, 200.0, 0.5)
    for _ in range(10):
        true = Mode(rng.uniform(30, 120), rng.uniform(0.03, 0.3), rng.uniform(0.8, 1.2))
        h = modal_response([true], f)
        h = h * (1 + 0.02 * (rng.normal(size=f.size) + 1j * rng.normal(size=f.size)))
        fit = fit_modes(f, h)
        m = fit.modes[0]
        assert m.freq_hz == pytest.approx(true.freq_hz, rel=0.01)
        assert m.damping == pytest.approx(true.damping, rel=0.05)
        assert m.damping > 0


def test_extra_mode_without_a_peak_is_placed_at_the_largest_residual():
    true = [Mode(50.0, 0.1, 0.9), Mode(120.0, 0.3, 0.1)]  # second barely visible
    f = np.arange(5.0, 200.0, 0.5)
    fit = fit_modes(f, modal_response(true, f), n_modes=2)
    assert len(fit.modes) == 2
    assert fit.accuracy_complex_pct > 99.0


def test_fit_refuses_too_few_points_and_flat_data():
    with pytest.raises(FitError, match="cannot determine"):
        fit_modes(np.arange(3.0), np.ones(3, complex), n_modes=1)
    f = np.arange(5.0, 100.0, 0.5)
    with pytest.raises(FitError, match="no resonance peak"):
        fit_modes(f, np.ones(f.size, complex) * (1 - f / 400.0))


# ----------------------------------------------------------------------------- racking (Eq. 2.7)


def test_racking_acceleration_eq_2_7():
    y1 = np.array([3.0, -1.0])
    y2 = np.array([1.0, 1.0])
    np.testing.assert_allclose(racking_acceleration(y1, y2, 200.0), [0.01, -0.01])
    with pytest.raises(FrfError):
        racking_acceleration(y1, y2, 0.0)


def test_racking_frf_recovers_theta_and_pivot():
    from gcode_fbs.identify.frf import Frf
    from gcode_fbs.identify.racking import fit_racking

    f = np.arange(5.0, 195.0, 0.5)
    gxx = [Mode(52.8, 0.1, 1.0)]
    s = 2j * np.pi * f
    theta = 4.5e-7 * s * s * modal_response(gxx, f) * modal_response([Mode(113.8, 0.25, 1.0)], f)
    ones = np.ones(f.size)
    f1 = Frf(f, (270.0 - 140.0) * theta, 0.99 * ones, ones, 10)
    f2 = Frf(f, (10.0 - 140.0) * theta, 0.99 * ones, ones, 10)
    np.testing.assert_allclose(racking_frf(f1, f2, 270.0, 10.0).h, theta, rtol=1e-12)
    fit, _ = fit_racking(f1, f2, gxx, (5.0, 190.0), p1_x_mm=270.0, p2_x_mm=10.0)
    assert fit.freq_hz == pytest.approx(113.8, rel=1e-6)
    assert fit.damping == pytest.approx(0.25, rel=1e-5)
    assert fit.gain_rad_per_mm_s2 == pytest.approx(4.5e-7, rel=1e-5)
    assert fit.pivot_x_mm == pytest.approx(140.0, abs=1e-6)
    given, _ = fit_racking(f1, f2, gxx, (5.0, 190.0), p1_x_mm=270.0, p2_x_mm=10.0, pivot_x_mm=150.0)
    assert given.pivot_x_mm == 150.0 and given.gain_rad_per_mm_s2 == pytest.approx(4.5e-7, rel=1e-5)
    with pytest.raises(FrfError, match="different x"):
        racking_frf(f1, f2, 10.0, 10.0)


# ----------------------------------------------------------------------------- TOML


def _fit(modes, delay=0.0):
    return ModalFit(tuple(modes), delay, 99.0, 98.0, 97.0, np.array([1.0]))


def test_tables_are_valid_toml_in_the_contract_layout():
    text = axis_table("x", _fit([Mode(52.81234, 0.1001, 1.0), Mode(140.0, 0.05, -0.02)], 0.0012),
                      write_delay=True, comment="two lines\nof comment")
    text += racking_table(RackingFit(113.8, 0.25, 4.5e-7, 140.0, 99.0, 99.0, 99.0))
    doc = tomllib.loads(text)
    x = doc["dynamics"]["x"]
    assert x["modes"][0] == {"freq_hz": 52.8123, "damping": 0.1001, "gain": 1.0}
    assert x["modes"][1]["gain"] == -0.02 and x["delay_s"] == 0.0012
    assert doc["dynamics"]["racking"] == {"freq_hz": 113.8, "damping": 0.25,
                                          "gain_rad_per_mm_s2": 4.5e-7, "pivot_x_mm": 140.0}
    assert "delay_s" not in tomllib.loads(axis_table("y", _fit([Mode(1.0, 0.1, 1.0)], 0.01)))["dynamics"]["y"]


def test_merge_replaces_only_the_dynamics_tables():
    base = (
        "# head\n[machine]\nname = \"m\"\n\n[dynamics.x]   # old x\nmodes = [{ freq_hz = 1.0, damping = 0.1, gain = 1.0 }]\n"
        "# about y\n[dynamics.y]\nmodes = [{ freq_hz = 2.0, damping = 0.1, gain = 1.0 }]\n\n[fbs]\ndegree = 5\n"
    )
    new_x = axis_table("x", _fit([Mode(52.8, 0.1, 1.0)]))
    rack = racking_table(RackingFit(113.8, 0.25, 4.5e-7, 140.0, 99.0, 99.0, 99.0))
    out = merge_into_profile(base, {"x": new_x, "racking": rack})
    doc = tomllib.loads(out)
    assert doc["dynamics"]["x"]["modes"][0]["freq_hz"] == 52.8
    assert doc["dynamics"]["y"]["modes"][0]["freq_hz"] == 2.0
    assert doc["dynamics"]["racking"]["pivot_x_mm"] == 140.0
    assert doc["machine"] == {"name": "m"} and doc["fbs"] == {"degree": 5}
    assert "# about y" in out and "# head" in out and "old x" not in out


def test_unit_static_gain_constraint():
    rng = np.random.default_rng(8)
    f = np.arange(5.0, 200.0, 0.5)
    true = [Mode(48.0, 0.09, 0.8), Mode(130.0, 0.05, 0.2)]
    h = modal_response(true, f) * 1.004  # a measurement 0.4% high everywhere
    h = h * (1 + 0.005 * (rng.normal(size=f.size) + 1j * rng.normal(size=f.size)))
    free = fit_modes(f, h, n_modes=2)
    fixed = fit_modes(f, h, n_modes=2, dc_gain=1.0)
    assert sum(m.gain for m in free.modes) == pytest.approx(1.004, abs=2e-3)
    assert sum(m.gain for m in fixed.modes) == pytest.approx(1.0, abs=1e-12)
    for got, exp in zip(fixed.modes, true):
        assert got.freq_hz == pytest.approx(exp.freq_hz, rel=0.005)
    one = fit_modes(f, modal_response([Mode(60.0, 0.1, 1.0)], f), dc_gain=1.0)
    assert one.modes[0].gain == 1.0 and one.modes[0].freq_hz == pytest.approx(60.0, rel=1e-6)


# ----------------------------------------------------------------------------- recordings


def _raw(n=600, fs=3200.0, start=1234.5, header="#time,accel_x,accel_y,accel_z", nl="\n", pre=""):
    t = start + np.arange(n) / fs
    x = 1000.0 * np.sin(2 * np.pi * 40.0 * (t - start))
    rows = [f"{a:.6f},{b:.6f},{b * 0.5:.6f},9806.65" for a, b in zip(t, x)]
    return pre + header + nl + nl.join(rows) + nl, x


def test_klipper_raw_parsing_rate_and_variants():
    from gcode_fbs.identify.recordings import parse_klipper_raw

    text, x = _raw()
    rec = parse_klipper_raw(text)
    # 1/3200 s needs 7 decimals: the 6 Klipper writes must not bias the rate
    assert rec.fs_hz == pytest.approx(3200.0, rel=1e-5) and rec.start_s == pytest.approx(1234.5)
    np.testing.assert_allclose(rec.column("x"), x, atol=2e-3 * 1000)
    np.testing.assert_allclose(rec.column("-y"), -0.5 * x, atol=2e-3 * 1000)
    # a statistics line before the header (newer Klipper) and CRLF line ends
    text2, _ = _raw(pre="##stats: 3200 Hz\n", nl="\r\n")
    assert parse_klipper_raw(text2).n == rec.n


def test_klipper_raw_timing_errors_name_the_line():
    from gcode_fbs.identify.recordings import RecordingError, parse_klipper_raw

    text, _ = _raw()
    lines = text.splitlines()
    swapped = lines[:101] + [lines[102], lines[101]] + lines[103:]
    with pytest.raises(RecordingError, match="time does not increase") as exc:
        parse_klipper_raw("\n".join(swapped))
    assert exc.value.line == 103
    gap = lines[:300] + lines[360:]  # 60 samples missing
    with pytest.raises(RecordingError, match="gap of 19.1 ms"):
        parse_klipper_raw("\n".join(gap))
    short_gap = lines[:300] + lines[305:]  # 5 samples missing: bridged
    assert parse_klipper_raw("\n".join(short_gap)).n == len(lines) - 1
    with pytest.raises(RecordingError, match="the file is empty"):
        parse_klipper_raw("\n\n")
