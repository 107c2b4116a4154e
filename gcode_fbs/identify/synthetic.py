"""Synthetic accelerometer recordings from a known model (for tests and benchmarks).

Simulates what a sensor on the machine would record during a Klipper resonance
test: the commanded acceleration (piecewise constant, :mod:`.excitation`) goes
through a modal position-to-position model (the same model maps commanded to
actual acceleration), optionally through a racking path, and is sampled at the
sensor rate with white noise, quantisation, a bias, gravity and a recording that
starts before the test.  Pure numpy/scipy.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from .excitation import KlipperSweep, command_segments, sample_command

GRAVITY_MM_S2 = 9806.65


def _modal_ss(modes, racking=None):
    """Continuous state space of the sum of modes, in series with an optional racking path.

    ``racking = (freq_hz, damping, gain)`` multiplies by ``gain s^2 w^2/(s^2+2 z w s+w^2)``
    (the H-frame racking model: theta = c_th R(s) s^2 Gxx(s) x_d).
    """
    blocks = []
    for m in modes:
        w = 2 * np.pi * m.freq_hz
        blocks.append((np.array([[0.0, 1.0], [-w * w, -2 * m.damping * w]]),
                       np.array([[0.0], [m.gain * w * w]]), np.array([[1.0, 0.0]])))
    n = 2 * len(blocks)
    a = np.zeros((n, n))
    b = np.zeros((n, 1))
    c = np.zeros((1, n))
    for i, (ai, bi, ci) in enumerate(blocks):
        a[2 * i:2 * i + 2, 2 * i:2 * i + 2] = ai
        b[2 * i:2 * i + 2] = bi
        c[:, 2 * i:2 * i + 2] = ci
    d = np.zeros((1, 1))
    if racking is not None:
        f, z, gain = racking
        w = 2 * np.pi * f
        # gain*w^2*s^2/(s^2+2zws+w^2) = gain*w^2*(1 - (2zws + w^2)/(s^2+2zws+w^2))
        a2 = np.array([[0.0, 1.0], [-w * w, -2 * z * w]])
        b2 = np.array([[0.0], [1.0]])
        c2 = -gain * w * w * np.array([[w * w, 2 * z * w]])
        d2 = np.array([[gain * w * w]])
        a = np.block([[a, np.zeros((n, 2))], [b2 @ c, a2]])
        b = np.vstack((b, np.zeros((2, 1))))
        c = np.hstack((d2 @ c, c2))
    return a, b, c, d


def simulate_response(modes, sweep: KlipperSweep, fs_hz: float, n: int, *, lead_s: float = 0.0,
                      delay_s: float = 0.0, racking=None, oversample: int = 8,
                      state_space=None) -> tuple[np.ndarray, np.ndarray]:
    """Commanded and actual acceleration sampled at ``fs_hz``.

    ``state_space = (A, B, C, D)`` (SISO, continuous) replaces the modal model
    ``modes`` (e.g. a delta's nozzle response at a point,
    :func:`gcode_fbs.identify.delta_fit.task_state_space`).

    The model is simulated at ``oversample * fs_hz`` with the exactly cell-averaged
    command (zero-order hold of the cell means) and point-sampled, so switching
    instants need not fall on samples.  Sample ``k`` is at ``k/fs_hz - lead_s``
    relative to the start of the test.

    Returns
    -------
    command_mm_s2, response_mm_s2 : ndarray (n,)
    """
    end_s, accel = command_segments(sweep)
    fine_fs = fs_hz * oversample
    n_fine = n * oversample
    # u_fine[j] = mean of the command over [t_j, t_j + dt): exactly what a ZOH step
    # from t_j integrates, so y_fine[j] is the response at t_j (up to the cell mean)
    u_fine = sample_command(end_s, accel, fine_fs, n_fine, start_s=-lead_s - delay_s + 0.5 / fine_fs)
    if state_space is not None:
        y_fine = _modal_filter(state_space, u_fine, 1.0 / fine_fs)
    else:
        ad, bd, cd, dd, _ = signal.cont2discrete(_modal_ss(modes, racking), 1.0 / fine_fs, method="zoh")
        z, p, k = signal.ss2zpk(ad, bd, cd, dd)
        y_fine = signal.sosfilt(signal.zpk2sos(z, p, k), u_fine)
        # zpk2sos pads the missing zeros at the origin, which drops the relative-degree delay
        shift = len(p) - len(z)
        y_fine = np.concatenate((np.zeros(shift), y_fine[: y_fine.size - shift]))
    y = y_fine[::oversample][:n]
    u = sample_command(end_s, accel, fs_hz, n, start_s=-lead_s)
    return u, y


def _modal_filter(state_space, u: np.ndarray, dt_s: float) -> np.ndarray:
    """Zero-order-hold response of a SISO state space, one first-order filter per eigenvalue.

    ``x' = A x + B u`` diagonalised, ``A = V diag(lam) V^-1``: each modal state
    ``z_i[k+1] = e^{lam_i T} z_i[k] + (e^{lam_i T} - 1)/lam_i (V^-1 B)_i u[k]`` (exact ZOH),
    ``y[k] = C V z[k] + D u[k]``.  Stays accurate at high oversampling, where a
    high-order transfer function's coefficients do not (a delta's 18 states).
    """
    from scipy import linalg

    a, b, c, d = (np.asarray(m, dtype=float) for m in state_space)
    lam, vec = linalg.eig(a)
    bm = np.linalg.solve(vec, b[:, 0])
    cm = (c @ vec)[0]
    y = np.zeros(u.size)
    for li, bi, ci in zip(lam, bm, cm):
        pole = np.exp(li * dt_s)
        gain = (pole - 1.0) / li * bi if li != 0 else dt_s * bi
        # z[k] from u[0..k-1]: y = C z (the state before this sample's input), as the ZOH step
        zk = signal.lfilter([0.0, gain], [1.0, -pole], u.astype(complex))
        y += (ci * zk).real
    return y + float(d[0, 0]) * u


def klipper_csv_text(accel_xyz_mm_s2: np.ndarray, fs_hz: float, start_s: float = 0.0) -> str:
    """Text of a Klipper ``raw_data`` CSV for the given samples."""
    t = start_s + np.arange(accel_xyz_mm_s2.shape[0]) / fs_hz
    flat = np.column_stack((t, accel_xyz_mm_s2)).ravel().tolist()
    row = "%.6f,%.6f,%.6f,%.6f\n"
    step = 4 * 1024
    parts = ["#time,accel_x,accel_y,accel_z\n"]
    for i in range(0, len(flat), step):  # %-format a block of rows at a time (fast)
        chunk = flat[i:i + step]
        parts.append((row * (len(chunk) // 4)) % tuple(chunk))
    return "".join(parts)


def sensor_noise(rng: np.random.Generator, n: int, noise_std_mm_s2: float,
                 lsb_mm_s2: float = 0.0) -> np.ndarray:
    """White noise of ``n`` samples (the caller adds it, quantises with :func:`quantise`)."""
    return rng.normal(0.0, noise_std_mm_s2, n)


def quantise(x: np.ndarray, lsb_mm_s2: float) -> np.ndarray:
    """Round to the sensor's resolution (no-op for ``lsb_mm_s2 <= 0``)."""
    return np.round(x / lsb_mm_s2) * lsb_mm_s2 if lsb_mm_s2 > 0 else x
