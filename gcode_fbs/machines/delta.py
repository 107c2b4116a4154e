"""Linear-delta (three vertical carriages) kinematics, Sec. 3.2 and App. D/E.

Geometry (thesis convention, Sec. 3.3.1): the origin is the bed centre, z up, and
the x axis points at carriage A, so the (virtual) columns stand at angles
0, 120 and 240 degrees at radius ``radius_mm``.  Carriage ``i`` at height ``q_i``
carries a forearm pair of length ``L``; the nozzle tip at ``(x, y, z)`` satisfies
the spherical constraint (Eq. 3.12-3.14)::

    (x - i_x)^2 + (y - i_y)^2 + (z + H - q_i)^2 = L^2

so the inverse kinematics is (Eq. 3.7-3.9 with the parenthesis the printed
equations drop restored)::

    q_i = z + H + sqrt(L^2 - (x - i_x)^2 - (y - i_y)^2)

``H`` (``effector_height_mm``, the thesis's H_ez) only shifts all three joints by
the same amount.  The shipped profile uses ``H = 0``: a joint value is then the
height of the carriage's forearm pivots above the nozzle-tip plane when the
nozzle touches the bed, the convention of Marlin's and Klipper's delta
kinematics, which fold the nozzle offset into the endstop calibration.

The forward kinematics is trilateration (App. E): the nozzle is the lower
intersection of three spheres of radius ``L`` centred at ``(i_x, i_y, q_i - H)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .base import as_points

__all__ = ["DeltaKinematics"]


@dataclass(frozen=True)
class DeltaKinematics:
    """Kinematics of a linear delta printer.

    Parameters
    ----------
    arm_length_mm : float
        Forearm length ``L`` (joint centre to joint centre).
    radius_mm : float
        Radius of the virtual columns (column pivot minus effector offset, App. D).
    tower_angles_deg : tuple of 3 floats
        Angle of columns A, B, C from the +x axis (thesis: 0, 120, 240).
    effector_height_mm : float
        ``H_ez`` of Eq. 3.4-3.9 (see module doc).
    printable_radius_mm : float
        Radius of the printable cylinder about the z axis.
    z_range_mm : (float, float)
        Lowest and highest nozzle height.
    min_arm_height_mm : float
        Smallest allowed vertical extent ``sqrt(L^2 - d_i^2)`` of any forearm: the
        margin that keeps the arms away from horizontal, where the IK's square
        root (and the Jacobian) become singular.
    steps_per_mm : tuple of 3 floats
        Carriage steps per mm (A, B, C).
    steps_per_mm_e : float
        Extruder steps per mm of filament.
    tolerance_mm : float
        Slack on the cylinder and z range in :meth:`reachable`.
    """

    arm_length_mm: float = 280.0
    radius_mm: float = 140.8
    tower_angles_deg: tuple[float, float, float] = (0.0, 120.0, 240.0)
    effector_height_mm: float = 0.0
    printable_radius_mm: float = 130.0
    z_range_mm: tuple[float, float] = (0.0, 300.0)
    min_arm_height_mm: float = 28.0
    steps_per_mm: tuple[float, float, float] = (80.0, 80.0, 80.0)
    steps_per_mm_e: float = 93.0
    tolerance_mm: float = 1e-6
    joint_names: tuple[str, ...] = ("A", "B", "C")

    # ---- geometry ---------------------------------------------------------------
    @property
    def steps_per_unit(self) -> tuple[float, float, float]:
        """Steps per joint unit (mm of carriage travel)."""
        return tuple(float(s) for s in self.steps_per_mm)  # type: ignore[return-value]

    @property
    def tower_angles_rad(self) -> np.ndarray:
        """Angles ``phi_i`` of columns A, B, C (rad), shape (3,)."""
        return np.radians(np.asarray(self.tower_angles_deg, dtype=float))

    @property
    def towers_xy_mm(self) -> np.ndarray:
        """Virtual column positions ``(i_x, i_y)``, shape (3, 2), rows A, B, C."""
        phi = self.tower_angles_rad
        return self.radius_mm * np.stack([np.cos(phi), np.sin(phi)], axis=1)

    @property
    def travel_min_mm(self) -> tuple[float, float, float]:
        """Lower corner of the printable cylinder's bounding box."""
        r = self.printable_radius_mm
        return (-r, -r, float(self.z_range_mm[0]))

    @property
    def travel_max_mm(self) -> tuple[float, float, float]:
        """Upper corner of the printable cylinder's bounding box."""
        r = self.printable_radius_mm
        return (r, r, float(self.z_range_mm[1]))

    def _arm_heights_sq(self, p: np.ndarray) -> np.ndarray:
        """``L^2 - (x - i_x)^2 - (y - i_y)^2`` per point and column, (N, 3)."""
        return np.column_stack(self._arm_heights_sq_cols(p))

    def _arm_heights_sq_cols(self, p: np.ndarray) -> list[np.ndarray]:
        """:meth:`_arm_heights_sq`'s three columns, each (N,) (computed column by column: numpy's loops
        over a trailing axis of 3 were most of the kinematics' time)."""
        t = self.towers_xy_mm
        l2 = self.arm_length_mm ** 2
        x, y = p[:, 0], p[:, 1]
        out = []
        for i in range(3):
            dx = x - t[i, 0]
            dy = y - t[i, 1]
            out.append(l2 - dx * dx - dy * dy)
        return out

    # ---- the Kinematics protocol ---------------------------------------------------
    def to_joints(self, xyz_mm: np.ndarray) -> np.ndarray:
        """Inverse kinematics, Eq. 3.7-3.9 (parenthesis restored).

        Parameters
        ----------
        xyz_mm : ndarray (N, 3) or (3,)
            Nozzle positions (mm).

        Returns
        -------
        ndarray (N, 3) or (3,)
            Carriage positions ``q_A, q_B, q_C`` (mm); NaN where a forearm cannot
            reach (negative square-root argument).
        """
        p, single = as_points(xyz_mm)
        q = np.empty((p.shape[0], 3))
        zh = p[:, 2] + self.effector_height_mm
        with np.errstate(invalid="ignore"):
            for i, h2 in enumerate(self._arm_heights_sq_cols(p)):
                q[:, i] = zh + np.sqrt(h2)
        return q[0] if single else q

    def from_joints(self, q: np.ndarray) -> np.ndarray:
        """Forward kinematics by trilateration (App. E), in closed form.

        The differences of the three sphere equations are linear in ``(x, y)`` given ``z``;
        substituted into carriage A's sphere they leave a quadratic in ``z`` whose lower
        root (numerically stable form) is the nozzle.

        Parameters
        ----------
        q : ndarray (N, 3) or (3,)
            Carriage positions (mm).

        Returns
        -------
        ndarray (N, 3) or (3,)
            Nozzle positions (mm): the intersection of the three forearm spheres
            below the carriages; NaN where the spheres do not meet.
        """
        qq, single = as_points(q, "q")
        t = self.towers_xy_mm
        n = qq.shape[0]
        w = [qq[:, i] - self.effector_height_mm for i in range(3)]  # sphere centres (i_x, i_y, w_i), by column
        # Differences of the sphere equations are linear: (t_i - t_A) . (x, y) = (k_i - k_A)/2 - (w_i - w_A) z
        # with k_i = |t_i|^2 + w_i^2 (i = B, C); solve for (x, y) = e + f z, then sphere A is a quadratic in z.
        # (Evaluated in place, in the order of operations of the expressions in the comments.)
        dt = t[1:] - t[0]
        minv = np.linalg.inv(dt)  # constant 2x2 (the columns are not collinear)
        t2 = np.einsum("ij,ij->i", t, t)
        w0 = w[0]
        ww0 = w0 * w0
        dt2 = t2[1:] - t2[0]
        g = np.empty((n, 2))  # (N, 2), filled by column (the same operations as on the array)
        dw = np.empty((n, 2))
        tmp = np.empty(n)
        for j in range(2):  # g = 0.5 (dt2 + (w_j^2 - w_A^2)), dw = w_j - w_A
            np.multiply(w[j + 1], w[j + 1], out=tmp)
            np.subtract(tmp, ww0, out=tmp)
            np.add(dt2[j], tmp, out=tmp)
            np.multiply(0.5, tmp, out=g[:, j])
            np.subtract(w[j + 1], w0, out=dw[:, j])
        e = g @ minv.T
        f = dw @ minv.T
        np.negative(f, out=f)  # f = -(dw minv^T)
        ux, uy = e[:, 0] - t[0, 0], e[:, 1] - t[0, 1]
        fx, fy = f[:, 0], f[:, 1]
        a = np.multiply(fx, fx)  # a = fx fx + fy fy + 1
        np.add(a, np.multiply(fy, fy, out=tmp), out=a)
        np.add(a, 1.0, out=a)
        b = np.multiply(ux, fx)  # b = 2 (ux fx + uy fy - w0)
        np.add(b, np.multiply(uy, fy, out=tmp), out=b)
        np.subtract(b, w0, out=b)
        np.multiply(2.0, b, out=b)
        c = np.multiply(ux, ux, out=ux)  # c = ux ux + uy uy + w0 w0 - L^2
        np.add(c, np.multiply(uy, uy, out=uy), out=c)
        np.add(c, ww0, out=c)
        np.subtract(c, self.arm_length_mm ** 2, out=c)
        with np.errstate(invalid="ignore", divide="ignore"):
            sq = np.multiply(b, b, out=ww0)  # sqrt(b b - 4 a c): NaN where the spheres do not meet
            np.multiply(4.0, a, out=tmp)
            np.multiply(tmp, c, out=tmp)
            np.subtract(sq, tmp, out=sq)
            np.sqrt(sq, out=sq)
            h = np.copysign(sq, b, out=sq)  # h = -0.5 (b + copysign(sq, b)): the stable pair of roots h / a, c / h
            np.add(b, h, out=h)
            np.multiply(-0.5, h, out=h)
            z = np.divide(h, a, out=a)
            np.minimum(z, np.divide(c, h, out=c), out=z)  # the nozzle hangs below the carriages: the lower intersection
        out = np.empty((n, 3))
        np.add(e[:, 0], np.multiply(fx, z, out=tmp), out=out[:, 0])
        np.add(e[:, 1], np.multiply(fy, z, out=tmp), out=out[:, 1])
        out[:, 2] = z
        return out[0] if single else out

    def jacobian(self, xyz_mm: np.ndarray) -> np.ndarray:
        """``d q / d xyz`` (row = carriage), shape (N, 3, 3) or (3, 3).

        Row ``i`` is ``[-(x - i_x)/S_i, -(y - i_y)/S_i, 1]`` with
        ``S_i = sqrt(L^2 - (x - i_x)^2 - (y - i_y)^2)``: the inverse of the
        thesis's Eq. 3.21 (see :meth:`task_jacobian`).
        """
        p, single = as_points(xyz_mm)
        t = self.towers_xy_mm
        with np.errstate(invalid="ignore"):
            s = np.sqrt(self._arm_heights_sq(p))
        jac = np.empty((p.shape[0], 3, 3))
        jac[:, :, 0] = -(p[:, 0:1] - t[None, :, 0]) / s
        jac[:, :, 1] = -(p[:, 1:2] - t[None, :, 1]) / s
        jac[:, :, 2] = 1.0
        return jac[0] if single else jac

    def task_jacobian(self, xyz_mm: np.ndarray) -> np.ndarray:
        """The thesis's Jacobian ``J = d xyz / d q`` (Eq. 3.21), (N, 3, 3) or (3, 3).

        Computed literally: ``J = -[s_A^T; s_B^T; s_C^T]^-1 diag(s_i^T b)`` with
        ``s_i = [x - i_x, y - i_y, z + H - q_i]`` (Eq. 3.16) and ``b = [0, 0, -1]``
        (Eq. 3.19).  Column ``i`` is ``d xyz / d q_i``.
        """
        p, single = as_points(xyz_mm)
        t = self.towers_xy_mm
        q = np.atleast_2d(self.to_joints(p))
        srows = np.empty((p.shape[0], 3, 3))
        srows[:, :, 0] = p[:, 0:1] - t[None, :, 0]
        srows[:, :, 1] = p[:, 1:2] - t[None, :, 1]
        srows[:, :, 2] = p[:, 2:3] + self.effector_height_mm - q
        stb = -srows[:, :, 2]  # s_i^T b with b = [0, 0, -1]
        diag = np.zeros((p.shape[0], 3, 3))
        diag[:, [0, 1, 2], [0, 1, 2]] = stb
        jac = -np.linalg.solve(srows, diag)
        return jac[0] if single else jac

    def reachable(self, xyz_mm: np.ndarray) -> np.ndarray:
        """Inside the printable cylinder and z range, forearms above the margin.

        Returns
        -------
        ndarray of bool, (N,) (a bool for a single point)
        """
        p, single = as_points(xyz_mm)
        tol = self.tolerance_mm
        z0, z1 = self.z_range_mm
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(p[:, 0]) & np.isfinite(p[:, 1]) & np.isfinite(p[:, 2])
            ok &= np.hypot(p[:, 0], p[:, 1]) <= self.printable_radius_mm + tol
            ok &= (p[:, 2] >= z0 - tol) & (p[:, 2] <= z1 + tol)
            ha, hb, hc = self._arm_heights_sq_cols(p)
            ok &= np.minimum(np.minimum(ha, hb), hc) >= self.min_arm_height_mm ** 2
        return bool(ok[0]) if single else ok

    # ---- checks -------------------------------------------------------------------
    def worst_arm_height_mm(self) -> float:
        """Smallest forearm vertical extent over the printable cylinder (mm).

        It occurs on the rim, diametrically opposite a column:
        ``sqrt(L^2 - (R + r_print)^2)`` (NaN if the rim cannot be reached).
        """
        # Largest column-to-point distance over the disc: |column| + r_print.
        far = np.max(np.hypot(self.towers_xy_mm[:, 0], self.towers_xy_mm[:, 1])) + self.printable_radius_mm
        h2 = self.arm_length_mm ** 2 - far ** 2
        return math.sqrt(h2) if h2 >= 0 else math.nan
