"""The delta printer's LPV limited-preview FBS in joint (carriage) space, Ch. IV.

:class:`DeltaLpvStream` streams desired carriage deviations ``q_d - q_d(0)``
(``(n, 3)``, carriages A, B, C) together with the desired nozzle positions (for
the configuration of the model) and returns the committed command deviations.
The window solve is Eq. 4.3-4.6 on the coupled 3-carriage system (Eq. 4.2):
``p_C = argmin || q_dC - N_PC p_P - N_C p_C ||``, ``n_up`` coefficients per
carriage committed, the window then advances ``n_up L`` samples.

Modes (``mode=``):

``"fbs-baseline"``
    LTI FBS, the model frozen at one configuration (the thesis's baseline: the
    bed centre); the window gain is pre-inverted once (App. B).
``"lpv-exact"``
    Controller (a): every window row uses the model at that row's configuration,
    evaluated directly (matrix form, Eq. 3.37-3.38, per-sample ZOH), pseudo-inverse.
``"lpv-param"``
    Controller (b): the same with the parameterised model (Sec. 4.2.2).
``"lpv-single"``
    Controller (c): one configuration per window, the middle (median) sample.
``"lpv-switch"``
    Controller (d): (c) plus the switching compensation of Eq. 4.10 (KKT, LU).
``"lpv"``
    Controller (e): (d) with the window least squares solved by QR (Eq. 4.25-4.29).

Past coefficients enter through the model's state, not a truncated ``N_PC``:
the prediction of the committed command over the window is the free response of
the (window's) model from its modal state at the window start plus the forced
response of the still-active past basis functions.  The electrical modes
(position-independent poles) are summed over the whole past exactly (a running
recursion); the position-dependent ones over ``n_taps`` past samples, chosen so
that the neglected tail is provably below ``tail_tol`` (a bound from the modal form).

The stream's parts: :mod:`.models` (a window configuration's modal tables), :mod:`.factor` (the window
least squares' matrices and factorisations), :mod:`.robust` (the robust set's stacked prediction),
:mod:`.grid` (the solves on the model grid, an operator per grid point), :mod:`.effort` (the bounded
carriage effort).  Everything here is numpy in / numpy out; the Cartesian wrapper (IK/FK, safety
checks) is :class:`~gcode_fbs.fbs.compensator.DeltaJointMap` in the one
:class:`~gcode_fbs.fbs.compensator.FbsCompensator`.
"""

from __future__ import annotations

import array
import collections

import numpy as np
import scipy.linalg

from ...errors import CompensationError
from ..core.bspline import evaluate_uniform
from ..core.effort import LADDER, EffortLimiter
from ..core.stream import WindowStream
from .effort import BoundedWindows, EffortRows, one_floor
from .factor import WindowFactors
from .grid import GridWindows
from .models import WindowModels, direct_impulse_batch, impulse_taps, workspace_grid
from .robust import RobustWindows
from .solve import _inv, _potrs, pinv_solve
from .window import DeltaWindowSettings, current_matrix, mode_kernels, rowwise_filtered_kernels

__all__ = ["DeltaLpvStream", "MODES"]

MODES = ("fbs-baseline", "lpv-exact", "lpv-param", "lpv-single", "lpv-switch", "lpv")
_BATCH = 48  #: windows whose models are evaluated together
_CHUNKS = 4  #: row chunks of the block lower triangular N_C (see factor.WindowFactors._factor)


