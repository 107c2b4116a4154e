"""A delta printer's ``[dynamics.delta]`` from nozzle FRFs measured at several points (pure numpy/scipy).

Klipper's ``TEST_RESONANCES`` with several ``probe_points`` moves the nozzle along
a task-space direction ``d`` at each point ``p``; an accelerometer on the effector
measures the nozzle's acceleration.  With the joint-space model of Eq. 3.38,
``q = G(s; p) q_d``, the linearised kinematics ``X = J q`` (Eq. 3.35) and the
command ``q_d = J^-1 d x_d`` the measured FRF is::

    H(s; p, d) = d^T J(p) G(s; p) J(p)^-1 d,   G = [I - GFq M W J]^-1 Gqd      (Eq. 3.38)

The masses (weighed) and the geometry stay as the base profile has them; the
stiffness, damping and electrical parameters of Table 3.1 (``k, c, b``,
``b_x..b_z``, ``k_x..k_z``, ``d0, d1, d2``) are fitted to all recordings at once
by nonlinear least squares on the coherence-weighted relative complex error
(as :mod:`.fit` weighs it), with one delay per recording (a Klipper recording's
clock is not the command's) and one sensor scale.  A weak prior pulls every
parameter towards the base value, which leaves the ones the recordings do not
excite (e.g. ``k_z`` without z tests) where they were.

The uncertainty written with it (``freq_tolerance``, ``damping_scale`` of
``[dynamics.delta]``: one band for every mode of the model at every position)
comes from the fit's covariance (the data's, without the prior) propagated to
the modes of the model at each measured point and direction, within the fitted
band, for the modes the recordings see (peak contribution >= 5 % of the static
response).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from ..dynamics.delta import DeltaModel, DeltaParameters, effector_impedance, gfq_continuous, gqd_continuous
from ..errors import GcodeFbsError
from ..profiles.settings import ModeUncertainty
from .fit import fit_accuracy, point_weights
from .frf import Frf
from .uncertainty import COVERAGE, band

#: the fitted parameters (DeltaParameters fields; vectors are fitted per component)
FITTED = ("k_n_m", "c_n_s_m", "b_n_s_m", "be_n_s_m", "ke_n_m", "d0_s2", "d1_s", "d2_s")
#: weight of the prior towards the base profile, per parameter (log scale)
PRIOR_WEIGHT = 1.0
D1_SCALE = 100.0  # d1 (1/s, negative in Table 3.1) is fitted linearly in units of this


class DeltaFitError(GcodeFbsError, ValueError):
    """The recordings do not determine the delta's parameters."""


@dataclass(frozen=True, slots=True)
class PointFrf:
    """A measured nozzle FRF: where, along which direction, and the FRF (its fitted band)."""

    point_mm: tuple[float, float, float]
    direction: tuple[float, float, float]
    frf: Frf
    path: str | None = None


@dataclass(frozen=True, slots=True)
class DeltaFit:
    """Result of :func:`fit_delta`.

    Attributes
    ----------
    params : DeltaParameters
        The fitted parameters (masses and geometry as the base's).
    delays_s : tuple of float
        Delay per recording (absorbs the alignment's residual).
    sensor_gain : float
        Measured level over the model's (sensor scale; 1 is ideal).
    accuracy_pct : tuple of (magnitude, phase, complex) per recording
        Eq. 3.80 of the fitted model against each measured FRF.
    band : ModeUncertainty
        The uncertainty of the model's modes.
    rel_std : dict of str -> float
        Standard deviation of each fitted parameter's log (``d1``: relative too).
    """

    params: DeltaParameters
    delays_s: tuple[float, ...]
    sensor_gain: float
    accuracy_pct: tuple[tuple[float, float, float], ...]
    band: ModeUncertainty
    rel_std: dict


def _names() -> list[tuple[str, int | None]]:
    out = []
    for name in FITTED:
        if name in ("be_n_s_m", "ke_n_m"):
            out += [(name, j) for j in range(3)]
        else:
            out.append((name, None))
    return out


def _encode(p: DeltaParameters) -> np.ndarray:
    x = []
    for name, j in _names():
        v = getattr(p, name) if j is None else getattr(p, name)[j]
        x.append(v / D1_SCALE if name == "d1_s" else math.log(max(v, 1e-3)))
    return np.array(x)


def _decode(x: np.ndarray, base: DeltaParameters) -> DeltaParameters:
    vals: dict = {}
    for (name, j), xi in zip(_names(), x):
        v = float(xi) * D1_SCALE if name == "d1_s" else float(np.exp(xi))
        if j is None:
            vals[name] = v
        else:
            vals.setdefault(name, list(getattr(base, name)))[j] = v
    return dataclasses.replace(base, **{k: tuple(v) if isinstance(v, list) else v for k, v in vals.items()})


