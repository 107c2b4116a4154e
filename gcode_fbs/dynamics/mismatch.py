"""Plant mismatch: the model a profile encodes with its resonances moved and their damping changed.

Used to ask how a compensation designed on the nominal model performs when the real
machine differs from it (``gcode-fbs simulate --mismatch``, ``benchmarks/bench_robustness.py``),
the way input-shaper users read a shaper's sensitivity curve.

A frequency scale ``s_f`` maps every pole and zero ``p`` of the scaled part's continuous
model to ``s_f p`` (``G(s) -> G(s / s_f)``: static gain kept); a damping scale ``s_d``
multiplies the damping ratio of every complex pole pair (``zeta -> s_d zeta``, natural
frequency kept; the gain factor that keeps a mode's static gain is kept too).  Which
part is scaled is a *plant mode* of :func:`plant_modes`:

* Cartesian: one per modelled axis (``x``, ``y``, ...);
* H-frame: ``x`` (Gxx; the racking path, driven by the actual x acceleration, is rebuilt
  with the scaled Gxx), ``y`` (Gyy) and ``racking`` (its mode of Eq. 2.6, ``c_th`` kept);
* delta: ``mechanical`` (every stiffness ``k`` times ``s_f^2`` and every damping ``c``, ``b``
  times ``s_f``, so each mass-spring-damper's frequency scales by ``s_f`` with its damping
  ratio kept; the damping scale multiplies the dampers once more).  The stepper drive's
  electrical part (Eq. 3.43) is left as is.

``only=None`` scales every plant mode together.  Pure numpy/scipy, no I/O.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .hframe import HFrameDynamics, racking_lti
from .lti import CartesianDynamics, DiscreteLTI

__all__ = ["plant_modes", "scale_continuous", "scale_lti", "scale_dynamics"]


def plant_modes(dynamics) -> list[str]:
    """The names of the plant modes that can be scaled one at a time."""
    if isinstance(dynamics, CartesianDynamics):
        return list(dynamics.axes)
    if isinstance(dynamics, HFrameDynamics):
        return ["x", "y", "racking"] + (["z"] if dynamics.gzz is not None else [])
    if hasattr(dynamics, "params") and hasattr(dynamics, "kinematics"):  # DeltaModel
        return ["mechanical"]
    raise TypeError(f"cannot scale dynamics of type {type(dynamics).__name__}")


def _scaled_quadratic(p: complex, freq_scale: float, damping_scale: float) -> np.ndarray:
    """``s^2 + 2 zeta' w' s + w'^2`` for the pair ``p, conj(p)`` with ``w' = s_f w``, ``zeta' = s_d zeta``."""
    w = abs(p)
    zeta = -p.real / w
    w2, z2 = freq_scale * w, damping_scale * zeta
    return np.array([1.0, 2.0 * z2 * w2, w2 * w2])


