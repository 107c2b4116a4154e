"""Input shaper definitions and figures: normalisation, vibration cancellation, published values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal as sig

from gcode_fbs.errors import CompensationError
from gcode_fbs.shapers.calibrate import MIN_FREQ_HZ
from gcode_fbs.shapers.defs import (
    EI_VIBRATION_TOLERANCE,
    MAX_DAMPING,
    SHAPER_NAMES,
    centred_times_s,
    get_shaper,
    shaper_duration_s,
)
from gcode_fbs.shapers.smoothing import (
    TARGET_SMOOTHING_MM,
    max_accel_mm_s2,
    residual_vibration,
    shaper_figures,
    shaper_smoothing_mm,
    tolerance_band_hz,
)

# Klipper's smoothing at 50 Hz, accel 5000 mm/s^2, square corner velocity 5 mm/s (issue 9).
PUBLISHED_SMOOTHING_50HZ = {
    "zv": 0.068,
    "mzv": 0.082,
    "zvd": 0.123,
    "ei": 0.132,
    "2hump_ei": 0.227,
    "3hump_ei": 0.362,
}


# -- an independent second-order plant (scipy) -----------------------------------------------


def _plant(freq_hz: float, damping: float) -> sig.StateSpace:
    w = 2.0 * math.pi * freq_hz
    return sig.StateSpace(*sig.tf2ss([w * w], [1.0, 2.0 * damping * w, w * w]))


def _free_amplitude(ss: sig.StateSpace, x: np.ndarray, target: float, freq_hz: float, damping: float) -> float:
    """Amplitude of the free oscillation about ``target`` from the plant state ``x``."""
    w = 2.0 * math.pi * freq_hz
    wd = w * math.sqrt(1.0 - damping**2)
    e = (ss.C @ x).item() - target
    de = (ss.C @ ss.A @ x).item()  # C B = 0: relative degree two
    return math.hypot(e, (de + damping * w * e) / wd)


def _staircase_state(ss: sig.StateSpace, a: np.ndarray, t_s: np.ndarray, t_end_s: float) -> np.ndarray:
    """Plant state at ``t_end_s`` for the input ``sum_i a_i step(t - t_i)``, exact (piecewise-constant lsim)."""
    x = np.zeros(ss.A.shape[0])
    edges = list(t_s) + [t_end_s]
    level = 0.0
    for i in range(len(t_s)):
        level += a[i]
        span = edges[i + 1] - edges[i]
        if span <= 0.0:
            continue
        t = np.linspace(0.0, span, 5)
        _, _, xs = sig.lsim(ss, np.full(t.size, level), t, X0=x, interp=False)
        x = np.atleast_2d(xs)[-1]
    return x


def _simulated_vibration_ratio(a, t_s, freq_hz: float, damping: float, plant_freq_hz: float | None = None) -> float:
    """Residual vibration of the shaped step over that of a plain step given at the last impulse time.

    That is the definition the published shapers are designed to (Singer &
    Seering; Klipper's ``_estimate_shaper``).
    """
    f = plant_freq_hz or freq_hz
    ss = _plant(f, damping)
    t_end = float(t_s[-1]) + 0.013
    shaped = _staircase_state(ss, a, t_s, t_end)
    plain = _staircase_state(ss, np.array([1.0]), np.array([float(t_s[-1])]), t_end)
    return _free_amplitude(ss, shaped, 1.0, f, damping) / _free_amplitude(ss, plain, 1.0, f, damping)


# -- normalisation and definitions -----------------------------------------------------------


@pytest.mark.parametrize("name", SHAPER_NAMES)
def test_impulses_sum_to_one_and_times_increase(name):
    rng = np.random.default_rng(9)
    for _ in range(25):
        f = rng.uniform(15.0, 150.0)
        z = rng.uniform(0.0, MAX_DAMPING[name])
        a, t = get_shaper(name, f, z)
        assert a.sum() == pytest.approx(1.0, abs=1e-14)
        assert np.all(a > 0.0)
        assert t[0] == 0.0 and np.all(np.diff(t) > 0.0)
        # durations scale with 1/f: ~0.5, 0.75, 1, 1, 1.5, 2 periods
        nominal = {"zv": 0.5, "mzv": 0.75, "zvd": 1.0, "ei": 1.0, "2hump_ei": 1.5, "3hump_ei": 2.0}[name]
        if name in ("zv", "mzv", "zvd", "ei"):  # multiples of the damped period
            assert shaper_duration_s(a, t) * f * math.sqrt(1.0 - z * z) == pytest.approx(nominal, rel=1e-12)
        else:  # curve fits in the damping
            assert shaper_duration_s(a, t) * f == pytest.approx(nominal, rel=0.03)


def test_zv_undamped_is_two_half_impulses_half_a_period_apart():
    a, t = get_shaper("zv", 40.0, 0.0)
    np.testing.assert_allclose(a, [0.5, 0.5], atol=1e-15)
    np.testing.assert_allclose(t, [0.0, 1.0 / 80.0], atol=1e-15)
    a, t = get_shaper("zvd", 40.0, 0.0)
    np.testing.assert_allclose(a, [0.25, 0.5, 0.25], atol=1e-15)


def test_centred_times_have_zero_weighted_mean():
    for name in SHAPER_NAMES:
        a, t = get_shaper(name, 47.0, 0.07)
        tau = centred_times_s(a, t)
        assert abs(np.dot(a, tau)) < 1e-16
        np.testing.assert_allclose(np.diff(tau), np.diff(t), atol=1e-15)


@pytest.mark.parametrize(
    "args",
    [("nope", 50.0, 0.1), ("zv", 0.0, 0.1), ("zv", -3.0, 0.1), ("zv", math.nan, 0.1), ("ei", 50.0, 0.45), ("3hump_ei", 50.0, 0.25), ("zv", 50.0, -0.1)],
)
def test_invalid_shaper_arguments_raise(args):
    with pytest.raises(CompensationError):
        get_shaper(*args)


def test_names_are_case_insensitive():
    np.testing.assert_array_equal(get_shaper("2HUMP_EI", 50.0)[1], get_shaper("2hump_ei", 50.0)[1])


# -- residual vibration on a second-order plant ----------------------------------------------


@pytest.mark.parametrize("name", ["zv", "mzv", "zvd"])
@pytest.mark.parametrize("freq_hz,damping", [(52.8, 0.1), (78.9, 0.1), (35.0, 0.02), (120.0, 0.3)])
def test_zero_vibration_shapers_cancel_at_design(name, freq_hz, damping):
    a, t = get_shaper(name, freq_hz, damping)
    assert _simulated_vibration_ratio(a, t, freq_hz, damping) < 1e-7


@pytest.mark.parametrize("name", ["ei", "2hump_ei", "3hump_ei"])
@pytest.mark.parametrize("freq_hz,damping", [(52.8, 0.1), (78.9, 0.05), (40.0, 0.0), (60.0, 0.15)])
def test_ei_shapers_within_tolerance_at_design(name, freq_hz, damping):
    """EI family: at most v_tol = 5 % at the design mode (the published curve fits reach 5.1 %)."""
    a, t = get_shaper(name, freq_hz, damping)
    v = _simulated_vibration_ratio(a, t, freq_hz, damping)
    assert v <= EI_VIBRATION_TOLERANCE * 1.03
    unshaped = _simulated_vibration_ratio(np.array([1.0]), np.array([0.0]), freq_hz, damping)
    assert unshaped == pytest.approx(1.0, abs=1e-9)


def test_ei_is_designed_to_the_tolerance_not_to_zero():
    """EI puts exactly ~v_tol at the design frequency and zeros either side (its insensitivity)."""
    a, t = get_shaper("ei", 50.0, 0.1)
    assert 0.045 < residual_vibration(a, t, 50.0, 0.1) < 0.052
    v = residual_vibration(a, t, np.linspace(40.0, 60.0, 801), 0.1)
    assert v.max() < 0.055 and v.min() < 0.002


def test_closed_form_residual_matches_simulated_plant_off_design():
    rng = np.random.default_rng(3)
    for name in SHAPER_NAMES:
        a, t = get_shaper(name, 50.0, 0.1)
        for _ in range(3):
            f = rng.uniform(25.0, 110.0)
            z = rng.uniform(0.0, 0.2)
            simulated = _simulated_vibration_ratio(a, t, 50.0, z, plant_freq_hz=f)
            assert float(residual_vibration(a, t, f, z)) == pytest.approx(simulated, rel=1e-6, abs=1e-9)


def test_robustness_grows_along_the_shaper_list():
    widths = []
    for name in SHAPER_NAMES:
        a, t = get_shaper(name, 50.0, 0.1)
        lo, hi = tolerance_band_hz(a, t, 50.0, 0.1)
        assert lo < 50.0 < hi
        widths.append(hi - lo)
    assert widths == sorted(widths) and len(set(widths)) == len(widths)


# -- smoothing and recommended acceleration --------------------------------------------------


def test_smoothing_zv_undamped_analytic():
    # tau = +-1/(4f); 180-degree offset accel/2 * tau^2; the 90-degree one is smaller here.
    f = 50.0
    a, t = get_shaper("zv", f, 0.0)
    tau = 1.0 / (4.0 * f)
    off_180 = 2500.0 * tau**2
    off_90 = math.sqrt(2.0) * 0.5 * (5.0 + 2500.0 * tau) * tau
    assert shaper_smoothing_mm(a, t) == pytest.approx(max(off_90, off_180), rel=1e-14)
    assert shaper_smoothing_mm(a, t) == pytest.approx(0.0625, rel=1e-14)


@pytest.mark.parametrize("name", SHAPER_NAMES)
def test_smoothing_matches_published_values(name):
    """50 Hz, damping 0.1, 5000 mm/s^2, scv 5 mm/s: within the published 3-digit rounding (+0.1 um).

    MZV comes out 0.08147 (Klipper itself prints 0.081 for it); the others round to the figure.
    """
    a, t = get_shaper(name, 50.0, 0.1)
    s = shaper_smoothing_mm(a, t, 5000.0, 5.0)
    assert abs(s - PUBLISHED_SMOOTHING_50HZ[name]) <= 0.0006


def test_published_smoothing_table_is_for_damping_0p1():
    """Of the dampings 0..0.2 only those near 0.1 reproduce the whole published table."""
    fits = []
    for z in np.round(np.arange(0.0, 0.2001, 0.01), 3):
        ok = all(
            abs(shaper_smoothing_mm(*get_shaper(n, 50.0, z)) - PUBLISHED_SMOOTHING_50HZ[n]) <= 0.0006
            for n in SHAPER_NAMES
        )
        if ok:
            fits.append(float(z))
    assert fits and min(fits) >= 0.09 and max(fits) <= 0.11 and 0.1 in fits


def _bisect_max_accel(a, t, scv):
    """Klipper's find_shaper_max_accel: bisect smoothing(accel) <= 0.12."""
    ok = lambda acc: shaper_smoothing_mm(a, t, acc, scv) <= TARGET_SMOOTHING_MM  # noqa: E731
    if not ok(1e-9):
        return 0.0
    left = right = 1.0
    while not ok(left):
        right = left
        left *= 0.5
    if right == left:
        while ok(right):
            right *= 2.0
    while right - left > 1e-8:
        mid = 0.5 * (left + right)
        if ok(mid):
            left = mid
        else:
            right = mid
    return left


def test_max_accel_closed_form_matches_bisection():
    rng = np.random.default_rng(12)
    for name in SHAPER_NAMES:
        for _ in range(4):
            a, t = get_shaper(name, rng.uniform(20.0, 140.0), rng.uniform(0.0, MAX_DAMPING[name]))
            scv = rng.uniform(0.0, 10.0)
            closed = max_accel_mm_s2(a, t, scv)
            assert closed == pytest.approx(_bisect_max_accel(a, t, scv), rel=1e-9, abs=1e-6)
            assert shaper_smoothing_mm(a, t, closed, scv) == pytest.approx(TARGET_SMOOTHING_MM, rel=1e-12)


def test_max_accel_zero_when_corner_term_alone_too_large():
    a, t = get_shaper("3hump_ei", 5.0, 0.1)
    assert max_accel_mm_s2(a, t, 20.0) == 0.0


@pytest.mark.parametrize("name", SHAPER_NAMES)
def test_klipper_min_freq_projects_max_accel_near_1500(name):
    """Klipper chose each shaper's min_freq so that the projected max_accel is ~1500 mm/s^2."""
    a, t = get_shaper(name, MIN_FREQ_HZ[name], 0.1)
    assert max_accel_mm_s2(a, t, 5.0) == pytest.approx(1500.0, rel=0.1)


def test_smoothing_scales_with_inverse_square_frequency_at_zero_scv():
    for name in SHAPER_NAMES:
        s1 = shaper_smoothing_mm(*get_shaper(name, 40.0, 0.1), 5000.0, 0.0)
        s2 = shaper_smoothing_mm(*get_shaper(name, 80.0, 0.1), 5000.0, 0.0)
        assert s1 / s2 == pytest.approx(4.0, rel=1e-12)


def test_shaper_figures_rows():
    rows = shaper_figures(50.0, 0.1)
    assert [r["shaper"] for r in rows] == list(SHAPER_NAMES)
    for r in rows:
        a, t = get_shaper(r["shaper"], 50.0, 0.1)
        assert r["smoothing_mm"] == shaper_smoothing_mm(a, t)
        assert r["impulses"] == a.size
        assert r["band_lo_hz"] < 50.0 < r["band_hi_hz"]