def _geometry(model: DeltaModel, point_mm, direction):
    jac, mrows = model.coupling(np.asarray(point_mm, dtype=float))
    d = np.asarray(direction, dtype=float)
    return jac, mrows, np.linalg.solve(jac, d), jac.T @ d


def task_frf(params: DeltaParameters, geometry, freq_hz) -> np.ndarray:
    """``d^T J G J^-1 d`` of Eq. 3.38 at ``s = j 2 pi f`` for one point and direction.

    ``geometry`` is ``(J, M, J^-1 d, J^T d)`` of the point (see :func:`point_geometry`).
    """
    jac, mrows, qd, out = geometry
    s = 2j * np.pi * np.asarray(freq_hz, dtype=float)
    num, den = gqd_continuous(params)
    fnum, fden = gfq_continuous(params)
    gqd = np.polyval(num, s) / np.polyval(den, s)
    gfq = np.polyval(fnum, s) / np.polyval(fden, s)
    w = effector_impedance(params, s)  # diagonal of W (Eq. 3.70/3.76), (F, 3)
    loop = np.eye(3)[None] - gfq[:, None, None] * ((mrows[None, :, :] * w[:, None, :]) @ jac)
    q = np.linalg.solve(loop, np.broadcast_to(qd, (s.size, 3))[..., None])[..., 0] * gqd[:, None]
    return q @ out


def point_geometry(model: DeltaModel, point_mm, direction):
    """``(J, M, J^-1 d, J^T d)`` at a point (raises DeltaFitError where no forearm reaches)."""
    try:
        return _geometry(model, point_mm, direction)
    except ValueError as exc:
        raise DeltaFitError(f"point {tuple(point_mm)} mm: {exc}") from None


def task_state_space(model: DeltaModel, point_mm, direction):
    """The SISO state space ``(A, B J^-1 d, d^T J C, 0)`` of :func:`task_frf` (for simulation)."""
    ss = model.state_space(np.asarray(point_mm, dtype=float))
    _, _, qd, out = point_geometry(model, point_mm, direction)
    return ss.A, ss.B @ qd[:, None], out[None, :] @ ss.C, np.zeros((1, 1))


def _delay_guess(h_model, frf: Frf, wts) -> float:
    s = 2j * np.pi * frf.freq_hz
    best, best_cost = 0.0, np.inf
    for tau in np.arange(-0.02, 0.05 + 1e-9, 2e-4):
        a = h_model * np.exp(-s * tau) * wts
        b = frf.h * wts
        g = float(np.real(np.vdot(a, b)) / max(np.vdot(a, a).real, 1e-300))
        cost = float(np.sum(np.abs(g * a - b) ** 2))
        if cost < best_cost:
            best, best_cost = float(tau), cost
    return best


#: a mode whose peak contributes less than this to a measured nozzle FRF (static gain 1) is not
#: seen by the recordings: its uncertainty is not claimed (and it matters as little to the nozzle)
VISIBLE = 0.05


def _modes(model: DeltaModel, params: DeltaParameters, point_mm, direction) -> np.ndarray:
    """(freq_hz, damping, peak contribution) of the oscillatory poles of the nozzle response at a point.

    The contribution of pole ``lam`` with residue ``r`` peaks at ``|r| / |Re lam|``.
    """
    m = dataclasses.replace(model, params=params)
    a, b, c, _ = task_state_space(m, point_mm, direction)
    lam, vec = np.linalg.eig(a)
    res = (c @ vec)[0] * np.linalg.solve(vec, b[:, 0])
    up = lam.imag > 1e-6
    wn = np.abs(lam[up])
    out = np.column_stack((wn / (2 * np.pi), -lam[up].real / wn, np.abs(res[up]) / np.abs(lam[up].real)))
    return out[np.argsort(out[:, 0])]


def _mode_band(model, params, cov, band_hz, measured) -> ModeUncertainty:
    """Covariance of the parameters -> the worst visible mode within the band at any measured point."""
    x0 = _encode(params)
    worst_f = worst_z = 0.0
    for point, direction in sorted({(tuple(m.point_mm), tuple(m.direction)) for m in measured}):
        m0 = _modes(model, params, point, direction)
        keep = (m0[:, 0] >= band_hz[0]) & (m0[:, 0] <= band_hz[1]) & (m0[:, 2] >= VISIBLE)
        if not keep.any():
            continue
        grads = []
        for i in range(x0.size):
            h = 1e-4
            xp = x0.copy()
            xp[i] += h
            mp = _modes(model, _decode(xp, params), point, direction)
            # pair each mode with the nearest perturbed one
            j = np.argmin(np.abs(mp[None, :, 0] - m0[:, None, 0]), axis=1)
            grads.append((np.log(mp[j, :2]) - np.log(m0[:, :2])) / h)
        g = np.stack(grads, axis=-1)  # (modes, 2, params)
        var = np.einsum("mkp,pq,mkq->mk", g, cov, g)
        std = np.sqrt(np.maximum(var, 0.0))[keep]
        worst_f = max(worst_f, float(std[:, 0].max()))
        worst_z = max(worst_z, float(std[:, 1].max()))
    return band(COVERAGE * worst_f, COVERAGE * worst_z)


