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
from ..core.cache import solver as cached_solver
from ..core.lti import STABLE_RADIUS, LtiWindowSolver, past_count
from ..core.settings import WindowSettings

#: default relative frequency step between levels
FREQ_STEP = 0.0025


class MassLevels:
    """Lazily built window solvers (and effort ladders) on the payload grid of one axis.

    A level is built when the print's mass first reaches it (most prints touch a few), through
    the solver cache (:mod:`..core.cache`), so a compensator built again (after a G28) reuses it.

    Parameters
    ----------
    payload : PayloadSettings
        The axis, its empty mass, modes and law (``payload.plant_at``).
    settings : WindowSettings
    dt_s : float
    models : callable(plant) -> (impulses, weights)
        One level's models: its plant's truncated impulse (nominal, the default) or the plant and
        its band's corners (robust), with their row weights.
    freq_step : float
        Relative frequency step between levels, in (0, 0.1].
    max_payload_kg : float
        Heaviest payload the grid covers; more is an error naming this option.
    rcond : float
    limiter : callable(solver) -> EffortLimiter or None, optional
        The effort ladder of a level's solver (None: effort not bounded).
    level0 : LtiWindowSolver, optional
        The empty axis's solver when the caller has built it (``models`` of the empty axis's plant).
    """

    def __init__(self, payload: Any, settings: WindowSettings, dt_s: float,
                 models: Callable[[Any], tuple[list, list[float]]] | None = None, *,
                 freq_step: float = FREQ_STEP, max_payload_kg: float | None = None, rcond: float = 1e-10,
                 limiter: Callable[[LtiWindowSolver], Any] | None = None, level0: LtiWindowSolver | None = None):
        if not 0.0 < freq_step <= 0.1:
            raise CompensationError(f"freq_step must be in (0, 0.1], got {freq_step!r}")
        self.payload = payload
        self.settings = settings
        self.dt_s = float(dt_s)
        self.freq_step = float(freq_step)
        self.rcond = float(rcond)
        self._log_r = math.log1p(-self.freq_step)
        m0 = float(payload.empty_mass_kg)
        self.max_payload_kg = float(m0 if max_payload_kg is None else max_payload_kg)
        if not (self.max_payload_kg >= 0 and math.isfinite(self.max_payload_kg)):
            raise CompensationError(f"max_payload_kg must be >= 0 kg, got {max_payload_kg!r}")
        self._models = models or (lambda plant: ([_impulse(plant, settings)], [1.0]))
        self._limiter = limiter
        self._solvers: dict[int, LtiWindowSolver] = {} if level0 is None else {0: level0}
        self._imps: dict[int, tuple] = {}  # the models of levels sized but not built (the heaviest)
        self._limiters: dict[int, Any] = {}
        #: windows of every level whose command broke the bound at the ladder's last rung, and the
        #: windows solved at each rung > 0 (one record for all levels' ladders)
        self.failures: list = []
        self.rungs: dict = {}
        self.max_level = self.level_of(self.max_payload_kg)
        self.row0: int | None = None
        self.row0 = self.solver(0).row0
        # the heaviest level reads the longest past (its impulses are the longest): the stream sizes
        # its buffers by it; its solver is built only if the print gets there
        imps, _ = self._imps[self.max_level] = self._models(self._plant(self.max_level))
        L = settings.knot_spacing
        klen = (settings.degree + 1) * L + 1  # the uniform kernel's support (samples)
        self.n_past_max = max(self.solver(0).n_past,
                              *(past_count(klen + i.length - 1, self.row0, L) for i in imps))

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

    def _plant(self, level: int):
        return self.payload.plant_at(self.payload_of(level), self.dt_s)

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
        imps, w = self._imps.pop(level, None) or self._models(self._plant(level))
        kw = {} if self.row0 is None else {"row0": self.row0}  # level 0: the fixed-model solve's own key
        s = cached_solver(LtiWindowSolver, imps, self.settings, rcond=self.rcond, weights=w, **kw)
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

    def limiter(self, level: int):
        """The effort ladder of ``level``'s solver (None without effort bounds); its failures and rung
        counts go to :attr:`failures` and :attr:`rungs`."""
        if self._limiter is None:
            return None
        lim = self._limiters.get(level)
        if lim is None:
            lim = self._limiters[level] = self._limiter(self.solver(level))
            lim.failures, lim.rungs = self.failures, self.rungs
        return lim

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
