"""Models from a profile's uncertainty set, for the robust (multi-model) FBS solve (issue 16).

A profile states how well each mode is known (``freq_tolerance``, ``damping_scale``:
:class:`gcode_fbs.profiles.settings.ModeUncertainty`).  The robust solve fits one
set of B-spline coefficients to the desired trajectory through several models at
once (stacked least squares, the "multi-model" robust FBS of Ramani & Okwudire,
JDSMC 2021): the nominal model and, per mode, the corners of its band -- frequency
``f (1 -+ tol)`` and damping ``zeta * lo``, ``zeta * hi`` -- each as one model with
the other modes nominal.  With ``tol = 0`` and ``damping_scale = (1, 1)`` every
corner *is* the nominal model and the stacked solve equals the nominal one.

A mode is scaled on its own second-order term of the continuous model's partial
fractions, ``(b1 s + b0) / (s^2 + 2 zeta w s + w^2)``: ``w -> f w``, ``zeta -> s zeta``,
``b0 -> b0 f^2`` (the term's static gain kept), ``b1 -> b1 f``; a pure mode sum
(``b1 = 0``) is then exactly the model with that mode moved.  The H-frame's racking
model is rebuilt from its modal parameters (Eq. 2.5-2.6) around the scaled ``Gxx``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from ...dynamics.lti import DiscreteLTI, from_partial_fractions, partial_fractions


@dataclasses.dataclass(frozen=True)
class Band:
    """A mode's uncertainty (the fields of the profile's ``ModeUncertainty``)."""

    freq_tolerance: float = 0.10
    damping_scale: tuple[float, float] = (0.5, 2.0)


#: the profile's defaults (``freq_tolerance = 0.10``, ``damping_scale = [0.5, 2.0]``)
DEFAULT_BAND = Band()

#: damping ratios above this are held here when scaled (the mode stays a complex pair)
MAX_DAMPING = 0.95


def _pairs(poles: np.ndarray) -> list[int]:
    """Indices of the poles with positive imaginary part, sorted by |p| (one per complex pair)."""
    idx = [i for i, p in enumerate(poles) if p.imag > 1e-9 * max(1.0, abs(p))]
    return sorted(idx, key=lambda i: abs(poles[i]))


def mode_count(model: DiscreteLTI) -> int:
    """Number of complex pole pairs (modes) of the model's continuous form (0 without one)."""
    if model.continuous is None:
        return 0
    return len(_pairs(np.roots(np.asarray(model.continuous[1], float))))


def scale_modes(model: DiscreteLTI, factors: Sequence[tuple[float, float]]) -> DiscreteLTI:
    """``model`` with mode ``i`` (complex pole pairs by increasing frequency) at ``f_i`` times its
    frequency and ``s_i`` times its damping ratio, ``factors[i] = (f_i, s_i)``.

    Returns ``model`` itself when every factor is ``(1, 1)``; raises ValueError if the model
    has no continuous form or fewer modes than factors.
    """
    factors = [(float(f), float(s)) for f, s in factors]
    if all(f == 1.0 and s == 1.0 for f, s in factors):
        return model
    if model.continuous is None:
        raise ValueError("scaling a mode needs the model's continuous form (modes or continuous)")
    num, den = (np.asarray(v, float) for v in model.continuous)
    r, p, k = partial_fractions(num, den)
    pairs = _pairs(p)
    if len(factors) > len(pairs):
        raise ValueError(f"{len(factors)} mode factors for a model with {len(pairs)} modes")
    r, p = r.astype(complex).copy(), p.astype(complex).copy()
    for (f, s), i in zip(factors, pairs):
        if f == 1.0 and s == 1.0:
            continue
        j = int(np.argmin(np.abs(p - np.conj(p[i])) + (np.arange(p.size) == i) * 1e300))  # the conjugate
        w = abs(p[i])
        zeta = -p[i].real / w
        b1 = 2.0 * r[i].real
        b0 = -2.0 * (r[i] * np.conj(p[i])).real
        w2, z2 = f * w, min(s * zeta, MAX_DAMPING)
        q = w2 * complex(-z2, np.sqrt(1.0 - z2 * z2))
        b1, b0 = b1 * f, b0 * f * f
        r[i] = (b1 * q + b0) / (q - np.conj(q))
        r[j] = np.conj(r[i])
        p[i], p[j] = q, np.conj(q)
    n2, d2 = from_partial_fractions(r, p, k)
    n2, d2 = np.real_if_close(n2, tol=1e6).real, np.real_if_close(d2, tol=1e6).real
    # the partial fractions' sum leaves rounding residue in the numerator's leading powers: drop it
    lead = np.abs(n2) <= 1e-12 * np.abs(n2).max()
    first = int(np.argmin(lead)) if not lead.all() else n2.size - 1
    n2 = n2[first:]
    return DiscreteLTI.from_continuous(n2, d2, model.dt_s, delay_s=model.delay_samples * model.dt_s)