def scale_continuous(num, den, freq_scale: float = 1.0, damping_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``num(s)/den(s)`` (descending powers of s) with its poles and zeros scaled (module doc).

    Real poles and zeros scale with the frequency only; complex zeros too (the damping
    scale acts on the poles, the resonances).  The leading-coefficient ratio becomes
    ``(num0 / den0) s_f^(np - nz)``: exactly ``G(s / s_f)`` when ``s_d = 1``, and a mode's
    static gain kept when ``s_d != 1``.
    """
    num = np.trim_zeros(np.asarray(num, float), "f")
    den = np.trim_zeros(np.asarray(den, float), "f")
    if not (freq_scale > 0 and damping_scale > 0 and math.isfinite(freq_scale) and math.isfinite(damping_scale)):
        raise ValueError(f"scales must be finite and > 0, got frequency {freq_scale!r}, damping {damping_scale!r}")
    zeros, poles = np.roots(num), np.roots(den)
    k = num[0] / den[0] * freq_scale ** (poles.size - zeros.size)
    new_num = np.real(np.poly(freq_scale * zeros)) * k if zeros.size else np.array([k])
    new_den = np.array([1.0])
    for p in poles:
        if abs(p.imag) > 1e-9 * max(abs(p), 1.0):
            if p.imag > 0:
                new_den = np.polymul(new_den, _scaled_quadratic(p, freq_scale, damping_scale))
        else:
            new_den = np.polymul(new_den, [1.0, -freq_scale * p.real])
    return new_num, new_den


def scale_lti(g: DiscreteLTI, freq_scale: float = 1.0, damping_scale: float = 1.0) -> DiscreteLTI:
    """``g`` re-discretised (ZOH, same delay) from its continuous model with the scales applied."""
    if freq_scale == 1.0 and damping_scale == 1.0:
        return g
    if g.continuous is None:
        raise ValueError("a model given as discrete coefficients only cannot be scaled (no continuous form)")
    num, den = scale_continuous(*g.continuous, freq_scale, damping_scale)
    return DiscreteLTI.from_continuous(num, den, g.dt_s, delay_s=g.delay_samples * g.dt_s)


def _scale_hframe(d: HFrameDynamics, sf: float, sd: float, only: str | None) -> HFrameDynamics:
    def on(name: str) -> bool:
        return only is None or only == name

    gxx = scale_lti(d.gxx, sf, sd) if on("x") else d.gxx
    gyy = scale_lti(d.gyy, sf, sd) if on("y") else d.gyy
    gzz = scale_lti(d.gzz, sf, sd) if (d.gzz is not None and on("z")) else d.gzz
    rack = d.racking_mode
    if on("racking") or on("x"):
        if rack is None:
            raise ValueError("the racking path has no modal form (racking_mode): it cannot be scaled")
        f_hz, zeta, c_th = rack
        if on("racking"):
            f_hz, zeta = f_hz * sf, zeta * sd
        rack = (f_hz, zeta, c_th)
        gxtheta = racking_lti(f_hz, zeta, c_th, gxx)  # Eq. 2.6: driven by the (scaled) actual x motion
    else:
        gxtheta = d.gxtheta
    return dataclasses.replace(d, gxx=gxx, gyy=gyy, gzz=gzz, gxtheta=gxtheta, racking_mode=rack)


def _scale_delta(model, sf: float, sd: float):
    p = model.params
    damp = sf * sd
    params = dataclasses.replace(
        p, k_n_m=p.k_n_m * sf * sf, ke_n_m=tuple(k * sf * sf for k in p.ke_n_m),
        c_n_s_m=p.c_n_s_m * damp, b_n_s_m=p.b_n_s_m * damp, be_n_s_m=tuple(b * damp for b in p.be_n_s_m))
    return dataclasses.replace(model, params=params)


def scale_dynamics(dynamics, freq_scale: float = 1.0, damping_scale: float = 1.0, only: str | None = None):
    """``dynamics`` (Cartesian, H-frame or delta model) with plant mode ``only`` (None: all) scaled.

    Returns a new dynamics object of the same type; the input is not changed.  Scales
    of 1 return ``dynamics`` itself.

    Raises
    ------
    ValueError
        For an unknown plant mode (the message lists :func:`plant_modes`) or a scale <= 0.
    """
    modes = plant_modes(dynamics)
    if only is not None and only not in modes:
        raise ValueError(f"unknown plant mode {only!r}; this machine has: {', '.join(modes)}")
    if not (freq_scale > 0 and damping_scale > 0):
        raise ValueError(f"scales must be > 0, got frequency {freq_scale!r}, damping {damping_scale!r}")
    if freq_scale == 1.0 and damping_scale == 1.0:
        return dynamics
    if isinstance(dynamics, CartesianDynamics):
        axes = {a: (scale_lti(g, freq_scale, damping_scale) if only in (None, a) else g) for a, g in dynamics.axes.items()}
        return dataclasses.replace(dynamics, axes=axes)
    if isinstance(dynamics, HFrameDynamics):
        return _scale_hframe(dynamics, freq_scale, damping_scale, only)
    return _scale_delta(dynamics, freq_scale, damping_scale)
