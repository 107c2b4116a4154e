"""Filtering B-spline basis functions through a plant's truncated impulse response (Eq. 2.12, App. B).

The bar of Eq. (B.2) -- "the impulse response of the transfer function used for
filtering the B-splines is truncated" -- is made explicit here: the impulse
response is cut after its last sample whose magnitude exceeds a stated fraction
of its peak.  Every uniform basis function is a shift of one kernel, so the
filtered basis matrix of any window is made of shifts of one filtered kernel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...dynamics.lti import impulse_response as _impulse_response


def _coefficients(plant) -> tuple[np.ndarray, np.ndarray]:
    try:
        return np.atleast_1d(np.asarray(plant.b, dtype=float)), np.atleast_1d(np.asarray(plant.a, dtype=float))
    except AttributeError:
        b, a = plant
        return np.atleast_1d(np.asarray(b, dtype=float)), np.atleast_1d(np.asarray(a, dtype=float))


def impulse_response(plant, n_samples: int) -> np.ndarray:
    """First ``n_samples`` of the impulse response of ``plant`` (``b, a`` in scipy's lfilter convention).

    ``plant`` is an object with ``b`` and ``a`` (e.g. ``DiscreteLTI``) or a tuple ``(b, a)``.
    """
    b, a = _coefficients(plant)
    if a.size > 1:  # lfilter's numbers without importing scipy.signal (~0.2-0.3 s; issue 16)
        return _impulse_response(b, a, n_samples)
    from scipy.signal import lfilter  # noqa: PLC0415  (an FIR plant: lfilter's own path)

    u = np.zeros(n_samples)
    if n_samples:
        u[0] = 1.0
    return lfilter(b, a, u)


@dataclass(frozen=True, slots=True)
class TruncatedImpulse:
    """An impulse response cut where it has settled.

    Attributes
    ----------
    h : ndarray
        ``h[k]`` for ``k = 0 .. len(h) - 1``; later samples are treated as zero.
    delay : int
        Index of the first sample whose magnitude exceeds the threshold (the plant's dead time).
    tolerance : float
        Relative threshold used (fraction of ``max |h|``).
    """

    h: np.ndarray
    delay: int
    tolerance: float

    @property
    def length(self) -> int:
        return int(self.h.size)


def truncate_impulse(plant, tolerance: float, max_samples: int = 100_000, preserve_dc: bool = True) -> TruncatedImpulse:
    """Impulse response of ``plant`` truncated after its last sample above ``tolerance * max|h|``.

    Parameters
    ----------
    plant : object with ``b``, ``a`` or tuple ``(b, a)``, or an ndarray that *is* the impulse response (FIR)
    tolerance : float
        Relative truncation threshold, ``0 < tolerance < 1``.
    max_samples : int
        Give up (``ValueError``) if the response has not settled within this many samples.
    preserve_dc : bool
        Restore the plant's static gain (the sum of the untruncated response) after
        truncation by spreading the lost tail over the kept samples in proportion
        to ``|h|``; otherwise a rest position would be reached with a relative error
        of about ``tolerance``.

    Returns
    -------
    TruncatedImpulse
    """
    if not 0.0 < tolerance < 1.0:
        raise ValueError(f"impulse tolerance must be in (0, 1), got {tolerance!r}")
    if isinstance(plant, np.ndarray):
        h = np.asarray(plant, dtype=float)
    else:
        n = 256
        while True:
            h = impulse_response(plant, n)
            peak = np.abs(h).max()
            # settled if the last quarter is far below the threshold
            if peak > 0 and np.abs(h[3 * n // 4:]).max() < tolerance * peak * 1e-2:
                break
            if n >= max_samples:
                raise ValueError(f"impulse response has not settled to {tolerance:g} of its peak within {max_samples} samples")
            n *= 2
    peak = np.abs(h).max()
    if not peak > 0:
        raise ValueError("impulse response is identically zero")
    above = np.flatnonzero(np.abs(h) > tolerance * peak)
    kept = h[: above[-1] + 1].copy()
    if preserve_dc:
        lost = h.sum() - kept.sum()  # the full response has settled: h.sum() is the static gain
        kept += lost * np.abs(kept) / np.abs(kept).sum()
    return TruncatedImpulse(h=kept, delay=int(above[0]), tolerance=float(tolerance))


def settling_samples(plant, tolerance: float) -> int:
    """Samples until the impulse response stays below ``tolerance * max|h|`` (Sec. 4.3.1's window length)."""
    return truncate_impulse(plant, tolerance).length


def filtered_kernel(kernel: np.ndarray, impulse: TruncatedImpulse | np.ndarray) -> np.ndarray:
    """A basis function filtered through the truncated plant: ``kernel * h`` (full convolution)."""
    h = impulse.h if isinstance(impulse, TruncatedImpulse) else np.asarray(impulse, dtype=float)
    return np.convolve(kernel, h)


def shifted_columns(fkernel: np.ndarray, rows: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """Matrix ``M[i, c] = f(rows[i] - shifts[c])`` with ``f`` zero outside ``0 .. len(f) - 1``.

    With ``f`` the filtered kernel and ``shifts = j L`` this is the filtered
    B-spline matrix ``N~`` (Eq. 2.12) of basis functions ``j`` at the given rows.
    """
    idx = np.asarray(rows)[:, None] - np.asarray(shifts)[None, :]
    ok = (idx >= 0) & (idx < fkernel.size)
    out = np.zeros(idx.shape)
    out[ok] = fkernel[idx[ok]]
    return out
