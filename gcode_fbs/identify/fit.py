"""Fitting a stable modal model to a measured FRF, and the fit's accuracy (Eq. 3.80).

The model is the profile's modal form (``[dynamics.x] modes = ...``)::

    G(s) = e^{-s tau} * sum_i g_i * w_i^2 / (s^2 + 2 z_i w_i s + w_i^2),   w_i = 2 pi f_i

Peak picking gives starting frequencies and half-power damping; the gains, which
enter linearly, start from a linear least-squares solve; then
``scipy.optimize.least_squares`` refines everything on the complex residual
(real and imaginary parts stacked) with bounds that keep every damping ratio
positive, so every fitted model is stable.  Each point is weighted by the
inverse of its H1 standard deviation, ``~ |H| sqrt((1 - coh) / coh)``, i.e. a
coherence-weighted relative error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize, signal

from ..errors import GcodeFbsError

DAMPING_BOUNDS = (1e-4, 2.0)


class FitError(GcodeFbsError, ValueError):
    """The FRF cannot be fitted with the requested model."""


@dataclass(frozen=True, slots=True)
class Mode:
    """One second-order mode: natural frequency (Hz), damping ratio, static gain."""

    freq_hz: float
    damping: float
    gain: float


@dataclass(frozen=True, slots=True)
class ModalFit:
    """Result of :func:`fit_modes`.

    Attributes
    ----------
    modes : tuple of Mode, sorted by frequency
    delay_s : float
        Fitted pure delay (0 when not fitted).
    accuracy_mag_pct, accuracy_phase_pct : float
        Mean absolute percentage accuracy of magnitude and phase over the fitted
        band (Eq. 3.80).
    accuracy_complex_pct : float
        The same with the complex difference ``|M - P| / |M|``.
    freq_hz : ndarray
        Frequencies the fit used.
    freq_rel_std, damping_log_std : tuple of float
        Standard deviation of each mode's ``log f`` (the relative frequency error)
        and ``log damping`` from the fit's covariance, ``s^2 (J^T J)^-1`` with
        ``s^2`` the weighted residual variance (empty when not computed).
    """

    modes: tuple[Mode, ...]
    delay_s: float
    accuracy_mag_pct: float
    accuracy_phase_pct: float
    accuracy_complex_pct: float
    freq_hz: np.ndarray
    freq_rel_std: tuple[float, ...] = ()
    damping_log_std: tuple[float, ...] = ()


def modal_response(modes, freq_hz, delay_s: float = 0.0) -> np.ndarray:
    """Frequency response of the modal model at ``freq_hz`` (complex ndarray)."""
    s = 2j * np.pi * np.asarray(freq_hz, dtype=float)
    h = np.zeros(s.shape, complex)
    for m in modes:
        w = 2 * np.pi * m.freq_hz
        h += m.gain * w * w / (s * s + 2 * m.damping * w * s + w * w)
    return h * np.exp(-s * delay_s)


def mean_absolute_percentage_accuracy(measured, predicted) -> float:
    """Eq. 3.80: ``100 - mean(|M_f - P_f| / |M_f|) * 100`` over the points given.

    Works on real (magnitudes, phases) or complex arrays; points with ``M_f = 0``
    are skipped.
    """
    m = np.asarray(measured)
    p = np.asarray(predicted)
    ok = np.abs(m) > 0
    if not ok.any():
        return float("nan")
    return float(100.0 - 100.0 * np.mean(np.abs(m[ok] - p[ok]) / np.abs(m[ok])))


def fit_accuracy(h_measured, h_model) -> tuple[float, float, float]:
    """(magnitude, phase, complex) accuracies, Eq. 3.80; phase in unwrapped degrees."""
    mag = mean_absolute_percentage_accuracy(np.abs(h_measured), np.abs(h_model))
    ph_m = np.degrees(np.unwrap(np.angle(h_measured)))
    ph_p = np.degrees(np.unwrap(np.angle(h_model)))
    # put the model's unwrapped phase on the same 360-degree branch as the measurement
    ph_p = ph_p + 360.0 * np.round((ph_m[0] - ph_p[0]) / 360.0) if ph_m.size else ph_p
    phase = mean_absolute_percentage_accuracy(ph_m, ph_p)
    cplx = mean_absolute_percentage_accuracy(h_measured, h_model)
    return mag, phase, cplx


def point_weights(h, coherence) -> np.ndarray:
    """Inverse H1 standard deviation, up to a constant: ``sqrt(coh/(1-coh)) / |H|``."""
    coh = np.clip(np.asarray(coherence, dtype=float), 1e-6, 1 - 1e-6)
    mag = np.maximum(np.abs(h), 1e-12 * max(np.max(np.abs(h)), 1e-300))
    return np.sqrt(coh / (1 - coh)) / mag


def _basis(freq_hz, fz, delay_s):
    s = 2j * np.pi * freq_hz
    cols = []
    for f, z in fz:
        w = 2 * np.pi * f
        cols.append(w * w / (s * s + 2 * z * w * s + w * w))
    return np.column_stack(cols) * np.exp(-s * delay_s)[:, None]


def _linear_gains(freq_hz, h, wts, fz, delay_s, dc_gain=None):
    """Real gains of the modes ``fz`` by weighted least squares; with ``dc_gain``
    given they are constrained to sum to it (the last one is eliminated)."""
    a = _basis(freq_hz, fz, delay_s) * wts[:, None]
    b = h * wts
    if dc_gain is not None:
        b = b - dc_gain * a[:, -1]
        a = a[:, :-1] - a[:, -1:]
        if a.shape[1] == 0:
            return np.array([dc_gain])
    a_ri = np.vstack((a.real, a.imag))
    b_ri = np.concatenate((b.real, b.imag))
    g, *_ = np.linalg.lstsq(a_ri, b_ri, rcond=None)
    if dc_gain is not None:
        g = np.append(g, dc_gain - g.sum())
    return g


def _half_power_damping(freq_hz, mag, i):
    """Damping from the -3 dB width around peak index ``i`` (fallback 0.05)."""
    level = mag[i] / np.sqrt(2)
    lo = i
    while lo > 0 and mag[lo] > level:
        lo -= 1
    hi = i
    while hi < mag.size - 1 and mag[hi] > level:
        hi += 1
    if lo == 0 or hi == mag.size - 1 or hi - lo < 2:
        return 0.05
    width = freq_hz[hi] - freq_hz[lo]
    return float(np.clip(width / (2 * freq_hz[i]), 0.005, 0.5))


def _peak_guesses(freq_hz, h, n):
    mag = np.abs(h)
    smooth = np.convolve(np.pad(mag, 1, mode="edge"), np.ones(3) / 3, mode="valid") if mag.size > 5 else mag
    peaks, props = signal.find_peaks(smooth, prominence=0.02 * smooth.max())
    order = np.argsort(props["prominences"])[::-1] if peaks.size else []
    return [(float(freq_hz[peaks[k]]), _half_power_damping(freq_hz, smooth, peaks[k]))
            for k in list(order)[:n]]


def fit_modes(freq_hz, h, *, n_modes: int = 1, coherence=None, weights=None,
              fit_delay: bool = False, delay_bounds_s: tuple[float, float] = (-0.02, 0.05),
              initial: list[Mode] | None = None, dc_gain: float | None = None) -> ModalFit:
    """Fit ``n_modes`` stable second-order modes (and optionally a delay) to an FRF.

    Parameters
    ----------
    freq_hz : ndarray (k,)
        Frequencies of the points to fit (the band: select it beforehand).
    h : complex ndarray (k,)
        Measured FRF, position per commanded position.
    n_modes : int
        Number of modes.
    coherence : ndarray (k,), optional
        Used for the default weights (see :func:`point_weights`).
    weights : ndarray (k,), optional
        Explicit per-point weights (override ``coherence``).
    fit_delay : bool
        Fit a pure delay bounded by ``delay_bounds_s``.
    initial : list of Mode, optional
        Starting modes instead of peak picking.
    dc_gain : float, optional
        Constrain the static gain ``sum(g_i)`` to this value.  A stepper-driven
        axis reaches its commanded position at rest, so its position-to-position
        model has unit static gain (e.g. Eq. 3.41 at ``s = 0``); fixing it keeps
        a small gain error of the measurement from becoming a scale error of
        every compensated position.

    Returns
    -------
    ModalFit
    """
    freq_hz = np.asarray(freq_hz, dtype=float)
    h = np.asarray(h, dtype=complex)
    if n_modes < 1:
        raise FitError(f"the number of modes must be >= 1, got {n_modes}")
    if freq_hz.size < 3 * n_modes + 2:
        raise FitError(f"{freq_hz.size} FRF points cannot determine {n_modes} modes")
    if weights is None:
        weights = point_weights(h, coherence if coherence is not None else np.full(h.size, 0.99))
    wts = np.asarray(weights, dtype=float)
    fmin, fmax = float(freq_hz.min()), float(freq_hz.max())
    lo_f, hi_f = max(0.5 * fmin, 1e-3), 2.0 * fmax

    if initial is not None:
        guesses = [(m.freq_hz, m.damping) for m in initial]
    else:
        guesses = _peak_guesses(freq_hz, h, n_modes)
    if not guesses:
        raise FitError(f"no resonance peak in the FRF between {fmin:g} and {fmax:g} Hz; "
                       f"widen the band or check the data")
    delay0 = 0.0

    def run(fz, delay0):
        k = len(fz)
        n_g = k - 1 if dc_gain is not None else k  # free gains
        g0 = _linear_gains(freq_hz, h, wts, fz, delay0, dc_gain)[:n_g]
        x0 = np.concatenate([np.log([f for f, _ in fz]), np.log([z for _, z in fz]), g0])
        lb = np.concatenate([np.full(k, np.log(lo_f)), np.full(k, np.log(DAMPING_BOUNDS[0])), np.full(n_g, -np.inf)])
        ub = np.concatenate([np.full(k, np.log(hi_f)), np.full(k, np.log(DAMPING_BOUNDS[1])), np.full(n_g, np.inf)])
        x0[:2 * k] = np.clip(x0[:2 * k], lb[:2 * k] + 1e-9, ub[:2 * k] - 1e-9)
        if fit_delay:
            x0 = np.append(x0, np.clip(delay0, *delay_bounds_s))
            lb = np.append(lb, delay_bounds_s[0])
            ub = np.append(ub, delay_bounds_s[1])

        def model(x):
            gains = x[2 * k:2 * k + n_g]
            if dc_gain is not None:
                gains = np.append(gains, dc_gain - gains.sum())
            modes = [Mode(float(np.exp(x[i])), float(np.exp(x[k + i])), float(gains[i])) for i in range(k)]
            return modes, (float(x[-1]) if fit_delay else 0.0)

        def resid(x):
            modes, tau = model(x)
            r = (modal_response(modes, freq_hz, tau) - h) * wts
            return np.concatenate((r.real, r.imag))

        sol = optimize.least_squares(resid, x0, bounds=(lb, ub), x_scale="jac", max_nfev=400 * x0.size)
        modes, tau = model(sol.x)
        return modes, tau, float(sol.cost), _log_std(sol, k)

    if fit_delay:
        # the phase slope far from resonances gives a starting delay
        delay0 = _delay_guess(freq_hz, h, wts, guesses, delay_bounds_s, dc_gain)
    modes, tau, cost, std = run(guesses, delay0)
    # more modes requested than peaks found: add one where the residual is largest
    while len(modes) < n_modes:
        r = np.abs(modal_response(modes, freq_hz, tau) - h) * wts
        i = int(np.argmax(r))
        fz = [(m.freq_hz, m.damping) for m in modes] + [(float(freq_hz[i]), 0.05)]
        modes, tau, cost, std = run(fz, tau)
    order = sorted(range(len(modes)), key=lambda i: modes[i].freq_hz)
    modes = tuple(modes[i] for i in order)
    acc = fit_accuracy(h, modal_response(modes, freq_hz, tau))
    f_std, z_std = std
    return ModalFit(modes, tau, *acc, freq_hz=freq_hz, freq_rel_std=tuple(f_std[i] for i in order),
                    damping_log_std=tuple(z_std[i] for i in order))


def _log_std(sol, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Standard deviations of the first ``2k`` parameters (``log f``, ``log damping``) of a
    ``least_squares`` solution: ``s^2 (J^T J)^+`` with ``s^2 = 2 cost / (m - p)``."""
    jac = np.asarray(sol.jac, dtype=float)
    m, p = jac.shape
    s2 = 2.0 * float(sol.cost) / max(m - p, 1)
    cov = np.linalg.pinv(jac.T @ jac) * s2
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return std[:k], std[k:2 * k]


