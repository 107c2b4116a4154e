"""Builders of the compensation table (:mod:`gcode_fbs.compensation`): profile + options -> compensator.

One builder per CLI name (see the map in :mod:`gcode_fbs.fbs`); each checks its
options (unknown ones are refused, naming the allowed ones), derives the window
settings, builds the core (window streams) and wraps it in the one
:class:`~.compensator.FbsCompensator` with the kind's joint map.

Options: the FBS settings ``degree``, ``knot_spacing``, ``window_points``,
``coefficients``, ``update``, ``impulse_tolerance`` (each may be ``"auto"``: derived).
Cartesian / H-frame: ``rcond``, ``lever`` (``command`` or ``desired``: ``D_xd`` from
the x command or from ``x_d``), ``design_lever_mm`` (``fbs-racking``: the fixed lever
of its x solve, Eq. C.3; 0 solves x by Eq. B.3 alone, the thesis's decoupled controller).
Delta: see :mod:`.delta.settings` (``switch_coefficients``, ``tail_tol``, ``qr_method``,
``baseline_at``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import CompensationError
from .compensator import DeltaJointMap, FbsCompensator, IdentityMap
from .core.filtered import truncate_impulse
from .core.lti import STABLE_RADIUS, LtiFbsStream, LtiWindowSolver
from .core.settings import SETTING_NAMES, WindowSettings, derive_settings

_EXTRA_OPTIONS = ("rcond", "lever", "design_lever_mm")


def check_options(options: dict, allowed: tuple[str, ...], what: str) -> None:
    """Refuse options not in ``allowed``, naming the allowed ones."""
    unknown = set(options) - set(allowed)
    if unknown:
        raise CompensationError(f"unknown {what} option(s) {', '.join(sorted(unknown))}; choose from {', '.join(allowed)}")


# --- cores: the window streams behind the compensator, in the joint map's columns ---------------

class _AxesCore:
    """Independent LTI streams, one per column."""

    def __init__(self, streams: list[LtiFbsStream]):
        self._streams = streams
        self._ready = [np.zeros(0) for _ in streams]

    def _collect(self, parts: list[np.ndarray]) -> np.ndarray:
        self._ready = [np.concatenate([r, v]) for r, v in zip(self._ready, parts)]
        k = min(v.size for v in self._ready)
        out = np.column_stack([r[:k] for r in self._ready])
        self._ready = [r[k:] for r in self._ready]
        return out

    def push(self, dev: np.ndarray, xyz: np.ndarray) -> np.ndarray:
        return self._collect([s.push(dev[:, i]) for i, s in enumerate(self._streams)])

    def finish(self) -> np.ndarray:
        return self._collect([s.finish() for s in self._streams])


class _RackingCore:
    """x and y through a racking stream (decoupled or coupled), optional z through its own LTI stream."""

    def __init__(self, stream, z_stream: LtiFbsStream | None):
        self.stream = stream
        self._z = _AxesCore([z_stream]) if z_stream is not None else None
        self._xy = np.zeros((0, 2))
        self._zr = np.zeros((0, 1))

    def _collect(self, xy: tuple[np.ndarray, np.ndarray], z: np.ndarray | None) -> np.ndarray:
        self._xy = np.concatenate([self._xy, np.column_stack(xy)])
        if self._z is None:
            out, self._xy = self._xy, np.zeros((0, 2))
            return out
        self._zr = np.concatenate([self._zr, z])
        k = min(self._xy.shape[0], self._zr.shape[0])
        out = np.column_stack([self._xy[:k], self._zr[:k]])
        self._xy, self._zr = self._xy[k:], self._zr[k:]
        return out

    def push(self, dev: np.ndarray, xyz: np.ndarray) -> np.ndarray:
        xy = self.stream.push(dev[:, 0], dev[:, 1], xyz[:, 0])
        return self._collect(xy, self._z.push(dev[:, 2:3], xyz) if self._z else None)

    def finish(self) -> np.ndarray:
        return self._collect(self.stream.finish(), self._z.finish() if self._z else None)


# --- LTI and H-frame -----------------------------------------------------------------------------

def _split_options(options: dict) -> tuple[dict, dict]:
    check_options(options, SETTING_NAMES + _EXTRA_OPTIONS, "FBS")
    return ({k: v for k, v in options.items() if k in SETTING_NAMES},
            {k: v for k, v in options.items() if k in _EXTRA_OPTIONS})


def _settings(profile: Any, plants: list, options: dict) -> WindowSettings:
    return derive_settings(plants, profile.sample_period_s, getattr(profile, "fbs", None), options)


def _wrap(core, axes: tuple[int, ...], settings: WindowSettings, mode: str, profile: Any) -> FbsCompensator:
    # rest the pipeline should pad before and after the motion: one window to settle
    pad_s = 1.2 * settings.window_points * profile.sample_period_s
    return FbsCompensator(core, IdentityMap(axes), settings, mode, pad_s)


def _solver(plant, settings: WindowSettings, rcond: float, name: str) -> LtiWindowSolver:
    try:
        imp = truncate_impulse(plant, settings.impulse_tolerance)
    except ValueError as exc:
        raise CompensationError(f"{name}: {exc}") from None
    solver = LtiWindowSolver(imp, settings, rcond=rcond)
    return solver


def _stable_solvers(plants: dict[str, Any], settings: WindowSettings, rcond: float,
                    update_given: bool) -> tuple[WindowSettings, dict[str, LtiWindowSolver]]:
    """Build the solvers; if the window recursion is unstable, halve a derived n_up or refuse a given one."""
    while True:
        solvers = {k: _solver(p, settings, rcond, k) for k, p in plants.items()}
        worst = max(solvers.items(), key=lambda kv: kv[1].recursion_radius())
        radius = worst[1].recursion_radius()
        if radius < STABLE_RADIUS:
            return settings, solvers
        if update_given or settings.update == 1:
            raise CompensationError(
                f"FBS window recursion for {worst[0]} is unstable (spectral radius {radius:.3g} >= {STABLE_RADIUS}) with "
                f"L = {settings.knot_spacing}, L_C = {settings.window_points}, n_C = {settings.coefficients}, "
                f"n_up = {settings.update}: the window must see the coefficients it commits; lengthen "
                f"window_points or lower update")
        settings = WindowSettings(settings.degree, settings.knot_spacing, settings.window_points,
                                  settings.coefficients, max(1, settings.update // 2), settings.impulse_tolerance)


def _update_given(profile: Any, options: dict) -> bool:
    return options.get("update") is not None or getattr(getattr(profile, "fbs", None), "update", None) is not None


def _lti_plants(profile: Any) -> dict[int, Any]:
    d = profile.dynamics
    if profile.kind == "cartesian":
        return {i: d.axes[a] for i, a in enumerate("xyz") if d.axes.get(a) is not None}
    if profile.kind == "hframe":
        out = {0: d.gxx, 1: d.gyy}
        if getattr(d, "gzz", None) is not None:
            out[2] = d.gzz
        return out
    raise CompensationError(f"FBS per axis does not apply to a {profile.kind} machine")


def build_fbs(profile: Any, options: dict) -> FbsCompensator:
    """Standard windowed FBS on each modelled axis (``--compensation fbs``)."""
    opts, extra = _split_options(dict(options))
    plants = _lti_plants(profile)
    if not plants:
        raise CompensationError(f"profile {profile.name!r} models no axis dynamics: nothing for FBS to compensate")
    settings = _settings(profile, list(plants.values()), opts)
    settings, solvers = _stable_solvers({"xyz"[i]: p for i, p in plants.items()}, settings,
                                        float(extra.get("rcond", 1e-10)), _update_given(profile, opts))
    axes = tuple(sorted(plants))
    core = _AxesCore([LtiFbsStream(solvers["xyz"[i]]) for i in axes])
    return _wrap(core, axes, settings, "fbs", profile)


def _racking_parts(profile: Any, options: dict):
    if profile.kind != "hframe":
        raise CompensationError(f"racking compensation applies to an H-frame machine, not {profile.kind}")
    opts, extra = _split_options(dict(options))
    d = profile.dynamics
    plants = {"x": d.gxx, "y": d.gyy, "racking": d.gxtheta}
    settings = _settings(profile, list(plants.values()), opts)
    rcond = float(extra.get("rcond", 1e-10))
    lever = extra.get("lever", "command")
    if lever not in ("command", "desired"):
        raise CompensationError(f"lever must be 'command' or 'desired', got {lever!r}")
    settings, solvers = _stable_solvers({"x": d.gxx, "y": d.gyy}, settings, rcond, _update_given(profile, opts))
    z_stream = None
    if getattr(d, "gzz", None) is not None:
        z_stream = LtiFbsStream(_solver(d.gzz, settings, rcond, "z"))
    return d, settings, solvers, rcond, lever, z_stream, extra


def _design_lever(extra: dict) -> float | None:
    v = extra.get("design_lever_mm")
    if v is None:
        return None
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise CompensationError(f"design_lever_mm must be a number (mm), got {v!r}") from None
    if not np.isfinite(v):
        raise CompensationError(f"design_lever_mm must be finite, got {v!r}")
    return v


def build_fbs_racking(profile: Any, options: dict) -> FbsCompensator:
    """Decoupled LPV racking FBS, Eq. (2.23) / (C.4) (``--compensation fbs-racking``)."""
    from .hframe.racking import DecoupledRackingStream  # noqa: PLC0415

    d, settings, solvers, rcond, lever, z_stream, extra = _racking_parts(profile, options)
    stream = DecoupledRackingStream(solvers["x"], solvers["y"], (d.gxtheta.b, d.gxtheta.a), d.pivot_x_mm, lever=lever,
                                    design_lever_mm=_design_lever(extra), rcond=rcond)
    axes = (0, 1, 2) if z_stream is not None else (0, 1)
    return _wrap(_RackingCore(stream, z_stream), axes, settings, "fbs-racking", profile)


def build_fbs_racking_coupled(profile: Any, options: dict) -> FbsCompensator:
    """Coupled LPV racking FBS, Eq. (2.22) / (C.3) (``--compensation fbs-racking-coupled``)."""
    from .hframe.racking import CoupledRackingStream  # noqa: PLC0415

    d, settings, solvers, rcond, lever, z_stream, _ = _racking_parts(profile, options)
    try:
        # The racking response reaches the nozzle times the lever arm (tens of mm) and rings
        # long at the racking mode: cut it 10x later than the axes' responses (its 1e-6 tail
        # cost the coupled solve 0.015 um RMS on the high-speed rectangle, more than the
        # decoupled mode's whole gap to it; the decoupled one filters the racking exactly).
        it = truncate_impulse(d.gxtheta, settings.impulse_tolerance * 0.1)
    except ValueError as exc:
        raise CompensationError(f"racking: {exc}") from None
    stream = CoupledRackingStream(solvers["x"].impulse, it, solvers["y"].impulse, settings, d.pivot_x_mm,
                                  rcond=rcond, lever=lever)
    axes = (0, 1, 2) if z_stream is not None else (0, 1)
    return _wrap(_RackingCore(stream, z_stream), axes, settings, "fbs-racking-coupled", profile)


# --- delta ---------------------------------------------------------------------------------------

def build_delta(profile: Any, mode: str, options: dict | None = None) -> FbsCompensator:
    """The delta compensator ``mode`` (a CLI name: ``fbs-baseline`` or ``lpv-*``), see :mod:`.delta.lpv`."""
    from .delta.lpv import DeltaLpvStream  # noqa: PLC0415
    from .delta.settings import EXTRA, SETTINGS, derive_delta_settings, parse_xyz  # noqa: PLC0415
    from .delta.window import DeltaWindowSettings  # noqa: PLC0415

    if getattr(profile, "kind", None) != "delta":
        raise CompensationError(f"the delta LPV FBS applies to a delta machine, not {getattr(profile, 'kind', None)}")
    options = dict(options or {})
    check_options(options, SETTINGS + EXTRA, "delta FBS")
    s = derive_delta_settings(profile, options)
    nsw = int(options.get("switch_coefficients", s["degree"] + 1))
    if nsw < 2:
        # Eq. 4.17: C (position and velocity of the 3 carriages, 6 rows) needs independent rows,
        # so at least 6 unknowns (measured: 1 gives a singular KKT system and a runaway command)
        raise CompensationError(f"switch_coefficients must be >= 2 (the 6 boundary conditions of Eq. 4.10 "
                                f"need at least 6 past coefficients), got {nsw}")
    try:
        settings = DeltaWindowSettings(s["degree"], s["knot_spacing"], s["window_points"], s["coefficients"],
                                       s["update"], s["impulse_tolerance"], switch_coefficients=nsw)
    except ValueError as exc:
        raise CompensationError(f"delta {exc}") from None
    kin = profile.kinematics
    base = parse_xyz(options.get("baseline_at", (0.0, 0.0, float(np.clip(30.0, *kin.z_range_mm)))))
    if not bool(kin.reachable(np.array(base))):
        raise CompensationError(f"baseline_at {base} mm is outside the reachable workspace")
    qr_method = str(options.get("qr_method", "cholesky"))
    if qr_method not in ("cholesky", "householder"):
        raise CompensationError(f"qr_method must be 'cholesky' or 'householder', got {qr_method!r}")
    tail_tol = float(options.get("tail_tol", 1e-9))
    if not 0 < tail_tol < 1e-3:
        raise CompensationError(f"tail_tol must be in (0, 1e-3), got {tail_tol!r}")
    joint_map = DeltaJointMap(kin, profile.sample_period_s)
    stream = DeltaLpvStream(profile.dynamics, settings, mode, baseline_xyz_mm=base, tail_tol=tail_tol,
                            qr_method=qr_method)
    pad_s = 1.5 * (settings.window_points + settings.advance) * float(profile.sample_period_s)
    return FbsCompensator(stream, joint_map, settings, mode, pad_s)


def build_fbs_baseline(profile: Any, options: dict) -> FbsCompensator:
    """LTI FBS with the model frozen at the bed centre (``--compensation fbs-baseline``)."""
    return build_delta(profile, "fbs-baseline", options)


def build_lpv_exact(profile: Any, options: dict) -> FbsCompensator:
    """Controller (a): the direct model at every window row (``lpv-exact``; slow)."""
    return build_delta(profile, "lpv-exact", options)


def build_lpv_param(profile: Any, options: dict) -> FbsCompensator:
    """Controller (b): the parameterised model at every window row (``lpv-param``)."""
    return build_delta(profile, "lpv-param", options)


def build_lpv_single(profile: Any, options: dict) -> FbsCompensator:
    """Controller (c): one (median) configuration per window (``lpv-single``)."""
    return build_delta(profile, "lpv-single", options)


def build_lpv_switch(profile: Any, options: dict) -> FbsCompensator:
    """Controller (d): (c) plus switching compensation, KKT by LU (``lpv-switch``)."""
    return build_delta(profile, "lpv-switch", options)


def build_lpv(profile: Any, options: dict) -> FbsCompensator:
    """Controller (e): (d) with the window solved by QR (``lpv``, the delta default)."""
    return build_delta(profile, "lpv", options)
