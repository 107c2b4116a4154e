"""``--compensation fbs-payload``: the payload axis mass-scheduled, the other axes as ``fbs``.

Options: the FBS settings, ``rcond``, ``robust`` and ``robust_weight`` (as ``fbs`` / ``fbs-robust``:
each level solved over the profile's declared uncertainty set); ``freq_step`` (relative frequency
step between the mass levels, default 0.0025); ``max_payload_kg`` (the heaviest payload
the schedule covers, default the axis's empty mass: its frequency then down by 1/sqrt(2)).
The window settings are derived from the empty axis and the other axes, as ``fbs``
derives them, so that before anything is deposited the two modes are the same solve.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ...errors import CompensationError
from ..builders import (
    ROBUST_WEIGHT,
    _AxesCore,
    _flag,
    _lti_plants,
    _positive,
    _robust_impulses,
    _robust_solver,
    _settings,
    _solver,
    _split_options,
    _stable_solvers,
    _update_given,
    check_options,
)
from ..compensator import FbsCompensator, IdentityMap
from ..core.lti import LtiFbsStream, LtiWindowSolver
from ..core.settings import SETTING_NAMES
from .levels import FREQ_STEP, MassLevels
from .stream import ScheduledLtiStream

OPTIONS = ("freq_step", "max_payload_kg")
#: ``robust`` by default: each level (and each other axis) solved over the profile's declared
#: uncertainty set, as ``fbs-robust`` solves its fixed models (multi-model LS, :mod:`..core.robust`)
ROBUST = False


class _PayloadCore(_AxesCore):
    """Independent axes; the payload axis's stream also takes the payload per sample."""

    def __init__(self, streams: list, scheduled: int):
        super().__init__(streams)
        self._k = scheduled  # column of the scheduled stream
        self.payload_kg: np.ndarray | None = None  # set by PayloadCompensator.push for the next push

    def push(self, dev: np.ndarray, xyz: np.ndarray) -> np.ndarray:
        pay, self.payload_kg = self.payload_kg, None
        return self._collect([s.push(dev[:, i], pay) if i == self._k else s.push(dev[:, i])
                              for i, s in enumerate(self._streams)])


class PayloadCompensator(FbsCompensator):
    """:class:`FbsCompensator` whose ``push`` also takes the deposited payload per sample.

    ``push(xyz_mm (n, 3), payload_kg (n,))``; without ``payload_kg`` the last payload is
    held (nothing deposited before the first).  ``takes_payload`` tells the pipeline to
    pass it (:mod:`gcode_fbs.planning.deposition` computes it from E).
    """

    takes_payload = True

    def push(self, xyz_mm: np.ndarray, payload_kg: np.ndarray | None = None) -> np.ndarray:
        if payload_kg is not None:
            pay = np.asarray(payload_kg, dtype=float).ravel()
            if pay.size != np.asarray(xyz_mm).reshape(-1, 3).shape[0]:
                raise CompensationError(f"payload_kg has {pay.size} samples for {np.asarray(xyz_mm).reshape(-1, 3).shape[0]}")
            if not np.all(np.isfinite(pay)):
                raise CompensationError("non-finite deposited mass")
            self.core.payload_kg = pay if pay.size else None
        return super().push(xyz_mm)

    @property
    def levels(self) -> MassLevels:
        return self.core._streams[self.core._k].levels


def build_fbs_payload(profile: Any, options: dict) -> PayloadCompensator:
    """FBS per axis with the ``[payload]`` axis scheduled on the deposited mass."""
    options = dict(options)
    pay = getattr(profile, "payload", None)
    if pay is None or profile.kind != "cartesian":
        raise CompensationError(f"fbs-payload needs a cartesian profile with a [payload] section; "
                                f"{profile.name!r} has {'none' if pay is None else 'a ' + profile.kind + ' kind'}")
    extra_p = {k: options.pop(k) for k in OPTIONS if k in options}
    check_options(options, SETTING_NAMES + ("rcond", "robust", "robust_weight"), "fbs-payload")
    opts, extra = _split_options(options)
    plants = _lti_plants(profile)
    k_axis = "xyz".index(pay.axis)
    if k_axis not in plants:
        raise CompensationError(f"[payload] axis {pay.axis} has no model")
    settings = _settings(profile, list(plants.values()), opts)
    rcond = float(extra.get("rcond", 1e-10))
    settings, solvers = _stable_solvers({"xyz"[i]: p for i, p in plants.items()}, settings, rcond,
                                        _update_given(profile, opts))
    try:
        step = float(extra_p.get("freq_step", FREQ_STEP))
        max_kg = extra_p.get("max_payload_kg")
        max_kg = None if max_kg is None else float(max_kg)
    except (TypeError, ValueError):
        raise CompensationError(f"freq_step and max_payload_kg must be numbers, got {extra_p}") from None

    robust = _flag(extra, "robust", ROBUST)
    weight = _positive(extra, "robust_weight", ROBUST_WEIGHT)
    unc = getattr(profile, "uncertainty", {}) or {}
    if robust:
        solvers = {k: _robust_solver(sol, plants["xyz".index(k)], unc.get(k, ()), weight, rcond, k)
                   for k, sol in solvers.items()}

    def make(plant, s, row0):
        if robust:  # the level's model and the corners of its declared band (nominal first)
            imps, w = _robust_impulses(plant, unc.get(pay.axis, ()), s, weight, pay.axis)
            return LtiWindowSolver(imps, s, row0=row0, rcond=rcond, weights=w)
        sv = _solver(plant, s, rcond, pay.axis)
        return sv if row0 is None or sv.row0 == row0 else type(sv)(sv.impulse, s, row0=row0, rcond=rcond)

    levels = MassLevels(pay, settings, profile.sample_period_s, make, freq_step=step, max_payload_kg=max_kg)
    axes = tuple(sorted(plants))
    streams = [ScheduledLtiStream(levels) if i == k_axis else LtiFbsStream(solvers["xyz"[i]]) for i in axes]
    core = _PayloadCore(streams, axes.index(k_axis))
    pad_s = 1.2 * settings.window_points * profile.sample_period_s
    return PayloadCompensator(core, IdentityMap(axes), settings, "fbs-payload", pad_s)
