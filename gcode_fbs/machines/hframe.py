"""H-frame (H-bot) kinematics: two stationary motors drive x and y together (Sec. 2.2.1).

Eq. 2.1-2.3 (inverse)::

    r φ1 = -x - y        r φ2 = -x + y

Eq. 2.4 (forward)::

    x = -r/2 (φ1 + φ2)   y = r/2 (φ2 - φ1)

The angles are zero at the origin; z is driven directly (mm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import as_points

__all__ = ["HFrameKinematics"]


@dataclass(frozen=True)
class HFrameKinematics:
    """H-frame kinematics inside a box-shaped travel.

    Parameters
    ----------
    pulley_radius_mm : float
        ``r`` of Eq. 2.1-2.4.
    travel_min_mm, travel_max_mm : tuple of 3 floats
        The reachable box (Cartesian).
    steps_per_rad : float
        Motor steps per radian of φ1, φ2.
    steps_per_mm_z, steps_per_mm_e : float
    tolerance_mm : float
        Slack on the box in :meth:`reachable`.
    """

    pulley_radius_mm: float
    travel_min_mm: tuple[float, float, float]
    travel_max_mm: tuple[float, float, float]
    steps_per_rad: float = 500.0
    steps_per_mm_z: float = 400.0
    steps_per_mm_e: float = 93.0
    tolerance_mm: float = 1e-6
    joint_names: tuple[str, ...] = ("phi1", "phi2", "z")

    @property
    def steps_per_unit(self) -> tuple[float, float, float]:
        return (self.steps_per_rad, self.steps_per_rad, self.steps_per_mm_z)

    def _ik_matrix(self) -> np.ndarray:
        r = self.pulley_radius_mm
        # Eq. 2.3, extended by z.
        return np.array([[-1.0 / r, -1.0 / r, 0.0], [-1.0 / r, 1.0 / r, 0.0], [0.0, 0.0, 1.0]])

    def to_joints(self, xyz_mm: np.ndarray) -> np.ndarray:
        p, single = as_points(xyz_mm)
        x, y = p[:, 0], p[:, 1]
        r = self.pulley_radius_mm
        # Eq. 2.3, column by column into one (3, n) buffer: the (n, 3) result is its transpose (Fortran
        # order: contiguous columns, which every caller reads); the same operations as (-x -+ y) / r
        qt = np.empty((3, p.shape[0]))
        np.negative(x, out=qt[2])
        np.subtract(qt[2], y, out=qt[0])
        np.divide(qt[0], r, out=qt[0])
        np.add(qt[2], y, out=qt[1])
        np.divide(qt[1], r, out=qt[1])
        qt[2] = p[:, 2]
        q = qt.T
        return q[0] if single else q

    def from_joints(self, q: np.ndarray) -> np.ndarray:
        j, single = as_points(q, "q")
        r = self.pulley_radius_mm
        p1, p2, z = j[:, 0], j[:, 1], j[:, 2]
        p = np.column_stack([-0.5 * r * (p1 + p2), 0.5 * r * (p2 - p1), z])
        return p[0] if single else p

    def jacobian(self, xyz_mm: np.ndarray) -> np.ndarray:
        p, single = as_points(xyz_mm)
        jac = np.broadcast_to(self._ik_matrix(), (p.shape[0], 3, 3)).copy()
        return jac[0] if single else jac

    def reachable(self, xyz_mm: np.ndarray) -> np.ndarray:
        p, single = as_points(xyz_mm)
        lo = np.asarray(self.travel_min_mm) - self.tolerance_mm
        hi = np.asarray(self.travel_max_mm) + self.tolerance_mm
        ok = np.all((p >= lo) & (p <= hi), axis=1)
        return ok[0] if single else ok
