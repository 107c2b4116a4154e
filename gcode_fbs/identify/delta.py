"""Delta printer parameters from FRFs: the least-squares steps of Sec. 3.4.

Sub-model 1 (Sec. 3.4.1), a carriage without the end effector, measured twice
(as is, and with an added mass ``m_add`` on the carriage):

1. fit each FRF with a 4th-order rational model (Eq. 3.51),
   ``(g2 s^2 + g1 s + g0) / (s^4 + h3 s^3 + h2 s^2 + h1 s + h0)``;
2. split its two pole pairs into the electrical pair (the one both
   measurements share: ``s^2 + d2 s + d0`` does not depend on the mass) and the
   mechanical pair (``w_n``, ``zeta`` resp. ``w_n'``, ``zeta'``);
3. ``m = w_n'^2 / (w_n^2 - w_n'^2) m_add`` (Eq. 3.50), ``k = m w_n^2`` (Eq. 3.45),
   ``c + b = 2 zeta w_n m`` (Eq. 3.44) and ``= 2 zeta' w_n' (m + m_add)`` (Eq. 3.48),
   averaged;
4. ``d0, d1, d2`` and ``c/m`` by least squares on the coefficient equations of
   Eq. 3.52 (``g2 = (c/m) d1``, ``g1 = (c/m) d0 + w_n^2 d1``, ``g0 = w_n^2 d0``,
   ``h3 = d2 + 2 zeta w_n``, ``h2 = d0 + w_n^2 + 2 zeta w_n d2``,
   ``h1 = w_n^2 d2 + 2 zeta w_n d0``, ``h0 = w_n^2 d0``), each relative to its
   fitted value.

Pure numpy/scipy.  Units: s-domain coefficients in rad/s powers; masses kg,
stiffness N/m, damping N s/m (only ratios to the mass enter, so any consistent
unit works).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize

from ..errors import GcodeFbsError


class DeltaIdentificationError(GcodeFbsError, ValueError):
    """The FRFs do not determine the delta parameters."""


@dataclass(frozen=True, slots=True)
class RationalFit:
    """``num(s)/den(s)``, descending powers, ``den`` monic; ``accuracy_pct`` is Eq. 3.80 (complex)."""

    num: np.ndarray
    den: np.ndarray
    accuracy_pct: float

    def __call__(self, freq_hz) -> np.ndarray:
        s = 2j * np.pi * np.asarray(freq_hz, dtype=float)
        return np.polyval(self.num, s) / np.polyval(self.den, s)


def fit_rational(freq_hz, h, num_order: int, den_order: int, *, weights=None,
                 iterations: int = 20) -> RationalFit:
    """Fit ``H(s) ~ N(s)/D(s)`` (``D`` monic of ``den_order``) to an FRF.

    Sanathanan-Koerner iterations (linear least squares of ``N - H D`` weighted by
    the previous ``1/|D|``) on a frequency-scaled ``s``, then a nonlinear least
    squares refinement of the relative complex error.
    """
    f = np.asarray(freq_hz, dtype=float)
    h = np.asarray(h, dtype=complex)
    if f.size < num_order + den_order + 2:
        raise DeltaIdentificationError(f"{f.size} FRF points cannot determine a "
                                       f"{num_order}/{den_order} rational model")
    w0 = 2 * np.pi * float(np.median(f))
    sc = 2j * np.pi * f / w0
    wts = np.ones(f.size) if weights is None else np.asarray(weights, dtype=float)
    wts = wts / np.maximum(np.abs(h), 1e-300)  # relative error
    npow = sc[:, None] ** np.arange(num_order, -1, -1)[None, :]
    dpow = sc[:, None] ** np.arange(den_order - 1, -1, -1)[None, :]
    lead = sc ** den_order
    d_prev = np.ones(f.size, complex)
    x = None
    for _ in range(iterations):
        wk = wts / np.abs(d_prev)
        # N(s) - H (s^n + d_{n-1} s^{n-1} + ...) = 0  ->  [npow, -H dpow] x = H s^n
        a = np.hstack((npow, -h[:, None] * dpow)) * wk[:, None]
        b = h * lead * wk
        sol, *_ = np.linalg.lstsq(np.vstack((a.real, a.imag)), np.concatenate((b.real, b.imag)), rcond=None)
        x = sol
        d_prev = lead + dpow @ sol[num_order + 1:]

    def model(x):
        return (npow @ x[:num_order + 1]) / (lead + dpow @ x[num_order + 1:])

    def resid(x):
        r = (model(x) - h) * wts
        return np.concatenate((r.real, r.imag))

    x = optimize.least_squares(resid, x, x_scale="jac", max_nfev=2000).x
    # undo the scaling: s = w0 sc; coefficient of sc^p -> divided by w0^p (monic den)
    num = x[:num_order + 1] * w0 ** (den_order - np.arange(num_order, -1, -1))
    den = np.concatenate(([1.0], x[num_order + 1:] * w0 ** (den_order - np.arange(den_order - 1, -1, -1))))
    from .fit import mean_absolute_percentage_accuracy

    fit = RationalFit(num, den, 0.0)
    return RationalFit(num, den, mean_absolute_percentage_accuracy(h, fit(f)))


def _pairs(den: np.ndarray) -> list[tuple[float, float]]:
    """(w_n, zeta) of each pole pair of a real polynomial of even order."""
    roots = np.roots(den)
    upper = sorted((r for r in roots if r.imag > 1e-9 * abs(r)), key=lambda r: abs(r))
    if 2 * len(upper) != den.size - 1:
        raise DeltaIdentificationError(
            "the fitted carriage model has real poles (an overdamped pair): expected two lightly "
            "damped pole pairs, electrical and mechanical")
    return [(abs(r), -r.real / abs(r)) for r in upper]


@dataclass(frozen=True, slots=True)
class CarriageParameters:
    """Sub-model 1 of Table 3.1 identified from the carriage FRFs.

    ``m_c_kg`` is ``m - m_f/2`` when ``m_f_kg`` was given (Eq. 3.39), else None.
    """

    m_kg: float
    c_n_s_m: float
    b_n_s_m: float
    k_n_m: float
    d0_s2: float
    d1_s: float
    d2_s: float
    wn_rad_s: float
    zeta: float
    wn_added_rad_s: float
    zeta_added: float
    m_c_kg: float | None
    fit: RationalFit
    fit_added: RationalFit


def _electrical_ls(g, hcoef, wn2, two_zw):
    """Eq. 3.52 by least squares: (d0, d1, d2, c/m) from the fitted coefficients."""
    g2, g1, g0 = g
    h3, h2, h1, h0 = hcoef
    # linear in (d0, d2) given w_n, zeta: g0, h3, h2, h1, h0 rows, each relative
    rows = np.array([[wn2, 0.0], [0.0, 1.0], [1.0, two_zw], [two_zw, wn2], [wn2, 0.0]])
    rhs = np.array([g0, h3 - two_zw, h2 - wn2, h1, h0])
    scale = 1.0 / np.maximum(np.abs(np.array([g0, h3, h2, h1, h0])), 1e-300)
    (d0, d2), *_ = np.linalg.lstsq(rows * scale[:, None], rhs * scale, rcond=None)
    # g2 = gamma d1, g1 = gamma d0 + wn2 d1  ->  wn2 d1^2 - g1 d1 + g2 d0 = 0
    disc = g1 * g1 - 4 * wn2 * g2 * d0
    cands = []
    for sgn in (1.0, -1.0):
        d1 = (g1 + sgn * np.sqrt(max(disc, 0.0))) / (2 * wn2)
        if d1 != 0:
            cands.append((d1, g2 / d1))
    physical = [c for c in cands if c[1] > 0]  # c >= 0: belt damping is not negative
    d1, gamma = (physical or cands)[0]

    def resid(x):
        d0_, d1_, d2_, ga = x
        pred = np.array([ga * d1_, ga * d0_ + wn2 * d1_, wn2 * d0_, d2_ + two_zw,
                         d0_ + wn2 + two_zw * d2_, wn2 * d2_ + two_zw * d0_, wn2 * d0_])
        meas = np.array([g2, g1, g0, h3, h2, h1, h0])
        return (pred - meas) / np.maximum(np.abs(meas), 1e-300)

    x = optimize.least_squares(resid, [d0, d1, d2, gamma], x_scale="jac").x
    return tuple(float(v) for v in x)


def identify_carriage(freq_hz, h, h_added, m_add_kg: float, *, m_f_kg: float | None = None,
                      weights=None, weights_added=None) -> CarriageParameters:
    """Sub-model 1 (Sec. 3.4.1) from the carriage FRF and the FRF with ``m_add_kg`` added.

    Parameters
    ----------
    freq_hz : ndarray
        Frequencies of both FRFs (the band to fit).
    h, h_added : complex ndarray
        Carriage position-to-position FRFs without and with the added mass.
    m_add_kg : float
        The added mass (200 g in the thesis).
    m_f_kg : float, optional
        Forearm pair mass, to report ``m_c = m - m_f/2`` (Eq. 3.39).
    """
    if m_add_kg <= 0:
        raise DeltaIdentificationError(f"the added mass must be > 0 kg, got {m_add_kg}")
    fit = fit_rational(freq_hz, h, 2, 4, weights=weights)
    fit_add = fit_rational(freq_hz, h_added, 2, 4, weights=weights_added)
    p, pa = _pairs(fit.den), _pairs(fit_add.den)
    # electrical pair: the one shared by both measurements
    best = min(((i, j) for i in range(2) for j in range(2)),
               key=lambda ij: abs(np.log(p[ij[0]][0] / pa[ij[1]][0])) + abs(p[ij[0]][1] - pa[ij[1]][1]))
    wn, zeta = p[1 - best[0]]
    wna, zetaa = pa[1 - best[1]]
    if not wna < wn:
        raise DeltaIdentificationError(
            f"the added mass did not lower the mechanical mode ({wn / 2 / np.pi:.1f} Hz without, "
            f"{wna / 2 / np.pi:.1f} Hz with): check which FRF is which")
    m = wna ** 2 / (wn ** 2 - wna ** 2) * m_add_kg  # Eq. 3.50
    k = m * wn ** 2  # Eq. 3.45
    cb = 0.5 * (2 * zeta * wn * m + 2 * zetaa * wna * (m + m_add_kg))  # Eq. 3.44, 3.48
    g = fit.num[-3:] if fit.num.size >= 3 else np.concatenate((np.zeros(3 - fit.num.size), fit.num))
    d0, d1, d2, gamma = _electrical_ls(g, fit.den[1:], wn ** 2, cb / m)
    c = gamma * m
    return CarriageParameters(
        m_kg=float(m), c_n_s_m=float(c), b_n_s_m=float(cb - c), k_n_m=float(k), d0_s2=d0, d1_s=d1, d2_s=d2,
        wn_rad_s=float(wn), zeta=float(zeta), wn_added_rad_s=float(wna), zeta_added=float(zetaa),
        m_c_kg=None if m_f_kg is None else float(m - 0.5 * m_f_kg), fit=fit, fit_added=fit_add)


# ----------------------------------------------------------------------------- sub-model 2


def full_assembly_denominator(m_kg: float, cb_n_s_m: float, k_n_m: float, m1_kg: float, m2_kg: float,
                              b_j: float, k_j: float, alpha: float) -> np.ndarray:
    """``D_ji(s)`` of Eq. 3.77 (descending powers), the carriage-``i`` characteristic polynomial
    with the effector's axis-``j`` impedance ``alpha w_j(s)`` (Eq. 3.76) acting on it.

    It is ``(m s^2 + (c+b) s + k)(m2 s^2 + b_j s + k_j) + alpha s^2 (m1 m2 s^2 + (m1+m2)(b_j s + k_j))``.
    Note: the printed Eq. 3.77 has ``alpha (c+b) b_j`` in the ``s^2`` coefficient; expanding
    the product gives ``(c+b) b_j`` (with ``alpha = 0`` the polynomial must factor into the
    carriage's and the effector's), which is used here.
    """
    mm = m_kg + alpha * (m1_kg + m2_kg)
    return np.array([
        (m_kg + alpha * m1_kg) * m2_kg,
        mm * b_j + m2_kg * cb_n_s_m,
        mm * k_j + m2_kg * k_n_m + cb_n_s_m * b_j,
        cb_n_s_m * k_j + b_j * k_n_m,
        k_j * k_n_m,
    ])


@dataclass(frozen=True, slots=True)
class EffectorAxis:
    """``b_j``, ``k_j`` of one task axis (Table 3.1) and the rational fits used."""

    b_n_s_m: float
    k_n_m: float
    fits: tuple[RationalFit, ...]


def identify_effector_axis(freq_hz, frfs, alphas, carriage: CarriageParameters, m1_kg: float,
                           m2_kg: float) -> EffectorAxis:
    """``b_j``, ``k_j`` from the full-assembly FRFs of one axis (Sec. 3.4.2, Eq. 3.75-3.77).

    Each FRF (commanded ``j``-axis motion to carriage ``i``) is divided by the
    identified electrical part ``(d1 s + d0)/(s^2 + d2 s + d0)``, fitted with a
    3/4 rational model (Eq. 3.75), and its monic denominator matched to
    ``D_ji / ((m + alpha_ji m1) m2)`` (Eq. 3.77); the coefficient equations are
    linear in ``(b_j, k_j)`` and are solved together, each relative to its fitted
    value, by least squares over all carriages.

    Parameters
    ----------
    freq_hz : ndarray
    frfs : sequence of complex ndarray
        One per carriage that moves (the thesis has 3 for x and z, 2 for y).
    alphas : sequence of float
        ``alpha_ji`` of each (Eq. 3.78).
    carriage : CarriageParameters
        Sub-model 1.
    m1_kg, m2_kg : float
        Nozzle-holder and extruder-motor masses (Eq. 3.58).
    """
    if len(frfs) != len(alphas) or not frfs:
        raise DeltaIdentificationError("give one alpha per full-assembly FRF")
    f = np.asarray(freq_hz, dtype=float)
    s = 2j * np.pi * f
    elec = (carriage.d1_s * s + carriage.d0_s2) / (s * s + carriage.d2_s * s + carriage.d0_s2)
    m, k, cb = carriage.m_kg, carriage.k_n_m, carriage.c_n_s_m + carriage.b_n_s_m
    rows, rhs, fits = [], [], []
    for h, alpha in zip(frfs, alphas):
        fit = fit_rational(f, np.asarray(h, dtype=complex) / elec, 3, 4)
        fits.append(fit)
        a3, a2, a1, a0 = fit.den[1:]
        lead = (m + alpha * m1_kg) * m2_kg
        mm = m + alpha * (m1_kg + m2_kg)
        # Eq. 3.77 / lead, unknowns (b_j, k_j): A [b_j, k_j] = rhs
        eq = [([mm, 0.0], a3 * lead - m2_kg * cb, a3),
              ([cb, mm], a2 * lead - m2_kg * k, a2),
              ([k, cb], a1 * lead, a1),
              ([0.0, k], a0 * lead, a0)]
        for coef, r, fitted in eq:
            sc = 1.0 / max(abs(fitted * lead), 1e-300)
            rows.append(np.array(coef) * sc)
            rhs.append(r * sc)
    (b_j, k_j), *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    return EffectorAxis(float(b_j), float(k_j), tuple(fits))


def axis_command_frfs(model, xyz_mm, freq_hz) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Full-assembly FRFs as Sec. 3.4.2 measures them, from a delta model.

    For each task axis ``j`` the carriages are commanded to move the nozzle along
    ``j`` only (``q_d = J^-1 e_j``); the FRF of carriage ``i`` is its motion per
    its own command.  Carriages that do not move for ``j`` are left out (carriage A
    on pure y in the thesis convention).

    Returns
    -------
    dict
        ``j -> (carriage indices (k,), FRFs (F, k))``.
    """
    jac, _ = model.coupling(np.asarray(xyz_mm, dtype=float))
    qd = np.linalg.inv(jac)
    g = model.joint_frf(np.asarray(xyz_mm, dtype=float), freq_hz)
    out = {}
    for j in range(3):
        col = qd[:, j]
        idx = np.flatnonzero(np.abs(col) > 1e-9 * np.abs(col).max())
        out[j] = (idx, np.stack([(g[:, i, :] @ col) / col[i] for i in idx], axis=1))
    return out


