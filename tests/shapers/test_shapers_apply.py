"""Applying shapers to sampled trajectories: time-centring, interpolation, streaming, ends."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal as sig

from gcode_fbs.errors import CompensationError
from gcode_fbs.shapers.apply import apply_kernel, kernel_extent, shape_trajectory, shaper_kernel
from gcode_fbs.shapers.compensators import ShaperCompensator
from gcode_fbs.shapers.defs import MAX_DAMPING, SHAPER_NAMES, centred_times_s, get_shaper

DT = 0.001


def _random_shaper(rng):
    name = SHAPER_NAMES[rng.integers(len(SHAPER_NAMES))]
    return name, get_shaper(name, rng.uniform(20.0, 140.0), rng.uniform(0.0, MAX_DAMPING[name]))


def _move(n_rest_before: int, length_mm: float, v_mm_s: float, n_rest_after: int, dt: float = DT) -> np.ndarray:
    """Rest, a constant-velocity move (velocity steps at both ends), rest: samples of x."""
    n_move = int(round(length_mm / v_mm_s / dt))
    ramp = np.linspace(0.0, length_mm, n_move + 1)
    return np.concatenate([np.zeros(n_rest_before), ramp, np.full(n_rest_after, length_mm)])


def test_kernel_equals_direct_interpolated_convolution():
    """y(t_k) = sum_i A_i x(t_k - tau_i) on the piecewise-linear trajectory, ends held (np.interp)."""
    rng = np.random.default_rng(1)
    for _ in range(30):
        name, (a, t) = _random_shaper(rng)
        dt = rng.choice([0.001, 0.0005, 0.00125])
        n = int(rng.integers(20, 400))
        x = np.cumsum(rng.normal(size=n))
        tk = np.arange(n) * dt
        tau = centred_times_s(a, t)
        direct = sum(ai * np.interp(tk - ti, tk, x) for ai, ti in zip(a, tau))
        offsets, weights = shaper_kernel(a, t, dt)
        np.testing.assert_allclose(apply_kernel(x, offsets, weights), direct, atol=1e-11, err_msg=name)
        assert weights.sum() == pytest.approx(1.0, abs=1e-14)
        assert np.all(np.diff(offsets) > 0)


def test_kernel_lookahead_is_the_centring_shift():
    for name in SHAPER_NAMES:
        a, t = get_shaper(name, 52.8, 0.1)
        offsets, _ = shaper_kernel(a, t, DT)
        back, ahead = kernel_extent(offsets)
        tau = centred_times_s(a, t)
        assert ahead == math.ceil(-tau[0] / DT - 1e-9)
        assert back == math.ceil(tau[-1] / DT - 1e-9)
        causal, _ = shaper_kernel(a, t, DT, centred=False)
        assert kernel_extent(causal)[1] == 0


@pytest.mark.parametrize("name", SHAPER_NAMES)
def test_constant_velocity_ramp_passes_unchanged(name):
    """Time-centred: zero delay, so a ramp is unchanged wherever the kernel sees only the ramp."""
    a, t = get_shaper(name, 41.0, 0.08)
    x = 3.0 + 0.15 * np.arange(600)  # 150 mm/s at 1 kHz
    offsets, w = shaper_kernel(a, t, DT)
    back, ahead = kernel_extent(offsets)
    y = apply_kernel(x, offsets, w)
    np.testing.assert_allclose(y[back : x.size - ahead], x[back : x.size - ahead], atol=1e-11)
    # an uncentred (causal) shaper delays the ramp by the weighted mean impulse time
    yc = apply_kernel(x, *shaper_kernel(a, t, DT, centred=False))
    delay_s = float(np.dot(a, t))
    np.testing.assert_allclose(yc[back + ahead + 5 :], x[back + ahead + 5 :] - 150.0 * delay_s, atol=1e-9)


def test_zero_group_delay_of_a_rest_to_rest_move():
    rng = np.random.default_rng(4)
    for _ in range(10):
        _, (a, t) = _random_shaper(rng)
        x = _move(80, rng.uniform(5.0, 40.0), rng.uniform(50.0, 200.0), 120)
        y = shape_trajectory(np.column_stack([x, x, x]), {0: (a, t)}, DT)[:, 0]
        vx, vy = np.diff(x), np.diff(y)
        k = np.arange(vx.size)
        assert vy.sum() == pytest.approx(vx.sum(), abs=1e-10)
        assert np.dot(k, vy) / vy.sum() == pytest.approx(np.dot(k, vx) / vx.sum(), abs=1e-8)


def test_rest_positions_are_passed_exactly():
    rng = np.random.default_rng(5)
    for _ in range(10):
        _, (a, t) = _random_shaper(rng)
        comp = ShaperCompensator({0: (a, t), 1: (a, t)}, DT)
        settle = comp.settle_samples + comp.lookahead_samples
        lead = comp.lead_samples
        x = np.concatenate([_move(lead, 12.0, 120.0, settle + 7), 12.0 + _move(0, -20.0, -100.0, comp.settle_samples)])
        xyz = np.column_stack([x, -x, np.zeros_like(x)])
        out = np.concatenate([comp.push(xyz), comp.finish()])
        assert out.shape == xyz.shape
        assert np.array_equal(out[-1], xyz[-1]) or np.abs(out[-1] - xyz[-1]).max() < 1e-12  # final position
        assert np.abs(out[0] - xyz[0]).max() < 1e-12  # start at rest
        # the dwell at 12 mm between the moves: passes through the rest position
        i = lead + 100 + comp.settle_samples + 2
        assert abs(out[i, 0] - 12.0) < 1e-12 and abs(out[i, 1] + 12.0) < 1e-12


def test_ends_need_the_lead_and_settle_time():
    """Without rest before/after the motion the shaped command starts early / arrives late (so planners pad)."""
    a, t = get_shaper("ei", 50.0, 0.1)
    comp = ShaperCompensator({0: (a, t)}, DT)
    assert comp.lead_samples == comp.lookahead_samples > 0 and comp.settle_samples > 0
    x = _move(2, 10.0, 100.0, 0)
    out = np.concatenate([comp.push(np.column_stack([x, x, x])), comp.finish()])
    assert abs(out[-1, 0] - x[-1]) > 1e-3
    assert abs(out[0, 0] - x[0]) > 1e-3


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_streaming_is_independent_of_chunking(seed):
    rng = np.random.default_rng(seed)
    shapers = {0: _random_shaper(rng)[1], 1: _random_shaper(rng)[1]}
    n = 1500
    xyz = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    whole = shape_trajectory(xyz, shapers, DT)
    comp = ShaperCompensator(shapers, DT)
    pieces, i = [], 0
    while i < n:
        k = int(rng.choice([0, 1, 2, 3, 7, 40, 200]))
        pieces.append(comp.push(xyz[i : i + k]))
        i += k
    pieces.append(comp.finish())
    out = np.concatenate(pieces)
    assert out.shape == (n, 3)
    np.testing.assert_allclose(out, whole, atol=1e-11)
    np.testing.assert_array_equal(out[:, 2], xyz[:, 2])  # z is not shaped


def test_streaming_releases_all_but_the_lookahead():
    a, t = get_shaper("2hump_ei", 40.0, 0.1)
    comp = ShaperCompensator({0: (a, t)}, DT)
    got = comp.push(np.zeros((500, 3)))
    assert got.shape[0] == 500 - comp.lookahead_samples
    assert comp.push(np.zeros((0, 3))).shape == (0, 3)
    assert comp.finish().shape[0] == comp.lookahead_samples
    assert comp.finish().shape == (0, 3)
    with pytest.raises(CompensationError):
        comp.push(np.zeros((1, 3)))


def test_short_input_and_empty_run():
    a, t = get_shaper("3hump_ei", 30.0, 0.1)
    comp = ShaperCompensator({0: (a, t)}, DT)
    assert comp.push(np.array([[1.0, 2.0, 3.0]])).shape == (0, 3)
    np.testing.assert_allclose(comp.finish(), [[1.0, 2.0, 3.0]])
    empty = ShaperCompensator({0: (a, t)}, DT)
    assert empty.finish().shape == (0, 3)
    with pytest.raises(CompensationError):
        ShaperCompensator({0: (a, t)}, DT).push(np.zeros((4, 2)))


# -- at 1 kHz through an independent plant: interpolating beats whole-sample shaping -------


def _residual(u: np.ndarray, freq_hz: float, damping: float, settle_from: int) -> float:
    w = 2.0 * math.pi * freq_hz
    t = np.arange(u.size) * DT
    _, y, _ = sig.lsim(sig.lti([w * w], [1.0, 2.0 * damping * w, w * w]), u, t)  # exact for piecewise-linear u
    return float(np.max(np.abs(y[settle_from:] - u[-1])))


def _whole_sample_shaped(x: np.ndarray, a, t) -> np.ndarray:
    """The shaper with each impulse rounded to a whole sample (what interpolation avoids)."""
    d = np.round(-centred_times_s(a, t) / DT).astype(int)
    lo, hi = max(0, -d.min()), max(0, d.max())
    xp = np.pad(x, (lo, hi), mode="edge")
    return sum(ai * xp[lo + di : lo + di + x.size] for ai, di in zip(a, d))


@pytest.mark.parametrize("freq_hz", [52.8, 78.9])
def test_sampled_shaping_cancels_on_a_plant_with_interpolation(freq_hz):
    z = 0.1
    x = _move(50, 20.0, 100.0, 350)
    unshaped = _residual(x, freq_hz, z, 350)
    for name in SHAPER_NAMES:
        a, t = get_shaper(name, freq_hz, z)
        y = shape_trajectory(np.column_stack([x, x, x]), {0: (a, t)}, DT)[:, 0]
        ratio = _residual(y, freq_hz, z, 350) / unshaped
        # expected: |sum_i A_i exp(-p tau_i)| at the plant pole p (centred impulses)
        w = 2.0 * math.pi * freq_hz
        p = complex(-z * w, w * math.sqrt(1 - z * z))
        expected = abs(np.sum(a * np.exp(-p * centred_times_s(a, t))))
        assert ratio == pytest.approx(expected, abs=0.02), name
        if name in ("zv", "mzv", "zvd", "2hump_ei"):
            assert ratio < 0.02, name
    a, t = get_shaper("zv", freq_hz, z)
    interp = _residual(shape_trajectory(np.column_stack([x, x, x]), {0: (a, t)}, DT)[:, 0], freq_hz, z, 350)
    rounded = _residual(_whole_sample_shaped(x, a, t), freq_hz, z, 350)
    assert rounded > 5.0 * interp


@pytest.mark.parametrize("name", SHAPER_NAMES)
def test_reversal_deficit_equals_the_180_degree_smoothing(name):
    """At the apex of a constant-acceleration reversal the shaped command falls short by
    exactly Klipper's 180-degree offset, sum_i A_i accel/2 tau_i^2 (up to the 1 kHz
    linear interpolation of the parabola, accel/8 dt^2 at most)."""
    accel = 5000.0
    a, t = get_shaper(name, 50.0, 0.1)
    k = np.arange(-200, 201)
    x = 10.0 - 0.5 * accel * (k * DT) ** 2
    y = shape_trajectory(np.column_stack([x, x, x]), {0: (a, t)}, DT)[:, 0]
    tau = centred_times_s(a, t)
    offset_180 = float(np.sum(a * 0.5 * accel * tau**2))
    assert 10.0 - y[200] == pytest.approx(offset_180, abs=accel / 8.0 * DT**2 + 1e-12)


def test_streaming_memory_stays_bounded():
    a, t = get_shaper("3hump_ei", 30.0, 0.1)
    comp = ShaperCompensator({0: (a, t), 1: (a, t)}, DT)
    rng = np.random.default_rng(8)
    for _ in range(200):
        comp.push(rng.normal(size=(int(rng.integers(1, 300)), 3)))
        assert comp._buf.shape[0] <= comp.lookback_samples + comp.lookahead_samples + 300
