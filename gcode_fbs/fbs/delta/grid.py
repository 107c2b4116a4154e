"""Window solves on the model grid (``model_grid_mm > 0``: ``lpv-robust``'s default, an option of ``lpv``): a
grid point's window operators are built once, and a window there is then two matrix products and
the triangular solves (a mixin of :class:`~.lpv.DeltaLpvStream`).

The right-hand side of a window's normal equations (Eq. 4.21, 4.28) is

    N^T q = sum_k w_k^2 N_k^T (x_d - y_P,k) - N_0^T M r

over the models ``k`` (the nominal ``k = 0``, weight 1, and the robust set's corners), with
``y_P,k`` model ``k``'s prediction of the committed past (Eq. 4.3-4.4) and ``M r`` the switching
compensation of Eq. 4.10 (the nominal's; ``r`` the boundary mismatch).  The prediction is the free
response of the model's modal state ``z_k`` at the window start plus the forced response of the
committed coefficients' tail (as :meth:`~.lpv.DeltaLpvStream._modal_past` evaluates it):

    y_P,k = Re(Phi_k z_k) + Psi_k p_tail,    Phi_k[(rho, o), r] = c_k[o, r] lam_k,r^rho,

``Psi_k`` the model's impulse response convolved with the spline of the last ``m`` committed
coefficients ``p_tail``.  So ``N^T q = (sum_k w_k^2 N_k)^T x_d + K v`` with
``v = (z_k as (Re, Im) pairs, p_tail, r)`` and ``K`` one small matrix per grid point; the first
term is a correlation of ``x_d`` with the weighted filtered kernels (``N_C`` is Toeplitz in its
coefficient blocks), one product of a strided view of ``x_d`` with a (3 (L_C + 1), 3) table.
The modal states are the history sums of ``_modal_past`` (the electrical ones by their exact
recursion) and are carried from window to window in real arithmetic.  The numbers equal the
per-window prediction's to rounding (the products are merged: tests/fbs/test_delta_grid.py
compares the two paths).

Pure numpy.
"""

from __future__ import annotations

import numpy as np

from ...errors import CompensationError
from .solve import _potrs

_ADD = np.add.reduce  # ndarray.sum without its Python wrapper

__all__ = ["GridWindows"]


def _interleaved(c: np.ndarray, axis: int) -> np.ndarray:
    """Real array with Re and Im of complex ``c`` side by side along ``axis`` (as ``c.view(float)`` lays
    them out along the last axis)."""
    out = np.stack([c.real, c.imag], axis=axis + 1)
    shape = list(c.shape)
    shape[axis] *= 2
    return out.reshape(shape)


