"""The plant of a bed-slinger's payload axis: its modes move with the mass deposited on it (pure).

The yardstick ``fbs-payload`` is measured with, so independent of the compensator's
code on purpose: a time-varying integration of each mode's physical state, not the
compensator's mass grid.  Every mode ``g w^2 / (s^2 + 2 zeta w s + w^2)`` of the
empty axis is a mass on a spring; with a payload ``p`` its ``w`` and ``zeta`` are
the profile's law's (``PayloadSettings.mode_at``).  The print is cut where the
law's log-frequency crosses a multiple of ``resolution`` (relative, default 1e-4: 25 times finer than the compensator's grid); on each piece the mode is the exact zero-order-hold discretisation at
the piece's first sample, and its state (position, velocity) carries over the cut
unchanged (the bed keeps its position and velocity when filament lands on it).
At a constant payload this is the plain ZOH simulation of the axis
(``scipy.signal.lsim`` with a held input, see ``tests/test_payload_plant.py``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg

from .kernels import lfilter

__all__ = ["simulate_payload_axis", "simulate_payload_plant", "PayloadAxisStream", "PayloadPlantStream"]

#: relative frequency change at which the integration takes the mode's new parameters
RESOLUTION = 1e-4


def _zoh(w: float, zeta: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Ad, Bd)`` of ``q'' = w^2 (u - q) - 2 zeta w q'``, state ``(q, q')``, input held over ``dt_s``."""
    m = np.zeros((3, 3))
    m[0, 1] = 1.0
    m[1, 0], m[1, 1], m[1, 2] = -w * w, -2.0 * zeta * w, w * w
    e = scipy.linalg.expm(m * dt_s)  # [[Ad, Bd], [0, 1]]
    return e[:2, :2], e[:2, 2]


def _piece(ad: np.ndarray, bd: np.ndarray, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outputs ``q_k`` of ``x_(k+1) = Ad x_k + Bd u_k`` from state ``x`` over inputs ``u``, and the state after."""
    # the same recursion as a transfer function (y = q, strictly proper): lfilter with the
    # direct-form-II-transposed state that reproduces x, then x back from the final state
    a1, a2 = -np.trace(ad), np.linalg.det(ad)
    c = np.array([1.0, 0.0])
    b1 = bd[0]
    b2 = (ad @ bd)[0] + a1 * b1
    obs = np.vstack([c, c @ ad + a1 * c])  # zi = obs @ x (see the module tests)
    y, zf = lfilter([0.0, b1, b2], [1.0, a1, a2], u, zi=obs @ x)
    return y, np.linalg.solve(obs, zf)


class PayloadAxisStream:
    """The payload axis fed in chunks: outputs equal :func:`simulate_payload_axis` of the whole.

    Pieces are bins of ``resolution`` in ``log(f / f_empty)``; a piece's parameters are the
    law's at its first sample, carried across chunks, so the result does not depend on the chunking.
    """

    def __init__(self, payload: Any, dt_s: float, resolution: float = RESOLUTION):
        if payload.delay_s:
            raise NotImplementedError("a delayed payload axis is not simulated")
        self.payload = payload
        self.dt_s = float(dt_s)
        self.resolution = float(resolution)
        self._u0: float | None = None
        self._x = [np.zeros(2) for _ in payload.modes]
        self._bin: int | None = None
        self._zoh: list = []

    def _set_piece(self, payload_kg: float) -> None:
        self._zoh = []
        for f0, z0, _ in self.payload.modes:
            f, z = self.payload.mode_at(f0, z0, payload_kg)
            self._zoh.append(_zoh(2.0 * math.pi * f, z, self.dt_s))

    def push(self, command_mm: np.ndarray, payload_kg: np.ndarray) -> np.ndarray:
        """Outputs (n,) for the next n commands (mm) with the payload (kg) at each."""
        u = np.asarray(command_mm, dtype=float).ravel()
        p = np.asarray(payload_kg, dtype=float).ravel()
        if p.shape != u.shape:
            raise ValueError(f"payload_kg has {p.size} samples for {u.size} commands")
        if u.size == 0:
            return np.zeros(0)
        if not np.all(np.isfinite(p)) or (p.min() + self.payload.empty_mass_kg) <= 0:
            self.payload.mode_at(1.0, 1.0, float(p[~(np.isfinite(p) & (p > -self.payload.empty_mass_kg))][0]))
        if self._u0 is None:
            self._u0 = float(u[0])
        du = u - self._u0
        m0 = float(self.payload.empty_mass_kg)
        # f ~ 1 / sqrt(m0 + p) under both laws: bins of `resolution` in log f
        q = np.floor(-0.5 * np.log1p(p / m0) / self.resolution).astype(np.int64)
        cuts = [0, *(np.flatnonzero(np.diff(q)) + 1).tolist(), u.size]
        y = np.zeros(u.size)
        for a, b in zip(cuts[:-1], cuts[1:]):
            if q[a] != self._bin:
                self._bin = int(q[a])
                self._set_piece(float(p[a]))
            for i, ((ad, bd), (_, _, g)) in enumerate(zip(self._zoh, self.payload.modes)):
                yi, self._x[i] = _piece(ad, bd, self._x[i], du[a:b])
                y[a:b] += g * yi
        return y + sum(g for _, _, g in self.payload.modes) * self._u0  # static response to the rest position


def simulate_payload_axis(payload: Any, command_mm: np.ndarray, payload_kg: np.ndarray, dt_s: float,
                          resolution: float = RESOLUTION) -> np.ndarray:
    """Output of the payload axis for a command, the payload varying along it.

    Parameters
    ----------
    payload : PayloadSettings
        The axis's empty modes (``payload.modes``) and law (``payload.mode_at``).
    command_mm : ndarray (N,)
        Command samples; the axis is at rest at the first one.
    payload_kg : ndarray (N,)
        Mass on the axis at each sample (kg).
    dt_s : float
    resolution : float
        Relative frequency change that starts a new piece of the integration.

    Returns
    -------
    ndarray (N,)
    """
    return PayloadAxisStream(payload, dt_s, resolution).push(command_mm, payload_kg)


def simulate_payload_plant(profile: Any, command_xyz_mm: np.ndarray, payload_kg: np.ndarray) -> np.ndarray:
    """:func:`~.simulate.simulate_plant` of a Cartesian profile with its ``[payload]`` axis mass-varying."""
    from .simulate import simulate_plant  # noqa: PLC0415

    out = simulate_plant(profile, command_xyz_mm)
    pay = profile.payload
    k = "xyz".index(pay.axis)
    out[:, k] = simulate_payload_axis(pay, np.asarray(command_xyz_mm, float)[:, k], payload_kg, profile.sample_period_s)
    return out


class PayloadPlantStream:
    """:class:`~.simulate.PlantStream` of a Cartesian profile with its ``[payload]`` axis mass-varying:
    ``push(command_xyz_mm (n, 3), payload_kg (n,)) -> (n, 3)``."""

    def __init__(self, profile: Any, resolution: float = RESOLUTION):
        from .simulate import PlantStream  # noqa: PLC0415

        self._fixed = PlantStream(profile)
        self._k = "xyz".index(profile.payload.axis)
        self._axis = PayloadAxisStream(profile.payload, profile.sample_period_s, resolution)

    def push(self, command_xyz_mm: np.ndarray, payload_kg: np.ndarray) -> np.ndarray:
        u = np.asarray(command_xyz_mm, dtype=float).reshape(-1, 3)
        out = self._fixed.push(u)
        out[:, self._k] = self._axis.push(u[:, self._k], payload_kg)
        return out
