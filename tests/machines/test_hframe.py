"""H-frame: kinematics (Eq. 2.1-2.4) and the racking model of REFERENCE §1.1."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from gcode_fbs.dynamics.hframe import racking_continuous
from gcode_fbs.dynamics.simulate import racking_dy_mm, simulate_plant
from gcode_fbs.machines import HFrameKinematics, Kinematics
from gcode_fbs.profiles import load_profile

from conftest import central_jacobian

R_MM = 5.15


# ---- an independent jerk-limited trajectory (not the planner) and contour error ----

def scurve(distance_mm: float, v: float, a: float, j: float) -> tuple[list[float], list[float]]:
    """Durations and jerks of the 7 constant-jerk pieces of a rest-to-rest move."""

    def parts(vv: float) -> tuple[float, float, float]:
        tj = min(a / j, math.sqrt(vv / j))
        ta = max(vv / (j * tj) - tj, 0.0)
        return tj, ta, vv * (2 * tj + ta)

    tj, ta, d_acc = parts(v)
    if d_acc > distance_mm:  # the cruise speed is not reached: bisect on it
        lo, hi = 0.0, v
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if parts(mid)[2] > distance_mm else (mid, hi)
        v = lo
        tj, ta, d_acc = parts(v)
    tv = (distance_mm - d_acc) / v if v > 0 else 0.0
    return [tj, ta, tj, tv, tj, ta, tj], [j, 0.0, -j, 0.0, -j, 0.0, j]


def exact_stop_path(corners, v, a, j, dt_s, pre_s=0.05, post_s=0.3):
    """Sample a polyline moved with an exact stop at each corner; returns (t, (N, 2))."""
    corners = np.asarray(corners, float)
    moves = []
    t0 = pre_s
    for p, q in zip(corners[:-1], corners[1:]):
        d = float(np.linalg.norm(q - p))
        durs, jerks = scurve(d, v, a, j)
        moves.append((t0, p, (q - p) / d, durs, jerks))
        t0 += sum(durs)
    t = np.arange(int(math.ceil((t0 + post_s) / dt_s)) + 1) * dt_s
    out = np.tile(corners[0], (t.size, 1))
    for ts, p, u, durs, jerks in moves:
        s = vel = acc = 0.0
        tb = ts
        for d, jj in zip(durs, jerks):
            m = (t >= tb) & (t < tb + d)
            tau = t[m] - tb
            out[m] = p + np.outer(s + vel * tau + acc * tau**2 / 2 + jj * tau**3 / 6, u)
            s, vel, acc = s + vel * d + acc * d * d / 2 + jj * d**3 / 6, vel + acc * d + jj * d * d / 2, acc + jj * d
            tb += d
        out[t >= tb] = p + s * u
    return t, out


def contour_error_mm(points, corners) -> np.ndarray:
    """Distance of each point to the polyline through ``corners``."""
    pts = np.asarray(points, float)
    c = np.asarray(corners, float)
    best = np.full(len(pts), np.inf)
    for p, q in zip(c[:-1], c[1:]):
        pq = q - p
        s = np.clip(((pts - p) @ pq) / (pq @ pq), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(pts - (p + s[:, None] * pq), axis=1))
    return best


@pytest.fixture(scope="module")
def profile():
    return load_profile("hframe_ender5")


@pytest.fixture(scope="module")
def kin() -> HFrameKinematics:
    return HFrameKinematics(pulley_radius_mm=R_MM, travel_min_mm=(0, 0, 0), travel_max_mm=(280, 295, 300))


def test_protocol(kin):
    assert isinstance(kin, Kinematics)
    assert kin.joint_names == ("phi1", "phi2", "z")
    assert kin.steps_per_unit == (500.0, 500.0, 400.0)


def test_signs_follow_eq_2_1_to_2_3(kin):
    # Eq. 2.1: positive phi1 alone moves the nozzle at 45 deg towards -x and -y
    p = kin.from_joints(np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(p, [-R_MM / 2, -R_MM / 2, 0.0], atol=1e-15)
    # Eq. 2.2: positive phi2 alone moves towards -x and +y
    p = kin.from_joints(np.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(p, [-R_MM / 2, R_MM / 2, 0.0], atol=1e-15)
    # Eq. 2.3 at a point: phi1 = (-x - y)/r, phi2 = (-x + y)/r
    np.testing.assert_allclose(kin.to_joints(np.array([10.0, 4.0, 7.0])), [-14 / R_MM, -6 / R_MM, 7.0], atol=1e-15)
    np.testing.assert_allclose(kin.to_joints(np.zeros(3)), 0.0)


def test_fk_ik_round_trip_over_workspace(kin):
    rng = np.random.default_rng(1)
    p = rng.uniform([0, 0, 0], [280, 295, 300], size=(2000, 3))
    np.testing.assert_allclose(kin.from_joints(kin.to_joints(p)), p, atol=1e-9, rtol=0)
    q = kin.to_joints(p)
    np.testing.assert_allclose(kin.to_joints(kin.from_joints(q)), q, atol=1e-12, rtol=0)


def test_jacobian_matches_finite_differences(kin):
    rng = np.random.default_rng(2)
    p = rng.uniform([0, 0, 0], [280, 295, 300], size=(50, 3))
    jac = kin.jacobian(p)
    np.testing.assert_allclose(jac, central_jacobian(kin.to_joints, p, 1e-5), atol=1e-8)
    # and it inverts the forward map's Jacobian (Eq. 2.4)
    fk = np.array([[-R_MM / 2, -R_MM / 2, 0], [-R_MM / 2, R_MM / 2, 0], [0, 0, 1]])
    np.testing.assert_allclose(jac[0] @ fk, np.eye(3), atol=1e-14)


def test_steps_resolution_matches_thesis(profile):
    # 2 mrad per step through r = 5.15 mm: 10.3 um per step along a belt
    k = profile.kinematics
    assert k.pulley_radius_mm / k.steps_per_rad * 1000 == pytest.approx(10.3)
    assert 2e-3 * k.pulley_radius_mm * 1000 == pytest.approx(10.3)  # r * dphi
    assert (1 / k.steps_per_rad) == pytest.approx(2e-3)


def test_shipped_model_is_reference_1_1(profile):
    d = profile.dynamics
    (fx, zx), = d.gxx.modal_summary()
    (fy, zy), = d.gyy.modal_summary()
    assert (fx, zx) == pytest.approx((52.8, 0.10), rel=1e-9)
    assert (fy, zy) == pytest.approx((78.9, 0.10), rel=1e-9)
    modes = d.gxtheta.modal_summary()
    assert len(modes) == 2
    assert modes[0] == pytest.approx((52.8, 0.10), rel=1e-9)
    assert modes[1] == pytest.approx((113.8, 0.25), rel=1e-9)
    assert d.pivot_x_mm == 140.0
    assert profile.travel_min_mm == (0.0, 0.0, 0.0)
    assert profile.travel_max_mm[:2] == (280.0, 295.0)
    assert (profile.limits.velocity_mm_s, profile.limits.accel_mm_s2, profile.limits.jerk_mm_s3) == (150.0, 1e4, 5e7)
    assert profile.junction == "exact-stop"
    f = profile.fbs  # settings chosen by the FBS work (not the thesis's L = 20, L_C = 220): all given
    assert f.degree == 5
    assert None not in (f.knot_spacing, f.window_points, f.coefficients, f.update)


def test_gxtheta_is_one_zoh_transfer_function(profile):
    wx, wth = 2 * math.pi * 52.8, 2 * math.pi * 113.8
    c_th = 4.5e-7
    num = c_th * wth**2 * np.polymul([1, 0, 0], [wx**2])
    den = np.polymul([1, 2 * 0.25 * wth, wth**2], [1, 2 * 0.1 * wx, wx**2])
    b, a, _ = signal.cont2discrete((num, den), 0.001, method="zoh")
    b = np.ravel(b)
    b = np.concatenate([np.zeros(a.size - b.size), b]) / a[0]
    g = profile.dynamics.gxtheta
    np.testing.assert_allclose(g.a, a / a[0], atol=1e-12)
    np.testing.assert_allclose(g.b, b, rtol=1e-9, atol=1e-20)
    n2, d2 = racking_continuous(113.8, 0.25, c_th, [wx**2], [1, 2 * 0.1 * wx, wx**2])
    np.testing.assert_allclose(n2, num, rtol=1e-12)
    np.testing.assert_allclose(d2, den, rtol=1e-12)
    # theta per unit gantry acceleration at low frequency is c_th: |G(jw)| ~ c_th w^2
    f = 1.0
    assert abs(g.continuous_freqresp(f)) == pytest.approx(c_th * (2 * math.pi * f) ** 2, rel=1e-3)
    assert g.dc_gain() == 0.0 or abs(g.dc_gain()) < 1e-16  # exact zero at z = 1
    assert np.polyval(g.b, 1.0) == pytest.approx(0.0, abs=1e-17)


def test_racking_term_vanishes_at_pivot_and_is_linear_in_lever_arm(profile):
    d = profile.dynamics
    t = np.arange(400) * 0.001
    bump = 2.0 * (1 - np.cos(2 * np.pi * np.clip(t / 0.1, 0, 1)))  # a smooth x excursion of 4 mm
    results = {}
    for offset in (0.0, 10.0, 20.0, -30.0, 60.0):
        x_d = d.pivot_x_mm + offset + bump
        cmd = np.column_stack([x_d, np.full_like(x_d, 150.0), np.zeros_like(x_d)])
        y = simulate_plant(profile, cmd)[:, 1]
        results[offset] = y - 150.0  # Gyy of a constant is the constant: what is left is racking
    theta = d.gxtheta.simulate_from_rest(d.pivot_x_mm + bump)
    np.testing.assert_allclose(results[0.0], bump * theta, atol=1e-12)  # only the excursion's own arm
    lin = results[20.0] - results[10.0]
    np.testing.assert_allclose(results[10.0] - results[0.0], lin, atol=1e-12)
    np.testing.assert_allclose(results[-30.0] - results[0.0], -3 * lin, atol=1e-12)
    np.testing.assert_allclose(results[60.0] - results[0.0], 6 * lin, atol=1e-12)
    assert np.max(np.abs(lin)) > 1e-3  # 10 mm of arm gives a visible error
    # exactly at the pivot, a command that stays at the pivot racks nothing
    x_d = np.full(200, d.pivot_x_mm)
    np.testing.assert_array_equal(racking_dy_mm(d, x_d), 0.0)


def test_racking_alone_on_the_high_speed_rectangle(profile):
    """Perfect x/y compensation ignoring racking: REFERENCE §1.1 says ~520 um max contour error."""
    corners = [(80, 140), (200, 140), (200, 160), (80, 160), (80, 140)]  # CCW from a corner
    _, xy = exact_stop_path(corners, 150.0, 1e4, 5e7, 0.001)
    dy = racking_dy_mm(profile.dynamics, xy[:, 0])
    actual = xy.copy()
    actual[:, 1] += dy
    err_um = contour_error_mm(actual, corners) * 1000
    assert 490 < err_um.max() < 550  # measured 523 um; the thesis reports 516 um (Table 2.4)
