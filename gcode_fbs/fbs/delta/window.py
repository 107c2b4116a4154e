"""Per-window filtered B-spline matrices of the delta's joint-space LPFBS (Eq. 4.1-4.4, 4.9).

Window geometry (the uniform knots of :mod:`..core.bspline`, as in :mod:`..core.lti`):
coefficient ``j`` of carriage ``i`` belongs to the basis function living on
samples ``(j L, (j + m + 1) L)``.  The window of the first still-free coefficient
``J`` holds the ``L_C`` rows ``k0 .. k0 + L_C - 1`` with ``k0 = J L + 1`` (the
first sample the basis ``J`` can influence); its current coefficients are
``J .. J + n - 1`` per carriage (only those whose filtered basis function is
non-zero somewhere in the window), the past ones ``< J`` are committed.

Two ways to filter the basis through the model:

* **modal** (one configuration per window, controllers (c)-(e) and the LTI
  baseline): the impulse response of the discrete (ZOH) model at a configuration
  is ``h[j] = sum_r w_r Re(c_r lam_r^(j-1) b_r)`` (:class:`~gcode_fbs.dynamics.delta.ModalForm`).
  The basis kernel filtered by one pole, ``g_r[t] = sum_(j>=1) lam_r^(j-1) B(t - j)``,
  is computed **once** for the position-independent electrical poles (Gqd_e, the
  ``n_fixed`` leading modes: Fig. 4.2's offline pre-filtering) and per window
  only for the position-dependent mechanical poles; the 3x3 filtered kernels are
  ``F[o, i, t] = sum_r w_r Re(c[o, r] b[r, i] g_r[t])``.
* **per row** (controllers (a) and (b)): every row ``k`` of the window uses the
  impulse response ``h_k`` of the model frozen at that sample's configuration
  (the frozen-model convention of :mod:`gcode_fbs.dynamics.delta_simulate`),
  truncated after ``n_h`` taps in the displacement form (the lost tail mass is
  put at lag 0, so a constant command stays exactly constant).

The discrete model is block triangular (the electrical states are driven by the
command only), so filtering by the electrical part first is exact: no
discretisation of a product of transfer functions is involved.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.bspline import uniform_kernel
from ..core.settings import WindowSettings

__all__ = ["DeltaWindowSettings", "mode_kernels", "modal_filtered_kernels", "current_matrix", "past_matrix",
           "rowwise_filtered_kernels"]


@dataclass(frozen=True, slots=True)
class DeltaWindowSettings(WindowSettings):
    """The window settings of :class:`~gcode_fbs.fbs.core.settings.WindowSettings` (``m``, ``L``,
    ``L_C``, ``n``: the most current coefficients per carriage, ``n_up``) plus the delta's
    switching size, and the index tables every window shares.

    Parameters
    ----------
    switch_coefficients : int
        Past coefficients per carriage that the switching compensation may move
        (Eq. 4.10).
    """

    switch_coefficients: int = 6

    @property
    def row0(self) -> int:
        """First window row relative to ``J L``."""
        return 1

    @property
    def n_cur(self) -> int:
        """Current coefficients per carriage actually solved: those reaching a window row.

        Basis ``c`` (relative to ``J``) first acts at lag 2 (``B(0) = 0`` and the
        model has no feed-through); later ones are identically zero in the window.
        """
        reach = (self.row0 + self.window_points - 3) // self.knot_spacing + 1
        return int(max(1, min(self.coefficients, reach)))

    @property
    def kernel(self) -> np.ndarray:
        return uniform_kernel(self.degree, self.knot_spacing)

    @property
    def n_lags(self) -> int:
        """Lags of the filtered kernel any window needs (current and switch columns)."""
        return self.row0 + self.window_points + (self.switch_coefficients + 1) * self.knot_spacing

    def current_lags(self) -> tuple[np.ndarray, np.ndarray]:
        """``lag[rho, c] = row0 + rho - c L`` and its validity mask (lag >= 0)."""
        rho = np.arange(self.window_points)[:, None]
        c = np.arange(self.n_cur)[None, :]
        lag = self.row0 + rho - c * self.knot_spacing
        return np.maximum(lag, 0), lag >= 0

    def past_lags(self, n_past: int) -> np.ndarray:
        """``lag[rho, q] = row0 + rho + (q + 1) L``: past coefficient ``J - 1 - q``."""
        rho = np.arange(self.window_points)[:, None]
        q = np.arange(n_past)[None, :]
        return self.row0 + rho + (q + 1) * self.knot_spacing


def mode_kernels(lam: np.ndarray, kernel: np.ndarray, n_lags: int) -> np.ndarray:
    """The basis kernel filtered by first-order poles: ``g[..., t] = sum_(j>=1) lam^(j-1) B(t - j)``.

    Parameters
    ----------
    lam : complex ndarray (...,)
        Discrete poles.
    kernel : ndarray (K,)
        ``B(s)``, ``s = 0 .. K - 1``.
    n_lags : int
        ``t = 0 .. n_lags - 1``.

    Returns
    -------
    complex ndarray (..., n_lags)
    """
    lam = np.asarray(lam, dtype=complex)
    pw = np.empty(lam.shape + (n_lags,), dtype=complex)  # lam^t
    pw[..., 0] = 1.0
    if n_lags > 1:
        pw[..., 1:] = lam[..., None]
        np.cumprod(pw, axis=-1, out=pw)
    K = kernel.size
    head = min(n_lags, K + 1)
    # forced part, t = 0 .. K: g[t] = sum_(t' < t) lam^t' B(t - 1 - t') -> pw[:head] @ Toeplitz(B)
    tt = np.arange(head)
    k = tt[None, :] - 1 - tt[:, None]  # B index for (t', t)
    top = np.where((k >= 0) & (k < K), kernel[np.clip(k, 0, K - 1)], 0.0)
    g = np.empty_like(pw)
    g[..., :head] = pw[..., :head] @ top
    if n_lags > head:  # past the kernel's support the response is free: g[t] = lam^(t-K) g[K]
        g[..., head:] = g[..., head - 1:head] * pw[..., 1:n_lags - head + 1]
    return g


def modal_filtered_kernels(c: np.ndarray, b: np.ndarray, weight: np.ndarray, g: np.ndarray) -> np.ndarray:
    """3x3 filtered kernels from a modal form: ``F[..., o, i, t] = sum_r w_r Re(c[o, r] b[r, i] g[r, t])``.

    Parameters
    ----------
    c : complex (W, 3, R)
    b : complex (W, R, 3)
    weight : (W, R)
    g : complex (W, R, T)

    Returns
    -------
    ndarray (W, 3, 3, T)
    """
    coef = (c.transpose(0, 2, 1)[:, :, :, None] * b[:, :, None, :]) * weight[:, :, None, None]  # (W, R, o, i)
    W, R = coef.shape[0], coef.shape[1]
    coef = coef.reshape(W, R, 9).transpose(0, 2, 1)  # (W, 9, R)
    out = coef.real @ g.real - coef.imag @ g.imag  # (W, 9, T)
    return out.reshape(W, 3, 3, g.shape[-1])


def current_matrix(F: np.ndarray, geom: DeltaWindowSettings) -> np.ndarray:
    """``N_C`` of Eq. 4.2/4.9 from 3x3 filtered kernels ``F`` (3, 3, T) of one window.

    Rows ``(o, rho)`` (output carriage, window row), columns ``(i, c)`` (input
    carriage, current coefficient ``J + c``); shape ``(3 L_C, 3 n_cur)``.
    """
    LC, n, L = geom.window_points, geom.n_cur, geom.knot_spacing
    front = (n - 1) * L
    Fp = np.zeros(F.shape[:2] + (front + F.shape[2],))
    Fp[:, :, front:] = F
    so, si, st = Fp.strides
    # view[i, c, o, rho] = Fp[o, i, front + row0 + rho - c L]: copied with rho innermost (contiguous
    # reads), returned transposed (Fortran order: N^T is C-contiguous for the Gram and N^T y)
    view = np.lib.stride_tricks.as_strided(Fp[:, :, front + geom.row0:], shape=(3, n, 3, LC),
                                           strides=(si, -L * st, so, st), writeable=False)
    return np.ascontiguousarray(view).reshape(3 * n, 3 * LC).T


def past_matrix(F: np.ndarray, geom: DeltaWindowSettings, n_past: int) -> np.ndarray:
    """``N_PC`` columns of the last ``n_past`` past coefficients per carriage, (3 L_C, 3 n_past).

    Column ``(i, q)`` is the past coefficient ``J - 1 - q`` of carriage ``i``.
    """
    lag = geom.past_lags(n_past)
    blocks = F[:, :, lag]
    return np.ascontiguousarray(blocks.transpose(0, 2, 1, 3)).reshape(3 * geom.window_points, 3 * n_past)


def rowwise_filtered_kernels(h: np.ndarray, kernel: np.ndarray, n_lags: int) -> np.ndarray:
    """Per-row filtered kernels from truncated impulse responses, displacement form.

    Parameters
    ----------
    h : ndarray (N, n_h, 3, 3)
        Impulse responses (``h[:, 0]`` = 0, no feed-through).
    kernel : ndarray (K,)
    n_lags : int

    Returns
    -------
    ndarray (N, 3, 3, n_lags)
        ``F[k, o, i, t] = sum_(j=1)^(n_h-1) h_k[j, o, i] B(t - j) + tail_k[o, i] B(t)``
        with ``tail_k = I - sum_j h_k[j]`` (the truncated mass at lag 0).
    """
    N, n_h = h.shape[0], h.shape[1]
    tail = np.eye(3)[None] - h.sum(axis=1)  # (N, 3, 3)
    F = np.zeros((N, 3, 3, n_lags))
    hh = h[:, : min(n_h, n_lags)].transpose(0, 2, 3, 1)  # (N, 3, 3, j)
    for s in np.flatnonzero(kernel):  # F[t] += B(s) h[t - s]
        if s < n_lags:
            m = min(hh.shape[-1], n_lags - s)
            F[..., s:s + m] += kernel[s] * hh[..., :m]
    kk = min(kernel.size, n_lags)
    F[..., :kk] += tail[..., None] * kernel[None, None, None, :kk]
    return F

