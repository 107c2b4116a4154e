"""The position-independent pieces of the delta model (Ch. III): Table 3.1 parameters,
Gqd and GFq (Eq. 3.39-3.43, 3.53), the force sharing P_i (Eq. 3.28-3.32), the effector
impedance W(s) (Eq. 3.76), a MIMO state-space container and the ZOH discretisation.

Pure functions of :class:`DeltaParameters`; :mod:`.model` and :mod:`.param` build on them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

__all__ = [
    "DeltaParameters",
    "StateSpace",
    "gqd_continuous",
    "gfq_continuous",
    "force_distribution",
    "effector_impedance",
    "zoh",
]


@dataclass(frozen=True)
class DeltaParameters:
    """Physical parameters of Table 3.1 (SI units, lengths of the CoM offset in mm).

    Parameters
    ----------
    m_c_kg, m_f_kg : float
        Carriage assembly mass and the mass of one forearm pair (Eq. 3.39).
    m1_kg, m2_kg : float
        Nozzle-holder and extruder-motor masses of the two-mass end effector.
    c_n_s_m, b_n_s_m, k_n_m : float
        Belt damping, guideway friction and belt stiffness (Eq. 3.41).
    be_n_s_m, ke_n_m : tuple of 3 floats
        End-effector damping ``b_x, b_y, b_z`` and stiffness ``k_x, k_y, k_z``.
    d0_s2, d1_s, d2_s : float
        Electrical coefficients of Eq. 3.43 (s^-2, s^-1, s^-1).
    delta_mm : tuple of 3 floats
        Centre of mass minus centroid of the effector, ``(δx, δy, δz)`` (Eq. 3.29).
    de_mm : float
        Centroid to forearm reaction point, ``D_e`` (Eq. 3.29).
    """

    m_c_kg: float = 0.179
    m_f_kg: float = 0.032
    m1_kg: float = 0.542
    m2_kg: float = 0.109
    c_n_s_m: float = 5.31
    b_n_s_m: float = 13.4
    k_n_m: float = 1.21e5
    be_n_s_m: tuple[float, float, float] = (20.4, 40.5, 19.6)
    ke_n_m: tuple[float, float, float] = (3.31e3, 7.04e3, 1.29e5)
    d0_s2: float = 1.43e5
    d1_s: float = -212.1
    d2_s: float = 36.2
    delta_mm: tuple[float, float, float] = (10.21, -16.52, 19.31)
    de_mm: float = 39.91

    @property
    def carriage_mass_kg(self) -> float:
        """``m = m_c + m_f / 2`` (Eq. 3.39)."""
        return self.m_c_kg + 0.5 * self.m_f_kg

    @property
    def rhp_zero_rad_s(self) -> float:
        """The electrical zero ``-d0/d1`` (rad/s); positive (right half plane) when ``d1 < 0``."""
        return -self.d0_s2 / self.d1_s if self.d1_s != 0 else math.inf


# ---- position-independent pieces (pure functions) -----------------------------------

def gqd_continuous(p: DeltaParameters) -> tuple[np.ndarray, np.ndarray]:
    """``Gqd(s) = Gqd_m Gqd_e`` (Eq. 3.40-3.43) as (num, den), descending powers of s."""
    m = p.carriage_mass_kg
    num_m = np.array([p.c_n_s_m, p.k_n_m])
    den_m = np.array([m, p.c_n_s_m + p.b_n_s_m, p.k_n_m])
    num_e = np.array([p.d1_s, p.d0_s2])
    den_e = np.array([1.0, p.d2_s, p.d0_s2])
    num, den = np.polymul(num_m, num_e), np.polymul(den_m, den_e)
    return num / den[0], den / den[0]


def gfq_continuous(p: DeltaParameters) -> tuple[np.ndarray, np.ndarray]:
    """``GFq(s) = -1 / (m s^2 + (c + b) s + k)`` (Eq. 3.53), m per N, as (num, den)."""
    m = p.carriage_mass_kg
    return np.array([-1.0]), np.array([m, p.c_n_s_m + p.b_n_s_m, p.k_n_m])


def _skew(r: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def force_distribution(p: DeltaParameters, tower_angles_rad: np.ndarray) -> np.ndarray:
    """The force-sharing matrices ``P_A, P_B, P_C`` (Eq. 3.28-3.32), shape (3, 3, 3).

    ``L = [I I I; S(r_A) S(r_B) S(r_C)]`` with ``r_i`` of Eq. 3.29; the minimum-norm
    solution ``f = L^T (L L^T)^-1 u`` (Eq. 3.31) of ``L f = [W X; 0]``; ``P_i`` is
    rows ``3i..3i+2`` of the first three columns of ``L^+``.  Independent of the
    position and of the length unit of ``r_i``.
    """
    dx, dy, dz = p.delta_mm
    phi = np.asarray(tower_angles_rad, dtype=float)
    r = np.stack([p.de_mm * np.cos(phi) - dx, p.de_mm * np.sin(phi) - dy, np.full(3, -dz)], axis=1)
    big_l = np.zeros((6, 9))
    for i in range(3):
        big_l[0:3, 3 * i:3 * i + 3] = np.eye(3)
        big_l[3:6, 3 * i:3 * i + 3] = _skew(r[i])
    pinv = big_l.T @ np.linalg.inv(big_l @ big_l.T)  # Eq. 3.31
    reduced = pinv[:, 0:3]  # the moment rows of u are zero
    return np.stack([reduced[3 * i:3 * i + 3, :] for i in range(3)])


def effector_impedance(p: DeltaParameters, s: np.ndarray) -> np.ndarray:
    """Diagonal of ``W(s)`` (Eq. 3.76) at complex ``s``, shape (F, 3) (N per m).

    ``w_j = s^2 (m1 m2 s^2 + (m1 + m2)(b_j s + k_j)) / (m2 s^2 + b_j s + k_j)``.
    """
    s = np.atleast_1d(np.asarray(s, dtype=complex))[:, None]
    b = np.asarray(p.be_n_s_m, float)[None, :]
    k = np.asarray(p.ke_n_m, float)[None, :]
    m1, m2 = p.m1_kg, p.m2_kg
    return s * s * (m1 * m2 * s * s + (m1 + m2) * (b * s + k)) / (m2 * s * s + b * s + k)


@dataclass(frozen=True)
class StateSpace:
    """A MIMO state-space model ``x' = A x + B u, y = C x + D u`` (or its ZOH discretisation).

    Attributes
    ----------
    A : ndarray (n, n)
    B : ndarray (n, 3)
    C : ndarray (3, n)
    D : ndarray (3, 3)
    dt_s : float or None
        Sample period of a discrete model, None for a continuous one.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt_s: float | None = None

    def impulse(self, n: int) -> np.ndarray:
        """Discrete impulse response ``h[0] = D, h[j] = C A^(j-1) B``, shape (n, 3, 3)."""
        if self.dt_s is None:
            raise ValueError("impulse() needs a discrete model (use DeltaModel.discrete)")
        h = np.empty((n, self.C.shape[0], self.B.shape[1]))
        if n == 0:
            return h
        h[0] = self.D
        x = self.B.copy()
        for j in range(1, n):
            h[j] = self.C @ x
            x = self.A @ x
        return h

    def poles(self) -> np.ndarray:
        """Eigenvalues of ``A`` (z-plane for a discrete model, s-plane otherwise)."""
        return np.linalg.eigvals(self.A)

    def freqresp(self, freq_hz: np.ndarray) -> np.ndarray:
        """Frequency response, shape (F, 3, 3): ``C (sI - A)^-1 B + D`` with ``s = j w``
        (continuous) or ``z = exp(j w dt)`` (discrete)."""
        w = 2.0 * np.pi * np.atleast_1d(np.asarray(freq_hz, float))
        pts = np.exp(1j * w * self.dt_s) if self.dt_s is not None else 1j * w
        n = self.A.shape[0]
        lhs = pts[:, None, None] * np.eye(n)[None] - self.A[None]
        return self.C[None] @ np.linalg.solve(lhs, np.broadcast_to(self.B, (pts.size,) + self.B.shape)) + self.D


def zoh(A: np.ndarray, B: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation ``(exp(A T), int_0^T exp(A t) dt B)``; batched over
    leading axes (``A`` (..., n, n), ``B`` (..., n, m))."""
    n, m = A.shape[-1], B.shape[-1]
    big = np.zeros(A.shape[:-2] + (n + m, n + m))
    big[..., :n, :n] = A * dt_s
    big[..., :n, n:] = B * dt_s
    e = scipy.linalg.expm(big)
    return e[..., :n, :n], e[..., :n, n:]
