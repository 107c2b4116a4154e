"""The point-by-point frozen-model delta simulator."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from gcode_fbs.dynamics.delta import DeltaModel
from gcode_fbs.dynamics.delta_simulate import simulate_delta
from gcode_fbs.errors import PlanningError

MODEL = DeltaModel()
KIN = MODEL.kinematics


def wiggle(n: int, centre, amp=(5.0, 4.0, 0.5), seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    freqs = rng.uniform(2.0, 40.0, 3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    out = np.asarray(centre, float) + np.asarray(amp) * np.sin(2 * np.pi * freqs * t[:, None] + ph)
    out[:30] = out[30]  # start at rest
    return out


def test_constant_configuration_equals_lti_simulation():
    x0 = np.array([20.0, -30.0, 30.0])
    cmd = wiggle(2500, x0)
    res = simulate_delta(MODEL, None, cmd, truncation_tol=1e-12, configuration_xyz_mm=np.repeat(x0[None], 2500, 0))
    d = MODEL.discrete(x0)
    u = KIN.to_joints(cmd)
    _, y, _ = signal.dlsim((d.A, d.B, d.C, d.D, d.dt_s), u - u[0])
    assert np.max(np.abs(res.joints_mm - (y + u[0]))) < 1e-9
    np.testing.assert_allclose(res.command_joints_mm, u)
    np.testing.assert_allclose(res.xyz_mm, KIN.from_joints(res.joints_mm), atol=1e-12)
    # Several modal blocks and a ragged last chunk give the same result.
    blocks = simulate_delta(MODEL, None, cmd, truncation_tol=1e-12, configuration_xyz_mm=np.repeat(x0[None], 2500, 0),
                            block=700, chunk=13)
    assert np.max(np.abs(blocks.joints_mm - res.joints_mm)) < 1e-11


def test_rest_stays_at_rest():
    cmd = np.repeat([[-80.0, 0.0, 30.0]], 200, axis=0)
    res = simulate_delta(MODEL, KIN, cmd)
    np.testing.assert_allclose(res.joints_mm, KIN.to_joints(cmd), rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.xyz_mm, cmd, rtol=0, atol=1e-9)


def test_varying_configuration_matches_brute_force_frozen_model():
    # Independent evaluation: the direct model's impulse response at each sample's position.
    n, taps = 80, 250
    cmd = np.linspace([-100.0, 40.0, 10.0], [60.0, -50.0, 20.0], n) + wiggle(n, [0, 0, 0], seed=3)
    cmd[:5] = cmd[5]
    res = simulate_delta(MODEL, KIN, cmd, n_taps=taps, exact_electrical=False, block=30)
    u = KIN.to_joints(cmd)
    pad = np.concatenate([np.repeat(u[:1], taps, axis=0), u])
    expect = np.empty_like(u)
    for k in range(n):
        h = MODEL.impulse(cmd[k], taps + 1)
        past = pad[taps + k - np.arange(1, taps + 1)]  # q_d[k - j], j = 1..taps
        expect[k] = u[k] + np.einsum("joi,ji->o", h[1:], past - u[k])
    assert np.max(np.abs(res.joints_mm - expect)) < 1e-10
    assert res.n_taps == taps


def test_exact_electrical_sum_equals_a_long_truncated_sum():
    cmd = np.linspace([-60.0, 80.0, 30.0], [70.0, -40.0, 30.0], 600) + wiggle(600, [0, 0, 0], seed=4)
    exact = simulate_delta(MODEL, KIN, cmd, truncation_tol=1e-12)
    literal = simulate_delta(MODEL, KIN, cmd, n_taps=4000, exact_electrical=False)
    assert exact.n_taps < 1500
    assert np.max(np.abs(exact.joints_mm - literal.joints_mm)) < 1e-10


def test_truncation_error_is_within_the_stated_bound():
    cmd = np.linspace([-90.0, -60.0, 30.0], [90.0, 60.0, 30.0], 1500)
    cmd = np.concatenate([np.repeat(cmd[:1], 20, 0), cmd, np.repeat(cmd[-1:], 300, 0)])
    fine = simulate_delta(MODEL, KIN, cmd, truncation_tol=1e-13)
    for tol in (1e-4, 1e-7):
        coarse = simulate_delta(MODEL, KIN, cmd, truncation_tol=tol)
        assert coarse.n_taps < fine.n_taps
        u = coarse.command_joints_mm
        reach = np.max(np.abs(u - u[0]))  # bound on |q_d[k-j] - q_d[k]| over any window
        err = np.max(np.abs(coarse.joints_mm - fine.joints_mm))
        assert err <= 2 * tol * reach
        assert err > 0


def test_dynamics_show_in_the_output():
    # A fast move leaves the carriages lagging and ringing, which the frozen model must show.
    t = np.arange(400) * 1e-3
    x = np.where(t < 0.1, 0.0, np.minimum((t - 0.1) * 150.0, 15.0))
    cmd = np.stack([x - 40.0, np.zeros_like(x), np.full_like(x, 30.0)], axis=1)
    res = simulate_delta(MODEL, KIN, cmd)
    err = res.xyz_mm - cmd
    assert 0.1 < np.max(np.abs(err)) < 5.0  # mm: a velocity step at infinite acceleration rings
    assert np.abs(err[-1]).max() < 0.05 * np.abs(err).max()  # settles


def test_unreachable_command_names_the_sample():
    cmd = np.repeat([[0.0, 0.0, 30.0]], 10, 0)
    cmd[7] = (0.0, 140.0, 30.0)
    with pytest.raises(PlanningError, match=r"command sample 7 at X0\.000 Y140\.000 Z30\.000 is outside"):
        simulate_delta(MODEL, KIN, cmd)