def fit_delta(model: DeltaModel, measured: list[PointFrf], band_hz: tuple[float, float]) -> DeltaFit:
    """Fit the stiffness, damping and electrical parameters of ``model`` to measured nozzle FRFs.

    Parameters
    ----------
    model : DeltaModel
        The base: geometry, masses and the starting values.
    measured : list of PointFrf
        Each recording's FRF restricted to the band to fit.
    band_hz : (float, float)
        The fitted band (for the uncertainty of the modes in it).
    """
    if not measured:
        raise DeltaFitError("no recordings to fit")
    base = model.params
    geos = [point_geometry(model, m.point_mm, m.direction) for m in measured]
    wts = [point_weights(m.frf.h, m.frf.coherence) for m in measured]
    x0 = _encode(base)
    n_p, n_r = x0.size, len(measured)
    h0 = [task_frf(base, g, m.frf.freq_hz) for g, m in zip(geos, measured)]
    tau0 = [_delay_guess(h, m.frf, w) for h, m, w in zip(h0, measured, wts)]
    # weights relative to the data's own scale, so the prior's weight means the same for any data
    scale = 1.0 / math.sqrt(np.mean(np.concatenate(wts) ** 2 * np.abs(np.concatenate([m.frf.h for m in measured])) ** 2))
    s_list = [2j * np.pi * m.frf.freq_hz for m in measured]

    def resid(z):
        params = _decode(z[:n_p], base)
        gain = np.exp(z[n_p + n_r])
        parts = []
        for g, m, w, s, tau in zip(geos, measured, wts, s_list, z[n_p:n_p + n_r]):
            r = (gain * np.exp(-s * tau) * task_frf(params, g, m.frf.freq_hz) - m.frf.h) * w * scale
            parts += [r.real, r.imag]
        parts.append(PRIOR_WEIGHT * (z[:n_p] - x0))
        return np.concatenate(parts)

    z0 = np.concatenate((x0, tau0, [0.0]))
    lb = np.concatenate((np.full(n_p, -np.inf), np.full(n_r, -0.03), [-math.log(3.0)]))
    ub = np.concatenate((np.full(n_p, np.inf), np.full(n_r, 0.06), [math.log(3.0)]))
    with np.errstate(all="ignore"):
        sol = optimize.least_squares(resid, z0, bounds=(lb, ub), x_scale="jac", max_nfev=100 * z0.size)
    params = _decode(sol.x[:n_p], base)
    fitted = dataclasses.replace(model, params=params)
    try:
        from ..dynamics.delta import check_stability

        check_stability(fitted)
    except GcodeFbsError as exc:
        raise DeltaFitError(f"the fitted delta model is unstable ({exc.message}): the recordings do not "
                            f"determine it; check the points in the file names and the sweep") from None
    # the data's covariance alone (without the prior's rows): a parameter the recordings do not
    # determine keeps a large variance instead of the prior's
    jac = np.asarray(sol.jac)[:-n_p]
    r_data = sol.fun[:-n_p]
    s2 = float(r_data @ r_data) / max(jac.shape[0] - jac.shape[1], 1)
    cov = np.linalg.pinv(jac.T @ jac, rcond=1e-12)[:n_p, :n_p] * s2
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    rel_std = {f"{n}[{j}]" if j is not None else n: float(v) for (n, j), v in zip(_names(), std)}
    gain = float(np.exp(sol.x[n_p + n_r]))
    acc = []
    for g, m, tau in zip(geos, measured, sol.x[n_p:n_p + n_r]):
        hm = gain * np.exp(-2j * np.pi * m.frf.freq_hz * tau) * task_frf(params, g, m.frf.freq_hz)
        acc.append(tuple(float(a) for a in fit_accuracy(m.frf.h, hm)))
    return DeltaFit(params, tuple(float(t) for t in sol.x[n_p:n_p + n_r]), gain, tuple(acc),
                    _mode_band(model, params, cov, band_hz, measured), rel_std)