def scale_hframe(dyn: Any, x: Sequence[tuple[float, float]] = (), y: Sequence[tuple[float, float]] = (),
                 racking: tuple[float, float] = (1.0, 1.0)) -> Any:
    """The H-frame dynamics with the x / y modes and the racking mode scaled (:func:`scale_modes`).

    ``Gxθ`` is rebuilt from the (scaled) racking mode around the scaled ``Gxx`` (Eq. 2.5-2.6);
    a racking model given in continuous / discrete form has its own modes scaled, x's kept.
    """
    from ...dynamics.hframe import racking_lti  # noqa: PLC0415

    gxx = scale_modes(dyn.gxx, x)
    gyy = scale_modes(dyn.gyy, y)
    if dyn.racking_mode is not None:
        f_hz, zeta, c = dyn.racking_mode
        fr, sr = racking
        mode = (f_hz * fr, min(zeta * sr, MAX_DAMPING), c)
        gxt = dyn.gxtheta if (gxx is dyn.gxx and tuple(racking) == (1.0, 1.0)) else racking_lti(*mode, gxx)
    else:
        mode = None
        gxt = scale_modes(dyn.gxtheta, [racking]) if tuple(racking) != (1.0, 1.0) else dyn.gxtheta
    return dataclasses.replace(dyn, gxx=gxx, gyy=gyy, gxtheta=gxt, racking_mode=mode)


def band_corners(bands: Sequence[Any], combined: bool = False) -> list[list[tuple[float, float]]]:
    """Factor lists ``[(f_i, s_i) per mode]`` of the robust model set of one axis (the nominal not included).

    Per mode alone: ``f = 1 -+ tol`` and ``1 -+ tol / 2`` (the error is not monotone in the
    frequency offset: the band's middle is fitted too) and ``s = lo, hi``; with ``combined``,
    also the four frequency-damping corners of that mode.  Corners equal to the nominal are
    left out.
    """
    n = len(bands)
    out: list[list[tuple[float, float]]] = []
    for i, b in enumerate(bands):
        tol = float(b.freq_tolerance)
        lo, hi = (float(v) for v in b.damping_scale)
        cands = [(1 - tol, 1.0), (1 - tol / 2, 1.0), (1 + tol / 2, 1.0), (1 + tol, 1.0), (1.0, lo), (1.0, hi)]
        if combined:
            cands += [(1 - tol, lo), (1 - tol, hi), (1 + tol, lo), (1 + tol, hi)]
        for c in dict.fromkeys(cands):
            if c == (1.0, 1.0):
                continue
            f = [(1.0, 1.0)] * n
            f[i] = c
            out.append(f)
    return out


def joint_corners(bands: Sequence[Any]) -> list[list[tuple[float, float]]]:
    """Factor lists ``[(f_i, s_i) per mode]`` of the four corners where every mode is off at once: each mode
    at the same end of its own band, frequency ``1 - tol_i`` or ``1 + tol_i`` and damping ``lo_i`` or ``hi_i``
    (the points ``simulate --mismatch`` scales all plant modes together to; the worst of the per-mode set
    :func:`band_corners` is one of them).  Corners equal to the nominal are left out, as are repeats."""
    out: list[list[tuple[float, float]]] = []
    for sf in (-1.0, 1.0):
        for side in (0, 1):
            c = [(1.0 + sf * float(b.freq_tolerance), float(b.damping_scale[side])) for b in bands]
            if all(v == (1.0, 1.0) for v in c) or c in out:
                continue
            out.append(c)
    return out


def corner_weights(corners: Sequence[Sequence[tuple[float, float]]], tilt: float = 0.0) -> list[float]:
    """Relative weight of each band corner: ``prod_i f_i ** -tilt`` over its modes' frequency factors.

    A plant below its model's frequency is the harder side: its resonance sits where the planned
    trajectory has more content, so an equal-weight fit leaves its largest error at ``f = 1 - tol``;
    ``tilt > 0`` moves weight from the upper to the lower band edge (1 for every corner at ``tilt = 0``).
    """
    return [float(np.prod([f ** -float(tilt) for f, _ in c])) for c in corners]


def robust_set(model: DiscreteLTI, bands: Sequence[Any], combined: bool = False,
               tilt: float = 0.0) -> tuple[list[DiscreteLTI], list[float]]:
    """The nominal model followed by its band corners (:func:`band_corners`), and each one's relative
    weight (1 for the nominal, :func:`corner_weights` for the corners); just ``[model], [1]`` if it has
    no continuous form or no mode."""
    nm = mode_count(model)
    if nm == 0:
        return [model], [1.0]
    bands = list(bands)[:nm]
    if len(bands) < nm:  # a table-wide band for every mode
        bands = bands + [bands[-1] if bands else DEFAULT_BAND] * (nm - len(bands))
    corners = band_corners(bands, combined)
    return [model] + [scale_modes(model, f) for f in corners], [1.0] + corner_weights(corners, tilt)


def robust_models(model: DiscreteLTI, bands: Sequence[Any], combined: bool = False) -> list[DiscreteLTI]:
    """The models of :func:`robust_set` (nominal first)."""
    return robust_set(model, bands, combined)[0]
