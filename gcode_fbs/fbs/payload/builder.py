"""``--compensation fbs-payload``: the payload axis mass-scheduled, the other axes as ``fbs-robust``.

The default (``auto`` on a profile with ``[payload]``) is robust and effort-bounded as the rest of
``auto`` is (issues 16, 19): every level and every other axis solved over the profile's declared
uncertainty set (``fbs-robust``'s multi-model solve, :mod:`..core.robust`, its corners at
:data:`ROBUST_WEIGHT`) and each window kept
within the ``[actuators]`` limits by its effort ladder (:mod:`..core.effort`).  ``robust=off``
and ``effort=off`` give the nominal schedule (each level the fixed-model ``fbs`` solve).

Options: the FBS settings, ``rcond``, ``robust``, ``robust_weight`` (default :data:`ROBUST_WEIGHT`,
``fbs-robust``'s), ``effort`` (as ``fbs-robust``);
``freq_step`` (relative frequency step between the mass levels, default :data:`ROBUST_FREQ_STEP`
robust, :data:`~.levels.FREQ_STEP` nominal); ``max_payload_kg`` (the heaviest payload the schedule
covers, default the axis's empty mass: its frequency then down by 1/sqrt(2)).
The window settings are derived from the empty axis and the other axes, as ``fbs``
derives them, so that before anything is deposited the mode is ``fbs-robust``'s solve
(``fbs``'s with ``robust=off effort=off``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ...errors import CompensationError
from ..builders import ROBUST_WEIGHT as ROBUST_WEIGHT_DEFAULT, AxesCore, check_options, lti_axes
from ..compensator import FbsCompensator, IdentityMap
from ..core.settings import SETTING_NAMES
from .levels import FREQ_STEP, MassLevels
from .stream import ScheduledLtiStream

OPTIONS = ("freq_step", "max_payload_kg")
#: the default: robust and effort-bounded (``auto``), as ``fbs-robust``
ROBUST = True
#: the robust schedule's default level step: the robust solve's error is flat over its band
#: (+-20 % on cartesian_generic), so a level covers a wider mass range (see the README's table)
ROBUST_FREQ_STEP = 0.01
#: the robust schedule's default ``robust_weight`` (every axis): ``fbs-robust``'s, so the schedule is robust to
#: the declared band as the rest of ``auto`` is.  Measured on the PrusaSlicer block (benchmarks/bench_payload.py,
#: max printing contour error early / late, um, on the mass-following plant): 0.5 9.63 / 11.17, 0.1 6.23 / 6.41
#: (the nominal schedule 5.73 / 5.74, fbs 13.43 late, MZV 21.33); but at 0.1 the cube's first layer off the band
#: (f x0.8, damping x0.5) gives 69.5 um, nearly the nominal schedule's 71.3 (0.5: 55.4, MZV 42.6): the lower
#: weight buys the accuracy at the model with the margin the band asks for, so it is an option, not the default
ROBUST_WEIGHT = ROBUST_WEIGHT_DEFAULT


class _PayloadCore(AxesCore):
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
    check_options(options, SETTING_NAMES + ("rcond", "robust", "robust_weight", "effort"), "fbs-payload")
    if "robust_weight" not in options:
        options["robust_weight"] = ROBUST_WEIGHT
    parts = lti_axes(profile, options, robust=ROBUST)
    k_axis = "xyz".index(pay.axis)
    if k_axis not in parts.plants:
        raise CompensationError(f"[payload] axis {pay.axis} has no model")
    try:
        step = float(extra_p.get("freq_step", ROBUST_FREQ_STEP if parts.robust else FREQ_STEP))
        max_kg = extra_p.get("max_payload_kg")
        max_kg = None if max_kg is None else float(max_kg)
    except (TypeError, ValueError):
        raise CompensationError(f"freq_step and max_payload_kg must be numbers, got {extra_p}") from None
    # the empty axis is the axis's own model ([payload] scales [dynamics.<axis>]'s modes): its solver is built
    p0, py = pay.plant_at(0.0, profile.sample_period_s), parts.plants[k_axis]
    same = np.array_equal(p0.b, py.b) and np.array_equal(p0.a, py.a) and p0.delay_samples == py.delay_samples
    levels = MassLevels(pay, parts.settings, profile.sample_period_s, lambda plant: parts.models(plant, pay.axis),
                        freq_step=step, max_payload_kg=max_kg, rcond=parts.rcond,
                        limiter=(lambda sv: parts.limiter(sv, pay.axis)) if parts.effort else None,
                        level0=parts.solvers[pay.axis] if same else None)
    axes = tuple(sorted(parts.plants))
    streams = [ScheduledLtiStream(levels) if i == k_axis else parts.stream("xyz"[i]) for i in axes]
    core = _PayloadCore(streams, axes.index(k_axis))
    pad_s = 1.2 * parts.settings.window_points * profile.sample_period_s
    return PayloadCompensator(core, IdentityMap(axes), parts.settings, "fbs-payload", pad_s)
