"""The delta receptance-coupling model (Eq. 3.37-3.38) and its parameterised form (Sec. 4.2.2)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import signal

from gcode_fbs.dynamics.delta import (
    DeltaModel,
    DeltaParameters,
    check_stability,
    force_distribution,
    gqd_continuous,
    settling_samples,
    workspace_grid_xy,
)
from gcode_fbs.dynamics.delta_report import THESIS_POSITIONS_MM, baseline_error, mirror_mismatch
from gcode_fbs.errors import ProfileError
from gcode_fbs.machines.delta import DeltaKinematics
from gcode_fbs.profiles.delta import parse_dynamics

from conftest import assert_close

MODEL = DeltaModel()
CENTRE = np.array([0.0, 0.0, 30.0])
FREQ = np.arange(2.0, 125.25, 0.5)  # Table 3.2's grid: 247 points, 2..125 Hz


def random_positions(n: int, seed: int, kin: DeltaKinematics = MODEL.kinematics) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = kin.printable_radius_mm * np.sqrt(rng.random(n))
    t = rng.random(n) * 2 * np.pi
    return np.stack([r * np.cos(t), r * np.sin(t), 300 * rng.random(n)], axis=1)


def peaks_hz(mag: np.ndarray, f: np.ndarray) -> np.ndarray:
    idx, _ = signal.find_peaks(mag)
    return f[idx]


# ---- sub-model 1 -----------------------------------------------------------------

def test_gqd_parts_table_3_1():
    p = DeltaParameters()
    assert p.carriage_mass_kg == pytest.approx(0.179 + 0.016)
    num, den = gqd_continuous(p)
    zeros = np.roots(num)
    poles = np.roots(den)
    # The electrical zero -d0/d1 = +674 rad/s (right half plane) and the mechanical -k/c.
    assert sorted(zeros.real) == pytest.approx(sorted([1.43e5 / 212.1, -1.21e5 / 5.31]), rel=1e-9)
    assert p.rhp_zero_rad_s == pytest.approx(674.2, abs=0.1)
    wn_e = math.sqrt(1.43e5)
    elec = poles[np.argsort(np.abs(poles))][:2]
    assert np.abs(elec) == pytest.approx([wn_e, wn_e], rel=1e-9)
    assert -elec.real / np.abs(elec) == pytest.approx([36.2 / (2 * wn_e)] * 2, rel=1e-9)  # zeta = 0.048
    mech = poles[np.argsort(np.abs(poles))][2:]
    assert np.abs(mech) == pytest.approx([math.sqrt(1.21e5 / 0.195)] * 2, rel=1e-9)
    assert np.polyval(num, 0) / np.polyval(den, 0) == pytest.approx(1.0)


# ---- the full model: two computations agree --------------------------------------

def test_state_space_realises_eq_3_38():
    for xyz in [CENTRE, np.array([-80.0, 0.0, 30.0]), np.array([55.0, 101.0, 200.0])]:
        direct = MODEL.joint_frf(xyz, FREQ)
        ss = MODEL.state_space(xyz).freqresp(FREQ)
        assert np.max(np.abs(ss - direct)) < 1e-10 * np.max(np.abs(direct))


def test_discretisation_matches_scipy_cont2discrete():
    ss = MODEL.state_space([40.0, -69.0, 30.0])
    ad, bd, cd, dd, _ = signal.cont2discrete((ss.A, ss.B, ss.C, ss.D), 0.001, method="zoh")
    d = MODEL.discrete([40.0, -69.0, 30.0])
    np.testing.assert_allclose(d.A, ad, atol=1e-12)
    np.testing.assert_allclose(d.B, bd, atol=1e-14)
    np.testing.assert_allclose(d.C, cd)


def test_unit_dc_gain_and_z_independence():
    g0 = MODEL.joint_frf([30.0, -50.0, 10.0], [0.0])[0]
    np.testing.assert_allclose(g0, np.eye(3), atol=1e-14)
    h = MODEL.parameterised().impulse_batch(np.array([[30.0, -50.0, 10.0]]), 3000)[0]
    np.testing.assert_allclose(h.sum(axis=0), np.eye(3), atol=1e-9)
    # J depends on x, y only (Eq. 3.21: s_i has z + H - q_i = -sqrt(L^2 - d_i^2)).
    np.testing.assert_allclose(MODEL.joint_frf([30.0, -50.0, 10.0], FREQ), MODEL.joint_frf([30.0, -50.0, 290.0], FREQ),
                               rtol=1e-12, atol=0)


# ---- where Table 3.1 puts the modes ------------------------------------------------

def test_modes_at_the_centre():
    f = np.arange(1.0, 200.0, 0.1)
    g = MODEL.joint_frf(CENTRE, f)
    pk = [peaks_hz(np.abs(g[:, i, i]), f) for i in range(3)]
    for i in range(3):
        assert np.min(np.abs(pk[i] - 60.5)) < 0.5  # the electrical pair (zeta 0.048)
        assert np.min(np.abs(pk[i] - 106.0)) < 1.0  # carriage + end effector
    assert np.min(np.abs(pk[0] - 80.0)) < 1.0
    # Sec. 3.5: delta_y < 0 puts the mass nearer A and C: they show more of the lower
    # (80 Hz) mode, B more of the higher (106 Hz) one.
    at = lambda hz: np.abs(g[np.argmin(np.abs(f - hz))].diagonal())  # noqa: E731
    a80, a106 = at(80.0), at(106.0)
    assert a80[0] > a80[1] and a80[2] > a80[1]
    assert a106[1] > a106[0] and a106[1] > a106[2]


def test_no_end_effector_reduces_to_gqd():
    p = dataclasses.replace(DeltaParameters(), m1_kg=0.0, m2_kg=0.0)
    m = DeltaModel(p)
    assert m.n_states == 12
    for xyz in [CENTRE, np.array([-80.0, 20.0, 5.0])]:
        g = m.joint_frf(xyz, FREQ)
        num, den = gqd_continuous(p)
        gq = np.polyval(num, 2j * np.pi * FREQ) / np.polyval(den, 2j * np.pi * FREQ)
        assert_close(g, gq[:, None, None] * np.eye(3), "rounding")
        # Discrete: each carriage is the ZOH Gqd (scipy's cont2discrete via DiscreteLTI), no coupling.
        h = m.impulse(xyz, 300)
        hq = m.gqd.impulse(300)
        np.testing.assert_allclose(h, hq[:, None, None] * np.eye(3), atol=1e-12)
        np.testing.assert_allclose(m.parameterised().impulse_batch(xyz[None], 300)[0], h, atol=1e-12)


# ---- symmetry ------------------------------------------------------------------------

def mirror(points: np.ndarray, angle_deg: float) -> np.ndarray:
    a = math.radians(2 * angle_deg)
    r = np.array([[math.cos(a), math.sin(a), 0.0], [math.sin(a), -math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return points @ r.T


def test_mirror_symmetry_about_a_line_of_action():
    # CoM on A's line of action (delta_y = 0): B and C are mirror images under y -> -y,
    # whatever delta_x, delta_z and the (anisotropic) effector stiffness.
    p = dataclasses.replace(DeltaParameters(), delta_mm=(10.21, 0.0, 19.31))
    pm = DeltaModel(p).parameterised()
    pts = random_positions(20, seed=5)
    g = pm.joint_frf(pts, FREQ)
    gm = pm.joint_frf(mirror(pts, 0.0), FREQ)
    swap = [0, 2, 1]  # A <-> A, B <-> C
    assert_close(gm, g[:, :, swap][:, :, :, swap], "model")


def test_mirror_symmetry_about_b_line_needs_isotropic_effector():
    # CoM on B's line of action (the thesis's delta is 2 deg from it) and k_x = k_y, b_x = b_y:
    # A and C are mirror images about that line.  With the table's anisotropic effector they are not.
    d = 19.42
    com = (d * math.cos(math.radians(-60.0)), d * math.sin(math.radians(-60.0)), 19.31)
    iso = dataclasses.replace(DeltaParameters(), delta_mm=com, be_n_s_m=(30.0, 30.0, 19.6), ke_n_m=(5e3, 5e3, 1.29e5))
    pts = random_positions(20, seed=6)
    swap = [2, 1, 0]  # A <-> C
    pm = DeltaModel(iso).parameterised()
    assert_close(pm.joint_frf(mirror(pts, 120.0), FREQ), pm.joint_frf(pts, FREQ)[:, :, swap][:, :, :, swap], "model")
    aniso = DeltaModel(dataclasses.replace(DeltaParameters(), delta_mm=com)).parameterised()
    g, gm = aniso.joint_frf(pts, FREQ), aniso.joint_frf(mirror(pts, 120.0), FREQ)
    assert np.max(np.abs(gm - g[:, :, swap][:, :, :, swap])) > 1e-3 * np.max(np.abs(g))


def test_centred_mass_gives_three_fold_symmetry():
    p = dataclasses.replace(DeltaParameters(), delta_mm=(0.0, 0.0, 19.31), be_n_s_m=(30.0, 30.0, 19.6),
                            ke_n_m=(5e3, 5e3, 1.29e5))
    pm = DeltaModel(p).parameterised()
    g0 = pm.joint_frf(CENTRE, FREQ)
    np.testing.assert_allclose(g0[:, 1, 1], g0[:, 0, 0], rtol=1e-10)
    np.testing.assert_allclose(g0[:, 2, 2], g0[:, 0, 0], rtol=1e-10)
    pts = random_positions(10, seed=7)
    rot = np.array([[-0.5, -math.sqrt(3) / 2, 0.0], [math.sqrt(3) / 2, -0.5, 0.0], [0.0, 0.0, 1.0]])  # +120 deg
    # Rotating the point by +120 deg hands A's role to B, B's to C, C's to A: G(Rp)[s(i), s(j)] = G(p)[i, j].
    assert_close(pm.joint_frf(pts @ rot.T, FREQ)[:, :, [1, 2, 0]][:, :, :, [1, 2, 0]], pm.joint_frf(pts, FREQ), "model")


# ---- parameterised == direct ------------------------------------------------------------

def test_parameterised_equals_direct():
    pm = MODEL.parameterised()
    pts = random_positions(25, seed=8)
    g_par = pm.joint_frf(pts, FREQ)
    h_batch = pm.impulse_batch(pts, 400)
    A, B, C, D = pm.state_space_batch(pts)
    for k, xyz in enumerate(pts):
        g_dir = MODEL.joint_frf(xyz, FREQ)
        assert np.max(np.abs(g_par[k] - g_dir)) <= 1e-9 * np.max(np.abs(g_dir))
        ss = MODEL.state_space(xyz)
        assert np.max(np.abs(A[k] - ss.A)) <= 1e-9 * np.max(np.abs(ss.A))
        assert np.max(np.abs(B[k] - ss.B)) <= 1e-9 * np.max(np.abs(ss.B))
        h_dir = MODEL.impulse(xyz, 400)
        assert np.max(np.abs(pm.impulse(xyz, 400) - h_dir)) <= 1e-9 * np.max(np.abs(h_dir))
        assert np.max(np.abs(h_batch[k] - h_dir)) <= 1e-9 * np.max(np.abs(h_dir))


def test_force_distribution_balances_forces_and_moments():
    p = DeltaParameters()
    phi = np.radians([0.0, 120.0, 240.0])
    pmat = force_distribution(p, phi)
    np.testing.assert_allclose(pmat.sum(axis=0), np.eye(3), atol=1e-14)  # Eq. 3.26
    r = np.stack([p.de_mm * np.cos(phi) - p.delta_mm[0], p.de_mm * np.sin(phi) - p.delta_mm[1],
                  np.full(3, -p.delta_mm[2])], axis=1)
    for axis in range(3):
        f = pmat[:, :, axis]  # forces per unit W X along this axis, (carriage, xyz)
        np.testing.assert_allclose(np.cross(r, f).sum(axis=0), 0.0, atol=1e-12)  # Eq. 3.28


# ---- stability, settling ---------------------------------------------------------------

def test_stable_everywhere_on_a_grid():
    pts = workspace_grid_xy(MODEL.kinematics, spacing_mm=10.0)
    assert pts.shape[0] > 500
    poles = MODEL.parameterised().discrete_poles(pts)
    assert np.max(np.abs(poles)) < 1.0 - 1e-3


def test_unstable_model_is_rejected_naming_the_pole():
    bad = DeltaModel(dataclasses.replace(DeltaParameters(), d2_s=-5.0))
    with pytest.raises(ProfileError, match=r"dynamics\.delta: unstable model at X0\.0 Y0\.0 Z0\.0: pole z = .*\|z\| = 1\.00"):
        check_stability(bad)


def test_settling_samples_on_an_exact_geometric_response():
    n = 100
    h = np.zeros((1, n, 3, 3))
    h[0, :, 1, 2] = 0.5 ** np.arange(n)
    assert settling_samples(h, 0.5 ** 10 * 1.0001)[0] == 10  # samples 0..9 are above the threshold


# ---- change of the FRF with position (the Table 3.3 measure) ----------------------------

def test_frf_change_along_the_lines_of_action():
    far = THESIS_POSITIONS_MM
    change = {k: np.diag(baseline_error(MODEL, v, relative_to="baseline")[0]) for k, v in far.items()}
    # REFERENCE §1.2: at (-80, 0, 30) carriage A's mean |G_AA| differs from the centre's by ~30 %.
    assert 0.28 < change["A"][0] < 0.35
    # Sec. 3.5: moving along a carriage's line of action changes that carriage most (holds for A and C;
    # B, which carries the least effector mass, changes more at (-80, 0) than on its own line).
    assert change["A"][0] == max(change[k][0] for k in far)
    assert change["C"][2] == max(change[k][2] for k in far)
    assert change["A"][1] > change["B"][1]
    # Eq. 3.80's normalisation (by the response at the position) gives the same ranking for A and C.
    eq380 = {k: np.diag(baseline_error(MODEL, v)[0]) for k, v in far.items()}
    assert eq380["A"][0] == max(eq380[k][0] for k in far) and eq380["C"][2] == max(eq380[k][2] for k in far)


def test_baseline_error_is_zero_at_the_baseline_and_matches_a_hand_computation():
    mag, ph = baseline_error(MODEL, (0.0, 0.0, 30.0))
    assert np.max(mag) == 0.0 and np.max(ph) < 1e-12
    g = MODEL.joint_frf([40.0, 69.0, 30.0], FREQ)[:, 2, 2]
    g0 = MODEL.joint_frf([0.0, 0.0, 30.0], FREQ)[:, 2, 2]
    mag, _ = baseline_error(MODEL, (40.0, 69.0, 30.0))
    assert mag[2, 2] == pytest.approx(np.mean(np.abs(np.abs(g) - np.abs(g0)) / np.abs(g)), rel=1e-12)


def test_table_3_1_carriages_a_and_c_are_nearly_mirror_images():
    # The CoM (delta) lies 1.7 deg off B's line of action and k_x != k_y: A and C are mirror
    # images about B's line to a few per cent, B and C about A's line are far from it.
    for p in [(0.0, 0.0, 30.0), (-80.0, 0.0, 30.0), (20.0, 60.0, 30.0)]:
        ac = np.diag(mirror_mismatch(MODEL, p, 120.0, (2, 1, 0)))
        bc = np.diag(mirror_mismatch(MODEL, p, 0.0, (0, 2, 1)))
        assert max(ac[0], ac[2]) < 0.08
        assert min(bc[1], bc[2]) > 0.15


# ---- profile section ------------------------------------------------------------------------

SECTION = {
    "m_c_kg": 0.179, "m_f_kg": 0.032, "m1_kg": 0.542, "m2_kg": 0.109, "c_n_s_m": 5.31, "b_n_s_m": 13.4,
    "k_n_m": 1.21e5, "be_n_s_m": [20.4, 40.5, 19.6], "ke_n_m": [3.31e3, 7.04e3, 1.29e5], "d0_per_s2": 1.43e5,
    "d1_per_s": -212.1, "d2_per_s": 36.2, "delta_mm": [10.21, -16.52, 19.31], "de_mm": 39.91,
}


def test_parse_dynamics():
    m = parse_dynamics(dict(SECTION), "dynamics.delta", 0.001, kinematics=DeltaKinematics())
    assert m.params == DeltaParameters()
    assert m.dt_s == 0.001
    assert m.gqd.dc_gain() == pytest.approx(1.0)


def test_parse_dynamics_messages():
    with pytest.raises(ProfileError, match=r"dynamics\.delta\.m1_kg = -0\.542 is out of range; allowed: >= 0 and <= 100 \(kg\)"):
        parse_dynamics({**SECTION, "m1_kg": -0.542}, "dynamics.delta", 0.001)
    with pytest.raises(ProfileError, match=r"dynamics\.delta\.kx_n_m: unknown key"):
        parse_dynamics({**SECTION, "kx_n_m": 1.0}, "dynamics.delta", 0.001)
    missing = dict(SECTION)
    del missing["de_mm"]
    with pytest.raises(ProfileError, match=r"dynamics\.delta\.de_mm is missing"):
        parse_dynamics(missing, "dynamics.delta", 0.001)
    with pytest.raises(ProfileError, match=r"dynamics\.delta\.ke_n_m\[2\] = 0 is out of range; allowed: > 0 \(N/m\)"):
        parse_dynamics({**SECTION, "ke_n_m": [3.31e3, 7.04e3, 0]}, "dynamics.delta", 0.001)


def test_modal_form_matches_state_space_recursion_over_the_workspace():
    pm = MODEL.parameterised()
    pts = np.vstack([[0.0, 0.0, 0.0], workspace_grid_xy(MODEL.kinematics, spacing_mm=25.0)])
    hb = pm.impulse_batch(pts, 300)
    for k, xyz in enumerate(pts):
        h = pm.discrete(xyz).impulse(300)
        assert np.max(np.abs(hb[k] - h)) <= 1e-10 * np.max(np.abs(h))


def test_positions_out_of_the_arms_reach_are_rejected():
    with pytest.raises(ValueError, match=r"position \(-141\.0, 0\.0, 30\.0\) mm: a forearm cannot reach it"):
        MODEL.joint_frf([-141.0, 0.0, 30.0], FREQ)
    with pytest.raises(ValueError, match=r"position \(-141\.0, 0\.0, 30\.0\) mm: a forearm cannot reach it"):
        MODEL.parameterised().impulse_batch(np.array([[0.0, 0.0, 0.0], [-141.0, 0.0, 30.0]]), 10)
