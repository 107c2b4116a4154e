"""The delta printer's receptance-coupling model G(s; x, y, z), Ch. III.

Sub-model 1 (Sec. 3.4.1): each carriage, without the end effector, is a belt
mass-spring-damper behind the stepper drive's electrical dynamics::

    Gqd(s)   = Gqd_m(s) Gqd_e(s)                                    (Eq. 3.40)
    Gqd_m(s) = (c s + k) / (m s^2 + (c + b) s + k),  m = m_c + m_f/2 (Eq. 3.39, 3.41)
    Gqd_e(s) = (d1 s + d0) / (s^2 + d2 s + d0)                      (Eq. 3.43)
    GFq(s)   = -1 / (m s^2 + (c + b) s + k)                          (Eq. 3.53)

``d1 < 0`` puts a right-half-plane zero at ``s = -d0/d1`` (+674 rad/s for
Table 3.1): the plant is non-minimum-phase.

Sub-model 2 (Sec. 3.3, 3.4.2): the two-mass end effector (nozzle holder ``m1``,
extruder motor ``m2``, per-axis spring/damper ``k_j``, ``b_j``) needs the force
``W(s) X`` (Eq. 3.70/3.76); the force is shared among the three forearm pairs by
the minimum-norm solution of the force and moment balance about the centre of
mass (Eq. 3.28-3.32, ``F_i = P_i W X``) and mapped to carriage ``i`` by column
``i`` of the linearised Jacobian ``J = dX/dq`` (Eq. 3.21, 3.34).  With
``X = J q`` (Eq. 3.35) the joint-space model is::

    q = G(s) q_d,  G(s) = [I - GFq(s) M W(s) J]^-1 Gqd(s),  M = [J_A^T P_A; J_B^T P_B; J_C^T P_C]
                                                                     (Eq. 3.37-3.38)

Only ``J`` (hence ``M``) depends on the position; ``P_i``, ``W``, ``Gqd`` and
``GFq`` do not (Sec. 4.2.2).  :class:`DeltaModel` evaluates everything from the
primitives at each call (the "direct" model, controller (a) of Sec. 4.3.1);
:meth:`DeltaModel.parameterised` returns the position-independent parts computed
once (:mod:`.param`), giving the same numbers much faster, batched.

Units: positions mm; masses kg, stiffness N/m, damping N s/m as in Table 3.1.
Every force term is a parameter times a motion, so the model is unchanged when
all of m, c, b, k are scaled alike: positions may be in mm while the parameters
stay in SI (no conversion needed).  The centre-of-mass offset and ``D_e`` only
enter through ``P_i``, which is independent of their length unit.

State-space realisation (:meth:`DeltaModel.state_space`), 18 states in the order
``[e_A1, e_A2, e_B1, e_B2, e_C1, e_C2, q_A, q_B, q_C, qdot_A.., X2_x.., X2dot_x..]``:
``e`` the electrical filter states (controllable canonical form of Gqd_e per
carriage), ``q`` the carriage positions (deviation from the operating point),
``X2`` the extruder-motor mass position.  Input ``q_d`` (3), output ``q`` (3),
``D = 0``.  With ``m2 = 0`` the ``X2`` states are dropped (12 states).  The
electrical block is position independent and upper-left: ``A`` is block lower
triangular, so the first 6 states evolve independently of the position.
"""


from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ...errors import ProfileError
from ...machines.delta import DeltaKinematics
from ..lti import DiscreteLTI
from .param import ParameterisedDeltaModel
from .parts import DeltaParameters, StateSpace, force_distribution, gfq_continuous, gqd_continuous, zoh

__all__ = ["DeltaModel", "check_stability"]


