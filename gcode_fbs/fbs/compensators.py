"""Streaming FBS compensators built from a profile (the protocol of :mod:`gcode_fbs.compensation`).

Modes:

* ``fbs`` -- standard windowed FBS per axis (Sec. 2.3, App. B): Cartesian x/y
  (and z if modelled); on an H-frame ``Gxx`` and ``Gyy`` only ("FBS without racking
  compensation").
* ``fbs-racking`` -- the decoupled LPV controller of Eq. (2.23) / (C.4).
* ``fbs-racking-coupled`` -- the coupled LPV controller of Eq. (2.22) / (C.3).

Every compensator works on deviations from the first sample (the machine is at
rest there), passes unmodelled axes through, and returns exactly as many
samples as it was given.  At the end the remaining windows are solved with the
final position held; the correction still left on the trailing rest samples
(normally far below a nanometre) is faded out with a raised-cosine over at most
one window so that the command ends exactly at the final rest position.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import CompensationError
from .defaults import SETTING_NAMES, derive_settings
from .filtered import truncate_impulse
from .racking import CoupledRackingStream, DecoupledRackingStream
from .windowed import (STABLE_RADIUS, LtiFbsStream, LtiWindowSolver, WindowSettings, fade_into_final_rest,
                       planned_samples)

_EXTRA_OPTIONS = ("rcond", "lever")


class _AxesCore:
    """Independent LTI streams for some of the columns."""

    def __init__(self, streams: dict[int, LtiFbsStream]):
        self.axes = tuple(sorted(streams))
        self._streams = streams
        self._ready = {a: np.zeros(0) for a in self.axes}

    def _collect(self, parts: dict[int, np.ndarray]) -> np.ndarray:
        for a, v in parts.items():
            self._ready[a] = np.concatenate([self._ready[a], v])
        k = min(v.size for v in self._ready.values())
        out = np.column_stack([self._ready[a][:k] for a in self.axes])
        for a in self.axes:
            self._ready[a] = self._ready[a][k:]
        return out

    def push(self, dev: np.ndarray, absolute: np.ndarray) -> np.ndarray:
        return self._collect({a: self._streams[a].push(dev[:, a]) for a in self.axes})

    def finish(self) -> np.ndarray:
        return self._collect({a: self._streams[a].finish() for a in self.axes})


class _RackingCore:
    """x and y through a racking stream (decoupled or coupled), optional z through its own LTI stream."""

    def __init__(self, stream, z_stream: LtiFbsStream | None):
        self._s = stream
        self._z = _AxesCore({2: z_stream}) if z_stream is not None else None
        self.axes = (0, 1, 2) if z_stream is not None else (0, 1)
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

    def push(self, dev: np.ndarray, absolute: np.ndarray) -> np.ndarray:
        xy = self._s.push(dev[:, 0], dev[:, 1], absolute[:, 0])
        return self._collect(xy, self._z.push(dev, absolute) if self._z else None)

    def finish(self) -> np.ndarray:
        return self._collect(self._s.finish(), self._z.finish() if self._z else None)


class FbsCompensator:
    """A streaming compensator: ``push(xyz_mm) -> (k, 3)``, ``finish() -> (r, 3)``.

    Parameters
    ----------
    core : object
        Computes the command deviations of its ``axes`` (column indices).
    settings : WindowSettings
        For information (and the end fade length).
    mode : str
    sample_period_s : float

    Attributes
    ----------
    pad_s : float
        Rest (s) the pipeline should add before and after the motion so the
        windows settle and the end fade acts on a negligible correction.
    """

    def __init__(self, core, settings: WindowSettings, mode: str, sample_period_s: float = 1e-3):
        self.core = core
        #: rest the pipeline should pad before and after the motion: one window to settle
        self.pad_s = 1.2 * settings.window_points * sample_period_s
        self.settings = settings
        self.mode = mode
        self._axes = list(core.axes)
        self._origin: np.ndarray | None = None
        self._pending = np.zeros((0, 3))  # planned samples not yet returned
        self._n_in = 0
        self._n_out = 0
        self._done = False

    def _merge(self, dev_cmd: np.ndarray) -> np.ndarray:
        k = dev_cmd.shape[0]
        out = self._pending[:k].copy()
        if k:
            out[:, self._axes] = self._origin[self._axes] + dev_cmd
        self._pending = self._pending[k:]
        self._n_out += k
        return out

    def push(self, xyz_mm: np.ndarray) -> np.ndarray:
        """Take the next planned samples (n, 3); return the command samples that are ready (k, 3)."""
        xyz = planned_samples(xyz_mm, self._done)
        if xyz.shape[0] == 0:
            return np.zeros((0, 3))
        if self._origin is None:
            self._origin = xyz[0].copy()
        self._pending = np.concatenate([self._pending, xyz])
        self._n_in += xyz.shape[0]
        return self._merge(self.core.push(xyz - self._origin, xyz))

    def finish(self) -> np.ndarray:
        """Solve the remaining windows (final position held) and return the rest of the command."""
        if self._done or self._origin is None:
            self._done = True
            return np.zeros((0, 3))
        self._done = True
        planned = self._pending.copy()
        out = self._merge(self.core.finish())
        if out.shape[0] != planned.shape[0] or self._n_out != self._n_in:
            raise CompensationError(f"internal error: {self._n_out} command samples for {self._n_in} planned")
        # fade the residual correction out over the trailing rest samples (exact final rest position)
        return fade_into_final_rest(out, planned, planned[-1], self.settings.window_points)


# --- building from a profile -------------------------------------------------------------------

def _split_options(options: dict) -> tuple[dict, dict]:
    unknown = set(options) - set(SETTING_NAMES) - set(_EXTRA_OPTIONS)
    if unknown:
        raise CompensationError(
            f"unknown FBS option(s) {', '.join(sorted(unknown))}; choose from {', '.join(SETTING_NAMES + _EXTRA_OPTIONS)}")
    return ({k: v for k, v in options.items() if k in SETTING_NAMES},
            {k: v for k, v in options.items() if k in _EXTRA_OPTIONS})


def _settings(profile: Any, plants: list, options: dict) -> WindowSettings:
    fbs_given = getattr(profile, "fbs", None)
    return derive_settings(plants, profile.sample_period_s, fbs_given, options)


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
    core = _AxesCore({i: LtiFbsStream(solvers["xyz"[i]]) for i in plants})
    return FbsCompensator(core, settings, "fbs", profile.sample_period_s)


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
    return d, settings, solvers, rcond, lever, z_stream


def build_fbs_racking(profile: Any, options: dict) -> FbsCompensator:
    """Decoupled LPV racking FBS, Eq. (2.23) / (C.4) (``--compensation fbs-racking``)."""
    d, settings, solvers, rcond, lever, z_stream = _racking_parts(profile, options)
    stream = DecoupledRackingStream(solvers["x"], solvers["y"], (d.gxtheta.b, d.gxtheta.a), d.pivot_x_mm, lever=lever,
                                    rcond=rcond)
    return FbsCompensator(_RackingCore(stream, z_stream), settings, "fbs-racking", profile.sample_period_s)


def build_fbs_racking_coupled(profile: Any, options: dict) -> FbsCompensator:
    """Coupled LPV racking FBS, Eq. (2.22) / (C.3) (``--compensation fbs-racking-coupled``)."""
    d, settings, solvers, rcond, lever, z_stream = _racking_parts(profile, options)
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
    return FbsCompensator(_RackingCore(stream, z_stream), settings, "fbs-racking-coupled", profile.sample_period_s)
