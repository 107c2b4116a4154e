"""Identification pipeline: recordings in memory -> FRFs -> fitted models (pure numpy).

Two sources of (command, measurement) pairs:

* Klipper raw data: the command is regenerated from the sweep parameters
  (:mod:`.excitation`) and aligned to the recording in two steps: an integer-sample
  lag from cross-correlation (the recording starts before the test moves), then a
  sub-sample refinement from a delay fitted to that recording's FRF.  Because the
  command is analytic, the refined offset is applied exactly (the command is
  re-integrated over shifted cells).  A Klipper recording's clock is not the
  command's, so any true machine delay ends up in the offset: no delay is fitted
  into the model.
* commanded/measured CSV: same clock, used as is; a delay may be fitted.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..errors import GcodeFbsError
from .excitation import KlipperSweep, command_segments, duration_s, pulse_segments, sample_command
from .fit import ModalFit, Mode, fit_delay_and_gains, fit_modes, modal_response
from .frf import Frf, FrfError, check_excitation, estimate_offset, h1_estimate
from .racking import RackingFit, fit_racking
from .recordings import RecordingError
from .uncertainty import mode_bands

#: measured samples kept after the end of the sweep (ring-down)
TAIL_S = 0.3


@dataclass(frozen=True, slots=True)
class AlignedPair:
    """Command and measurement on one grid, with how they were aligned.

    ``offset_s`` is the time of the test's start in the recording (from its first
    sample, after sub-sample refinement); ``correlation`` the normalised
    cross-correlation peak.
    """

    command_mm_s2: np.ndarray
    measured_mm_s2: np.ndarray
    fs_hz: float
    offset_s: float = 0.0
    correlation: float = float("nan")
    path: str | None = None
    command_start_s: float = 0.0  #: sweep time of the first sample of ``command_mm_s2``
    #: what a command sample is (see :func:`gcode_fbs.identify.frf.h1_estimate`); the
    #: regenerated Klipper command is cell means
    input_samples: str = "mean"


@dataclass(frozen=True, slots=True)
class AxisResult:
    """Identified axis: its FRF, the fit and the alignment of each recording.

    ``static_gain`` is the sum of the fitted gains before any normalisation (the
    measured level relative to the command: sensor scale, or a wrong
    ``accel_per_hz``).  ``per_recording`` holds each recording's own fit when
    there are several (their spread enters :attr:`bands`), ``bands`` the
    uncertainty of each mode (:func:`gcode_fbs.identify.uncertainty.mode_bands`).
    """

    axis: str
    frf: Frf
    fit: ModalFit
    band_hz: tuple[float, float]
    pairs: tuple[AlignedPair, ...] = field(default=())
    static_gain: float = 1.0
    per_recording: tuple[ModalFit, ...] = field(default=())
    bands: tuple = field(default=())


def sweep_frequency_at(sweep: KlipperSweep, t_s: float) -> float:
    """Test frequency at time ``t_s`` after the start of the sweep."""
    end_s, _, freq = pulse_segments(sweep)
    i = int(np.clip(np.searchsorted(end_s, t_s), 0, end_s.size - 1))
    return float(freq[i])


def _regenerate(sweep: KlipperSweep, fs_hz: float, n: int, start_s: float) -> np.ndarray:
    end_s, accel = command_segments(sweep)
    return sample_command(end_s, accel, fs_hz, n, start_s=start_s)


def align_klipper(measured_mm_s2: np.ndarray, fs_hz: float, sweep: KlipperSweep,
                  band_hz: tuple[float, float], *, path: str | None = None) -> AlignedPair:
    """Coarse alignment of a Klipper recording with the regenerated command.

    Finds the lag by cross-correlation, checks the recording covers the part of
    the sweep that excites ``band_hz`` and crops it to the sweep plus a short
    ring-down.

    Raises
    ------
    RecordingError
        If the recording ends (or starts) inside the part of the sweep needed.
    """
    y = np.asarray(measured_mm_s2, dtype=float)
    y = y - y.mean()
    dur = duration_s(sweep)
    n_cmd = int(np.ceil(dur * fs_hz)) + 1
    u_full = _regenerate(sweep, fs_hz, n_cmd, 0.0)
    # the recording should hold the whole test: the test starts between shortly
    # before the first sample and the point where what is left just holds it
    # (searching all lags finds false peaks where a square-wave harmonic of an
    # earlier part of the sweep passes the same frequency)
    slack = int(0.5 * fs_hz)
    max_start = max(y.size - n_cmd, 0) + slack
    lag, corr = estimate_offset(u_full, y, min_lag=-slack, max_lag=max_start)
    offset_s = lag / fs_hz
    t_first = -offset_s                      # sweep time at the first sample
    t_last = (y.size - 1) / fs_hz - offset_s  # sweep time at the last sample
    # frequencies the sweep needs for the band: its fundamental passes fmin..fmax
    f_lo, f_hi = band_hz
    f_start = sweep_frequency_at(sweep, max(t_first, 0.0))
    f_end = sweep_frequency_at(sweep, min(t_last, dur))
    if t_last < dur and f_end < f_hi:
        raise RecordingError(
            f"recording too short: it ends {dur - t_last:.2f} s before the sweep does, at "
            f"{f_end:.1f} Hz, but the fit band goes to {f_hi:g} Hz (record the whole test, or "
            f"check --sweep-max-hz/--hz-per-sec)", path=path)
    if t_first > 0 and f_start > f_lo:
        raise RecordingError(
            f"recording starts {t_first:.2f} s after the sweep did, at {f_start:.1f} Hz, but the "
            f"fit band starts at {f_lo:g} Hz", path=path)
    i0 = max(0, lag)
    i1 = min(y.size, lag + n_cmd + int(TAIL_S * fs_hz))
    ycrop = y[i0:i1]
    start = (i0 - lag) / fs_hz
    u = _regenerate(sweep, fs_hz, ycrop.size, start)
    return AlignedPair(u, ycrop - ycrop.mean(), fs_hz, offset_s, corr, path, start)


def _shift(pair: AlignedPair, sweep: KlipperSweep, delay_s: float) -> AlignedPair:
    """Re-integrate the command so that it lags a further ``delay_s`` behind."""
    start = pair.command_start_s - delay_s
    u = _regenerate(sweep, pair.fs_hz, pair.measured_mm_s2.size, start)
    return dataclasses.replace(pair, command_mm_s2=u, offset_s=pair.offset_s + delay_s, command_start_s=start)


def frf_of(pairs, nperseg: int | None = None) -> Frf:
    """Pooled H1 of several aligned pairs (same sample rate, same ``input_samples``)."""
    rates = np.array([p.fs_hz for p in pairs])
    # sensors' clocks differ slightly; each command is regenerated on its own
    # recording's grid, so pooling only needs the frequency bins to agree
    if rates.max() > rates.min() * (1 + 1e-3):
        raise RecordingError(
            "recordings have different sample rates ("
            + ", ".join(f"{p.path or '?'}: {p.fs_hz:.2f} Hz" for p in pairs)
            + "); identify them separately")
    return h1_estimate([(p.command_mm_s2, p.measured_mm_s2) for p in pairs], float(rates.mean()),
                       nperseg=nperseg, input_samples=pairs[0].input_samples)


def identify_axis(axis: str, pairs: list[AlignedPair], band_hz: tuple[float, float], *,
                  n_modes: int = 1, sweep: KlipperSweep | None = None, fit_delay: bool = False,
                  nperseg: int | None = None, unit_static_gain: bool = True) -> AxisResult:
    """Fit ``n_modes`` modes to the pooled FRF of ``pairs``.

    With ``sweep`` given (Klipper recordings aligned by :func:`align_klipper`),
    each recording's offset is first refined by a delay fitted to its own FRF,
    then the aligned recordings are pooled and fitted without delay.
    With ``unit_static_gain`` the fitted gains are scaled to sum to 1: a
    stepper-driven axis reaches its command at rest, so a level error of the
    measurement (sensor sensitivity, typically a few %, or a wrong
    ``accel_per_hz``) must not become a scale error of every compensated
    position; the frequencies and damping come from the free fit either way.
    """
    singles = []
    if sweep is not None:
        refined = []
        for p in pairs:
            f = frf_of([p], nperseg)
            _check(f, band_hz, p.path)
            b = f.band(*band_hz)
            one = fit_modes(b.freq_hz, b.h, n_modes=n_modes, coherence=b.coherence, fit_delay=True)
            _check_polarity(one, axis, p.path)
            singles.append(one)
            refined.append(_shift(p, sweep, one.delay_s))
        pairs = refined
        fit_delay = False
    elif len(pairs) > 1:
        for p in pairs:  # each alone, for the spread (a recording too poor alone only adds to the pool)
            b = frf_of([p], nperseg).band(*band_hz)
            try:
                singles.append(fit_modes(b.freq_hz, b.h, n_modes=n_modes, coherence=b.coherence,
                                         fit_delay=fit_delay, delay_bounds_s=(0.0, 0.05)))
            except GcodeFbsError:
                pass
    frf = frf_of(pairs, nperseg)
    _check(frf, band_hz, pairs[0].path if len(pairs) == 1 else None)
    b = frf.band(*band_hz)
    fit = fit_modes(b.freq_hz, b.h, n_modes=n_modes, coherence=b.coherence, fit_delay=fit_delay,
                    delay_bounds_s=(0.0, 0.05))
    static = _check_polarity(fit, axis, pairs[0].path if len(pairs) == 1 else None)
    if unit_static_gain:
        if not 0.5 <= static <= 2.0:
            raise RecordingError(
                f"the measured acceleration is {static:.2f} times the command at low frequency: "
                f"check --accel-per-hz (and the other sweep parameters) against the test that was "
                f"run, and the sensor's scale", path=pairs[0].path if len(pairs) == 1 else None)
        fit = dataclasses.replace(fit, modes=tuple(dataclasses.replace(m, gain=m.gain / static)
                                                   for m in fit.modes))
    singles = tuple(singles) if len(pairs) > 1 else ()
    return AxisResult(axis, frf, fit, band_hz, tuple(pairs), static, singles, mode_bands(fit, singles))


def _check_polarity(fit: ModalFit, axis: str, path) -> float:
    """The fit's static gain, checked positive.

    A position-to-position axis model has a positive static gain; a negative one
    means the measurement is the command's opposite (the cross-correlation peak's
    sign is not reliable for this: the peak can fall on a negative lobe of the
    resonance's oscillation)."""
    static = float(sum(m.gain for m in fit.modes))
    if static < 0:
        raise RecordingError(
            f"the measured acceleration is the opposite of the command (static gain {static:.2f}): "
            f"the sensor axis is reversed; use --sensor-axis -{axis} (or fix Klipper's axes_map)",
            path=path)
    return static


