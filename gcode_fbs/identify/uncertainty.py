"""A fitted mode's uncertainty as the profile's ``freq_tolerance`` / ``damping_scale`` (pure).

Two sources, the larger wins:

* the fit's covariance (:attr:`~gcode_fbs.identify.fit.ModalFit.freq_rel_std`,
  ``damping_log_std``), times a coverage factor of 3;
* the spread across recordings when several were given: each recording fitted
  alone, the largest deviation of its mode from the pooled fit (the machine
  really varies between recordings, so the band covers each of them, not only
  the mean's standard error).

Floors keep a band from claiming more than a second-order model can know about
a real machine: 1 % in frequency, a factor 1.1 in damping.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ..profiles.settings import ModeUncertainty
from .fit import ModalFit

COVERAGE = 3.0
FREQ_FLOOR = 0.01
DAMPING_FLOOR = math.log(1.1)
#: the schema's bounds (freq_tolerance <= 0.5; damping factors within 1/100 .. 100)
FREQ_CAP = 0.5
DAMPING_CAP = math.log(100.0)


def band(freq_rel: float, damping_log: float) -> ModeUncertainty:
    """A band from a relative frequency half-width and a log-damping half-width (floors, caps, rounding)."""
    tol = min(max(FREQ_FLOOR, freq_rel), FREQ_CAP) if math.isfinite(freq_rel) else FREQ_CAP
    u = min(max(DAMPING_FLOOR, damping_log), DAMPING_CAP) if math.isfinite(damping_log) else DAMPING_CAP
    # round outwards to 4 significant digits so the written band still covers the estimate
    lo = math.floor(math.exp(-u) * 1e4) / 1e4
    hi = math.ceil(math.exp(u) * 1e3) / 1e3
    return ModeUncertainty(math.ceil(tol * 1e4) / 1e4, (max(lo, 1e-4), hi))


def mode_bands(fit: ModalFit, others: Sequence[ModalFit] = ()) -> tuple[ModeUncertainty, ...]:
    """One band per mode of ``fit`` from its covariance and the fits ``others`` of single recordings.

    ``others`` with a different number of modes are ignored (their modes do not pair up).
    """
    out = []
    for i, m in enumerate(fit.modes):
        f_rel = COVERAGE * (fit.freq_rel_std[i] if i < len(fit.freq_rel_std) else math.inf)
        z_log = COVERAGE * (fit.damping_log_std[i] if i < len(fit.damping_log_std) else math.inf)
        for o in others:
            if len(o.modes) == len(fit.modes):
                f_rel = max(f_rel, abs(o.modes[i].freq_hz / m.freq_hz - 1.0))
                z_log = max(z_log, abs(math.log(o.modes[i].damping / m.damping)))
        out.append(band(f_rel, z_log))
    return tuple(out)