def effective_alphas(model, xyz_mm) -> np.ndarray:
    """``alpha_ji`` of Eq. 3.78 per carriage motion: ``M_ij / (J^-1)_ij``, shape (3 axes, 3 carriages).

    ``M = [J_i^T P_i]`` maps the effector force to carriage ``i``; dividing by the
    carriage's share of a pure ``j`` motion expresses it per unit of that
    carriage's own displacement, the form Eq. 3.77 needs (nan where the carriage
    does not move).
    """
    jac, mrows = model.coupling(np.asarray(xyz_mm, dtype=float))
    qd = np.linalg.inv(jac)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.where(np.abs(qd) > 1e-9, mrows / qd, np.nan)
    return a.T


def refine_effector(model, xyz_mm, freq_hz, measured: dict, b_start, k_start):
    """Refine all ``b_j``, ``k_j`` by nonlinear least squares against the full model (Eq. 3.38).

    Eq. 3.77 treats each carriage alone; where the carriages share a task-axis
    load unevenly (z, through the moment balance) that is only approximate.  This
    step predicts the same FRFs as :func:`axis_command_frfs` from ``model`` with
    trial ``b_j``, ``k_j`` and minimises the relative complex error over all of
    them, starting from the Eq. 3.77 estimates.

    Parameters
    ----------
    model : gcode_fbs.dynamics.delta.DeltaModel
        Model with the identified sub-model 1 and masses.
    measured : dict
        ``j -> (carriage indices, FRFs (F, k))`` as from :func:`axis_command_frfs`.
    b_start, k_start : sequence of 3 floats

    Returns
    -------
    (b (3,), k (3,))
    """
    import dataclasses

    f = np.asarray(freq_hz, dtype=float)

    def predict(x):
        b = tuple(float(v) for v in np.exp(x[:3]))
        k = tuple(float(v) for v in np.exp(x[3:]))
        m = dataclasses.replace(model, params=dataclasses.replace(model.params, be_n_s_m=b, ke_n_m=k))
        return axis_command_frfs(m, xyz_mm, f)

    def resid(x):
        pred = predict(x)
        parts = []
        for j, (_idx, h) in measured.items():
            hp = pred[j][1]
            r = (hp - h) / np.maximum(np.abs(h), 1e-300)
            parts.extend((r.real.ravel(), r.imag.ravel()))
        return np.concatenate(parts)

    x0 = np.log(np.concatenate((np.maximum(b_start, 1e-6), np.maximum(k_start, 1e-3))))
    sol = optimize.least_squares(resid, x0, x_scale=1.0, max_nfev=200)
    return np.exp(sol.x[:3]), np.exp(sol.x[3:])
