"""Jerk-limited profile math: closed forms against integration and analytic cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gcode_fbs.planning.scurve import (
    peak_speed_mm_s,
    phase_states,
    ramp_distance_mm,
    reachable_speed_array,
    reachable_speed_mm_s,
    segment_phases,
)

RNG_SEED = 20261213


def _integrate_phases(durations, jerks, v0):
    """Independent reference: integrate s''' = j piecewise with scipy."""
    state = np.array([0.0, v0, 0.0])
    for T, j in zip(durations, jerks):
        if T <= 0:
            continue
        sol = solve_ivp(lambda t, y, j=j: [y[1], y[2], j], (0, T), state, rtol=1e-12, atol=1e-12)
        state = sol.y[:, -1]
    return state


@pytest.mark.parametrize("dv,a,j", [(5.0, 1000.0, 5e7), (100.0, 1000.0, 5e7), (100.0, 1e4, 1e6), (0.5, 3000, 1e6)])
def test_ramp_distance_matches_integration(dv, a, j):
    T, vp = segment_phases([1e6], [10.0], [10.0], [10.0 + dv], a, j)
    T = T[0]
    assert vp[0] == pytest.approx(10.0 + dv)
    s, v, acc = _integrate_phases(T[:3], [j, 0, -j], 10.0)
    assert s == pytest.approx(ramp_distance_mm(10.0, 10.0 + dv, a, j), rel=1e-9)
    assert v == pytest.approx(10.0 + dv, rel=1e-9)
    assert abs(acc) < 1e-6 * a


def test_reachable_speed_inverts_ramp_distance():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(2000):
        v0 = rng.choice([0.0, rng.uniform(0, 300)])
        d = 10 ** rng.uniform(-4, 2.5)
        a = 10 ** rng.uniform(2, 4.5)
        j = 10 ** rng.uniform(5, 8)
        v = reachable_speed_mm_s(v0, d, a, j)
        assert v >= v0
        # abs 1 nm: v - v0 loses digits when v0 >> dv, in this check, not in the function
        assert ramp_distance_mm(v0, v, a, j) == pytest.approx(d, rel=1e-9, abs=1e-9)
        assert reachable_speed_array(np.array([v0]), np.array([d]), a, j)[0] == pytest.approx(v, rel=1e-12)


def test_short_move_peak_speed_analytic_triangular():
    # Rest to rest, acceleration limit not reached: 2 vp sqrt(vp/J) = L.
    L, a, j = 0.5, 1e4, 1e6
    vp = peak_speed_mm_s(L, 0.0, 0.0, 1e3, a, j)[0]
    expected = (L * L * j / 4) ** (1 / 3)
    assert j * np.sqrt(expected / j) < a  # the regime really is triangular
    assert vp == pytest.approx(expected, rel=1e-12)


def test_short_move_peak_speed_analytic_trapezoidal():
    # Rest to rest, acceleration limit reached: vp^2/A + vp A/J = L.
    L, a, j = 10.0, 1000.0, 5e7
    vp = peak_speed_mm_s(L, 0.0, 0.0, 1e3, a, j)[0]
    c = a * a / j
    expected = 0.5 * (-c + np.sqrt(c * c + 4 * a * L))
    assert expected > c
    assert vp == pytest.approx(expected, rel=1e-12)


def test_segment_phases_cover_length_and_end_at_exit_speed():
    rng = np.random.default_rng(RNG_SEED + 1)
    n = 500
    a = 10 ** rng.uniform(2, 4, n)
    j = 10 ** rng.uniform(5, 8, n)
    L = 10 ** rng.uniform(-3, 2, n)
    v0 = rng.uniform(0, 100, n)
    v1 = np.array([min(rng.uniform(0, 100), reachable_speed_mm_s(x, ln, aa, jj)) for x, ln, aa, jj in zip(v0, L, a, j)])
    v0 = np.array([min(x, reachable_speed_mm_s(y, ln, aa, jj)) for x, y, ln, aa, jj in zip(v0, v1, L, a, j)])
    vcap = np.maximum(np.maximum(v0, v1), rng.uniform(0, 200, n))
    T, vp = segment_phases(L, v0, v1, vcap, a, j)
    s, v, acc, jk = phase_states(v0, vp, v1, T, a, j, L)
    assert np.all(T >= 0)
    assert np.all(vp <= vcap * (1 + 1e-12))
    # End state of the last phase.
    t = T[:, 6]
    s_end = s[:, 6] + v[:, 6] * t + acc[:, 6] * t**2 / 2 + jk[:, 6] * t**3 / 6
    v_end = v[:, 6] + acc[:, 6] * t + jk[:, 6] * t**2 / 2
    a_end = acc[:, 6] + jk[:, 6] * t
    np.testing.assert_allclose(s_end, L, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(v_end, v1, rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(a_end, 0.0, atol=1e-6 * a.max())
    # Continuity between phases.
    for k in range(6):
        t = T[:, k]
        s_k = s[:, k] + v[:, k] * t + acc[:, k] * t**2 / 2 + jk[:, k] * t**3 / 6
        v_k = v[:, k] + acc[:, k] * t + jk[:, k] * t**2 / 2
        np.testing.assert_allclose(s_k, s[:, k + 1], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(v_k, v[:, k + 1], rtol=1e-9, atol=1e-7)
    assert np.all(np.abs(acc) <= a[:, None] * (1 + 1e-9))
