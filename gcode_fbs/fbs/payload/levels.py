"""The mass grid of a scheduled axis: one LTI window solver per level, built when first used (pure).

Level ``k`` is the model whose frequencies are ``(1 - step)^k`` times the empty
axis's: with the payload law ``f = f0 sqrt(m0 / (m0 + p))`` (stiffness fixed) its
payload is ``p_k = m0 ((1 - step)^(-2k) - 1)``.  A mass ``p`` takes the level
nearest to it in log-frequency, so the model used is within ``step / 2`` of the
law's frequency (0.125 % at the default 0.25 % step).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ...errors import CompensationError
from ..core.lti import STABLE_RADIUS, LtiWindowSolver
from ..core.settings import WindowSettings

#: default relative frequency step between levels
FREQ_STEP = 0.0025


class MassLevels:
    """Lazily built window solvers on the payload grid of one axis.

    Parameters
    ----------
    payload : PayloadSettings
        The axis, its empty mass, modes and law (``payload.plant_at``).
    settings : WindowSettings
    dt_s : float
    make_solver : callable(plant, settings, row0) -> LtiWindowSolver
        Builds one level's solver (the nominal Eq. B.3 solve by default).
    freq_step : float
        Relative frequency step between levels, in (0, 0.1].
    max_payload_kg : float
        Heaviest payload the grid covers; more is an error naming this option.
    """

    def __init__(self, payload: Any, settings: WindowSettings, dt_s: float,
                 make_solver: Callable[..., LtiWindowSolver] | None = None, *,
                 freq_step: float = FREQ_STEP, max_payload_kg: float | None = None):
        if not 0.0 < freq_step <= 0.1:
            raise CompensationError(f"freq_step must be in (0, 0.1], got {freq_step!r}")
        self.payload = payload
        self.settings = settings
        self.dt_s = float(dt_s)
        self.freq_step = float(freq_step)
        self._log_r = math.log1p(-self.freq_step)
        m0 = float(payload.empty_mass_kg)
        self.max_payload_kg = float(m0 if max_payload_kg is None else max_payload_kg)
        if not (self.max_payload_kg >= 0 and math.isfinite(self.max_payload_kg)):
            raise CompensationError(f"max_payload_kg must be >= 0 kg, got {max_payload_kg!r}")
        self._make = make_solver or (lambda plant, s, row0: LtiWindowSolver(_impulse(plant, s), s, row0=row0))
        self._solvers: dict[int, LtiWindowSolver] = {}
        self.max_level = self.level_of(self.max_payload_kg)
        self.row0: int | None = None
        self.row0 = self.solver(0).row0
        # the heaviest level reads the longest past: built now, so the stream can size its buffers
        # and an unstable recursion at the heaviest mass is refused before anything is processed
        self.n_past_max = max(self.solver(0).n_past, self.solver(self.max_level).n_past)

    def payload_of(self, level: int) -> float:
        """Payload (kg) of ``level``: ``m0 ((1 - step)^(-2 k) - 1)``."""
        return float(self.payload.empty_mass_kg * math.expm1(-2.0 * level * self._log_r))

    def level_start_kg(self, level: int) -> float:
        """The lightest payload (kg) :meth:`level_of` puts on ``level`` (half a step below its frequency)."""
        return float(max(0.0, self.payload.empty_mass_kg * math.expm1(-2.0 * (level - 0.5) * self._log_r)))

    def level_of(self, payload_kg: float | np.ndarray) -> Any:
        """The level nearest to ``payload_kg`` in log-frequency (vectorised)."""
        p = np.maximum(np.asarray(payload_kg, dtype=float), 0.0)
        # log(f / f0) = -0.5 log(1 + p / m0) = k log(1 - step)
        k = np.rint(-0.5 * np.log1p(p / self.payload.empty_mass_kg) / self._log_r).astype(np.int64)
        return int(k) if k.ndim == 0 else k

    def solver(self, level: int) -> LtiWindowSolver:
        """The window solver of ``level`` (built on first use; its recursion checked stable)."""
        s = self._solvers.get(level)
        if s is not None:
            return s
        if level > getattr(self, "max_level", level):
            exc = CompensationError(
                f"the deposited mass reached {self.payload_of(level) * 1e3:.0f} g on the {self.payload.axis} axis, past "
                f"the {self.max_payload_kg * 1e3:.0f} g the mass schedule covers: raise the option max_payload_kg")
            exc.payload_kg = self.level_start_kg(level)  # the pipeline names the line where the print got there
            raise exc
        plant = self.payload.plant_at(self.payload_of(level), self.dt_s)
        s = self._make(plant, self.settings, self.row0)
        if self.row0 is not None and s.row0 != self.row0:
            raise CompensationError("internal error: the payload levels' windows start at different rows")
        # an unrolled recursion (recursion_fir not None) has decayed below 1e-13 within 64 windows,
        # so its spectral radius is far below STABLE_RADIUS (0.9^64 ~ 1e-3): the eigenvalues
        # (most of a level's build time) are needed only when it has not
        radius = 0.0 if s.recursion_fir is not None else s.recursion_radius()
        if radius >= STABLE_RADIUS:
            exc = CompensationError(
                f"FBS window recursion of the {self.payload.axis} axis with {self.payload_of(level) * 1e3:.0f} g on it "
                f"is unstable (spectral radius {radius:.3g} >= {STABLE_RADIUS}): lengthen window_points or lower update")
            exc.payload_kg = self.level_start_kg(level)
            raise exc
        self._solvers[level] = s
        return s

    @property
    def built(self) -> int:
        """Levels built so far."""
        return len(self._solvers)


def _impulse(plant: Any, settings: WindowSettings):
    from ..core.filtered import truncate_impulse  # noqa: PLC0415

    try:
        return truncate_impulse(plant, settings.impulse_tolerance)
    except ValueError as exc:
        raise CompensationError(f"payload axis: {exc}") from None