def _delay_guess(freq_hz, h, wts, guesses, bounds_s, dc_gain=None):
    """Best delay on a coarse grid for the peak-picked modes (gains by linear LS)."""
    best, best_cost = 0.0, np.inf
    n = max(2, int(np.ceil((bounds_s[1] - bounds_s[0]) / 2e-4)) + 1)
    for tau in np.linspace(bounds_s[0], bounds_s[1], n):
        g = _linear_gains(freq_hz, h, wts, guesses, tau, dc_gain)
        model = _basis(freq_hz, guesses, tau) @ g
        cost = np.sum(np.abs((model - h) * wts) ** 2)
        if cost < best_cost:
            best, best_cost = float(tau), cost
    return best


def fit_delay_and_gains(freq_hz, h, modes, *, coherence=None,
                        delay_bounds_s: tuple[float, float] = (-0.02, 0.05)) -> tuple[float, np.ndarray, float]:
    """Best delay (and linear mode gains) with the modes' frequencies and damping fixed.

    A grid over ``delay_bounds_s`` (0.2 ms steps) with the gains solved by linear
    least squares at each delay, then a bounded scalar refinement around the best
    grid point.  Used to align recordings when the modal shape is known from a
    better one: with frequencies and damping fixed the sign of a gain cannot
    trade against half a period of delay.

    Returns
    -------
    (delay_s, gains, cost)
    """
    freq_hz = np.asarray(freq_hz, dtype=float)
    h = np.asarray(h, dtype=complex)
    wts = point_weights(h, coherence if coherence is not None else np.full(h.size, 0.99))
    fz = [(m.freq_hz, m.damping) for m in modes]

    def cost(tau):
        g = _linear_gains(freq_hz, h, wts, fz, tau)
        r = (_basis(freq_hz, fz, tau) @ g - h) * wts
        return float(np.sum(np.abs(r) ** 2)), g

    step = 2e-4
    grid = np.arange(delay_bounds_s[0], delay_bounds_s[1] + 0.5 * step, step)
    costs = [cost(t)[0] for t in grid]
    t0 = float(grid[int(np.argmin(costs))])
    lo, hi = max(delay_bounds_s[0], t0 - step), min(delay_bounds_s[1], t0 + step)
    res = optimize.minimize_scalar(lambda t: cost(t)[0], bounds=(lo, hi), method="bounded",
                                   options={"xatol": 1e-8})
    tau = float(res.x) if res.fun <= cost(t0)[0] else t0
    c, g = cost(tau)
    return tau, g, c
