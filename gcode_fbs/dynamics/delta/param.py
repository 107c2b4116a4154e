"""The parameterised delta model of Sec. 4.2.2: position-independent parts computed once.

In Eq. 4.7 only the Jacobian ``J(X)`` depends on the position; the force sharing
``P_i``, the effector impedance ``W(s)``, ``Gqd`` and ``GFq`` do not.  Here they
(and every constant block of the state-space matrices) are computed once; per
position only ``J`` (closed form, batched), ``M = [J_i^T P_i]`` and one 3x3
inverse remain.  The results equal :class:`~.model.DeltaModel`'s direct
evaluation to rounding (tests check 1e-9 relative).

Everything is batched over positions: ``xyz_mm`` of shape ``(N, 3)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .parts import StateSpace, effector_impedance, force_distribution, gqd_continuous, zoh

__all__ = ["ParameterisedDeltaModel", "ModalForm", "settling_samples", "workspace_grid_xy", "worst_settling_samples"]


@dataclass(frozen=True)
class ModalForm:
    """Modal form of the discrete (ZOH) model at ``N`` positions.

    For ``j >= 1`` the impulse response is
    ``h[j] = sum_r weight[r] * Re(c[:, r] * lam[r]**(j-1) * b[r, :])`` (and ``h[0] = 0``).
    Only one pole of each complex-conjugate pair is kept (``weight`` 2; real
    poles have weight 1; padding columns weight 0).

    Attributes
    ----------
    lam : complex ndarray (N, R)
        Discrete poles ``exp(p T)``.
    c : complex ndarray (N, 3, R)
        ``C V`` (output directions).
    b : complex ndarray (N, R, 3)
        ``diag((exp(pT) - 1)/p) V^-1 B`` (ZOH input directions).
    weight : ndarray (N, R)
    n_fixed : int
        The first ``n_fixed`` columns are the electrical modes, whose poles do not
        depend on the position (the same ``lam`` in every row).
    """

    lam: np.ndarray
    c: np.ndarray
    b: np.ndarray
    weight: np.ndarray
    n_fixed: int = 0

    def impulse(self, n: int) -> np.ndarray:
        """Impulse responses, (N, n, 3, 3)."""
        N, R = self.lam.shape
        h = np.zeros((N, n, 3, 3))
        if n <= 1:
            return h
        pw = np.empty((N, n - 1, R), dtype=complex)  # lam^(j-1), j = 1..n-1
        pw[:, 0] = 1.0
        pw[:, 1:] = self.lam[:, None, :]
        np.cumprod(pw, axis=1, out=pw)
        coef = (self.c.transpose(0, 2, 1)[:, :, :, None] * self.b[:, :, None, :]) * self.weight[:, :, None, None]
        coef = coef.reshape(N, R, 9)  # (N, R, 3 out * 3 in)
        h[:, 1:] = ((pw.real @ coef.real) - (pw.imag @ coef.imag)).reshape(N, n - 1, 3, 3)
        return h

    def tail_bound(self, n, *, skip: int = 0) -> np.ndarray:
        """Upper bound of ``sum_{j > n} |h[j]|`` (max over the 3x3 entries), per position (N,).

        ``skip`` leaves out the first ``skip`` modes (e.g. the ``n_fixed`` electrical
        ones when they are summed exactly elsewhere).
        """
        N = self.lam.shape[0]
        n = np.broadcast_to(np.asarray(n), (N,))
        lam, c, b, w = self.lam[:, skip:], self.c[:, :, skip:], self.b[:, skip:], self.weight[:, skip:]
        mag = np.abs(lam)
        coef = np.abs(c)[:, :, :, None] * np.abs(b)[:, None, :, :]  # (N, 3, R, 3)
        per_mode = w * mag ** n[:, None] / (1.0 - mag)  # sum_{j>n} |lam|^(j-1)
        return np.max(np.sum(coef * per_mode[:, None, :, None], axis=2), axis=(1, 2))

    def taps_for(self, tol: float, n_max: int = 100_000, *, skip: int = 0) -> np.ndarray:
        """Smallest ``n`` per position with :meth:`tail_bound` ``(n, skip=skip) <= tol``, (N,) int."""
        lo = np.zeros(self.lam.shape[0], dtype=np.int64)
        hi = np.full(self.lam.shape[0], n_max, dtype=np.int64)
        while np.any(lo < hi):
            mid = (lo + hi) // 2
            ok = self.tail_bound(mid, skip=skip) <= tol
            hi = np.where(ok, mid, hi)
            lo = np.where(ok, lo, mid + 1)
        return lo


def settling_samples(h: np.ndarray, tol: float) -> np.ndarray:
    """Settling length of impulse responses ``h`` (N, n, 3, 3) at a relative threshold.

    ``1 + max{j : max_oi |h[j, o, i]| > tol * max_{j, o, i} |h|}`` per response (the
    Sec. 4.3.1 criterion); ``n`` itself means "not settled within ``n``".
    """
    mag = np.max(np.abs(h), axis=(2, 3))  # (N, n)
    peak = np.max(mag, axis=1, keepdims=True)
    above = mag > tol * peak
    last = h.shape[1] - 1 - np.argmax(above[:, ::-1], axis=1)
    return np.where(above.any(axis=1), last + 1, 0)


def workspace_grid_xy(kinematics, spacing_mm: float = 5.0, z_mm: float = 0.0) -> np.ndarray:
    """Reachable grid points ``(x, y, z_mm)`` at ``spacing_mm`` over the printable disc, (M, 3).

    The model does not depend on z (the Jacobian depends on x, y only, Eq. 3.21), so
    a planar grid covers the workspace.
    """
    r = kinematics.printable_radius_mm
    ax = np.arange(-np.floor(r / spacing_mm), np.floor(r / spacing_mm) + 1) * spacing_mm
    gx, gy = np.meshgrid(ax, ax, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, float(z_mm))], axis=1)
    return pts[np.asarray(kinematics.reachable(pts), dtype=bool)]


def worst_settling_samples(model, tol: float = 1e-3, spacing_mm: float = 5.0, n_max: int = 2000,
                           batch: int = 256) -> tuple[int, np.ndarray]:
    """Sec. 4.3.1's offline window-length procedure: the worst settling over a workspace grid.

    Parameters
    ----------
    model : DeltaModel
    tol : float
        Relative truncation threshold (see :func:`settling_samples`).
    spacing_mm : float
        Grid spacing (the thesis uses 5 mm).
    n_max : int
        Longest impulse response computed.

    Returns
    -------
    (int, ndarray (3,))
        The worst settling length (samples) and the position where it occurs.
    """
    pm = model.parameterised()
    pts = workspace_grid_xy(model.kinematics, spacing_mm, z_mm=float(model.kinematics.z_range_mm[0]))
    worst, where = -1, pts[0]
    for k0 in range(0, pts.shape[0], batch):
        n_s = settling_samples(pm.impulse_batch(pts[k0:k0 + batch], n_max), tol)
        i = int(np.argmax(n_s))
        if n_s[i] > worst:
            worst, where = int(n_s[i]), pts[k0 + i]
    return worst, where


class ParameterisedDeltaModel:
    """:class:`~.model.DeltaModel` with its position-independent parts precomputed.

    Parameters
    ----------
    model : DeltaModel
        The model to parameterise (its params, kinematics and ``dt_s``).
    """

    def __init__(self, model) -> None:
        self.model = model
        pp, kin = model.params, model.kinematics
        self.dt_s = float(model.dt_s)
        self.n_states = model.n_states
        self._towers = kin.towers_xy_mm
        self._l2 = kin.arm_length_mm ** 2
        self._pmat = force_distribution(pp, kin.tower_angles_rad)  # (3 carriages, 3, 3)
        self._m = pp.carriage_mass_kg
        self._m1 = pp.m1_kg
        self._has2 = pp.m2_kg > 0
        self._be = np.asarray(pp.be_n_s_m, float)
        self._ke = np.asarray(pp.ke_n_m, float)
        c, b, k = pp.c_n_s_m, pp.b_n_s_m, pp.k_n_m
        d0, d1, d2 = pp.d0_s2, pp.d1_s, pp.d2_s
        ns = self.n_states
        a0 = np.zeros((ns, ns))
        b0 = np.zeros((ns, 3))
        ue = np.zeros((3, 6))
        for i in range(3):
            a0[2 * i, 2 * i + 1] = 1.0
            a0[2 * i + 1, 2 * i] = -d0
            a0[2 * i + 1, 2 * i + 1] = -d2
            b0[2 * i + 1, i] = 1.0
            ue[i, 2 * i] = c * (-d1 * d0) + k * d0
            ue[i, 2 * i + 1] = c * (d0 - d1 * d2) + k * d1
        a0[6:9, 9:12] = np.eye(3)
        if self._has2:
            m2i = 1.0 / pp.m2_kg
            a0[12:15, 15:18] = np.eye(3)
            a0[15:18, 12:15] = -m2i * np.diag(self._ke)
            a0[15:18, 15:18] = -m2i * np.diag(self._be)
            self._m2i = m2i
        self._a0, self._b0, self._ue = a0, b0, ue
        self._kq, self._cb, self._cd1 = k, c + b, c * d1
        self._C = np.zeros((3, ns))
        self._C[:, 6:9] = np.eye(3)
        self._D = np.zeros((3, 3))
        self._gqd = gqd_continuous(pp)
        self._dm = np.array([self._m, c + b, k])
        self._frf_cache: tuple[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None

    # ---- per-position pieces ----------------------------------------------------------
    @staticmethod
    def _points(xyz_mm) -> tuple[np.ndarray, bool]:
        p = np.asarray(xyz_mm, dtype=float)
        single = p.ndim == 1
        p = np.atleast_2d(p)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"xyz_mm must have shape (N, 3) or (3,), got {np.shape(xyz_mm)}")
        return p, single

    def coupling(self, xyz_mm) -> tuple[np.ndarray, np.ndarray]:
        """``J = dX/dq`` and ``M = [J_i^T P_i]`` per position, each (N, 3, 3)."""
        p, _ = self._points(xyz_mm)
        dx = p[:, 0:1] - self._towers[None, :, 0]
        dy = p[:, 1:2] - self._towers[None, :, 1]
        h2 = self._l2 - dx * dx - dy * dy
        if not np.all(h2 > 0):
            i = int(np.flatnonzero(~np.all(h2 > 0, axis=1))[0])
            raise ValueError(f"position {tuple(p[i].tolist())} mm: a forearm cannot reach it (no model there)")
        s = np.sqrt(h2)
        jq = np.empty((p.shape[0], 3, 3))  # dq/dX, row i = [-dx_i/S_i, -dy_i/S_i, 1]
        jq[:, :, 0] = -dx / s
        jq[:, :, 1] = -dy / s
        jq[:, :, 2] = 1.0
        jac = np.linalg.inv(jq)  # Eq. 3.21 (J = (dq/dX)^-1)
        mrows = np.einsum("nki,ikl->nil", jac, self._pmat)  # row i: J[:, i]^T P_i
        return jac, mrows

    def state_space_batch(self, xyz_mm) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Continuous ``(A (N,n,n), B (N,n,3), C (3,n), D (3,3))`` per position."""
        jac, mrows = self.coupling(xyz_mm)
        N = jac.shape[0]
        eye = np.eye(3)
        mt_inv = np.linalg.inv(self._m * eye + self._m1 * mrows @ jac)
        A = np.broadcast_to(self._a0, (N,) + self._a0.shape).copy()
        B = np.broadcast_to(self._b0, (N,) + self._b0.shape).copy()
        A[:, 9:12, 0:6] = mt_inv @ self._ue
        if self._has2:
            mk = mrows * self._ke[None, None, :]  # M diag(k)
            mb = mrows * self._be[None, None, :]
            A[:, 9:12, 6:9] = mt_inv @ (-self._kq * eye - mk @ jac)
            A[:, 9:12, 9:12] = mt_inv @ (-self._cb * eye - mb @ jac)
            A[:, 9:12, 12:15] = mt_inv @ mk
            A[:, 9:12, 15:18] = mt_inv @ mb
            A[:, 15:18, 6:9] = self._m2i * self._ke[None, :, None] * jac
            A[:, 15:18, 9:12] = self._m2i * self._be[None, :, None] * jac
        else:
            A[:, 9:12, 6:9] = -self._kq * mt_inv
            A[:, 9:12, 9:12] = -self._cb * mt_inv
        B[:, 9:12, :] = self._cd1 * mt_inv
        return A, B, self._C, self._D

    def state_space(self, xyz_mm) -> StateSpace:
        """Continuous state space at one position (same as ``DeltaModel.state_space``)."""
        A, B, C, D = self.state_space_batch(np.asarray(xyz_mm, float).reshape(1, 3))
        return StateSpace(A[0], B[0], C, D)

    def discrete_batch(self, xyz_mm) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """ZOH ``(Ad (N,n,n), Bd (N,n,3), C, D)`` per position."""
        A, B, C, D = self.state_space_batch(xyz_mm)
        ad, bd = zoh(A, B, self.dt_s)
        return ad, bd, C, D

    def discrete(self, xyz_mm) -> StateSpace:
        """ZOH discrete state space at one position."""
        ad, bd, C, D = self.discrete_batch(np.asarray(xyz_mm, float).reshape(1, 3))
        return StateSpace(ad[0], bd[0], C, D, self.dt_s)

    def impulse(self, xyz_mm, n: int) -> np.ndarray:
        """Impulse response at one position, (n, 3, 3) (state-space recursion)."""
        return self.discrete(xyz_mm).impulse(n)

    def impulse_batch(self, xyz_mm, n: int) -> np.ndarray:
        """Impulse responses at N positions, (N, n, 3, 3) (from :meth:`modal`)."""
        return self.modal(xyz_mm).impulse(n)

    def discrete_poles(self, xyz_mm) -> np.ndarray:
        """z-plane poles ``exp(eig(A) T)`` per position, (N, n_states) complex."""
        A, _, _, _ = self.state_space_batch(xyz_mm)
        return np.exp(np.linalg.eigvals(A) * self.dt_s)

    def modal(self, xyz_mm) -> ModalForm:
        """Modal form of the ZOH model at N positions.

        Uses the block-triangular structure of ``A`` (the 6 electrical states are
        driven by ``q_d`` only): the electrical eigenvectors are the per-carriage
        companion-form ones, extended into the mechanical states by a Sylvester
        solve, and only the 12x12 mechanical block is eigen-decomposed.  (The full
        18x18 eigenvector matrix has condition ~1e9 because the three carriages'
        electrical poles coincide; this keeps it ~1e4.)
        """
        A, B, C, _ = self.state_space_batch(xyz_mm)
        N, ns = A.shape[0], A.shape[1]
        am = A[:, 6:, 6:]
        gam = A[:, 6:, :6]
        bm = B[:, 6:, :].astype(complex)
        cm = C[:, 6:]
        pm_, vm = np.linalg.eig(am)  # (N, ns-6), (N, ns-6, ns-6)
        mu, ve, ve_inv = self._electrical_modes()
        # Electrical eigenvectors [v_e; w], (mu I - A_m) w = Gamma v_e.
        vme = np.empty((N, ns - 6, 6), dtype=complex)
        eye = np.eye(ns - 6)
        for sgn in range(2):
            cols = [2 * i + sgn for i in range(3)]
            rhs = gam @ ve[:, cols]  # (N, ns-6, 3)
            vme[:, :, cols] = np.linalg.solve(mu[sgn] * eye - am, rhs)
        be = ve_inv @ self._b0[:6]  # (6, 3) constant
        vib = np.empty((N, ns, 3), dtype=complex)
        vib[:, :6] = be
        vib[:, 6:] = np.linalg.solve(vm, bm - vme @ be)
        cv = np.concatenate([np.broadcast_to(cm @ vme, (N, 3, 6)), cm @ vm], axis=2)
        p = np.concatenate([np.broadcast_to(mu[np.arange(6) % 2], (N, 6)), pm_], axis=1)  # column 2i+s: mu[s]
        lam = np.exp(p * self.dt_s)
        phi = np.where(np.abs(p) > 0, (lam - 1.0) / np.where(p == 0, 1.0, p), self.dt_s)
        vib = vib * phi[:, :, None]
        imag = p.imag
        tiny = 1e-9 * np.maximum(np.abs(p), 1.0)
        weight = np.where(imag > tiny, 2.0, np.where(np.abs(imag) <= tiny, 1.0, 0.0))
        # Keep only weighted modes: the electrical ones first (same columns in every row),
        # then the mechanical ones packed to the front (count: the max over rows).
        e_keep = np.flatnonzero(weight[0, :6] > 0)
        mech = np.argsort(-weight[:, 6:], axis=1, kind="stable") + 6
        keep = int(np.max(np.sum(weight[:, 6:] > 0, axis=1)))
        order = np.concatenate([np.broadcast_to(e_keep, (N, e_keep.size)), mech[:, :keep]], axis=1)
        take = np.take_along_axis
        return ModalForm(take(lam, order, axis=1), take(cv, order[:, None, :], axis=2),
                         take(vib, order[:, :, None], axis=1), take(weight, order, axis=1), int(e_keep.size))

    def _electrical_modes(self):
        """Per-carriage electrical poles ``mu`` (2,) and the eigenvectors of the 6x6 block."""
        cached = getattr(self, "_emodes", None)
        if cached is None:
            ae = self._a0[:6, :6]
            d0, d2 = -ae[1, 0], -ae[1, 1]
            disc = np.sqrt(complex(d2 * d2 - 4.0 * d0))
            mu = np.array([(-d2 + disc) / 2.0, (-d2 - disc) / 2.0])
            ve = np.zeros((6, 6), dtype=complex)
            for i in range(3):
                for sgn in range(2):
                    ve[2 * i, 2 * i + sgn] = 1.0
                    ve[2 * i + 1, 2 * i + sgn] = mu[sgn]
            cached = (mu, ve, np.linalg.inv(ve))
            self._emodes = cached
        return cached

    # ---- frequency response -------------------------------------------------------------
    def _frf_parts(self, freq_hz: np.ndarray):
        key = freq_hz.tobytes()
        if self._frf_cache is not None and self._frf_cache[0] == key:
            return self._frf_cache[1]
        s = 2j * np.pi * freq_hz
        num, den = self._gqd
        gqd = np.polyval(num, s) / np.polyval(den, s)
        dm = np.polyval(self._dm, s)
        w = effector_impedance(self.model.params, s)  # (F, 3)
        parts = (gqd, dm, w)
        self._frf_cache = (key, parts)
        return parts

    def joint_frf(self, xyz_mm, freq_hz) -> np.ndarray:
        """Continuous frequency response, (F, 3, 3) for one position or (N, F, 3, 3).

        ``G = (D_m I + M W J)^-1 D_m Gqd`` with ``D_m = m s^2 + (c+b) s + k`` (Eq. 3.38
        multiplied through by ``D_m``; ``W``, ``D_m``, ``Gqd`` cached per frequency grid).
        """
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
        p, single = self._points(xyz_mm)
        gqd, dm, w = self._frf_parts(f)
        jac, mrows = self.coupling(p)
        # M W J = sum_j w_j (M[:, j] outer J[j, :]); E_j per position: (N, 3 axes, 3, 3)
        e = mrows.transpose(0, 2, 1)[:, :, :, None] * jac[:, :, None, :]
        lhs = dm[None, :, None, None] * np.eye(3) + np.einsum("fj,njab->nfab", w, e)
        out = np.linalg.solve(lhs, np.broadcast_to(np.eye(3), lhs.shape)) * (dm * gqd)[None, :, None, None]
        return out[0] if single else out
