"""Frequency response estimation: H1 with Welch averaging, coherence, time alignment.

Pure numpy/scipy: arrays in, arrays out.

The H1 estimator of the FRF from input ``u`` to output ``y`` is
``H1(f) = S_uy(f) / S_uu(f)`` with Welch-averaged cross and auto spectra; noise
on the output averages out of ``S_uy``.  The coherence
``|S_uy|^2 / (S_uu S_yy)`` (1 for a noise-free linear system) says how much of the
output the input explains at each frequency.  Several recordings of the same
path are combined by summing their spectra before the division.

With commanded acceleration in and measured acceleration out, H1 estimates the
position-to-position plant directly: both signals are the second derivatives of
the positions, and ``s^2 G / s^2 = G``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from ..errors import GcodeFbsError


class FrfError(GcodeFbsError, ValueError):
    """The data do not support an FRF over the requested band."""


@dataclass(frozen=True, slots=True)
class Frf:
    """A measured frequency response.

    Attributes
    ----------
    freq_hz : ndarray (k,)
    h : complex ndarray (k,)
        H1 estimate, output per input.
    coherence : ndarray (k,)
        Magnitude-squared coherence in [0, 1].
    input_psd : ndarray (k,)
        Welch PSD of the input, (input unit)^2/Hz.
    n_segments : int
        Number of Welch segments averaged (over all recordings).
    """

    freq_hz: np.ndarray
    h: np.ndarray
    coherence: np.ndarray
    input_psd: np.ndarray
    n_segments: int

    def band(self, fmin_hz: float, fmax_hz: float) -> Frf:
        """The points with ``fmin_hz <= f <= fmax_hz``."""
        keep = (self.freq_hz >= fmin_hz) & (self.freq_hz <= fmax_hz)
        return Frf(self.freq_hz[keep], self.h[keep], self.coherence[keep], self.input_psd[keep],
                   self.n_segments)


def default_nperseg(fs_hz: float, resolution_hz: float = 0.5) -> int:
    """Welch segment length giving about ``resolution_hz`` frequency spacing."""
    return max(16, int(round(fs_hz / resolution_hz)))


def h1_estimate(pairs: list[tuple[np.ndarray, np.ndarray]], fs_hz: float, *,
                nperseg: int | None = None, overlap: float = 0.5,
                input_samples: str = "mean") -> Frf:
    """H1 FRF estimate and coherence from one or more (input, output) recordings.

    Parameters
    ----------
    pairs : list of (u, y)
        Input and output samples of each recording, equal lengths within a pair,
        all at ``fs_hz``.  Means are removed per Welch segment.
    fs_hz : float
        Sample rate.
    nperseg : int, optional
        Welch segment length (default: 0.5 Hz resolution, capped by the shortest
        recording).
    overlap : float
        Fraction of segment overlap (Hann window).
    input_samples : {"mean", "hold", "point"}
        What an input sample is, relative to the continuous command the model
        refers to (the response is always taken as point samples):
        ``"mean"`` the command's average over the sample cell centred on the
        instant (:func:`gcode_fbs.identify.excitation.sample_command`; the box
        filter ``sinc(f/fs)`` is multiplied back), ``"hold"`` a value held from
        the instant to the next (a zero-order-hold command; ``sinc(f/fs)`` and
        the half-sample lag are divided out), ``"point"`` the command at the
        instant (no correction).

    Returns
    -------
    Frf
    """
    if not pairs:
        raise FrfError("no recordings to estimate an FRF from")
    shortest = min(min(len(u), len(y)) for u, y in pairs)
    if nperseg is None:
        nperseg = default_nperseg(fs_hz)
    nperseg = int(min(nperseg, shortest))
    if nperseg < 16:
        raise FrfError(f"recording too short for an FRF: {shortest} samples")
    noverlap = int(round(overlap * nperseg))
    kw = dict(fs=fs_hz, window="hann", nperseg=nperseg, noverlap=noverlap, detrend="constant")
    suu = syy = suy = None
    n_segments = 0
    for u, y in pairs:
        u = np.asarray(u, dtype=float)
        y = np.asarray(y, dtype=float)
        if u.shape != y.shape:
            raise FrfError(f"input and output lengths differ ({u.size} vs {y.size})")
        f, puu = signal.welch(u, **kw)
        _, pyy = signal.welch(y, **kw)
        _, puy = signal.csd(u, y, **kw)  # scipy: conj(U) * Y
        k = max(1, (u.size - noverlap) // (nperseg - noverlap))
        # weight each recording by its number of segments (scipy returns means)
        suu = puu * k if suu is None else suu + puu * k
        syy = pyy * k if syy is None else syy + pyy * k
        suy = puy * k if suy is None else suy + puy * k
        n_segments += k
    with np.errstate(divide="ignore", invalid="ignore"):
        h = suy / suu
        coh = np.abs(suy) ** 2 / (suu * syy)
    h = np.where(np.isfinite(h), h, 0.0)
    coh = np.clip(np.where(np.isfinite(coh), coh, 0.0), 0.0, 1.0)
    if input_samples == "mean":
        h = h * np.sinc(f / fs_hz)
    elif input_samples == "hold":
        h = h / (np.sinc(f / fs_hz) * np.exp(-1j * np.pi * f / fs_hz))
    elif input_samples != "point":
        raise FrfError(f"input_samples must be 'mean', 'hold' or 'point', got {input_samples!r}")
    return Frf(f, h, coh, suu / n_segments, n_segments)


def check_excitation(frf: Frf, fmin_hz: float, fmax_hz: float, *, rel_floor: float = 1e-4,
                     min_coherence: float = 0.3, min_fraction: float = 0.25, what: str = "input") -> None:
    """Raise :class:`FrfError` naming the frequencies the data do not cover.

    Two checks over ``[fmin_hz, fmax_hz]``: the input PSD must not fall below
    ``rel_floor`` times its median in the band (otherwise nothing was excited
    there), and the coherence must reach ``min_coherence`` on at least
    ``min_fraction`` of the band (otherwise the output is not explained by the
    input: wrong sensor axis, wrong sweep parameters, or a recording of something
    else).  The coherence of a swept test is modest even for good data: the sweep
    passes each frequency for a few segments while the noise is in all of them.
    """
    band = frf.band(fmin_hz, fmax_hz)
    if band.freq_hz.size < 4:
        raise FrfError(f"no FRF points between {fmin_hz:g} and {fmax_hz:g} Hz "
                       f"(resolution {frf.freq_hz[1] - frf.freq_hz[0]:.3g} Hz)")
    floor = rel_floor * np.median(band.input_psd)
    weak = band.input_psd < floor
    if weak.any():
        ranges = _ranges(band.freq_hz, weak)
        text = ", ".join(f"{a:.1f}-{b:.1f} Hz" if b > a else f"{a:.1f} Hz" for a, b in ranges[:4])
        raise FrfError(f"no excitation at some frequencies: the {what} has (almost) no power at "
                       f"{text}; record a sweep covering {fmin_hz:g}-{fmax_hz:g} Hz or narrow the "
                       f"fit band")
    good = band.coherence >= min_coherence
    if good.mean() < min_fraction:
        raise FrfError(
            f"the measured acceleration is not explained by the command: coherence >= "
            f"{min_coherence} on only {100 * good.mean():.0f}% of {fmin_hz:g}-{fmax_hz:g} Hz "
            f"(check the sensor axis, the sweep parameters, and that the recording is of this test)")


def _ranges(freq_hz: np.ndarray, mask: np.ndarray) -> list[tuple[float, float]]:
    padded = np.concatenate(([False], mask, [False]))
    d = np.diff(padded.astype(np.int8))
    starts = np.flatnonzero(d == 1)
    stops = np.flatnonzero(d == -1) - 1
    return [(float(freq_hz[a]), float(freq_hz[b])) for a, b in zip(starts, stops)]


def estimate_offset(command: np.ndarray, measured: np.ndarray, *, min_lag: int | None = None,
                    max_lag: int | None = None) -> tuple[int, float]:
    """Lag of ``measured`` behind ``command`` by cross-correlation.

    Returns the integer lag ``k`` (samples; ``measured[n + k]`` lines up with
    ``command[n]``) maximising ``|r_cy(k)|`` and the normalised correlation at it
    (in [-1, 1]; negative when the measurement is the command's opposite).  Both signals have their means removed.  The peak is biased by
    the plant's own group delay (a few ms for a printer); identification refines
    it with a fitted delay.

    Parameters
    ----------
    command, measured : ndarray
    min_lag, max_lag : int, optional
        Range of ``k`` searched (default: all overlaps).
    """
    u = np.asarray(command, dtype=float) - np.mean(command)
    y = np.asarray(measured, dtype=float) - np.mean(measured)
    n = u.size + y.size - 1
    nfft = 1 << int(np.ceil(np.log2(n)))
    r = np.fft.irfft(np.conj(np.fft.rfft(u, nfft)) * np.fft.rfft(y, nfft), nfft)
    # r[k] for k >= 0 at index k, for k < 0 at nfft + k
    lags = np.concatenate((np.arange(0, y.size), np.arange(-(u.size - 1), 0)))
    vals = np.concatenate((r[: y.size], r[nfft - (u.size - 1):]))
    ok = np.ones(lags.size, bool)
    if min_lag is not None:
        ok &= lags >= min_lag
    if max_lag is not None:
        ok &= lags <= max_lag
    if not ok.any():
        ok[:] = True
    idx = np.flatnonzero(ok)[np.argmax(np.abs(vals[ok]))]
    norm = np.sqrt(np.sum(u * u) * np.sum(y * y))
    return int(lags[idx]), float(vals[idx] / norm) if norm > 0 else 0.0
