"""The robust set of the delta LPFBS (issue 16): several models' past predictions at once (a mixin of
:class:`~.lpv.DeltaLpvStream`; the solves cached on the model grid are :mod:`.grid`'s).

The robust window least squares stacks, per window, the rows of the nominal model and of each
corner of the profile's uncertainty band (the mechanical part's frequency x(1 -+ tol), scaled
as :func:`gcode_fbs.dynamics.mismatch.scale_dynamics` scales it), each on its own target
``x_d - y_P,k`` (the model's own prediction of the committed past, Eq. 4.3-4.4), with weight
``w_k``: ``sum_k w_k^2 N_k^T N_k p = sum_k w_k^2 N_k^T q_k`` (one Gram, factorised by
Cholesky QR, Eq. 4.25).  With no corner (a band of zero width) it is the nominal solve.

Pure numpy.
"""

from __future__ import annotations

import numpy as np

#: the model tables stacked over the robust set (RobustWindows._modal_past_multi)
_STACKED = ("lam", "b", "cw", "pwf_r", "pwf_i", "wgt", "geo_n", "prow", "prow_r", "prow_i", "prow_inv")


class RobustWindows:
    """The stacked past prediction of :class:`~.lpv.DeltaLpvStream`."""

    def _modal_past_multi(self, S: dict, tail: np.ndarray, rows: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_modal_past` for the models stacked in ``S`` (axis 0) at once: ``(Y (M, 3, rows),
        the first (nominal) model's mechanical modal states)``."""
        nf = self._nf
        b, lam, cw = S["b"], S["lam"], S["cw"]
        z = np.empty(lam.shape, dtype=complex)
        if nf:
            z[:, :nf] = b[:, :nf] @ self._zeta
        hi = self._K - self._c0
        H = self._cmd[hi - self._n_taps:hi].reshape(self._nblk, self._blk * 3)
        TH = S["pwf_ri"] @ H  # Re, Im of the (M, R_m, (b, i)) table, stacked
        t = np.empty(S["wgt"].shape, dtype=complex)
        nr = TH.shape[0] // 2
        t.real = TH[:nr].reshape(t.shape)
        t.imag = TH[nr:].reshape(t.shape)
        z[:, nf:] = (S["wgt"] * t).sum(axis=2) + (b[:, nf:] @ self._cmd[hi - 1]) * S["geo_n"]
        z_mech = z[0, nf:].copy()
        out = np.empty((lam.shape[0], 3, rows))
        ns = min(tail.shape[0], rows - 1)
        if ns > 0:
            ut = (b @ tail[:ns].T) * S["prow_inv"][:, :, :ns]
            cum = np.cumsum(ut, axis=2)
            zh = S["prow"][:, :, :ns + 1] * z[:, :, None]
            zh[:, :, 1:] += S["prow"][:, :, :ns] * cum
            out[:, :, :ns + 1] = cw.real @ zh.real - cw.imag @ zh.imag
            z = z + cum[:, :, -1] / lam
        else:
            ns = -1
        if rows > ns + 1:
            cz = cw * z[:, None, :]
            out[:, :, ns + 1:] = cz.real @ S["prow_r"][:, :, ns + 1:rows] - cz.imag @ S["prow_i"][:, :, ns + 1:rows]
        return out, z_mech
