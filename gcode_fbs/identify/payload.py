"""A bed-slinger's payload law from fits at two or more known payloads (pure).

A mode of an axis that carries the print (a bed-slinger's y) is a mass on a belt:
with the stiffness ``k`` fixed, ``w^2 (m0 + p) = k`` for the empty moving mass
``m0`` and a payload ``p``, so ``1 / f^2`` is linear in ``p``::

    1 / f_p^2 = (m0 + p) / K,   K = k / (2 pi)^2      ->   m0 = intercept / slope

(least squares over the payloads of the dominant mode, the one of largest gain).
Every mode then scales as ``f = f0 r``, ``r = sqrt(m0 / (m0 + p))``; the damping
ratio as ``zeta = zeta0 r`` with the damping coefficient fixed (law
``"fixed-k-c"``, the default) or stays (``"fixed-k-zeta"``).  The empty-axis
modes ``f0``, ``zeta0`` are the (geometric) means over the payloads of each fit
mapped back to ``p = 0``; their uncertainty is the larger of the fits' own
(:mod:`.uncertainty`) and how far the law misses each fit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import GcodeFbsError
from ..profiles.settings import PAYLOAD_LAWS, ModeUncertainty
from .fit import ModalFit, Mode
from .uncertainty import COVERAGE, band


class PayloadError(GcodeFbsError, ValueError):
    """The fits do not determine a payload law."""


@dataclass(frozen=True, slots=True)
class PayloadFit:
    """The empty axis's modes, the empty moving mass and the law, with the modes' uncertainty."""

    modes: tuple[Mode, ...]
    empty_mass_kg: float
    law: str
    bands: tuple[ModeUncertainty, ...]
    #: largest relative miss of the law's frequency at any of the fits
    freq_residual: float


def fit_payload_law(fits: Sequence[tuple[float, ModalFit]], law: str = "fixed-k-c") -> PayloadFit:
    """The payload law from ``(payload_kg, fit)`` pairs (two or more distinct payloads, same mode count).

    Raises
    ------
    PayloadError
        Fewer than two payloads, a negative payload, mode counts that differ, or
        frequencies that do not fall with the payload (no positive empty mass).
    """
    if law not in PAYLOAD_LAWS:
        raise PayloadError(f"unknown payload law {law!r}; choose from: {', '.join(PAYLOAD_LAWS)}")
    pay = np.array([p for p, _ in fits], dtype=float)
    if np.unique(pay).size < 2:
        raise PayloadError("a payload law needs recordings at two or more different payloads")
    if (pay < 0).any() or not np.isfinite(pay).all():
        raise PayloadError(f"payloads must be >= 0 kg, got {', '.join(f'{p:g}' for p in pay)}")
    n_modes = {len(f.modes) for _, f in fits}
    if len(n_modes) != 1:
        raise PayloadError("the fits at the different payloads have different numbers of modes")
    freq = np.array([[m.freq_hz for m in f.modes] for _, f in fits])
    damp = np.array([[m.damping for m in f.modes] for _, f in fits])
    gains = np.array([[m.gain for m in f.modes] for _, f in fits])
    main = int(np.argmax(np.abs(gains).mean(axis=0)))
    # 1/f^2 = (m0 + p)/K: a line in p; slope 1/K > 0 and intercept m0/K > 0
    slope, intercept = np.polyfit(pay, 1.0 / freq[:, main] ** 2, 1)
    if not (slope > 0 and intercept > 0):
        order = np.argsort(pay)
        text = ", ".join(f"{freq[i, main]:.2f} Hz at {pay[i]:g} kg" for i in order)
        raise PayloadError(f"the mode does not fall with the payload as a mass on a spring does ({text}): "
                           f"no positive empty mass fits; check which recording has which --payload-kg")
    m0 = float(intercept / slope)
    r = np.sqrt(m0 / (m0 + pay))  # f_p = f0 r (k fixed)
    f0 = np.exp(np.mean(np.log(freq / r[:, None]), axis=0))
    z_r = r[:, None] if law == "fixed-k-c" else np.ones_like(r)[:, None]
    z0 = np.exp(np.mean(np.log(damp / z_r), axis=0))
    modes = tuple(Mode(float(f0[i]), float(z0[i]), float(gains[:, i].mean())) for i in range(freq.shape[1]))
    f_miss = np.abs(freq / (f0[None, :] * r[:, None]) - 1.0)
    z_miss = np.abs(np.log(damp / (z0[None, :] * z_r)))
    bands = []
    for i in range(freq.shape[1]):
        f_std = max((f.freq_rel_std[i] for _, f in fits if i < len(f.freq_rel_std)), default=math.inf)
        z_std = max((f.damping_log_std[i] for _, f in fits if i < len(f.damping_log_std)), default=math.inf)
        bands.append(band(max(COVERAGE * f_std, float(f_miss[:, i].max())),
                          max(COVERAGE * z_std, float(z_miss[:, i].max()))))
    return PayloadFit(modes, m0, law, tuple(bands), float(f_miss.max()))