class GridWindows:
    """The cached window solves of :class:`~.lpv.DeltaLpvStream` on its model grid (module doc)."""

    def _grid_init(self) -> None:
        """The buffers of the fast grid path (see :meth:`_solve_grid_window`)."""
        LC, n, L = self._LC, self._n, self._L
        # x_d carriage-major with a zero before (sample k0 - 1) and zeros after: row c of the correlation
        # with the filtered kernels reads samples k0 - 1 + c L .. k0 - 1 + c L + L_C (Toeplitz N_C)
        self._xpad = np.zeros((3, LC + (n - 1) * L + 1))
        st = self._xpad.strides
        self._xhank = np.lib.stride_tricks.as_strided(self._xpad, shape=(n, 3, LC + 1), strides=(L * st[1], st[0], st[1]),
                                                      writeable=False)
        self._hank = np.empty((n, 3 * (LC + 1)))  # the correlation's rows, contiguous (a copy of _xhank per window)
        self._hank3 = self._hank.reshape(n, 3, LC + 1)
        self._nt2 = np.empty((n, 3))  # the correlation's product, then N^T q: (c, i)
        self._nt = self._nt2.reshape(-1)
        self._tail_buf = np.empty(self._tail_mat.shape[:1] + (3,))  # the committed coefficients' tail
        self._tail0 = self._tail_buf[0]
        self._switching = self.mode in ("lpv-switch", "lpv")
        adv = self.geom.advance
        if self._nf:  # zeta += sum_k lam_e^(adv-1-k) v[K + k]: (Re, Im) rows per carriage, columns (k, i)
            ce = np.zeros((3, adv, 3), dtype=complex)
            for i in range(3):
                ce[i, :, i] = self._pw_e
            self._cz_e = _interleaved(ce.reshape(3, 3 * adv), 0)

    def _solve_cached(self, conf: np.ndarray) -> None:
        """Windows whose configurations ``conf`` (W, 3) are snapped to the model grid: the models and
        factorisations of a grid point are built once and reused (the delta's model does not
        depend on z; Sec. 4.2.2's parameterisation on a grid, here of the whole window solve)."""
        keys = [(int(a), int(b)) for a, b in np.rint(conf[:, :2] / self._grid).astype(np.int64)]
        cache = self._cache
        for k in keys:  # this batch's points last: the eviction below drops the oldest, never one of them
            if k in cache:
                cache.move_to_end(k)
        new = list(dict.fromkeys(k for k in keys if k not in cache))
        if new:
            z = float(self.geom_z)
            xyz = np.array([(a * self._grid, b * self._grid, z) for a, b in new])
            models = self._window_models(xyz)
            batch = self._prepare(models["F"], models["Fr"])
            if self._fast_grid:
                entries = self._grid_operators(models, batch)
            else:
                entries = [(self._take(models, i), self._factor(batch, i)) for i in range(len(new))]
            for k, e in zip(new, entries):
                cache[k] = e
            keep = max(self._cache_size, len(set(keys)))  # never fewer than this batch needs
            while len(cache) > keep:
                cache.popitem(last=False)
        for k in keys:
            mdl, prep = cache[k]
            cache.move_to_end(k)
            if self._fast_grid:
                self._solve_grid_window(mdl, prep)
            else:
                self._solve_window(dict(mdl), prep)

    # ---- a grid point's operators ------------------------------------------------------------
    def _grid_operators(self, models: dict, batch: dict) -> list[tuple[dict, dict]]:
        """``(tables, prep)`` per grid point of a batch (``models`` from :meth:`_window_models`, ``batch``
        from :meth:`_prepare`): the factorisation of :meth:`_factor` plus ``Fw`` (the weighted
        kernels of the x_d correlation), ``K`` and the modal-state tables (module doc)."""
        LC, n, m = self._LC, self._n, self._m
        rows = 3 * LC
        W = models["F"].shape[0]
        mlist = [(models, 1.0)] + list(models["Fr"])
        stacked = "S" in models
        # the x_d correlation's table: Fw[(o, t), i] = sum_k w_k^2 F_k[o, i, t], t = 0 .. L_C
        Fw = models["F"][..., :LC + 1].copy()
        for d, w in mlist[1:]:
            Fw += (w * w) * d["F"][..., :LC + 1]
        Fw = np.ascontiguousarray(Fw.transpose(0, 1, 3, 2)).reshape(W, 3 * (LC + 1), 3)
        # each model's columns of K before N_k^T: -(Re, Im) pairs of Phi_k (Re(Phi z) = Re Phi Re z - Im Phi Im z,
        # so the pair of -conj(Phi)), -Psi_k, and for the nominal -M (rows of M: (o, rho))
        # (written into one buffer per model: the negations are exact, so these are the values of
        # concatenating -conj(Phi) viewed as floats, -Psi and -M)
        has_r = "M" in batch
        cols = []
        for k, (d, _) in enumerate(mlist):
            R = d["lam"].shape[1]
            r2, r3 = 2 * R, 2 * R + 3 * m
            X = np.empty((W, rows, r3 + (6 if k == 0 and has_r else 0)))
            # Phi (W, (rho, o), r) into X's first 2 R columns seen as complex, then -conj: the real parts negated
            phi = X[:, :, :r2].view(complex).reshape(W, LC, 3, R)
            np.multiply(d["cw"][:, None, :, :], (d["prow_r"] + 1j * d["prow_i"]).transpose(0, 2, 1)[:, :, None, :], out=phi)
            re = X[:, :, 0:r2:2]
            np.negative(re, out=re)  # -conj(z) = -Re z + i Im z
            self._tail_responses(d, out=X[:, :, r2:r3])  # -Psi
            if r3 < X.shape[2]:
                np.negative(batch["M"].reshape(W, 3, LC, 6).transpose(0, 2, 1, 3), out=X[:, :, r3:].reshape(W, LC, 3, 6))
            cols.append(X)
        n_z = sum(X.shape[2] for X in cols) - len(cols) * 3 * m - (6 if has_r else 0)
        ncol = n_z + 3 * m + (6 if has_r else 0)
        out = []
        for w in range(W):
            prep = self._factor(batch, w)
            K = np.zeros((3 * n, ncol))
            col = 0
            for k, (parts, X) in enumerate(zip(prep.pop("parts_w"), cols)):
                Y = np.zeros((3 * n, X.shape[2]))
                for (a, b, nk), A in zip(self._chunks, parts):
                    Y[:3 * nk] += A @ X[w, 3 * a:3 * b]
                nz = X.shape[2] - 3 * m - (6 if (k == 0 and has_r) else 0)
                K[:, col:col + nz] = Y[:, :nz]
                K[:, n_z:n_z + 3 * m] += Y[:, nz:nz + 3 * m]
                if k == 0 and has_r:
                    K[:, n_z + 3 * m:] = Y[:, nz + 3 * m:]
                col += nz
            # the window's first n_up coefficients per unit right-hand side: S (S N^T N S)^-1 S, pre-inverted
            # once per grid point (as App. B's LTI gain) from the factor of Eq. 4.25 (or Eq. 4.22's inverse)
            nsol = 3 * self._nup
            sc = prep["s"]
            if "R" in prep:
                inv, info = _potrs(prep.pop("R"), np.eye(3 * n)[:, :nsol], lower=0)
                if info != 0:
                    raise CompensationError(f"delta FBS window: triangular solve failed (info {info})")
                prep["X"] = np.ascontiguousarray((sc[:nsol, None] * inv.T) * sc[None, :])
            else:
                prep["X"] = np.ascontiguousarray((sc[:nsol, None] * prep.pop("Ginv")[:nsol]) * sc[None, :])
            for key in ("parts", "M", "s"):
                prep.pop(key, None)
            prep["Fw"], prep["K"] = Fw[w], K
            prep["groups"] = self._state_tables(models, w, stacked)
            tab = self._nominal_tables(models, w)
            self._grid_buffers(prep, tab)
            out.append((tab, prep))
        return out

    def _tail_responses(self, d: dict, out: np.ndarray | None = None) -> np.ndarray:
        """``Psi`` of the module doc for a batch of models ``d``, (W, 3 L_C, 3 m): rows ``(rho, o)``, columns
        ``(j, i)`` (coefficient ``J - m + j`` of carriage ``i``): the forced response to the tail, in the form
        :meth:`_modal_past` evaluates it: ``Re sum_r cw[o, r] b[r, i] lam^(rho-1) sum_(s < min(rho, m L))
        lam^-s tail_mat[s, j]``.  ``out`` (W, 3 L_C, 3 m), a view: ``-Psi`` is written there instead (the
        negation exact: the values of ``np.negative(psi)``)."""
        LC = self._LC
        tm = self._tail_mat  # (m L, m)
        W, R = d["lam"].shape
        ns = min(tm.shape[0], LC - 1)
        m = tm.shape[1]
        C = np.cumsum(d["prow_inv"][:, :, :ns, None] * tm[None, None, :ns], axis=2)  # (W, R, s, j)
        coef = (d["cw"].transpose(0, 2, 1)[:, :, :, None] * d["b"][:, :, None, :]).reshape(W, R, 9)  # (W, R, (o, i))
        ct = coef.transpose(0, 2, 1)
        if out is None:
            psi = np.zeros((W, LC, 3, m, 3))
        else:
            psi = out.reshape(W, LC, 3, m, 3)
            psi[:, 0] = -0.0  # np.negative of the zeros of row 0
        # one model at a time, in a buffer that stays in cache (the batch's (W, R, L_C, m) products were
        # tens of MB of fresh memory per batch); per model the same products and the same matrix product.
        # The buffer is laid out (R, j, rho) (rho - 1 the contiguous axis: the broadcast of C's last row runs
        # along it); the matrix product's columns are then (j, rho), each the same sum over the modes
        A = np.empty((R, m, LC - 1), dtype=complex)
        Aw = A.reshape(R, -1)
        prows = d["prow_r"][:, :, :LC - 1] + 1j * d["prow_i"][:, :, :LC - 1]  # lam^(rho-1), rho = 1 .. L_C - 1
        Ct = C.transpose(0, 1, 3, 2)  # (W, R, j, s)
        for w in range(W):
            prow = prows[w]
            # (R, j, rho - 1): C's index min(rho, ns) - 1 is rho - 1 up to ns, then ns - 1 (no gathered copy of C)
            np.multiply(prow[:, None, :ns], Ct[w], out=A[:, :, :ns])
            np.multiply(prow[:, None, ns:], C[w, :, ns - 1, :, None], out=A[:, :, ns:])
            x = ct[w].real @ Aw.real - ct[w].imag @ Aw.imag
            xt = x.reshape(3, 3, m, LC - 1).transpose(3, 0, 2, 1)
            if out is None:
                psi[w, 1:] = xt
            else:
                np.negative(xt, out=psi[w, 1:])
        return psi.reshape(W, 3 * LC, -1) if out is None else out

    def _state_tables(self, models: dict, w: int, stacked: bool) -> list[dict]:
        """Grid point ``w``'s tables of the modal states' history sums, one group of models per call
        (the robust set stacked, or each model on its own: another number of modes)."""
        nf = self._nf
        if stacked:
            S = models["S"]
            src = [(S["b"][w], S["pwf_ri"][w], S["wgt"][w], S["geo_n"][w])]
        else:
            src = [(d["b"][w][None], np.concatenate([d["pwf_r"][w], d["pwf_i"][w]]), d["wgt"][w][None], d["geo_n"][w][None])
                   for d in [models] + [d for d, _ in models["Fr"]]]
        out = []
        for b, pwf_ri, wgt, geo_n in src:
            M, R = b.shape[0], b.shape[1]
            nm = pwf_ri.shape[0] // 2
            # z[r] = sum_(a, q) pwf[r, a] H[a, q] wgt[r, q]: first U = H wgt^T (wgt^T with each mode's (Re, Im) side
            # by side: U is a complex view), then the sum over the blocks a
            wt = np.ascontiguousarray(_interleaved(wgt.reshape(nm, -1).T, 1))  # (B 3, 2 R_m)
            pw = np.ascontiguousarray((pwf_ri[:nm] + 1j * pwf_ri[nm:]).T)  # (nb, R_m)
            # (M, R, bfix, wgtT, pwf, bg): a tuple, read once per window
            out.append((M, R, np.ascontiguousarray(b[:, :nf]), wt, pw,
                        np.ascontiguousarray((b[:, nf:] * geo_n[..., None]).reshape(nm, 3))))
        return out

    def _nominal_tables(self, models: dict, w: int) -> dict:
        """The nominal model's tables at grid point ``w`` for the switching compensation (Eq. 4.10): ``B6``
        maps ``(z (Re, Im pairs), tail[0])`` to ``(y[0], y[1] - y[0])`` of its past prediction, and the carry
        of its mechanical modal state over a window's committed samples."""
        nf = self._nf
        lam, b, cw = models["lam"][w], models["b"][w], models["cw"][w]
        R = lam.shape[0]
        B6 = np.zeros((6, 2 * R + 3))
        B6[:3, :2 * R] = _interleaved(np.conj(cw), 1)  # Re(cw z) = Re cw Re z - Im cw Im z
        B6[3:, :2 * R] = _interleaved(np.conj(cw * (lam - 1.0)), 1)
        B6[3:, 2 * R:] = (cw @ b).real
        adv = self.geom.advance
        padv = models["padv"][w]  # lam^(adv-1-k), k = 0 .. adv - 1, then lam^adv
        cm = (padv[:, :adv, None] * b[nf:, None, :]).reshape(R - nf, 3 * adv)
        cm = _interleaved(cm, 0)
        if nf:  # zeta's carry first (the same in every window), then this model's mechanical state's
            cm = np.concatenate([self._cz_e, cm])
        return {"B6": B6, "bfix": np.ascontiguousarray(b[:nf]), "cm": cm, "lam_adv": padv[:, adv].copy(), "R": R}

    # ---- one window --------------------------------------------------------------------------
    def _grid_buffers(self, prep: dict, tab: dict) -> None:
        """A grid point's window buffers (one grid point's windows run one after another): ``v`` (``K``'s
        columns, module doc) with each group's modal-state views into it and the tail's, the switching
        compensation's ``u`` (this window's boundary state) and ``up`` (the previous window's, carried)."""
        K = prep["K"]
        v = prep["v"] = np.empty(K.shape[1])
        nf, m = self._nf, self._m
        col, groups = 0, []
        for M, R, bfix, wgtT, pwf, bg in prep["groups"]:
            z = v[col:col + 2 * M * R].view(complex).reshape(M, R)
            groups.append((M, R, bfix, wgtT, pwf, bg, z[:, :nf], z[:, nf:]))
            col += 2 * M * R
        prep["groups"] = groups
        prep["v_tail"] = v[col:col + 3 * m].reshape(m, 3)
        prep["v_r"] = v[col + 3 * m:]
        R0 = tab["R"]
        prep["v_nom"], prep["v_zm"] = v[:2 * R0], v[2 * nf:2 * R0].view(complex)  # the nominal's state
        u, up = np.empty(2 * R0 + 3), np.empty(2 * R0 + 3)
        tab["u"], tab["u_z"], tab["u_t"] = u, u[:2 * R0], u[2 * R0:]
        tab["up"], tab["up_zf"], tab["up_zm"], tab["up_t"] = up, up[:2 * nf].view(complex), up[2 * nf:2 * R0].view(complex), up[2 * R0:]
        dz = tab["dz"] = np.empty(tab["cm"].shape[0])  # the carry: zeta's (3 complex, if nf), then the nominal's
        tab["dz_e"], tab["dz_m"] = dz.view(complex)[:3 if nf else 0], dz.view(complex)[3 if nf else 0:]

    def _solve_grid_window(self, tab: dict, prep: dict) -> None:
        """One window on its grid point's operators (module doc).  The committed samples are computed into
        the command history's free rows (``_cmd[hi:]``, beyond ``K``: scratch until :meth:`_advance`), so the
        effort check reads them with the two samples before as one view.  The vectors of the window live
        in the grid point's buffers (:meth:`_grid_buffers`): the same operations as on fresh arrays."""
        LC, L, J, m, nf, nup = self._LC, self._L, self._J, self._m, self._nf, self._nup
        k0 = J * L + self.row0
        i0 = k0 - self._x0
        self._xpad[:, 1:LC + 1] = self._x[i0:i0 + LC, :3].T
        np.copyto(self._hank3, self._xhank)
        np.matmul(self._hank, prep["Fw"], out=self._nt2)
        nt = self._nt  # (sum_k w_k^2 N_k)^T x_d, (c, i): _nt2 flat
        K = prep["K"]
        v = prep["v"]
        # modal states at the window start (_modal_past's history sums), as (Re, Im) pairs in v
        cmd = self._cmd
        hi = self._K - self._c0
        H = cmd[hi - self._n_taps:hi].reshape(self._nblk, self._blk * 3)
        last = cmd[hi - 1]
        zeta = self._zeta
        for M, R, bfix, wgtT, pwf, bg, zf, zm in prep["groups"]:
            if nf:
                np.matmul(bfix, zeta, out=zf)
            U = (H @ wgtT).view(complex)  # (nb, M R_m): sum_q H[a, q] lam_r^(B-1-b) b[r, i], q = (b, i)
            np.multiply(U, pwf, out=U)
            s = _ADD(U, axis=0)
            s += bg @ last
            zm[...] = s.reshape(M, R - nf)
        c = self._c  # the coefficient buffer: coefficient j at row j + o - J (WindowStream._coef)
        o = J + self._pad - self._coff
        cp = c[o - m:o]
        prep["v_tail"][...] = cp
        tail = np.matmul(self._tail_mat, cp, out=self._tail_buf)
        r = prep["v_r"]
        if r.size:  # the switching compensation's boundary mismatch r (Eq. 4.10)
            prev = self._prev
            if prev is None:
                r[...] = 0.0
            else:
                t0 = self._tail0
                tab["u_z"][...] = prep["v_nom"]
                tab["u_t"][...] = t0
                # the previous model's state: its mechanical part carried over its window's samples
                if nf:
                    np.matmul(prev["bfix"], zeta, out=prev["up_zf"])
                prev["up_t"][...] = t0
                np.subtract(prev["B6"] @ prev["up"], tab["B6"] @ tab["u"], out=r)
                r0, r1, r2 = r[:3].tolist()
                self.switch_mismatch_mm.append(max(abs(r0), abs(r1), abs(r2)))
        nt += K @ v
        p = (prep["X"] @ nt).reshape(nup, 3)  # Eq. 4.28-4.29 (or 4.22), pre-inverted
        # the committed samples (_candidate's), computed into the history's next rows
        n = nup * L
        if hi + n > cmd.shape[0]:
            cmd = self._cmd = np.concatenate([cmd, np.zeros((max(n, cmd.shape[0]), 3))])
        new = cmd[hi:hi + n]
        c[o:o + nup] = p  # WindowStream._set_coef
        np.matmul(self._commit_mat, c[o - m:o + nup], out=new)
        if self._eff is not None and not self._within_floors(cmd[hi - 2:hi + n]):
            # outside the floors: the full check and the effort ladder (BoundedWindows._bounded)
            p, new[...] = self._bounded(p, prep, nt, tail, k0)
        # carry the states over the committed samples: zeta exactly; the nominal's mechanical state for the
        # next window's switching compensation (z <- lam^n z + sum_k lam^(n-1-k) b v[K + k], as _commit),
        # into this grid point's ``up``
        np.matmul(tab["cm"], new.ravel(), out=tab["dz"])
        if nf:
            np.multiply(self._lam_e_adv, zeta, out=zeta)
            np.add(zeta, tab["dz_e"], out=zeta)
        if self._switching:
            zc = tab["up_zm"]
            np.multiply(tab["lam_adv"], prep["v_zm"], out=zc)  # the nominal's mechanical modes
            np.add(zc, tab["dz_m"], out=zc)
            self._prev = tab
        self._advance(n)
