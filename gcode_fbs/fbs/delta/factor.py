"""The window least squares of the delta LPFBS (Eq. 4.2-4.6, 4.9, 4.21-4.29): a batch of windows' filtered
kernels laid out as ``N_C``, its Gram and factorisation, and the switching operator of Eq. 4.14-4.19
(a mixin of :class:`~.lpv.DeltaLpvStream`, which owns the window settings and the row chunks).

Pure numpy/scipy.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.linalg.blas

from ...errors import CompensationError
from .solve import _potrf, _scale_gram, switching_operator

__all__ = ["WindowFactors"]

_dsyrk = scipy.linalg.blas.dsyrk


class WindowFactors:
    """``N_C`` and its factorisation per window (:meth:`_prepare` per batch, :meth:`_factor` per window)."""

    def _prepare(self, F: np.ndarray, Fr=()) -> dict:
        """What depends on a batch of windows' models ``F`` (W, 3, 3, T) only: the kernels laid out
        for :meth:`_factor` and the switching operator of Eq. 4.19 (``M``, per window); ``Fr``: the
        robust set's other models' kernels and weights (the switching operator is the nominal's)."""
        g, LC, n, L = self.geom, self._LC, self._n, self._L
        W = F.shape[0]
        front = (n - 1) * L
        # Fq[w, i, front + t, o] = F[w, o, i, t]: a row (c, i) of N_C^T over the rows (rho, o) of the
        # window is then one contiguous run of Fq (see _factor)
        Fq = np.zeros((W, 3, front + F.shape[3], 3))
        Fq[:, :, front:, :] = F.transpose(0, 2, 3, 1)
        out = {"Fq": Fq, "Fqr": []}
        for dk, wk in Fr:
            Fqk = np.zeros_like(Fq)
            Fqk[:, :, front:, :] = dk["F"].transpose(0, 2, 3, 1)
            out["Fqr"].append((Fqk, wk))
        if self.mode in ("lpv-switch", "lpv"):
            nsw = g.switch_coefficients
            if g.row0 + LC + nsw * L > F.shape[3]:
                raise ValueError("filtered kernels too short for the switching columns")
            # N_2,PC (Eq. 4.14): A[w, (o, rho), (i, q)] = F[w, o, i, row0 + rho + (q + 1) L] (g.past_lags)
            sw_, so, si, st = F.strides
            A = np.ascontiguousarray(np.lib.stride_tricks.as_strided(
                F[..., g.row0 + L:], shape=(W, 3, LC, 3, nsw), strides=(sw_, so, st, si, L * st),
                writeable=False)).reshape(W, 3 * LC, 3 * nsw)
            rows0 = np.arange(3) * LC
            C = np.concatenate([A[:, rows0], A[:, rows0 + 1] - A[:, rows0]], axis=1)  # Eq. 4.15
            out["M"] = switching_operator(A, C)  # A (p_hat - p_bar) = M r, the KKT system of Eq. 4.19 by LU
        return out

    def _factor(self, batch: dict, w: int) -> dict:
        """``N_C`` of window ``w`` of a batch (Eq. 4.2/4.9) and the factorisation its solve needs.

        ``N_C`` is stored transposed as row blocks: rows ``(c, i)`` (current coefficient ``J + c``
        of carriage ``i``), columns ``(rho, o)`` (window row, output carriage).  Column ``(c, i)``
        of ``N_C`` is zero on the rows before its basis function starts (``rho < c L - row0``),
        so ``N_C`` is block lower triangular: the rows are cut into chunks and each chunk keeps
        only the coefficients that reach it.  ``N_C^T N_C`` (Eq. 4.21) is the sum of the chunks'
        Grams (BLAS syrk), about half the flops of the full product.
        """
        g, LC, n, L = self.geom, self._LC, self._n, self._L
        Fw = batch["Fq"][w]
        base = (n - 1) * L + g.row0
        si, st, so = Fw.strides
        G = np.zeros((3 * n, 3 * n))
        parts = []
        for a, b, nk in self._chunks:
            # A[(c, i), (r, o)] = F[o, i, row0 + a + r - c L]  (a strided view of Fw, copied)
            A = np.ascontiguousarray(np.ndarray((nk, 3, b - a, 3), dtype=float, buffer=Fw, offset=(base + a) * st,
                                                strides=(-L * st, si, st, so))).reshape(3 * nk, 3 * (b - a))
            G[:3 * nk, :3 * nk] += _dsyrk(1.0, A.T, trans=1)  # upper triangle
            parts.append(A)
        # the robust set (multi-model LS): every model's rows stacked with weight w_k, each on its own
        # target q_k = x_d - y_P,k (its own past prediction): the normal equations are
        # sum_k w_k^2 N_k^T N_k p = sum_k w_k^2 N_k^T q_k (one Gram; the operators N_k^T kept)
        parts_r = []
        for Fqk, wk in batch["Fqr"]:
            Fk = Fqk[w]
            pk = []
            for a, b, nk in self._chunks:
                A = np.ascontiguousarray(np.ndarray((nk, 3, b - a, 3), dtype=float, buffer=Fk, offset=(base + a) * st,
                                                    strides=(-L * st, si, st, so))).reshape(3 * nk, 3 * (b - a))
                G[:3 * nk, :3 * nk] += _dsyrk(wk * wk, A.T, trans=1)
                pk.append((wk * wk) * A)
            parts_r.append(pk)
        g_raw = G.copy() if self._eff is not None else None
        G, sc = _scale_gram(G)  # S N^T N S (Eq. 4.21), in place
        prep = {"parts": parts, "s": sc, "G_raw": g_raw}
        if self._fast_grid:
            prep["parts_w"] = [parts] + parts_r  # every model's weighted N_k^T (GridWindows._grid_operator)
        elif parts_r:
            prep["parts_cat"] = [np.hstack([A] + [pk[j] for pk in parts_r]) for j, A in enumerate(parts)]
            prep["parts"] = None  # in parts_cat (the cached solves' memory: ~1.2 MB per grid point with 3 models)
        if "M" in batch:
            prep["M"] = batch["M"][w]
        if self.mode == "lpv" and self.qr_method == "cholesky":
            R, info = _potrf(G, lower=0, clean=1, overwrite_a=1)  # R of N_C S = Q R (Eq. 4.25, CholeskyQR)
            if info != 0:
                raise CompensationError(f"delta FBS window least squares is rank deficient (Cholesky info {info})")
            prep["R"] = R
            return prep
        try:
            if self.mode == "lpv":  # Householder QR of the scaled N_C (Eq. 4.25; slower, for comparison)
                NT = np.zeros((3 * n, 3 * LC))
                for (a, b, nk), A in zip(self._chunks, parts):
                    NT[:3 * nk, 3 * a:3 * b] = A
                prep["Q"], prep["R"] = scipy.linalg.qr(NT.T * sc, mode="economic", check_finite=False)
            else:
                G = np.triu(G) + np.triu(G, 1).T
                prep["Ginv"] = np.linalg.inv(G)  # Eq. 4.22
        except np.linalg.LinAlgError as exc:
            raise CompensationError(f"delta FBS window least squares is singular: {exc}") from None
        return prep

    def _nt_apply(self, prep: dict, q: np.ndarray, parts=None) -> np.ndarray:
        """``N_C^T q`` for ``q`` ordered ``(rho, o)``, (3 n,) ordered ``(c, i)``."""
        w = np.zeros(3 * self._n)
        for (a, b, nk), A in zip(self._chunks, prep["parts"] if parts is None else parts):
            w[:3 * nk] += A @ q[3 * a:3 * b]
        return w
