"""The plant simulator against direct scipy.signal.lfilter computations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from gcode_fbs.dynamics import CartesianDynamics, DiscreteLTI, HFrameDynamics, simulate_plant
from gcode_fbs.profiles import load_profile


def _random_command(seed: int, n: int = 3000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # smooth-ish random walk far from the origin, like a print
    steps = rng.normal(scale=0.05, size=(n, 3))
    return np.array([110.0, 120.0, 0.3]) + np.cumsum(steps, axis=0)


def _direct(b, a, u):
    """lfilter started from the steady state of u[0] (lfilter_zi)."""
    zi = signal.lfilter_zi(b, a) * u[0]
    return signal.lfilter(b, a, u, zi=zi)[0]


@pytest.mark.parametrize("seed", range(3))
def test_cartesian_profile_matches_lfilter(seed):
    p = load_profile("cartesian_generic")
    u = _random_command(seed)
    y = simulate_plant(p, u)
    for i, axis in enumerate("xy"):
        g = p.dynamics.axes[axis]
        np.testing.assert_allclose(y[:, i], _direct(g.b, g.a, u[:, i]), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(y[:, 2], u[:, 2])  # z not modelled


@pytest.mark.parametrize("seed", range(3))
def test_hframe_profile_matches_lfilter(seed):
    p = load_profile("hframe_ender5")
    d = p.dynamics
    u = _random_command(seed + 10)
    y = simulate_plant(p, u)
    x_ref = _direct(d.gxx.b, d.gxx.a, u[:, 0])
    theta = _direct(d.gxtheta.b, d.gxtheta.a, u[:, 0])
    y_ref = _direct(d.gyy.b, d.gyy.a, u[:, 1]) + (u[:, 0] - 140.0) * theta
    np.testing.assert_allclose(y[:, 0], x_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(y[:, 1], y_ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(y[:, 2], u[:, 2])


def test_at_rest_stays_at_rest():
    for name in ("cartesian_generic", "hframe_ender5"):
        p = load_profile(name)
        u = np.tile([37.0, 81.0, 2.0], (500, 1))
        np.testing.assert_allclose(simulate_plant(p, u), u, atol=1e-11)


def test_step_response_of_single_mode_is_analytic():
    # 2nd-order mode sampled exactly by ZOH: y(kT) equals the continuous step response
    f, z = 40.0, 0.1
    g = DiscreteLTI.from_modes([(f, z, 1.0)], 0.001)
    dyn = CartesianDynamics(axes={"x": g})
    u = np.zeros((300, 3))
    u[1:, 0] = 1.0  # step after the first (rest) sample
    y = simulate_plant(dyn, u)[:, 0]
    w = 2 * np.pi * f
    wd = w * np.sqrt(1 - z * z)
    t = (np.arange(300) - 1) * 0.001
    exact = np.where(t >= 0, 1 - np.exp(-z * w * t) * (np.cos(wd * t) + z / np.sqrt(1 - z * z) * np.sin(wd * t)), 0)
    # ZOH: the input steps at sample 1 and the output is sampled at the instants
    np.testing.assert_allclose(y, exact, atol=1e-12)


def test_dynamics_object_and_z_model():
    p = load_profile("hframe_ender5")
    gz = DiscreteLTI.from_modes([(30.0, 0.2, 1.0)], 0.001)
    d = HFrameDynamics(p.dynamics.gxx, p.dynamics.gyy, p.dynamics.gxtheta, p.dynamics.pivot_x_mm, gzz=gz)
    u = _random_command(5, 500)
    y = simulate_plant(d, u)
    np.testing.assert_allclose(y[:, 2], _direct(gz.b, gz.a, u[:, 2]), atol=1e-12)
    np.testing.assert_allclose(y[:, :2], simulate_plant(p, u)[:, :2], atol=0)


def test_bad_shape_rejected():
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        simulate_plant(load_profile("cartesian_generic"), np.zeros((10, 2)))


def test_delta_profile_dispatches_to_the_delta_simulator():
    from gcode_fbs.profiles import list_profiles

    if "delta_mp_pro" not in list_profiles():
        pytest.skip("no delta profile shipped yet")
    from gcode_fbs.dynamics.delta_simulate import simulate_delta

    p = load_profile("delta_mp_pro")
    t = np.arange(300) * 0.001
    cmd = np.column_stack([10 * np.sin(2 * np.pi * 5 * t), np.zeros_like(t), np.full_like(t, 30.0)])
    y = simulate_plant(p, cmd)
    ref = simulate_delta(p.dynamics, p.kinematics, cmd).xyz_mm
    np.testing.assert_array_equal(y, ref)
    assert 1e-3 < np.max(np.abs(y - cmd)) < 5.0  # it moved, and vibrates a little


@pytest.mark.parametrize("name", ["cartesian_generic", "hframe_ender5"])
def test_stream_in_chunks_equals_whole(name):
    from gcode_fbs.dynamics.simulate import PlantStream

    p = load_profile(name)
    u = _random_command(21, 2500)
    whole = simulate_plant(p, u)
    stream = PlantStream(p)
    cuts = [0, 1, 7, 7, 500, 1333, 2500]  # includes an empty chunk and a one-sample chunk
    parts = [stream.push(u[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]
    np.testing.assert_allclose(np.concatenate(parts), whole, rtol=0, atol=1e-12)