class DeltaLpvStream(BoundedWindows, GridWindows, RobustWindows, WindowFactors, WindowModels, WindowStream):
    """Streaming LPV FBS of the three carriages (see module doc).

    Parameters
    ----------
    model : DeltaModel
    geom : DeltaWindowSettings
        The window settings (also this stream's ``settings``).
    mode : str
        One of :data:`MODES`.
    baseline_xyz_mm : (3,), optional
        Configuration of the ``baseline`` model (default the bed centre).
    tail_tol : float
        Bound on each neglected impulse-response tail (mm per mm).
    qr_method : {'cholesky', 'householder'}
        How mode ``lpv`` factorises ``N_C`` (Eq. 4.25).
    bounds : sequence of 3 callables, optional
        Mode ``lpv`` (Cholesky QR) only: each carriage's actuator bound
        (:class:`~gcode_fbs.fbs.core.effort.AxisBound`), met by construction through the
        effort rows of :mod:`.effort` (None: no bound, the thesis's controller).
    dt_s : float
        The sample period (the bounds' differences).
    model_grid_mm : float
        Modes ``lpv-single``, ``lpv-switch``, ``lpv``: snap each window's configuration to
        this grid in x, y (0: no grid, the thesis's median configuration); the models and
        factorisations of the last ``cache_size`` grid points are kept and reused.
    robust : sequence of (DeltaModel, float)
        Mode ``lpv``: more models (the uncertainty set's corners) and their row weights,
        stacked with the nominal one (weight 1) in each window's least squares (see
        :meth:`_factor`); empty: the nominal solve.
    """

    def __init__(self, model, geom: DeltaWindowSettings, mode: str = "lpv", *, baseline_xyz_mm=(0.0, 0.0, 30.0),
                 tail_tol: float = 1e-9, qr_method: str = "cholesky", bounds=None, dt_s: float = 1e-3,
                 model_grid_mm: float = 0.0, cache_size: int = 256, robust=()):
        if mode not in MODES:
            raise ValueError(f"unknown delta FBS mode {mode!r}; choose from {', '.join(MODES)}")
        # coefficient sequences: the carriages A, B, C; desired rows: carriage deviations, then the
        # nozzle position (the configuration of the model)
        super().__init__(geom, geom.row0, max(geom.degree + 1, geom.switch_coefficients + 1), width=3, columns=6)
        self.model = model
        self.pm = model.parameterised()
        self._robust = [(m.parameterised(), float(w)) for m, w in robust]
        if self._robust and mode != "lpv":
            raise ValueError("the robust (stacked-model) solve applies to mode 'lpv'")
        self.geom = geom
        self.mode = mode
        self.qr_method = qr_method
        self.tail_tol = float(tail_tol)
        g = geom
        self._m, self._L, self._LC, self._nup, self._n = g.degree, g.knot_spacing, g.window_points, g.update, g.n_cur
        self._kernel = g.kernel
        self._lags = g.current_lags()
        # spline samples from coefficients: rows t = J L + 1 + r, columns coefficients J - m + j
        self._tail_mat = _spline_matrix(self._m, self._L, self._m, self._m * self._L)
        self._commit_mat = _spline_matrix(self._m, self._L, self._m + self._nup, self._nup * self._L)
        self._T = g.n_lags
        # row chunks of the window (rho in [a, b)) and the current coefficients reaching each (_factor)
        cuts = np.linspace(0, self._LC, _CHUNKS + 1).round().astype(int)
        self._chunks = [(int(a), int(b), int(min(self._n, (b - 1 + g.row0) // self._L + 1)))
                        for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
        # Position-independent electrical modes: one pole shared by the three carriages (Fig. 4.2:
        # the basis is filtered by it once, here).
        ref = self.pm.modal(np.asarray(baseline_xyz_mm, float).reshape(1, 3))
        self._nf = ref.n_fixed
        self._lam_e = complex(ref.lam[0, 0]) if self._nf else 0.0
        if self._nf and not np.allclose(ref.lam[0, :self._nf], self._lam_e):
            raise ValueError("the electrical modes of the delta model do not share one pole")
        self._g_e = mode_kernels(np.array([self._lam_e]), self._kernel, self._T)[0] if self._nf else None
        adv = g.advance  # samples committed per window
        self._pw_e = self._lam_e ** np.arange(adv - 1, -1, -1) if self._nf else None
        self._lam_e_adv = self._lam_e ** adv if self._nf else 0.0
        grid = workspace_grid(model.kinematics)
        self._n_taps = impulse_taps(model, self.tail_tol, grid, skip_fixed=True)
        self._blk = 64
        self._nblk = -(-self._n_taps // self._blk)
        self._n_taps = self._blk * self._nblk
        self._n_h = impulse_taps(model, self.tail_tol, grid, skip_fixed=False) if mode in ("lpv-exact", "lpv-param") else 0
        self._baseline = None
        if mode == "fbs-baseline":
            self._baseline = self._window_models(np.asarray(baseline_xyz_mm, float).reshape(1, 3))
            F = self._baseline["F"][0]
            N = current_matrix(F, g)
            s = _inv(np.linalg.norm(N, axis=0))  # unit-norm columns
            Ns = N * s
            self._gain = (np.linalg.pinv(Ns) * s[:, None]).reshape(3, self._n, -1)[:, :self._nup].reshape(
                3 * self._nup, -1)  # App. B: pre-inverted once
        self._ss_cache: dict = {}
        #: the model grid (mm; 0: the window's own median configuration, the thesis's controller)
        self._grid = float(model_grid_mm)
        if self._grid > 0 and mode not in ("lpv-single", "lpv-switch", "lpv"):
            raise ValueError("model_grid_mm applies to the one-configuration-per-window modes (lpv-single, lpv-switch, lpv)")
        self._cache: collections.OrderedDict = collections.OrderedDict()
        self._cache_size = int(cache_size)
        #: the grid's windows solved through one operator per grid point (:mod:`.grid`; not Householder QR,
        #: whose solve needs Q^T q itself)
        self._fast_grid = self._grid > 0 and not (mode == "lpv" and qr_method != "cholesky")
        self.geom_z = float(baseline_xyz_mm[2])

        # streaming state beyond the base's: the committed command (the models' input history)
        hist = max(self._n_taps, self._n_h) + 2
        self._keep = hist + 8 * self._L  # history rows kept when trimmed (_advance)
        self._cmd = np.zeros((hist + 1 + 8192, 3))  # committed command, absolute index _c0 .. (rows < _K - _c0 valid)
        self._c0 = -hist  # samples before 0 are at rest (0)
        self._K = 1  # committed samples: 0 .. K - 1
        self._zeta = np.zeros(3, dtype=complex)  # sum_(j>=1) lam_e^(j-1) v[K - j]
        self._prev = None  # previous window's model (lpv-switch, lpv: the switching compensation)
        self.windows = 0
        #: modes ``lpv-switch``, ``lpv``: the largest carriage position mismatch ``|r|`` of Eq. 4.10 at
        #: each window boundary (mm); entry ``i`` is window ``i + 1`` (the first has no past model),
        #: whose first row is sample ``(i + 1) n_up L + row0``
        self.switch_mismatch_mm = array.array("d")
        self._eff = self._limiters = None
        if bounds is not None:
            if mode != "lpv" or qr_method != "cholesky":
                raise ValueError("the carriage effort bound needs mode 'lpv' with qr_method 'cholesky'")
            self._eff = EffortRows(self._m, self._L, self._LC, self._n, g.row0)
            self._limiters = [EffortLimiter(list(LADDER), b, float(dt_s)) for b in bounds]
            # the bounds' floors (a CarriageBound never goes below its limits; others: no shortcut)
            self._floor_a = np.array([getattr(b, "accel_mm_s2", 0.0) for b in bounds])
            self._floor_v = np.array([getattr(b, "velocity_mm_s", 0.0) for b in bounds])
            dt = self._limiters[0].dt_s  # the floors per sample (what _check compares the differences with)
            self._thr_a, self._thr_v = self._floor_a * (dt * dt), self._floor_v * dt
            self._thr_one = one_floor(self._thr_a, self._thr_v)
        if self._fast_grid:
            self._grid_init()

    # ---- helpers -------------------------------------------------------------------------
    def _tail(self) -> np.ndarray:
        """Committed-only spline on samples ``k0 .. k0 + m L - 1`` (past bases still active), (m L, 3)."""
        J, m = self._J, self._m
        return self._tail_mat @ self._coef(J - m, J)

    def _history(self, n: int) -> np.ndarray:
        """Committed command ``v[K - 1], v[K - 2], ..., v[K - n]`` (most recent first), (n, 3)."""
        hi = self._K - self._c0
        return self._cmd[hi - n:hi][::-1]

    def _modal_past(self, mdl: dict, tail: np.ndarray, rows: int, z_mech: np.ndarray | None = None) -> np.ndarray:
        """Prediction of the committed command through a window's model on ``rows`` rows, (3, rows).

        ``z_mech``: the mechanical modal states at the window start if already known
        (propagated from the previous window); otherwise they are summed over the history
        and stored in ``mdl["z_mech"]``.
        """
        nf = self._nf
        b, lam = mdl["b"], mdl["lam"]
        z = np.empty(lam.shape[0], dtype=complex)
        if nf:
            z[:nf] = b[:nf] @ self._zeta  # exact, whole past (position-independent pole)
        if z_mech is None:
            # mechanical modes over n_taps = n past samples, displacement form about the latest sample:
            # sum_(j<=n) lam^(j-1) b (v[k0-j] - v[k0-1]) + b v[k0-1] / (1 - lam)
            #   = sum_(k<n) lam^(n-1-k) b v[k0-n+k] + b v[k0-1] lam^n / (1 - lam)
            # with n - 1 - k = (n_blk - 1 - a) B + (B - 1 - b) for k = a B + b (the tables of _window_models)
            hi = self._K - self._c0
            H = self._cmd[hi - self._n_taps:hi].reshape(self._nblk, self._blk * 3)  # oldest first
            t = mdl["pwf_r"] @ H + 1j * (mdl["pwf_i"] @ H)  # (R_m, (b, i))
            z_mech = (mdl["wgt"] * t).sum(axis=1) + (b[nf:] @ self._cmd[hi - 1]) * mdl["geo_n"]
            mdl["z_mech"] = z_mech
        z[nf:] = z_mech
        # z[rho] = lam^rho z + sum_(s < rho) lam^(rho-1-s) b tail[s]
        #        = lam^rho z + lam^(rho-1) sum_(s < rho) lam^(-s) b tail[s]   (tail: s < m L only)
        # and beyond the tail (rho > ns) a free response: lam^rho (z + lam^-1 sum_(s < ns) lam^(-s) b tail[s])
        cw = mdl["cw"]
        if rows == 2 and tail.shape[0] >= 1:  # the switch's boundary rows: z, lam z + b tail[0]
            out = np.empty((3, 2))
            out[:, 0] = (cw @ z).real
            out[:, 1] = (cw @ (lam * z + b @ tail[0])).real
            return out
        pr, pi = mdl["prow_r"], mdl["prow_i"]  # Re, Im of lam^rho
        out = np.empty((3, rows))
        ns = min(tail.shape[0], rows - 1)
        if ns > 0:
            ut = (b @ tail[:ns].T) * mdl["prow_inv"][:, :ns]  # b tail[s] lam^-s
            cum = np.cumsum(ut, axis=1)  # sum_(s <= rho - 1)
            zh = mdl["prow"][:, :ns + 1] * z[:, None]
            zh[:, 1:] += mdl["prow"][:, :ns] * cum
            out[:, :ns + 1] = cw.real @ zh.real - cw.imag @ zh.imag
            z = z + cum[:, -1] / lam
        else:
            ns = -1
        if rows > ns + 1:
            cz = cw * z[None, :]
            out[:, ns + 1:] = cz.real @ pr[:, ns + 1:rows] - cz.imag @ pi[:, ns + 1:rows]
        return out

    def _candidate(self, p_new: np.ndarray) -> np.ndarray:
        """Store coefficients ``J .. J + n_up - 1``; the samples ``J L + 1 .. (J + n_up) L`` they make final."""
        m, J, nup = self._m, self._J, self._nup
        self._set_coef(J, p_new)
        return self._commit_mat @ self._coef(J - m, J + nup)

    def _commit(self, p_new: np.ndarray, new: np.ndarray | None = None) -> None:
        """Store the committed coefficients and append the final command samples (``new``: already
        computed by :meth:`_candidate` from these coefficients)."""
        if new is None:
            new = self._candidate(p_new)
        # electrical recursion over the new samples: zeta[k+1] = lam zeta[k] + v[k]
        n = new.shape[0]  # always n_up L
        if self._nf:
            pw = self._pw_e  # lam_e^(n-1-k), k = 0 .. n - 1
            self._zeta = self._lam_e_adv * self._zeta + (pw.real @ new + 1j * (pw.imag @ new))
        prev = self._prev  # set in modes lpv-switch and lpv only
        if prev is not None and "z_mech" in prev and n < self._n_taps:
            # carry the previous window's mechanical modal states over the new samples (switching, Eq. 4.10)
            # z <- lam^n z + sum_(k=0..n-1) lam^(n-1-k) b v[K + k]
            pw = prev["padv"]  # lam^(n-1-k), k = 0 .. n - 1, then lam^n
            u = prev["padv_r"][:, :n] @ new + 1j * (prev["padv_i"][:, :n] @ new)  # (R_m, 3)
            prev["z_mech"] = pw[:, n] * prev["z_mech"] + (u * prev["b"][self._nf:]).sum(axis=1)
        self._append(new)

    def _append(self, new: np.ndarray) -> None:
        """Append the final command samples ``new`` (n_up L, 3) to the history; advance ``K`` and ``J``."""
        n = new.shape[0]
        hi = self._K - self._c0
        if hi + n > self._cmd.shape[0]:
            self._cmd = np.concatenate([self._cmd, np.zeros((max(n, self._cmd.shape[0]), 3))])
        self._cmd[hi:hi + n] = new
        self._advance(n)

    def _advance(self, n: int) -> None:
        """``n`` more committed samples (already in the history's rows ``K ..``): advance ``K`` and ``J``."""
        self._K += n
        self._J += self._nup
        # trim history
        keep = self._keep
        drop = min((self._K - self._c0) - keep, self._n_out - self._c0)
        if drop > 4096:
            rest = self._K - self._c0 - drop
            self._cmd[:rest] = self._cmd[drop:drop + rest].copy()
            self._c0 += drop

    # ---- one window --------------------------------------------------------------------
    def _solve_window(self, mdl: dict | None, prep: dict | None = None) -> None:
        g, LC, L, J = self.geom, self._LC, self._L, self._J
        k0 = J * L + g.row0
        xd = self._rows(k0, k0 + LC)[:, :3].T  # (3, L_C)
        tail = self._tail()
        if self.mode in ("lpv-exact", "lpv-param"):
            self._solve_rowwise(xd, tail, k0)
            return
        Y = None
        if mdl is not None and "S" in mdl:  # the robust set: every model's own past prediction at once
            Y, mdl["z_mech"] = self._modal_past_multi(mdl["S"], tail, LC)
            yP = Y[0]
        else:
            yP = self._modal_past(mdl, tail, LC)  # N_PC p_P through the window's model
            if mdl is not None and mdl.get("Fr"):
                Y = np.stack([yP] + [self._modal_past(mk, tail, LC) for mk, _ in mdl["Fr"]])
        if self.mode in ("lpv-switch", "lpv") and self._prev is not None:
            yP = yP + self._switch(prep, yP, tail)
        if self.mode == "fbs-baseline":
            p = (self._gain @ (xd - yP).ravel()).reshape(3, self._nup).T
        else:
            rhs = (xd - yP).T.ravel()  # rows (rho, o), as in _factor
            s = prep["s"]
            if "Q" in prep:  # w = Q^T q (Eq. 4.28), R p = w (Eq. 4.29)
                x = scipy.linalg.solve_triangular(prep["R"], prep["Q"].T @ rhs, check_finite=False)
            else:
                if Y is None:
                    nt = self._nt_apply(prep, rhs)
                else:  # sum_k w_k^2 N_k^T q_k, the operators side by side per chunk (see _factor)
                    Q = (xd[None] - Y).transpose(0, 2, 1).reshape(Y.shape[0], -1)
                    Q[0] = rhs
                    nt = np.zeros(3 * self._n)
                    for (a, b, nk), A in zip(self._chunks, prep["parts_cat"]):
                        nt[:3 * nk] += A @ Q[:, 3 * a:3 * b].ravel()
                w = s * nt
                if self.mode == "lpv":  # R^T w' = S N^T q (Eq. 4.28), R p = w' (Eq. 4.29)
                    x, info = _potrs(prep["R"], w, lower=0)
                    if info != 0:
                        raise CompensationError(f"delta FBS window: triangular solve failed (info {info})")
                else:  # pseudo-inverse, Eq. 4.5-4.6
                    x = prep["Ginv"] @ w
            p = (s * x).reshape(self._n, 3)[:self._nup]  # coefficients (c, i)
        if self.mode in ("lpv-switch", "lpv"):
            self._prev = mdl  # the past model of the next window's switching compensation
        if self._eff is not None:
            self._commit(*self._bounded(p, prep, nt, tail, k0))
            return
        self._commit(p)

    def _switch(self, prep: dict, yP2: np.ndarray, tail: np.ndarray) -> np.ndarray:
        """Switching compensation, Eq. 4.10: the change of the past prediction, (3, L_C).

        ``r``: model 1's position and velocity at the boundary minus model 2's.
        """
        y1 = self._modal_past(self._prev, tail, 2, self._prev.get("z_mech"))
        r = np.empty(6)
        r[:3] = y1[:, 0] - yP2[:, 0]
        r[3:] = (y1[:, 1] - y1[:, 0]) - (yP2[:, 1] - yP2[:, 0])
        r0, r1, r2 = r[:3].tolist()
        self.switch_mismatch_mm.append(max(abs(r0), abs(r1), abs(r2)))
        return (prep["M"] @ r).reshape(3, self._LC)

    def _solve_rowwise(self, xd: np.ndarray, tail: np.ndarray, k0: int) -> None:
        """Controllers (a)/(b): a model per row."""
        g, LC, n_h = self.geom, self._LC, self._n_h
        conf = np.ascontiguousarray(self._rows(k0, k0 + LC)[:, 3:])
        if self.mode == "lpv-exact":
            for key in [k for k in self._ss_cache if k < k0]:
                del self._ss_cache[key]
            h = direct_impulse_batch(self.model, conf, n_h, self._ss_cache, np.arange(k0, k0 + LC))
        else:
            h = self.pm.impulse_batch(conf, n_h)
        T = g.row0 + LC
        F = rowwise_filtered_kernels(h, self._kernel, T)  # (rho, o, i, t)
        lag, ok = self._lags
        rho = np.arange(LC)[:, None]
        blocks = F[rho, :, :, lag] * ok[:, :, None, None]  # (rho, c, o, i)
        N = np.ascontiguousarray(blocks.transpose(2, 0, 3, 1)).reshape(3 * LC, 3 * self._n)
        # past prediction: v_P over [k0 - n_h + 1, k0 + LC): committed history then the tail
        hist = self._history(n_h)[::-1]  # v[k0 - n_h] .. v[k0 - 1]
        vP = np.concatenate([hist, tail, np.zeros((LC - tail.shape[0], 3))])  # index t - (k0 - n_h)
        # row rho uses v_P[k0 + rho - j], j = 0 .. n_h - 1: vP[n_h + rho - j]
        win = np.lib.stride_tricks.sliding_window_view(vP, n_h, axis=0)[1:LC + 1, :, ::-1]  # (LC, 3, j)
        hfull = h.copy()
        hfull[:, 0] = np.eye(3)[None] - h.sum(axis=1)  # displacement form: lost tail at lag 0
        yP = np.einsum("rjoi,rij->or", hfull, win)
        rhs = (xd - yP).ravel()
        p = pinv_solve(N, rhs).reshape(3, self._n)[:, :self._nup].T
        self._commit(p)

    # ---- streaming -----------------------------------------------------------------------
    def _solve(self, n_win: int) -> None:
        g, L, LC = self.geom, self._L, self._LC
        w = 0
        while w < n_win:
            nb = min(_BATCH, n_win - w)
            models = None
            if self.mode in ("lpv-single", "lpv-switch", "lpv"):
                mids = (self._J + np.arange(nb) * self._nup) * L + g.row0 + LC // 2  # Sec. 4.2.2: median
                conf = self._x[mids - self._x0, 3:]
                if self._grid > 0:
                    self._solve_cached(conf)
                    w += nb
                    continue
                models = self._window_models(conf)
            mdls = [None] * nb
            if self.mode == "fbs-baseline":
                mdls = [self._take(self._baseline, 0)] * nb
            elif models is not None:
                mdls = [self._take(models, k) for k in range(nb)]
            batch = self._prepare(models["F"], models["Fr"]) if models is not None else None
            for k in range(nb):
                self._solve_window(mdls[k], None if batch is None else self._factor(batch, k))
            w += nb
        self.windows += n_win

    def _emit(self, limit: int) -> np.ndarray:
        hi = min(self._K, limit)
        lo = self._n_out
        if hi <= lo:
            return np.zeros((0, 3))
        out = self._cmd[lo - self._c0:hi - self._c0].copy()
        self._n_out = hi
        return out

    def push(self, dev_mm: np.ndarray, xyz_mm: np.ndarray) -> np.ndarray:
        """Append desired carriage deviations (n, 3) and nozzle positions (n, 3); return final commands."""
        dev = np.asarray(dev_mm, float).reshape(-1, 3)
        return self._push_rows(np.concatenate([dev, np.asarray(xyz_mm, float).reshape(-1, 3)], axis=1))


def _spline_matrix(m: int, L: int, n_coef: int, n_rows: int) -> np.ndarray:
    """``S[r, j]``: sample ``J L + 1 + r`` of a uniform spline per unit coefficient ``J - m + j``."""
    S = np.zeros((n_rows, n_coef))
    for j in range(n_coef):
        e = np.zeros(n_coef + m + 1)
        e[j] = 1.0
        q = (n_rows + 1 + L - 1) // L + 1
        v = evaluate_uniform(np.concatenate([e, np.zeros(q)]), m, L, 0, q)
        S[:, j] = v[1:n_rows + 1]
    return S
