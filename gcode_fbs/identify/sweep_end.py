"""Where a Klipper resonance test ended, read from the recording itself (pure numpy).

Klipper does not write the test's parameters into ``raw_data_*.csv``; the sweep's
start, rate and amplitude are config values a user rarely changes, but its end
(``max_freq``: 135 Hz since Klipper's sweeping test of Dec 2024, 10000/75 =
133.3 Hz before, ``FREQ_END=`` per test) matters for the fit band.  The command
up to any instant does not depend on the end, so:

1. the test's start is found by cross-correlating the first seconds of the
   command with the recording;
2. the measured acceleration is followed along the sweep's ridge: in short
   windows, the power at the sweep's instantaneous frequency against the power at
   a few frequencies off the ridge (and off its square wave's odd harmonics);
   the last window where the ridge stands clear is the end of the test;
3. the end frequency is snapped to Klipper's defaults or to a whole Hz.

A ridge that fades long before the recording ends (a wrong ``hz_per_sec`` or start)
gives no end.  When the recording stops while the ridge is still clear (Klipper itself stops
recording with the last move) the end is the recording's end if that is close
to one of Klipper's defaults; otherwise the caller's default stays and the
"recording too short" check reports the truncated recording.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .excitation import KlipperSweep, command_segments, pulse_segments, sample_command
from .frf import estimate_offset

#: Klipper's ``max_freq`` defaults: since the sweeping test (Dec 2024), before it, and ``max_freq_z``
KLIPPER_SWEEP_ENDS_HZ = (135.0, 10000.0 / 75.0, 100.0)
#: a sweep cannot run past Klipper's ``maxval`` of ``max_freq``
MAX_SWEEP_END_HZ = 300.0
WINDOW_S = 0.2
STEP_S = 0.1
#: ridge-to-off-ridge power ratio that counts as "the test is running"
RIDGE_RATIO = 8.0
#: frequencies (times the instantaneous one) where the off-ridge power is read;
#: between the odd harmonics 1, 3, 5 of the square-wave pulses
OFF_RIDGE = (0.6, 0.75, 1.5, 2.0, 2.5, 4.0)
ALIGN_SPAN_S = 20.0


@dataclasses.dataclass(frozen=True, slots=True)
class SweepEnd:
    """Result of :func:`infer_sweep_end`.

    ``freq_hz`` is None when nothing could be inferred; ``raw_hz`` the unsnapped
    frequency at the last window of the ridge; ``until_end`` whether the ridge was
    still clear at the end of the recording.
    """

    freq_hz: float | None
    raw_hz: float
    until_end: bool


def _sweep_frequency(end_s, freq, t_s):
    i = np.clip(np.searchsorted(end_s, t_s), 0, end_s.size - 1)
    return freq[i]


def _snap(f_hz: float) -> float:
    for cand in KLIPPER_SWEEP_ENDS_HZ:
        if abs(f_hz - cand) <= 1.0:
            return cand
    return float(round(f_hz))


def infer_sweep_end(measured_mm_s2: np.ndarray, fs_hz: float, sweep: KlipperSweep) -> SweepEnd:
    """Infer ``max_freq_hz`` of the test in a recording (``sweep``'s own end is ignored).

    Parameters
    ----------
    measured_mm_s2 : ndarray (n,)
        The sensor column along the test axis, uniform at ``fs_hz``.
    sweep : KlipperSweep
        The test's other parameters (start, rate, amplitude, sweeping).
    """
    y = np.asarray(measured_mm_s2, dtype=float)
    y = y - y.mean()
    # the test cannot outlast the recording (the sweep's rate is hz_per_sec)
    longest_hz = sweep.min_freq_hz + sweep.hz_per_sec * (y.size / fs_hz + 1.0) + 1.0
    probe = dataclasses.replace(sweep, max_freq_hz=min(MAX_SWEEP_END_HZ, longest_hz))
    end_s, accel = command_segments(probe)
    p_end, _, p_freq = pulse_segments(probe)
    # 1. the start: the first seconds of the command do not depend on its end
    n_head = int(min(ALIGN_SPAN_S, 0.5 * y.size / fs_hz) * fs_hz)
    head = sample_command(end_s, accel, fs_hz, n_head)
    slack = int(0.5 * fs_hz)
    lag, _ = estimate_offset(head, y, min_lag=-slack, max_lag=max(y.size - n_head, 0))
    offset_s = lag / fs_hz
    # 2. the ridge, window by window (sweep time t of each window's centre)
    nwin = int(round(WINDOW_S * fs_hz))
    win = np.hanning(nwin)
    t_last = (y.size - nwin // 2 - 1) / fs_hz - offset_s
    centres = np.arange(max(WINDOW_S, -offset_s + WINDOW_S), t_last, STEP_S)
    if centres.size < 3:
        return SweepEnd(None, float("nan"), False)
    starts = np.round((centres + offset_s) * fs_hz).astype(int) - nwin // 2
    segs = y[starts[:, None] + np.arange(nwin)[None, :]] * win
    f0 = _sweep_frequency(p_end, p_freq, centres)
    tt = np.arange(nwin) / fs_hz

    def power(f):
        return np.abs(np.sum(segs * np.exp(-2j * np.pi * f[:, None] * tt[None, :]), axis=1)) ** 2

    ridge = power(f0)
    nyq = 0.5 * fs_hz
    off = [power(np.minimum(k * f0, 0.95 * nyq)) for k in OFF_RIDGE]
    ratio = ridge / np.maximum(np.median(np.stack(off), axis=0), 1e-300)
    on = ratio > RIDGE_RATIO
    if not on.any():
        return SweepEnd(None, float("nan"), False)
    # the end: the last running window followed by none (tolerate single dropouts)
    last = int(np.flatnonzero(on)[-1])
    raw = float(f0[last])
    until_end = last >= centres.size - 3
    if until_end:
        near = [c for c in KLIPPER_SWEEP_ENDS_HZ if raw - 1.0 <= c <= raw + 2.0]
        return SweepEnd(near[0] if near else None, raw, True)
    # Klipper stops recording with the test's last move: a ridge that fades long before the
    # recording ends means the sweep's other parameters (rate, start) are not the test's
    if t_last - centres[last] > max(3.0, 0.2 * centres[last]):
        return SweepEnd(None, raw, False)
    return SweepEnd(_snap(raw), raw, False)