@dataclass(frozen=True)
class DeltaModel:
    """The joint-space LPV model of Eq. 3.37-3.38 of a delta printer.

    Parameters
    ----------
    params : DeltaParameters
        Table 3.1 values.
    kinematics : DeltaKinematics
        Geometry (column angles and radius, forearm length) for the Jacobian and ``r_i``.
    dt_s : float
        Sample period of the discrete models (ZOH).

    Notes
    -----
    All methods taking ``xyz_mm`` linearise at that nozzle position (Remark 3.3(b)).
    ``joint_frf`` rows are the output carriage, columns the commanded carriage.
    """

    params: DeltaParameters = field(default_factory=DeltaParameters)
    kinematics: DeltaKinematics = field(default_factory=DeltaKinematics)
    dt_s: float = 0.001

    # ---- position-independent -----------------------------------------------------
    @cached_property
    def gqd(self) -> DiscreteLTI:
        """ZOH discretisation of ``Gqd(s)`` (Eq. 3.40), the position-independent part."""
        return DiscreteLTI.from_continuous(*gqd_continuous(self.params), self.dt_s)

    @property
    def n_states(self) -> int:
        """18, or 12 without the extruder-motor mass (``m2 = 0``)."""
        return 18 if self.params.m2_kg > 0 else 12

    def parameterised(self):
        """The same model with the position-independent parts computed once (Sec. 4.2.2).

        Returns
        -------
        ParameterisedDeltaModel
            Batched over positions; the same outputs as this object's methods.
        """
        cached = self.__dict__.get("_parameterised")
        if cached is None:
            cached = ParameterisedDeltaModel(self)
            object.__setattr__(self, "_parameterised", cached)
        return cached

    # ---- position-dependent, direct evaluation --------------------------------------
    def _single(self, xyz_mm) -> np.ndarray:
        p = np.asarray(xyz_mm, dtype=float)
        if p.shape != (3,):
            raise ValueError(f"xyz_mm must be one position of shape (3,), got {p.shape}")
        if not np.all(self.kinematics._arm_heights_sq(p[None]) > 0):
            raise ValueError(f"position {tuple(p.tolist())} mm: a forearm cannot reach it (no model there)")
        return p

    def coupling(self, xyz_mm) -> tuple[np.ndarray, np.ndarray]:
        """``(J, M)`` at a position: the Jacobian ``dX/dq`` (Eq. 3.21) and
        ``M = [J_A^T P_A; J_B^T P_B; J_C^T P_C]`` (Eq. 3.36/3.78), both (3, 3)."""
        p = self._single(xyz_mm)
        jac = self.kinematics.task_jacobian(p)
        pmat = force_distribution(self.params, self.kinematics.tower_angles_rad)
        mrows = np.stack([jac[:, i] @ pmat[i] for i in range(3)])  # J_i = column i of J
        return jac, mrows

    def joint_frf(self, xyz_mm, freq_hz) -> np.ndarray:
        """Continuous frequency response of Eq. 3.38 at ``s = j 2 pi f``, (F, 3, 3).

        Evaluated directly: ``G = [I - GFq M W J]^-1 Gqd`` with ``W`` of Eq. 3.70
        (matrix form) and complex 3x3 solves per frequency.
        """
        pp = self.params
        jac, mrows = self.coupling(xyz_mm)
        s = 2j * np.pi * np.atleast_1d(np.asarray(freq_hz, dtype=float))
        num, den = gqd_continuous(pp)
        gqd = np.polyval(num, s) / np.polyval(den, s)
        fnum, fden = gfq_continuous(pp)
        gfq = np.polyval(fnum, s) / np.polyval(fden, s)
        eye = np.eye(3)
        bmat, kmat = np.diag(pp.be_n_s_m), np.diag(pp.ke_n_m)
        out = np.empty((s.size, 3, 3), dtype=complex)
        for f, sf in enumerate(s):
            bk = bmat * sf + kmat
            inner = pp.m2_kg * sf * sf * eye + bk
            wmat = pp.m1_kg * sf * sf * eye + bk - bk @ np.linalg.solve(inner, bk)  # Eq. 3.70
            loop = eye - gfq[f] * (mrows @ wmat @ jac)
            out[f] = np.linalg.solve(loop, eye) * gqd[f]  # Eq. 3.38
        return out

    def state_space(self, xyz_mm) -> StateSpace:
        """Continuous state-space realisation of Eq. 3.38 at a position (see module doc)."""
        pp = self.params
        jac, mrows = self.coupling(xyz_mm)
        m, c, b, k = pp.carriage_mass_kg, pp.c_n_s_m, pp.b_n_s_m, pp.k_n_m
        d0, d1, d2 = pp.d0_s2, pp.d1_s, pp.d2_s
        bmat, kmat = np.diag(pp.be_n_s_m), np.diag(pp.ke_n_m)
        eye = np.eye(3)
        has2 = pp.m2_kg > 0
        ns = self.n_states
        A = np.zeros((ns, ns))
        B = np.zeros((ns, 3))
        e, q, qd, x2, x2d = slice(0, 6), slice(6, 9), slice(9, 12), slice(12, 15), slice(15, 18)
        ue = np.zeros((3, 6))  # c*du/dt + k*u in terms of the electrical states
        for i in range(3):
            A[2 * i, 2 * i + 1] = 1.0
            A[2 * i + 1, 2 * i] = -d0
            A[2 * i + 1, 2 * i + 1] = -d2
            B[2 * i + 1, i] = 1.0
            ue[i, 2 * i] = c * (-d1 * d0) + k * d0
            ue[i, 2 * i + 1] = c * (d0 - d1 * d2) + k * d1
        mt_inv = np.linalg.inv(m * eye + pp.m1_kg * mrows @ jac)  # carriage + nozzle-holder inertia
        A[q, qd] = eye
        A[qd, e] = mt_inv @ ue
        A[qd, q] = mt_inv @ (-k * eye - (mrows @ kmat @ jac if has2 else 0.0))
        A[qd, qd] = mt_inv @ (-(c + b) * eye - (mrows @ bmat @ jac if has2 else 0.0))
        B[qd, :] = mt_inv * (c * d1)
        if has2:
            m2i = 1.0 / pp.m2_kg
            A[qd, x2] = mt_inv @ mrows @ kmat
            A[qd, x2d] = mt_inv @ mrows @ bmat
            A[x2, x2d] = eye
            A[x2d, q] = m2i * kmat @ jac
            A[x2d, qd] = m2i * bmat @ jac
            A[x2d, x2] = -m2i * kmat
            A[x2d, x2d] = -m2i * bmat
        C = np.zeros((3, ns))
        C[:, q] = eye
        return StateSpace(A, B, C, np.zeros((3, 3)))

    def discrete(self, xyz_mm) -> StateSpace:
        """ZOH discretisation at ``dt_s`` of :meth:`state_space` (the plant sampled at 1 kHz)."""
        ss = self.state_space(xyz_mm)
        ad, bd = zoh(ss.A, ss.B, self.dt_s)
        return StateSpace(ad, bd, ss.C, ss.D, self.dt_s)

    def impulse(self, xyz_mm, n: int) -> np.ndarray:
        """Discrete impulse response at a position, (n, 3, 3) (``h[j][out, in]``, mm per mm)."""
        return self.discrete(xyz_mm).impulse(n)

    def poles(self, xyz_mm) -> np.ndarray:
        """Discrete (z-plane) poles at a position."""
        return self.discrete(xyz_mm).poles()


def check_stability(model: DeltaModel, where: str = "dynamics.delta") -> None:
    """Raise :class:`ProfileError` if the model has a pole on or outside the unit circle at
    any of a ring of workspace positions (centre and 12 rim points, bottom and top)."""
    kin = model.kinematics
    ang = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    rim = kin.printable_radius_mm
    pts = [(0.0, 0.0)] + [(rim * math.cos(a), rim * math.sin(a)) for a in ang]
    xyz = np.array([(x, y, z) for z in kin.z_range_mm for (x, y) in pts])
    poles = model.parameterised().discrete_poles(xyz)
    mag = np.abs(poles)
    bad = np.argwhere(mag >= 1.0 - 1e-9)
    if bad.size:
        i, j = bad[0]
        zpole = poles[i, j]
        s = np.log(zpole) / model.dt_s
        x, y, z = xyz[i]
        raise ProfileError(
            f"{where}: unstable model at X{x:.1f} Y{y:.1f} Z{z:.1f}: pole z = {zpole.real:.6g}{zpole.imag:+.6g}j "
            f"(|z| = {abs(zpole):.6g}, s = {s.real:.4g}{s.imag:+.4g}j rad/s) is not inside the unit circle"
        )