def _check(frf: Frf, band_hz, path) -> None:
    try:
        check_excitation(frf, *band_hz)
    except FrfError as exc:
        exc.located(path)
        raise


def identify_racking(pairs_p1: list[AlignedPair], pairs_p2: list[AlignedPair],
                     x_modes: tuple[Mode, ...], band_hz: tuple[float, float], *,
                     p1_x_mm: float, p2_x_mm: float, sweep: KlipperSweep | None = None,
                     nperseg: int | None = None, x_delay_s: float = 0.0) -> tuple[RackingFit, Frf, tuple]:
    """Racking of an H-frame from y accelerations at the bridge ends during an x sweep.

    See :func:`gcode_fbs.identify.racking.fit_racking`.  For Klipper recordings
    each is re-aligned by a delay fitted to its own FRF with the racking model
    shape (Klipper cannot align both on one clock).

    Returns
    -------
    (RackingFit, theta_frf, (pairs_p1, pairs_p2))
    """
    if sweep is not None:
        # each recording alone gives a racking mode and a delay; the mode of the
        # best-fitting one then fixes the shape while each delay is re-estimated
        # (alone, a noisy recording can trade the sign of its gain for half a
        # period of delay)
        bands, fits = [], []
        for p in (*pairs_p1, *pairs_p2):
            f = frf_of([p], nperseg)
            _check(f, band_hz, p.path)
            b = f.band(*band_hz)
            shape = _racking_shape(b.freq_hz, x_modes, x_delay_s)
            bands.append((b, shape))
            fits.append(fit_modes(b.freq_hz, b.h / shape, n_modes=1, coherence=b.coherence,
                                  fit_delay=True))
        ref = max(fits, key=lambda ft: ft.accuracy_complex_pct).modes
        shifted = []
        for p, (b, shape) in zip((*pairs_p1, *pairs_p2), bands):
            tau, _, _ = fit_delay_and_gains(b.freq_hz, b.h / shape, ref, coherence=b.coherence)
            shifted.append(_shift(p, sweep, tau))
        pairs_p1, pairs_p2 = shifted[:len(pairs_p1)], shifted[len(pairs_p1):]
    f1 = frf_of(pairs_p1, nperseg)
    f2 = frf_of(pairs_p2, nperseg)
    for f, group in ((f1, pairs_p1), (f2, pairs_p2)):
        _check(f, band_hz, group[0].path if len(group) == 1 else None)
    fit, theta = fit_racking(f1, f2, x_modes, band_hz, p1_x_mm=p1_x_mm, p2_x_mm=p2_x_mm,
                             x_delay_s=x_delay_s)
    return fit, theta, (tuple(pairs_p1), tuple(pairs_p2))


def _racking_shape(freq_hz, x_modes, x_delay_s=0.0):
    s = 2j * np.pi * freq_hz
    return s * s * modal_response(x_modes, freq_hz, x_delay_s)
