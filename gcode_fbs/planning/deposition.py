"""The mass a print has deposited on its moving axis so far, from E (pure: numpy in, numpy out).

A bed-slinger's bed carries the part being printed: every millimetre of filament
pushed through the nozzle adds ``rho * pi * d^2 / 4`` of mass to it.  The planner's
E is the cumulative machine E (``G92 E0`` does not reset it, see
:mod:`gcode_fbs.gcode.model`), so the filament deposited up to a sample is the
running maximum of E since the start: a retraction lowers E and the prime that
follows returns it to where it was, depositing nothing; only E beyond the highest
value reached so far leaves the nozzle for the first time.

:class:`DepositedMass` streams that schedule chunk by chunk (the pipeline's chunks,
or the whole planned trajectory at once); :func:`deposited_mass_kg` is the one-shot
form.  Both return kg per sample.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["DepositedMass", "deposited_mass_kg", "filament_kg_per_mm", "DEFAULT_DENSITY_G_CM3",
           "DEFAULT_FILAMENT_DIAMETER_MM"]

#: PLA, the fallback when neither the slicer's header nor the profile gives a density
DEFAULT_DENSITY_G_CM3 = 1.24
DEFAULT_FILAMENT_DIAMETER_MM = 1.75


def filament_kg_per_mm(diameter_mm: float, density_g_cm3: float) -> float:
    """Mass of one millimetre of filament (kg): ``rho * pi d^2 / 4`` (g/cm^3 = 1e-6 kg/mm^3)."""
    d, rho = float(diameter_mm), float(density_g_cm3)
    if not (d > 0 and math.isfinite(d) and rho > 0 and math.isfinite(rho)):
        raise ValueError(f"filament diameter {d!r} mm and density {rho!r} g/cm^3 must be positive and finite")
    return rho * 1e-6 * math.pi * d * d / 4.0


class DepositedMass:
    """Deposited mass per sample from the cumulative machine E, streamed.

    Parameters
    ----------
    diameter_mm, density_g_cm3 : float
        The filament (the slicer's header, else the profile's, else 1.75 mm PLA).
    e0_mm : float
        E at the start of the stream (nothing deposited yet).
    """

    def __init__(self, diameter_mm: float = DEFAULT_FILAMENT_DIAMETER_MM,
                 density_g_cm3: float = DEFAULT_DENSITY_G_CM3, e0_mm: float = 0.0):
        self.kg_per_mm = filament_kg_per_mm(diameter_mm, density_g_cm3)
        self._e0 = float(e0_mm)
        self._high = float(e0_mm)  # highest E reached so far

    def push(self, e_mm: np.ndarray) -> np.ndarray:
        """kg deposited up to each sample of ``e_mm`` (cumulative machine E, mm), shape ``(n,)``."""
        e = np.asarray(e_mm, dtype=float).ravel()
        if e.size == 0:
            return np.zeros(0)
        high = np.maximum.accumulate(np.maximum(e, self._high))
        self._high = float(high[-1])
        return (high - self._e0) * self.kg_per_mm

    @property
    def total_kg(self) -> float:
        """kg deposited so far."""
        return (self._high - self._e0) * self.kg_per_mm


def deposited_mass_kg(e_mm: np.ndarray, diameter_mm: float = DEFAULT_FILAMENT_DIAMETER_MM,
                      density_g_cm3: float = DEFAULT_DENSITY_G_CM3) -> np.ndarray:
    """:class:`DepositedMass` over a whole trajectory, starting from its first E."""
    e = np.asarray(e_mm, dtype=float).ravel()
    return DepositedMass(diameter_mm, density_g_cm3, float(e[0]) if e.size else 0.0).push(e)
