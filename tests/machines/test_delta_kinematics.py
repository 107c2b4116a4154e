"""Delta kinematics: IK Eq. 3.7 (parenthesis restored), FK by trilateration (App. E), Jacobians."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcode_fbs.errors import ProfileError
from gcode_fbs.machines.base import Kinematics
from gcode_fbs.machines.delta import DeltaKinematics
from gcode_fbs.profiles.delta import parse_kinematics

from conftest import central_jacobian

N_SWEEP = 20_000


def random_workspace(kin: DeltaKinematics, n: int, seed: int) -> np.ndarray:
    """Uniform points in the printable cylinder (rim and z limits included)."""
    rng = np.random.default_rng(seed)
    r = kin.printable_radius_mm * np.sqrt(rng.random(n))
    r[:10] = kin.printable_radius_mm  # the rim, where the arms are lowest
    t = rng.random(n) * 2 * np.pi
    z0, z1 = kin.z_range_mm
    z = z0 + (z1 - z0) * rng.random(n)
    z[:5], z[5:10] = z0, z1
    return np.stack([r * np.cos(t), r * np.sin(t), z], axis=1)


GEOMETRIES = [
    DeltaKinematics(),
    # Klipper/Marlin tower order, another radius, a nozzle offset H, a smaller bed.
    DeltaKinematics(arm_length_mm=217.0, radius_mm=97.0, tower_angles_deg=(210.0, 330.0, 90.0),
                    effector_height_mm=12.5, printable_radius_mm=85.0, z_range_mm=(0.0, 250.0)),
    # Clockwise order (the FK must still pick the point below the carriages).
    DeltaKinematics(tower_angles_deg=(0.0, 240.0, 120.0)),
]


def test_protocol():
    assert isinstance(DeltaKinematics(), Kinematics)
    assert DeltaKinematics().joint_names == ("A", "B", "C")


@pytest.mark.parametrize("kin", GEOMETRIES)
def test_fk_of_ik_is_identity(kin):
    p = random_workspace(kin, N_SWEEP, seed=1)
    assert kin.reachable(p).all()
    q = kin.to_joints(p)
    assert np.all(np.isfinite(q))
    assert np.max(np.abs(kin.from_joints(q) - p)) < 1e-9


@pytest.mark.parametrize("kin", GEOMETRIES)
def test_ik_satisfies_the_sphere_constraints(kin):
    # Eq. 3.12-3.14: (x - ix)^2 + (y - iy)^2 + (z + H - q_i)^2 = L^2, carriages above the nozzle.
    p = random_workspace(kin, 2000, seed=2)
    q = kin.to_joints(p)
    t = kin.towers_xy_mm
    for i in range(3):
        lhs = (p[:, 0] - t[i, 0]) ** 2 + (p[:, 1] - t[i, 1]) ** 2 + (p[:, 2] + kin.effector_height_mm - q[:, i]) ** 2
        np.testing.assert_allclose(lhs, kin.arm_length_mm ** 2, rtol=1e-12)
    assert np.all(q > p[:, 2:3] + kin.effector_height_mm)


def test_exact_values_at_the_centre_and_towards_a():
    kin = DeltaKinematics()
    s = math.sqrt(280.0 ** 2 - 140.8 ** 2)
    np.testing.assert_allclose(kin.to_joints([0.0, 0.0, 30.0]), [30.0 + s] * 3, rtol=0, atol=1e-12)
    # x axis points at carriage A: moving +x lifts A and lowers B and C equally.
    q = kin.to_joints([10.0, 0.0, 0.0])
    assert q[0] > s and q[1] < s and q[1] == pytest.approx(q[2], abs=1e-12)
    np.testing.assert_allclose(kin.jacobian([0.0, 0.0, 0.0])[0], [140.8 / s, 0.0, 1.0], atol=1e-15)
    assert kin.from_joints(np.array([300.0, 300.0, 300.0]))[:2] == pytest.approx([0.0, 0.0], abs=1e-12)


@pytest.mark.parametrize("kin", GEOMETRIES[:2])
def test_jacobians_match_finite_differences(kin):
    p = random_workspace(kin, 200, seed=3)
    h = 1e-5
    jac = kin.jacobian(p)
    np.testing.assert_allclose(jac, central_jacobian(kin.to_joints, p, h), rtol=0, atol=1e-7)
    # Eq. 3.21's J = dX/dq, against finite differences of the forward kinematics.
    q = kin.to_joints(p)
    tj = kin.task_jacobian(p)
    np.testing.assert_allclose(tj, central_jacobian(kin.from_joints, q, h), rtol=0, atol=1e-6)
    np.testing.assert_allclose(tj @ jac, np.broadcast_to(np.eye(3), jac.shape), atol=1e-12)


def test_reachable():
    kin = DeltaKinematics()
    assert kin.reachable([130.0, 0.0, 0.0])
    assert kin.reachable([0.0, -130.0, 300.0])
    assert not kin.reachable([130.1, 0.0, 10.0])
    assert not kin.reachable([0.0, 0.0, -0.1])
    assert not kin.reachable([0.0, 0.0, 300.1])
    assert not kin.reachable([np.nan, 0.0, 1.0])
    # Inside a wider "bed", opposite column A the forearm would stand 19.8 mm tall: below the margin.
    wide = DeltaKinematics(printable_radius_mm=139.0)
    assert not wide.reachable([-138.5, 0.0, 0.0])
    assert DeltaKinematics(printable_radius_mm=139.0, min_arm_height_mm=19.0).reachable([-138.5, 0.0, 0.0])
    assert np.isnan(kin.to_joints([-140.0, 0.0, 0.0])[0])


def test_worst_arm_height_is_on_the_rim_opposite_a_column():
    kin = DeltaKinematics()
    ang = np.linspace(0, 2 * np.pi, 3601)
    rim = np.stack([130 * np.cos(ang), 130 * np.sin(ang), np.zeros_like(ang)], axis=1)
    h = np.sqrt(np.min(kin._arm_heights_sq(rim)))
    assert kin.worst_arm_height_mm() == pytest.approx(h, rel=1e-9)
    assert kin.worst_arm_height_mm() == pytest.approx(math.sqrt(280.0 ** 2 - 270.8 ** 2), rel=1e-12)


SECTION = {"arm_length_mm": 280.0, "radius_mm": 140.8, "tower_angles_deg": [0.0, 120.0, 240.0],
           "printable_radius_mm": 130.0, "z_mm": [0.0, 300.0], "steps_per_mm": [80.0, 80.0, 80.0]}


def test_parse_kinematics():
    kin = parse_kinematics(dict(SECTION), "kinematics")
    assert kin.arm_length_mm == 280.0 and kin.tower_angles_deg == (0.0, 120.0, 240.0)
    assert kin.min_arm_height_mm == pytest.approx(28.0)
    assert kin.travel_min_mm == (-130.0, -130.0, 0.0) and kin.travel_max_mm == (130.0, 130.0, 300.0)


def test_parse_kinematics_messages():
    with pytest.raises(ProfileError, match=r"kinematics\.arm_lenght_mm: unknown key \(did you mean 'arm_length_mm'\?\)"):
        parse_kinematics({**SECTION, "arm_lenght_mm": 1.0}, "kinematics")
    with pytest.raises(ProfileError, match=r"kinematics\.radius_mm = -140\.8 is out of range; allowed: >= 1 and <= 10000 \(mm\)"):
        parse_kinematics({**SECTION, "radius_mm": -140.8}, "kinematics")
    with pytest.raises(ProfileError, match=r"kinematics\.printable_radius_mm = 150 is out of reach: .*290\.8 mm "
                                           r"from a column.*allowed: printable_radius_mm <= 137\.8"):
        parse_kinematics({**SECTION, "printable_radius_mm": 150.0}, "kinematics")
    with pytest.raises(ProfileError, match=r"tower_angles_deg = \[0\.0, 0\.0, 240\.0\] must place the three columns"):
        parse_kinematics({**SECTION, "tower_angles_deg": [0.0, 0.0, 240.0]}, "kinematics")
