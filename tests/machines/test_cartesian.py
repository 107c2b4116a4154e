"""Cartesian kinematics: identity, Jacobian, workspace; the shipped bed-slinger's model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcode_fbs.errors import PlanningError
from gcode_fbs.machines import CartesianKinematics, Kinematics, require_reachable
from gcode_fbs.profiles import load_profile

from conftest import central_jacobian


@pytest.fixture(scope="module")
def kin() -> CartesianKinematics:
    return CartesianKinematics(travel_min_mm=(0.0, 0.0, 0.0), travel_max_mm=(220.0, 220.0, 250.0))


def test_protocol(kin):
    assert isinstance(kin, Kinematics)
    assert kin.joint_names == ("x", "y", "z")


def test_fk_ik_round_trip_and_jacobian(kin):
    rng = np.random.default_rng(0)
    p = rng.uniform([0, 0, 0], [220, 220, 250], size=(1000, 3))
    np.testing.assert_allclose(kin.from_joints(kin.to_joints(p)), p, atol=1e-9, rtol=0)
    jac = kin.jacobian(p)
    assert jac.shape == (1000, 3, 3)
    np.testing.assert_allclose(jac, central_jacobian(kin.to_joints, p, 1e-6), atol=1e-7)


def test_single_point_shape(kin):
    assert kin.to_joints([1.0, 2.0, 3.0]).shape == (3,)
    assert kin.jacobian([1.0, 2.0, 3.0]).shape == (3, 3)
    assert kin.reachable([1.0, 2.0, 3.0]) == True  # noqa: E712


def test_reachable_box(kin):
    p = np.array([[0, 0, 0], [220, 220, 250], [110, 110, 10], [-0.01, 5, 5], [5, 220.01, 5], [5, 5, 251]], float)
    np.testing.assert_array_equal(kin.reachable(p), [True, True, True, False, False, False])


def test_require_reachable_names_point_and_line(kin):
    p = np.array([[10, 10, 0.2], [230, 10, 0.2]])
    with pytest.raises(PlanningError) as exc:
        require_reachable(kin, p, lines=np.array([17, 18]), path="part.gcode")
    assert str(exc.value) == "part.gcode:18: position X230.000 Y10.000 Z0.200 is outside the machine's reach"
    require_reachable(kin, p[:1])


def test_shipped_cartesian_generic_model():
    p = load_profile("cartesian_generic")
    assert p.kind == "cartesian"
    assert set(p.dynamics.axes) == {"x", "y"}
    for axis, f_hz in (("x", 46.0), ("y", 42.5)):
        (fn, zeta), = p.dynamics.axes[axis].modal_summary()
        assert fn == pytest.approx(f_hz, rel=1e-9)
        assert zeta == pytest.approx(0.1, rel=1e-9)
        assert p.dynamics.axes[axis].dc_gain() == pytest.approx(1.0, rel=1e-9)
        # the resonance peak of a 0.1-damped mode is ~1/(2 zeta sqrt(1 - zeta^2)) = 5.03
        f = np.linspace(30, 60, 3001)
        peak = np.max(np.abs(p.dynamics.axes[axis].freqresp(f)))
        assert peak == pytest.approx(1 / (2 * 0.1 * math.sqrt(1 - 0.01)), rel=0.02)
    assert p.kinematics.steps_per_unit == (80.0, 80.0, 400.0)
    assert p.junction == "deviation"
