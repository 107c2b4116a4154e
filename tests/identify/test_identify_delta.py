"""Delta identification (Sec. 3.4): carriage sub-model (Eq. 3.50-3.52) and effector b_j, k_j (Eq. 3.77).

Synthetic FRFs come from the delta engineer's model (gcode_fbs/dynamics/delta/)
with the Table 3.1 parameters of the shipped delta_mp_pro profile.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gcode_fbs.dynamics.delta import gqd_continuous
from gcode_fbs.identify.delta import (
    DeltaIdentificationError,
    axis_command_frfs,
    effective_alphas,
    fit_rational,
    full_assembly_denominator,
    identify_carriage,
    identify_effector_axis,
    refine_effector,
)
from gcode_fbs.profiles import load_profile

F_HZ = np.arange(2.0, 200.0, 0.5)
S = 2j * np.pi * F_HZ


@pytest.fixture(scope="module")
def model():
    return load_profile("delta_mp_pro").dynamics


def _gqd(params):
    num, den = gqd_continuous(params)
    return np.polyval(num, S) / np.polyval(den, S)


def _carriage_frfs(params, m_add=0.2):
    return _gqd(params), _gqd(dataclasses.replace(params, m_c_kg=params.m_c_kg + m_add))


def test_rational_fit_is_exact_on_a_rational_frf():
    num, den = np.array([2.0e3, 5.0e7]), np.polymul([1.0, 30.0, 2.0e5], [1.0, 60.0, 6.0e5])
    h = np.polyval(num, S) / np.polyval(den, S)
    fit = fit_rational(F_HZ, h, 1, 4)
    np.testing.assert_allclose(fit.den, den, rtol=1e-6)
    np.testing.assert_allclose(fit.num, num, rtol=1e-6)
    assert fit.accuracy_pct > 99.9999


def test_carriage_parameters_exact(model):
    p = model.params
    h, h_add = _carriage_frfs(p)
    r = identify_carriage(F_HZ, h, h_add, 0.2, m_f_kg=p.m_f_kg)
    for got, exp in ((r.m_kg, p.carriage_mass_kg), (r.m_c_kg, p.m_c_kg), (r.c_n_s_m, p.c_n_s_m),
                     (r.b_n_s_m, p.b_n_s_m), (r.k_n_m, p.k_n_m), (r.d0_s2, p.d0_s2), (r.d1_s, p.d1_s),
                     (r.d2_s, p.d2_s)):
        assert got == pytest.approx(exp, rel=1e-6)
    # Eq. 3.50 consistency: k/m and k/(m + m_add) are the two mechanical modes
    assert r.wn_rad_s ** 2 == pytest.approx(p.k_n_m / p.carriage_mass_kg, rel=1e-6)
    assert r.wn_added_rad_s ** 2 == pytest.approx(p.k_n_m / (p.carriage_mass_kg + 0.2), rel=1e-6)


def test_carriage_parameters_with_noise(model):
    p = model.params
    rng = np.random.default_rng(11)
    h, h_add = _carriage_frfs(p)
    noisy = [x * (1 + 0.01 * (rng.normal(size=x.size) + 1j * rng.normal(size=x.size))) for x in (h, h_add)]
    r = identify_carriage(F_HZ, *noisy, 0.2)
    assert r.m_kg == pytest.approx(p.carriage_mass_kg, rel=0.01)
    assert r.k_n_m == pytest.approx(p.k_n_m, rel=0.01)
    assert r.d0_s2 == pytest.approx(p.d0_s2, rel=0.01)
    assert r.d2_s == pytest.approx(p.d2_s, rel=0.03)
    assert r.d1_s == pytest.approx(p.d1_s, rel=0.03)
    assert r.c_n_s_m + r.b_n_s_m == pytest.approx(p.c_n_s_m + p.b_n_s_m, rel=0.05)


def test_swapped_carriage_frfs_are_refused(model):
    h, h_add = _carriage_frfs(model.params)
    with pytest.raises(DeltaIdentificationError, match="did not lower"):
        identify_carriage(F_HZ, h_add, h, 0.2)


def test_eq_3_77_factors_without_effector_coupling():
    d = full_assembly_denominator(0.2, 18.0, 1.2e5, 0.5, 0.1, 20.0, 3.0e3, alpha=0.0)
    np.testing.assert_allclose(d, np.polymul([0.2, 18.0, 1.2e5], [0.1, 20.0, 3.0e3]), rtol=1e-12)


def test_effector_axis_exact_on_the_decoupled_model(model):
    p = model.params
    h, h_add = _carriage_frfs(p)
    car = identify_carriage(F_HZ, h, h_add, 0.2)
    elec = (p.d1_s * S + p.d0_s2) / (S * S + p.d2_s * S + p.d0_s2)
    cb = p.c_n_s_m + p.b_n_s_m
    for j in range(3):
        alphas = [0.47, 0.2, 0.33]
        frfs = []
        for a in alphas:
            den = full_assembly_denominator(p.carriage_mass_kg, cb, p.k_n_m, p.m1_kg, p.m2_kg,
                                            p.be_n_s_m[j], p.ke_n_m[j], a)
            num = np.polymul([p.c_n_s_m, p.k_n_m], [p.m2_kg, p.be_n_s_m[j], p.ke_n_m[j]])
            frfs.append(elec * np.polyval(num, S) / np.polyval(den, S))
        e = identify_effector_axis(F_HZ, frfs, alphas, car, p.m1_kg, p.m2_kg)
        assert e.b_n_s_m == pytest.approx(p.be_n_s_m[j], rel=1e-5)
        assert e.k_n_m == pytest.approx(p.ke_n_m[j], rel=1e-5)


def test_effector_on_the_full_model(model):
    """x and y: Eq. 3.77 is exact on Eq. 3.38; z (uneven load sharing): refined on the model."""
    p = model.params
    f = np.arange(2.0, 200.0, 1.0)
    xyz = np.array([0.0, 0.0, 30.0])
    measured = axis_command_frfs(model, xyz, f)
    assert list(measured[1][0]) == [1, 2]  # carriage A does not move on pure y
    alphas = effective_alphas(model, xyz)
    s = 2j * np.pi * f
    num, den = gqd_continuous(p)
    num_a, den_a = gqd_continuous(dataclasses.replace(p, m_c_kg=p.m_c_kg + 0.2))
    car = identify_carriage(f, np.polyval(num, s) / np.polyval(den, s),
                            np.polyval(num_a, s) / np.polyval(den_a, s), 0.2, m_f_kg=p.m_f_kg)
    b0, k0 = [], []
    for j in range(3):
        idx, h = measured[j]
        e = identify_effector_axis(f, list(h.T), list(alphas[j, idx]), car, p.m1_kg, p.m2_kg)
        b0.append(e.b_n_s_m)
        k0.append(e.k_n_m)
    for j in (0, 1):
        assert b0[j] == pytest.approx(p.be_n_s_m[j], rel=1e-5)
        assert k0[j] == pytest.approx(p.ke_n_m[j], rel=1e-5)
    ident = dataclasses.replace(model, params=dataclasses.replace(
        p, m_c_kg=car.m_c_kg, c_n_s_m=car.c_n_s_m, b_n_s_m=car.b_n_s_m, k_n_m=car.k_n_m,
        d0_s2=car.d0_s2, d1_s=car.d1_s, d2_s=car.d2_s, be_n_s_m=(1.0, 1.0, 1.0), ke_n_m=(1.0, 1.0, 1.0)))
    b, k = refine_effector(ident, xyz, f, measured, b0, k0)
    np.testing.assert_allclose(b, p.be_n_s_m, rtol=1e-4)
    np.testing.assert_allclose(k, p.ke_n_m, rtol=1e-4)
