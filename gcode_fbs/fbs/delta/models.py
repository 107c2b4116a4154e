"""The delta model where the LPFBS evaluates it: impulse responses, tail bounds, and the modal tables of
a window's configuration (:class:`WindowModels`, a mixin of :class:`~.lpv.DeltaLpvStream`) (Ch. IV).

Pure numpy on :class:`~gcode_fbs.dynamics.delta.DeltaModel` and its parameterised form.
"""

from __future__ import annotations

import numpy as np

from .robust import _STACKED
from .window import modal_filtered_kernels, mode_kernels

__all__ = ["WindowModels", "direct_impulse_batch", "impulse_taps", "workspace_grid"]


class WindowModels:
    """The modal tables of one configuration per window, batched (:meth:`_window_models`), and one
    window's share of a batch (:meth:`_take`); the stream owns the model, the kernels and the power-table
    sizes."""

    def _window_models(self, xyz: np.ndarray, pm=None) -> dict:
        """Modal forms and 3x3 filtered kernels of one configuration per window, batched (``pm``:
        another parameterised model than the nominal one, a corner of the robust set)."""
        mf = (self.pm if pm is None else pm).modal(xyz)
        nf = self._nf
        lam_m = mf.lam[:, nf:]
        g = np.empty((xyz.shape[0], mf.lam.shape[1], self._T), dtype=complex)
        if nf:
            g[:, :nf] = self._g_e[None, None, :]
        g[:, nf:] = mode_kernels(lam_m, self._kernel, self._T)
        F = modal_filtered_kernels(mf.c, mf.b, mf.weight, g)
        Fr = [(self._window_models(xyz, pmk), w) for pmk, w in self._robust] if pm is None else []
        # lam^(j-1), j = 1 .. n_taps, as lam^b (lam^B)^a with j - 1 = a B + b (two short tables)
        B, nb = self._blk, self._nblk
        pws = np.empty(lam_m.shape + (B + 1,), dtype=complex)
        pws[..., 0] = 1.0
        pws[..., 1:] = lam_m[..., None]
        np.cumprod(pws, axis=-1, out=pws)
        pwb = np.empty(lam_m.shape + (nb,), dtype=complex)
        pwb[..., 0] = 1.0
        if nb > 1:
            pwb[..., 1:] = pws[..., B:B + 1]
            np.cumprod(pwb, axis=-1, out=pwb)
        # forward tables for the history sum of _modal_past: lam^((nb-1-a) B), and lam^(B-1-b) b[r, i]
        pwf = pwb[..., ::-1]
        wgt = (pws[..., B - 1::-1][..., :, None] * mf.b[:, nf:, None, :]).reshape(lam_m.shape + (B * 3,))
        geo_n = pwb[..., nb - 1] * pws[..., B] / (1.0 - lam_m)  # lam^(n_taps) / (1 - lam)
        adv = self.geom.advance  # lam^(adv-1-k), k = 0 .. adv - 1, then lam^adv (the carry in _commit)
        j = np.concatenate([np.arange(adv - 1, -1, -1), [adv]])
        padv = pws[..., j % B] * pwb[..., np.minimum(j // B, nb - 1)] if adv // B < nb else lam_m[..., None] ** j
        prow = np.empty(mf.lam.shape + (self._LC,), dtype=complex)  # lam^rho over the window's rows
        prow[..., 0] = 1.0
        prow[..., 1:] = mf.lam[..., None]
        np.cumprod(prow, axis=-1, out=prow)
        ntail = min(self._m * self._L, self._LC)
        out = {"lam": mf.lam, "b": mf.b, "cw": mf.c * mf.weight[:, None, :], "F": F, "Fr": Fr,
                "pwf_r": np.ascontiguousarray(pwf.real), "pwf_i": np.ascontiguousarray(pwf.imag), "wgt": wgt,
                "geo_n": geo_n, "prow": np.ascontiguousarray(prow[..., :ntail + 1]), "prow_r": np.ascontiguousarray(prow.real),
                "prow_i": np.ascontiguousarray(prow.imag), "prow_inv": 1.0 / prow[..., :ntail], "padv": padv,
               # contiguous Re, Im of lam^(n-1-k) for _commit's carry (the same products as of the views)
               "padv_r": np.ascontiguousarray(padv.real[..., :adv]), "padv_i": np.ascontiguousarray(padv.imag[..., :adv])}
        if Fr and all(d["lam"].shape == mf.lam.shape for d, _ in Fr):
            # the robust set's models stacked on axis 1 (nominal first): one past prediction for all (a
            # corner with another number of modes, a damped pair turned real, is predicted on its own)
            S = out["S"] = {key: np.stack([out[key]] + [d[key] for d, _ in Fr], axis=1) for key in _STACKED}
            # Re and Im of the history powers of every model as the rows of one matrix (one GEMM per window)
            W = xyz.shape[0]
            S["pwf_ri"] = np.concatenate([S.pop("pwf_r").reshape(W, -1, nb), S.pop("pwf_i").reshape(W, -1, nb)], axis=1)
            for key in _STACKED:  # the nominal's tables: views of the stacked ones (memory of the cached solves)
                if key in S:
                    out[key] = S[key][:, 0]
        return out

    @staticmethod
    def _take(models: dict, k: int) -> dict:
        out = {key: val[k] for key, val in models.items() if key not in ("Fr", "S")}
        if "S" in models:
            out["S"] = {key: val[k] for key, val in models["S"].items()}
        # with the stacked tables the corners' own are not needed per window (their kernels are in _prepare's)
        out["Fr"] = [] if "S" in models else [(WindowModels._take(d, k), w) for d, w in models.get("Fr", ())]
        return out



def impulse_taps(model, tol: float, xyz_mm: np.ndarray, *, skip_fixed: bool) -> int:
    """Taps after which the impulse-response tail is below ``tol`` at every given configuration."""
    mf = model.parameterised().modal(np.asarray(xyz_mm, float).reshape(-1, 3))
    return int(np.max(mf.taps_for(tol, skip=mf.n_fixed if skip_fixed else 0))) + 1


def direct_impulse_batch(model, xyz_mm: np.ndarray, n: int, cache: dict | None = None,
                         keys=None) -> np.ndarray:
    """Impulse responses of the **direct** model (``DeltaModel.discrete``, Eq. 3.37-3.38) at N positions.

    The discrete state space is evaluated per position (optionally cached by
    ``keys``); the responses ``h[j] = C A^(j-1) B`` are then computed for all
    positions at once.  Returns (N, n, 3, 3).
    """
    xyz = np.asarray(xyz_mm, float).reshape(-1, 3)
    ads, bds = [], []
    for k, p in enumerate(xyz):
        key = None if keys is None else int(keys[k])
        ss = cache.get(key) if (cache is not None and key is not None) else None
        if ss is None:
            d = model.discrete(p)
            ss = (d.A, d.B)
            if cache is not None and key is not None:
                cache[key] = ss
        ads.append(ss[0])
        bds.append(ss[1])
    A = np.stack(ads)
    X = np.stack(bds).copy()  # (N, ns, 3)
    h = np.zeros((xyz.shape[0], n, 3, 3))
    q = slice(6, 9)  # output: the carriage positions (see DeltaModel.state_space)
    for j in range(1, n):
        h[:, j] = X[:, q, :]
        X = A @ X
    return h


def workspace_grid(kinematics, n_ring: int = 12) -> np.ndarray:
    """Centre and two rings of the printable disc (where the tail bounds are taken)."""
    r = kinematics.printable_radius_mm
    z = float(kinematics.z_range_mm[0])
    pts = [(0.0, 0.0, z)]
    for frac in (0.5, 1.0):
        for a in np.linspace(0, 2 * np.pi, n_ring, endpoint=False):
            pts.append((frac * r * np.cos(a), frac * r * np.sin(a), z))
    return np.array(pts)
