"""H-frame racking from two accelerometers at the ends of the bridge (Sec. 2.2.2).

During an x sweep the sensors at ``P1`` (x = ``p1_x_mm``) and ``P2`` (x =
``p2_x_mm``) measure the y accelerations caused by the racking angle; with small
angles (Eq. 2.7)::

    theta_dd = (y1_dd - y2_dd) / L_G,        L_G = p1_x_mm - p2_x_mm

and ``G_x_theta`` is the FRF from commanded x acceleration to ``theta_dd`` (rad
per mm).  The profile's racking model (REFERENCE §1.1, Eq. 2.5-2.6 with
``Delta y = (x_d - pivot) theta``)::

    G_x_theta(s) = c_th * w^2 / (s^2 + 2 z w s + w^2) * s^2 * G_xx(s)

so, with ``G_xx`` identified first, ``G_x_theta / (s^2 G_xx)`` is a single
mode of gain ``c_th`` (rad per mm/s^2).  Each sensor sees
``y_i_dd = (x_i - pivot) theta_dd``, which gives the pivot by least squares.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .fit import fit_accuracy, fit_modes, modal_response
from .frf import Frf, FrfError


@dataclass(frozen=True, slots=True)
class RackingFit:
    """Fitted racking path: ``[dynamics.racking]`` of a profile, plus fit quality."""

    freq_hz: float
    damping: float
    gain_rad_per_mm_s2: float
    pivot_x_mm: float
    accuracy_mag_pct: float
    accuracy_phase_pct: float
    accuracy_complex_pct: float
    #: the racking mode's log-frequency and log-damping standard deviations (fit covariance)
    freq_rel_std: float = float("nan")
    damping_log_std: float = float("nan")


def racking_acceleration(y1_dd_mm_s2, y2_dd_mm_s2, bridge_length_mm: float) -> np.ndarray:
    """Eq. 2.7: racking angular acceleration (rad/s^2) from the two y accelerations."""
    if bridge_length_mm == 0:
        raise FrfError("the two racking sensors must be at different x (L_G = 0)")
    return (np.asarray(y1_dd_mm_s2, dtype=float) - np.asarray(y2_dd_mm_s2, dtype=float)) / bridge_length_mm


def racking_frf(f1: Frf, f2: Frf, p1_x_mm: float, p2_x_mm: float) -> Frf:
    """``G_x_theta`` from the FRFs of the two sensors (Eq. 2.7 per frequency)."""
    if f1.freq_hz.shape != f2.freq_hz.shape or not np.allclose(f1.freq_hz, f2.freq_hz):
        raise FrfError("the two racking recordings give FRFs on different frequency grids "
                       "(different sample rates or lengths)")
    length = p1_x_mm - p2_x_mm
    if length == 0:
        raise FrfError("the two racking sensors must be at different x (L_G = 0)")
    h = (f1.h - f2.h) / length
    return Frf(f1.freq_hz, h, np.minimum(f1.coherence, f2.coherence), f1.input_psd,
               min(f1.n_segments, f2.n_segments))


def fit_racking(f1: Frf, f2: Frf, x_modes, band_hz: tuple[float, float], *, p1_x_mm: float,
                p2_x_mm: float, x_delay_s: float = 0.0,
                pivot_x_mm: float | None = None) -> tuple[RackingFit, Frf]:
    """Fit the racking mode, gain and pivot.

    Parameters
    ----------
    f1, f2 : Frf
        FRFs from commanded x acceleration to the y acceleration at P1 and P2.
    x_modes : sequence of Mode
        The identified x axis ``G_xx``.
    band_hz : (float, float)
        Fit band.
    p1_x_mm, p2_x_mm : float
        x positions of the sensors.
    pivot_x_mm : float, optional
        Use this pivot instead of estimating it.

    Returns
    -------
    (RackingFit, theta_frf)
    """
    theta = racking_frf(f1, f2, p1_x_mm, p2_x_mm)
    b = theta.band(*band_hz)
    s = 2j * np.pi * b.freq_hz
    shape = s * s * modal_response(x_modes, b.freq_hz, x_delay_s)
    fit = fit_modes(b.freq_hz, b.h / shape, n_modes=1, coherence=b.coherence)
    mode = fit.modes[0]
    model = shape * modal_response([mode], b.freq_hz)
    acc = fit_accuracy(b.h, model)
    if pivot_x_mm is None:
        b1, b2 = f1.band(*band_hz), f2.band(*band_hz)
        coh = np.clip(b.coherence, 1e-6, 1 - 1e-6)
        w = coh / (1 - coh) / np.maximum(np.abs(b.h) ** 2, 1e-300)
        # y_i = (x_i - p) theta  ->  p * theta = x_i theta - y_i, least squares in p
        num = sum(np.sum(w * np.real(np.conj(b.h) * (x * b.h - bi.h)))
                  for x, bi in ((p1_x_mm, b1), (p2_x_mm, b2)))
        den = 2.0 * np.sum(w * np.abs(b.h) ** 2)
        pivot_x_mm = float(num / den)
    return RackingFit(mode.freq_hz, mode.damping, mode.gain, float(pivot_x_mm), *acc,
                      freq_rel_std=fit.freq_rel_std[0], damping_log_std=fit.damping_log_std[0]), theta
