"""Builders of the compensation table (:mod:`gcode_fbs.compensation`): profile + options -> compensator.

One builder per CLI name (see the map in :mod:`gcode_fbs.fbs`); each checks its
options (unknown ones are refused, naming the allowed ones), derives the window
settings, builds the core (window streams) and wraps it in the one
:class:`~.compensator.FbsCompensator` with the kind's joint map.

Options: the FBS settings ``degree``, ``knot_spacing``, ``window_points``,
``coefficients``, ``update``, ``impulse_tolerance`` (each may be ``"auto"``: derived).
Cartesian / H-frame: ``rcond``, ``lever`` (``command`` or ``desired``: ``D_xd`` from
the x command or from ``x_d``), ``design_lever_mm`` (``fbs-racking``: the fixed lever
of its x solve, Eq. C.3; 0 solves x by Eq. B.3 alone, the thesis's decoupled controller);
``fbs-racking-robust``: ``robust_rows`` (``uniform``, ``motion`` or ``contour``: :mod:`.hframe.weighted`)
and ``robust_tangent`` (the along-path weight of the weighted rows); ``fbs-robust`` on a Cartesian
machine: ``robust_rows`` ``uniform`` (the per-axis solve) or ``contour`` (:mod:`.contour`).
Delta: see :mod:`.delta.settings` (``switch_coefficients``, ``tail_tol``, ``qr_method``,
``baseline_at``).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np

from ..errors import CompensationError
from .compensator import DeltaJointMap, FbsCompensator, IdentityMap
from .core.cache import memo, solver as cached_solver
from .core.filtered import truncate_impulse
from .core.lti import STABLE_RADIUS, LtiFbsStream, LtiWindowSolver
from .core.settings import SETTING_NAMES, WindowSettings, derive_settings

_EXTRA_OPTIONS = ("rcond", "lever", "design_lever_mm", "effort", "robust", "robust_weight", "robust_tilt", "y_reserve", "effort_axes",
                  "robust_corners", "robust_rows", "robust_tangent", "contour_above_um", "robust_path", "tangent_weight", "path_effort", "path_slow_mm_s")


#: the options of fbs-robust's path solve (:func:`build_fbs_robust`)
_PATH_OPTIONS = ("robust_path", "tangent_weight", "path_effort", "path_slow_mm_s")
#: the options of fbs-racking-robust's weighted rows (:func:`build_fbs_racking`)
_ROW_OPTIONS = ("robust_rows", "robust_tangent", "contour_above_um")


def _refuse(options: dict, names: tuple[str, ...], mode: str) -> None:
    """Refuse the options ``names`` (those of another mode), naming the mode they belong to."""
    given = sorted(set(options) & set(names))
    if given:
        raise CompensationError(f"option(s) {', '.join(given)} apply to {mode} only")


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

    def limiters(self) -> dict:
        """The effort limiters of the streams, by axis (empty without effort bounds)."""
        return {"xyz"[i]: s.effort for i, s in enumerate(self._streams) if getattr(s, "effort", None) is not None}


class _BeltAxesCore(_AxesCore):
    """The H-frame's x and y streams (and z) with belt-motor bounds: the planned y and the x command
    logged for the bounds (:class:`~.core.effort.BeltBound`) before the streams that read them run."""

    def __init__(self, streams: list[LtiFbsStream], y_log, x_log):
        super().__init__(streams)
        self._y_log, self._x_log = y_log, x_log

    def push(self, dev: np.ndarray, xyz: np.ndarray) -> np.ndarray:
        self._y_log.append(dev[:, 1])
        parts = []
        for i, s in enumerate(self._streams):
            parts.append(s.push(dev[:, i]))
            if i == 0:
                self._x_log.append(parts[0])
        return self._collect(parts)

    def finish(self) -> np.ndarray:
        parts = []
        for i, s in enumerate(self._streams):
            parts.append(s.finish())
            if i == 0:
                self._x_log.append(parts[0])
        return self._collect(parts)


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

    def limiters(self) -> dict:
        """The effort limiters of x, y (and z), by axis (empty without effort bounds)."""
        out = {k: getattr(getattr(self.stream, a, None), "effort", None) for k, a in (("x", "_xs"), ("y", "_ys"))}
        if self._z is not None:
            out["z"] = self._z._streams[0].effort
        return {k: v for k, v in out.items() if v is not None}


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
    return cached_solver(LtiWindowSolver, imp, settings, rcond=rcond)  # a rebuild (G28) reuses it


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


def _flag(extra: dict, key: str, default: bool) -> bool:
    v = extra.get(key, default)
    if isinstance(v, bool):
        return v
    text = str(v).strip().lower()
    if text in ("1", "on", "true", "yes"):
        return True
    if text in ("0", "off", "false", "no"):
        return False
    raise CompensationError(f"{key} must be on or off, got {v!r}")


def _positive(extra: dict, key: str, default: float) -> float:
    try:
        v = float(extra.get(key, default))
    except (TypeError, ValueError):
        raise CompensationError(f"{key} must be a number, got {extra.get(key)!r}") from None
    if not (np.isfinite(v) and v >= 0):
        raise CompensationError(f"{key} must be a finite number >= 0, got {v!r}")
    return v


#: whether the nominal solves (``fbs``, ``fbs-racking``) bound the effort unless told (``effort=on|off``).
#: The robust modes (and so ``auto``) always do by default.  Off: the nominal names stay the thesis's
#: controllers (their figures, and the references other modes are measured against); on the
#: high-speed rectangle the nominal racking solve needs y at ~15x its planned acceleration, and
#: bounded it keeps little of its racking cancellation (270 um max contour error vs 0.74 unbounded).
NOMINAL_EFFORT = False

#: weight of each band-corner model against the nominal one's 1 in the robust solve
ROBUST_WEIGHT = 0.5
#: the band corners' weight tilt toward the lower frequency edge (:func:`~.core.robust.corner_weights`),
#: by machine kind (option ``robust_tilt``; 0 for a kind not listed, and in fbs-payload).  Measured (max
#: contour error um, nominal / worst over f x0.9..1.1 per mode and together, damping x0.5, x2):
#: hframe_ender5 high-speed rectangle 20.5 / 51.8 at 0, 21.7 / 50.0 at 4, 22.1 / 49.2 at 6 (the lower
#: edge, x -10 %, was the worst; damping x2 is now).  cartesian_generic (+-20 %), first layers of the
#: PrusaSlicer cube, nominal / worst over f x0.8..1.2: 8.9 / 40.6 at 0 (MZV 23.0 / 31.8), 15.9 / 25.8
#: at 3 -- below MZV everywhere, but the nominal fit doubles and on the thesis rectangle at f x1.2 the
#: tilted fit loses to the nominal fbs: left at 0 there.
ROBUST_TILT: dict[str, float] = {"hframe": 6.0}
#: the H-frame's robust model set (option ``robust_corners``): ``modes``, each mode's band points alone
#: (:func:`~.core.robust.band_corners`), or ``joint``, the four corners with every mode off at once
#: (:func:`~.core.robust.joint_corners`).  Measured (``simulate --mismatch`` on the high-speed rectangle, max
#: contour error um, effort bound on; nominal / worst over f x0.9..1.1 (all modes and each alone) x damping
#: x0.5, 1, 2): modes 22.1 / 73.1 (all f x0.9 damping x2), joint 32.2 / 50.7 (all f x0.9 damping x0.5).  Issue
#: 16 asks for <= 10 / <= 50: neither meets both, so the default stays the set with the lower nominal error.
HFRAME_ROBUST_CORNERS = "modes"
#: the H-frame's robust row weights (option ``robust_rows``): ``uniform`` (every row 1), ``motion`` or ``contour``
#: (:mod:`.hframe.weighted`: along-path error weighted ``robust_tangent``, solved window by window), or ``adaptive``:
#: the contour rows in the windows near a sample where the plan, run uncompensated on the nominal plant, is off by
#: more than ``contour_above_um`` (a window's length either side), the uniform rows' batched solve elsewhere.
#: Measured on the high-speed rectangle sample (max contour error um, nominal / worst over f x0.9..1.1 all modes
#: and each alone x damping x0.5..2, effort bound on): uniform 21.8 / 73.6, motion 17.3 / 62.6 (w_t 0.01), contour
#: 10.0 / 47.0 (w_t 0.002; the thesis rectangle 9.1 / 39.6), adaptive 9.99 / 47.0.  contour solves every window on
#: its own: streaming the high-speed rectangle x30, 1.66 -> 7.9 s CPU (4.8x), a cut PrusaSlicer cube's whole process
#: 6.8 -> 48 s CPU.  adaptive leaves a print whose plan stays under the threshold to the uniform rows, bit for bit
#: (the cube's corners reach 157 um; the high-speed rectangle's 320, the thesis print rectangle's 277).
HFRAME_ROBUST_ROWS = "adaptive"
#: ``robust_rows=adaptive``'s threshold (um; option ``contour_above_um``): on the high-speed rectangle 100-160 keep
#: 9.99 um nominal, 180 and 200 leave corners to the uniform rows (15.8 um), 300 16.6 um
CONTOUR_ABOVE_UM = 160.0
#: share of the margin (limit - planned) of a belt the H-frame's x solve leaves to y's correction
Y_RESERVE = 0.5


def _robust_impulses(plant, bands, settings: WindowSettings, weight: float, name: str, tilt: float = 0.0):
    """Truncated impulses and weights of the robust model set of one axis (nominal first); ``tilt``:
    :func:`~.core.robust.corner_weights` (0: every corner at ``weight``, as ``fbs-payload`` uses it)."""
    from .core.robust import robust_set  # noqa: PLC0415

    try:
        models, rel = robust_set(plant, bands, tilt=tilt)
        imps = [truncate_impulse(m, settings.impulse_tolerance) for m in models]
    except ValueError as exc:
        raise CompensationError(f"{name}: {exc}") from None
    return imps, [1.0] + [weight * r for r in rel[1:]]


def _robust_solver(solver: LtiWindowSolver, plant, bands, weight: float, rcond: float, name: str,
                   tilt: float = 0.0) -> LtiWindowSolver:
    """The multi-model solver of ``plant``'s uncertainty set, with the nominal ``solver``'s geometry."""
    imps, w = memo(_robust_impulses, plant, bands, solver.settings, weight, name, tilt)
    if len(imps) == 1:
        return solver
    return cached_solver(LtiWindowSolver, imps, solver.settings, rcond=rcond, weights=w)


def _limiter(solver: LtiWindowSolver, bound, dt_s: float):
    from .core.effort import LADDER, EffortLimiter  # noqa: PLC0415

    rungs = [functools.partial(cached_solver, LtiWindowSolver, solver.impulses, solver.settings, row0=solver.row0,
                               weights=solver.weights, effort_weight=lam) for lam in LADDER[1:]]
    return EffortLimiter([solver] + rungs, bound, dt_s)


def _bounds(profile: Any):
    """The actuator limits (``profile.actuators``, or the defaults from ``[limits]``)."""
    act = getattr(profile, "actuators", None)
    if act is None:
        from ..profiles.actuators import parse_actuators  # noqa: PLC0415

        act = parse_actuators({}, profile.kind, profile.limits)
    return act


def _belt_bounds(profile: Any, reserve_share: float, axes: bool = False):
    """x and y :class:`~.core.effort.BeltBound` of an H-frame and their logs (planned y, x command)."""
    from ..profiles.actuators import ACCEL_FACTOR, VELOCITY_FACTOR  # noqa: PLC0415
    from .core.effort import BeltBound, SampleLog  # noqa: PLC0415

    act = _bounds(profile)
    (aa, va), (ab, vb) = act.of("a"), act.of("b")
    pa = min(act.planned_accel_mm_s2[:2])
    pv = min(act.planned_velocity_mm_s[:2])
    reserve = (reserve_share * max(0.0, min(aa, ab) - pa), reserve_share * max(0.0, min(va, vb) - pv))
    y_log, x_log = SampleLog(), SampleLog()
    dt = profile.sample_period_s
    if axes:
        # per Cartesian axis: x and y each within the belts' limits (a belt may then see up to twice them)
        from .core.effort import AxisBound  # noqa: PLC0415

        return AxisBound(min(aa, ab), min(va, vb)), AxisBound(min(aa, ab), min(va, vb)), y_log, x_log
    # each axis also within ACCEL_FACTOR / VELOCITY_FACTOR of the path limits (an axis-aligned move's belt)
    lim = profile.limits
    cap = (ACCEL_FACTOR * float(lim.accel_mm_s2), VELOCITY_FACTOR * float(lim.velocity_mm_s))
    xb = BeltBound((aa, ab), (va, vb), y_log, dt, reserve, cap)
    yb = BeltBound((aa, ab), (va, vb), x_log, dt, axis_cap=cap)
    return xb, yb, y_log, x_log


def _axis_solves(profile: Any, options: dict, robust: bool, tilted: bool):
    """The per-axis window solvers of a Cartesian profile and the flags they were built with:
    ``(extra options, plants by column, settings, rcond, solvers by axis, effort, robust, weight)``.
    ``robust`` is the default of both flags; ``tilted``: the robust corners weighted by the
    ``robust_tilt`` option (else every corner at ``robust_weight``, as ``fbs-payload`` uses them)."""
    opts, extra = _split_options(dict(options))
    plants = _lti_plants(profile)
    if not plants:
        raise CompensationError(f"profile {profile.name!r} models no axis dynamics: nothing for FBS to compensate")
    settings = _settings(profile, list(plants.values()), opts)
    rcond = float(extra.get("rcond", 1e-10))
    settings, solvers = _stable_solvers({"xyz"[i]: p for i, p in plants.items()}, settings,
                                        rcond, _update_given(profile, opts))
    effort = _flag(extra, "effort", robust or NOMINAL_EFFORT)
    robust = _flag(extra, "robust", robust)
    weight = _positive(extra, "robust_weight", ROBUST_WEIGHT)
    tilt = _positive(extra, "robust_tilt", ROBUST_TILT.get(profile.kind, 0.0)) if tilted else 0.0
    unc = getattr(profile, "uncertainty", {}) or {}
    if robust:
        solvers = {k: _robust_solver(sol, plants["xyz".index(k)], unc.get(k, ()), weight, rcond, k, tilt)
                   for k, sol in solvers.items()}
    return extra, plants, settings, rcond, solvers, effort, robust, weight


def build_fbs(profile: Any, options: dict, mode: str = "fbs", robust: bool = False) -> FbsCompensator:
    """Standard windowed FBS on each modelled axis (``--compensation fbs``; ``fbs-robust``: the
    multi-model solve over the profile's uncertainty set).  Options ``effort`` (on: the actuator
    bounds by construction, :mod:`.core.effort`), ``robust`` and ``robust_weight``."""
    _refuse(options, _PATH_OPTIONS, "fbs-robust")  # build_fbs_robust takes them (and calls this without them)
    _refuse(options, _ROW_OPTIONS, "fbs-racking-robust" if profile.kind == "hframe" else "fbs-robust")
    extra, plants, settings, rcond, solvers, effort, robust, weight = _axis_solves(profile, options, robust, True)
    axes = tuple(sorted(plants))
    if not effort:
        core = _AxesCore([LtiFbsStream(solvers["xyz"[i]]) for i in axes])
        return _wrap(core, axes, settings, mode, profile)
    from .core.effort import AxisBound  # noqa: PLC0415

    act = _bounds(profile)
    dt = profile.sample_period_s
    if profile.kind == "hframe":
        xb, yb, y_log, x_log = _belt_bounds(profile, _positive(extra, "y_reserve", Y_RESERVE), _flag(extra, "effort_axes", False))
        bound = {0: xb, 1: yb, 2: AxisBound(*act.of("z"))}
        streams = [LtiFbsStream(solvers["xyz"[i]], effort=_limiter(solvers["xyz"[i]], bound[i], dt)) for i in axes]
        return _wrap(_BeltAxesCore(streams, y_log, x_log), axes, settings, mode, profile)
    streams = [LtiFbsStream(solvers["xyz"[i]], effort=_limiter(solvers["xyz"[i]], AxisBound(*act.of("xyz"[i])), dt))
               for i in axes]
    return _wrap(_AxesCore(streams), axes, settings, mode, profile)


#: whether ``fbs-robust`` on a Cartesian machine solves x and y jointly with path-coordinate error rows
#: (:mod:`.core.path`; option ``robust_path``), and its model weight (squared-error weight of each band
#: corner, option ``robust_weight``: the per-axis solve's row weight is its square root).  Off: measured on
#: the cut PrusaSlicer cube (max printing contour error, nominal / worst of f x0.8..1.2 x damping x0.5..2,
#: as a share of MZV's) it is 0.54 / 0.63 (the per-axis solve 0.42 / 1.30): within MZV everywhere, but
#: issue 16 also asks for 1/3 of MZV at the nominal model, and it costs ~100x the compensation CPU time.
#: The corner weight, measured the same way (max um, MZV 23.0 at the model): 0.5 12.7 nominal, worst 0.63 of
#: MZV's (f x0.8 damping x0.5 25.5); 0.2 10.2, worst 0.72 (f x0.9 damping x0.5 14.0, f x0.8 x0.5 26.3; all 15
#: points within MZV); 0.1 9.1 nominal, f x0.8 x0.5 31.3; the per-axis solve at 0.1 6.0 nominal but f x0.8
#: x0.5 69.2: 0.2 (none reaches 1/3 of MZV at the model with the bound held: the effort rows cost it)
ROBUST_PATH = False
PATH_ROBUST_WEIGHT = 0.2
#: ``lambda`` of the path solve's effort rows (:class:`~.core.path.PathWindowSolver`; option ``path_effort``):
#: below ~1 its command leaves the bound often and the ladder cannot recover (see :mod:`.core.path`)
PATH_EFFORT = 1.0
#: planned speed (mm/s) below which the path solve's along-path weight rises to 1 (option ``path_slow_mm_s``,
#: :func:`~.core.path.path_weights`'s ``slow_mm``; 0: none).  The H-frame contour rows' ramp
#: (:mod:`.hframe.weighted`), measured on the cut cube (max um, nominal / f x0.8 damping x0.5; MZV 23.0 / 42.6):
#: none 12.7 / 25.5, 30 mm/s with tangent_weight 0.002 11.0 / 49.3, with 0.02 11.0 / 49.4, 30 mm/s, 0.002 and
#: no effort rows 43.0 / 50.2 (one window over the bound): the slow stretches weighed per axis lose the
#: robustness the path rows give, so none by default
PATH_SLOW_MM_S = 0.0


def _path_solver(solvers: dict, settings: WindowSettings, weight: float, tangent_weight: float, effort_weight: float = 0.0,
                 slow_mm: float = 0.0):
    """The joint x/y solver (:class:`~.core.path.PathWindowSolver`) over the x and y solvers' model sets,
    or None if the two sets do not pair (another number of models)."""
    from .core.bspline import uniform_kernel  # noqa: PLC0415
    from .core.filtered import filtered_kernel  # noqa: PLC0415
    from .core.lti import past_count, window_matrices  # noqa: PLC0415
    from .core.path import PathWindowSolver  # noqa: PLC0415

    sx, sy = solvers["x"], solvers["y"]
    if len(sx.impulses) != len(sy.impulses) or len(sx.impulses) == 1:  # unpaired, or no uncertainty: the nominal solve
        return None
    row0 = min(sx.row0, sy.row0)
    kernel = uniform_kernel(settings.degree, settings.knot_spacing)
    mats = []
    for sol in (sx, sy):
        fk = [filtered_kernel(kernel, i) for i in sol.impulses]
        n_past = max(past_count(f.size, row0, settings.knot_spacing) for f in fk)
        mats.append([window_matrices(f, settings, row0, n_past) for f in fk])
    rel = np.asarray(sx.weights, float) / np.where(sx.weights[0] > 0, sx.weights[0], 1.0)
    w = np.where(np.arange(rel.size) == 0, 1.0, weight * (rel > 0))  # every corner at `weight`
    return PathWindowSolver(mats[0], mats[1], w, settings, row0, tangent_weight, effort_weight, slow_mm)


#: ``fbs-robust --option robust_rows=contour`` on a Cartesian machine (:mod:`.contour`): its band corners' weight,
#: their tilt toward the lower frequency edge, the along-path weight and the knot spacing, unless given (options
#: ``robust_weight``, ``robust_tilt``, ``robust_tangent``, ``knot_spacing``).  Measured on cartesian_generic's
#: empty-bed plant, max printing contour error um, nominal and against MZV over f x0.8..1.2 by damping x0.5 / 1 / 2
#: (15 points): the cut PrusaSlicer cube 6.4 (MZV 23.0) and within MZV at all 15 (nearest: f x0.9 damping x0.5
#: 18.8 vs 19.3, f x1.2 damping x0.5 29.5 vs 30.2); the cut Cura prism 4.1 (MZV 18.2), all 15 within (13.0 vs
#: 13.7 at f x0.8 damping x0.5); the cut Slic3r cylinder 12.5 (MZV 67.3), over MZV at f x0.8 damping x0.5 (65.3 vs
#: 51.4: after a 0.5 mm travel between two printed moves; the default auto there 64.4).  Knot spacing 4 with
#: weight 0.2, tilt 4: 9.5 nominal on the cube; weight 0.15, tilt 4, spacing 2: 7.2, but 31.6 at f x1.2 damping
#: x0.5.  About 10x real time (a weighted least squares per window at twice the knots): an option, not auto.
CONTOUR_ROBUST_WEIGHT = 0.15
CONTOUR_ROBUST_TILT = 3.0
CONTOUR_TANGENT = 0.02
CONTOUR_KNOT_SPACING = 2


def _build_cartesian_contour(profile: Any, options: dict) -> FbsCompensator:
    """``fbs-robust`` with ``robust_rows=contour`` (or ``uniform``: the per-axis solve) on a Cartesian machine."""
    from .contour import ContourXYStream  # noqa: PLC0415

    rows = str(options.get("robust_rows"))
    rest = {k: v for k, v in options.items() if k not in _ROW_OPTIONS}
    if rows == "uniform":
        return build_fbs(profile, rest, "fbs-robust", robust=True)
    if rows != "contour":
        raise CompensationError(f"robust_rows on a Cartesian machine must be 'uniform' or 'contour', got {rows!r}")
    _refuse(options, _PATH_OPTIONS + ("contour_above_um",), "fbs-robust robust_rows=contour")
    tangent = _positive(options, "robust_tangent", CONTOUR_TANGENT)
    if not 0.0 < tangent <= 1.0:
        raise CompensationError(f"robust_tangent must be within 0..1, got {tangent!r}")
    base = {"robust_weight": CONTOUR_ROBUST_WEIGHT, "robust_tilt": CONTOUR_ROBUST_TILT,
            "knot_spacing": CONTOUR_KNOT_SPACING, **{k: v for k, v in rest.items() if k != "robust_tangent"}}
    _, plants, settings, _, solvers, effort, _, _ = _axis_solves(profile, base, True, True)
    if 0 not in plants or 1 not in plants:
        raise CompensationError(f"profile {profile.name!r}: robust_rows=contour needs x and y modelled")
    from .core.effort import AxisBound  # noqa: PLC0415

    dt = profile.sample_period_s
    act = _bounds(profile)
    bound = {a: AxisBound(*act.of(a)) for a in "xyz"} if effort else None
    z = None
    if 2 in plants:
        z = LtiFbsStream(solvers["z"], effort=_limiter(solvers["z"], bound["z"], dt) if effort else None)
    gxx = plants[0]
    stream = ContourXYStream(solvers["x"], solvers["y"], (gxx.b, gxx.a), bound and (bound["x"], bound["y"]), dt, tangent)
    return _wrap(_RackingCore(stream, z), tuple(sorted(plants)), settings, "fbs-robust", profile)


def build_fbs_robust(profile: Any, options: dict) -> FbsCompensator:
    """``fbs-robust``: :func:`build_fbs` over the profile's uncertainty set (multi-model LS).

    ``robust_path=on`` (default off, :data:`ROBUST_PATH`; a Cartesian machine with x and y modelled and an
    uncertainty band): x and y solved jointly, their error rows in path coordinates (:mod:`.core.path`;
    ``tangent_weight``: the along-path error's weight, ``path_effort``: its effort rows' ``lambda``,
    ``robust_weight``: each band corner's squared-error weight, default :data:`PATH_ROBUST_WEIGHT`); with
    ``effort`` on (the default) a window over the actuator bound is solved again along the effort ladder."""
    opts, extra = _split_options(dict(options))
    if profile.kind == "cartesian" and "robust_rows" in extra:
        return _build_cartesian_contour(profile, options)
    if profile.kind != "cartesian" or not _flag(extra, "robust_path", ROBUST_PATH) or not _flag(extra, "robust", True):
        return build_fbs(profile, {k: v for k, v in options.items() if k not in _PATH_OPTIONS},
                         "fbs-robust", robust=True)
    from .core.path import TANGENT_WEIGHT, PathCore, PathFbsStream  # noqa: PLC0415

    base = {k: v for k, v in options.items() if k not in (*_PATH_OPTIONS, "robust_weight")}
    _, plants, settings, _, solvers, effort, _, _ = _axis_solves(profile, base, True, True)
    per_axis = {k: v for k, v in options.items() if k not in _PATH_OPTIONS}
    if 0 not in plants or 1 not in plants:
        return build_fbs(profile, per_axis, "fbs-robust", robust=True)
    weight = _positive(extra, "robust_weight", PATH_ROBUST_WEIGHT)
    tw = _positive(extra, "tangent_weight", TANGENT_WEIGHT)
    slow = _positive(extra, "path_slow_mm_s", PATH_SLOW_MM_S) * profile.sample_period_s  # mm per sample
    sol = memo(_path_solver, solvers, settings, weight, tw, _positive(extra, "path_effort", PATH_EFFORT), slow)
    if sol is None:  # no uncertainty (or unpaired model sets): the per-axis solve, at zero width the nominal one
        return build_fbs(profile, per_axis, "fbs-robust", robust=True)
    from .core.effort import AxisBound, EffortLimiter  # noqa: PLC0415

    act = _bounds(profile)
    dt = profile.sample_period_s
    lims = tuple(EffortLimiter([None], AxisBound(*act.of(a)), dt) for a in "xy") if effort else None
    z = None
    if 2 in plants:
        z = LtiFbsStream(solvers["z"], effort=_limiter(solvers["z"], AxisBound(*act.of("z")), dt) if effort else None)
    core = PathCore(PathFbsStream(sol, lims, dt_s=dt), z)
    return _wrap(core, tuple(sorted(plants)), settings, "fbs-robust", profile)


# --- the per-axis solve as a public interface (fbs-payload schedules one axis on it) --------------

AxesCore = _AxesCore  #: independent LTI streams, one per column (the core of ``fbs``)


@dataclasses.dataclass(frozen=True)
class LtiAxes:
    """What :func:`build_fbs` derives for a Cartesian profile's axes, for a builder that swaps one
    axis's stream (``fbs-payload``): the window settings, the plants by column, the solvers by axis
    (robust already applied) and how a model's solve and effort bound are made."""

    profile: Any
    settings: WindowSettings
    plants: dict  #: column -> plant
    solvers: dict  #: axis name -> LtiWindowSolver
    robust: bool
    effort: bool
    weight: float
    rcond: float

    def models(self, plant, axis: str) -> tuple[list, list[float]]:
        """Truncated impulses and row weights of ``plant``'s solve on ``axis``: the plant alone, or
        (robust) the plant and the corners of ``axis``'s declared band, nominal first."""
        unc = getattr(self.profile, "uncertainty", {}) or {}
        if self.robust:
            return _robust_impulses(plant, unc.get(axis, ()), self.settings, self.weight, axis)
        try:
            return [truncate_impulse(plant, self.settings.impulse_tolerance)], [1.0]
        except ValueError as exc:
            raise CompensationError(f"{axis}: {exc}") from None

    def limiter(self, solver: LtiWindowSolver, axis: str):
        """The effort ladder of ``solver`` within ``axis``'s actuator limits, or None with effort off."""
        if not self.effort:
            return None
        from .core.effort import AxisBound  # noqa: PLC0415

        return _limiter(solver, AxisBound(*_bounds(self.profile).of(axis)), self.profile.sample_period_s)

    def stream(self, axis: str) -> LtiFbsStream:
        """``axis``'s stream as :func:`build_fbs` builds it."""
        sol = self.solvers[axis]
        return LtiFbsStream(sol, effort=self.limiter(sol, axis))


def lti_axes(profile: Any, options: dict, robust: bool = False) -> LtiAxes:
    """The per-axis LTI solve of a Cartesian profile as :func:`build_fbs` derives it (its options: the FBS
    settings, ``rcond``, ``robust``, ``robust_weight``, ``effort``; ``robust`` the default of both flags)."""
    _, plants, settings, rcond, solvers, effort, robust, weight = _axis_solves(profile, options, robust, False)
    return LtiAxes(profile, settings, plants, solvers, robust, effort, weight, rcond)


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


def build_fbs_racking(profile: Any, options: dict, mode: str = "fbs-racking", robust: bool = False) -> FbsCompensator:
    """Decoupled LPV racking FBS, Eq. (2.23) / (C.4) (``--compensation fbs-racking``; ``fbs-racking-robust``:
    x and y solved over the profile's uncertainty set).  Options as :func:`build_fbs`'s."""
    from .hframe.racking import DecoupledRackingStream  # noqa: PLC0415

    _refuse(options, _PATH_OPTIONS, "fbs-robust")
    if not robust:
        _refuse(options, _ROW_OPTIONS, "fbs-racking-robust")
    d, settings, solvers, rcond, lever, z_stream, extra = _racking_parts(profile, options)
    effort = _flag(extra, "effort", robust or NOMINAL_EFFORT)
    robust = _flag(extra, "robust", robust)
    weight = _positive(extra, "robust_weight", ROBUST_WEIGHT)
    tilt = _positive(extra, "robust_tilt", ROBUST_TILT.get(profile.kind, 0.0))
    unc = getattr(profile, "uncertainty", {}) or {}
    x_models = theta_models = tangent = above_mm = None
    rows = "uniform"
    if robust:
        rows = str(extra.get("robust_rows", HFRAME_ROBUST_ROWS))
        if rows not in ("uniform", "motion", "contour", "adaptive"):
            raise CompensationError(f"robust_rows must be 'uniform', 'motion', 'contour' or 'adaptive', got {rows!r}")
        if rows == "adaptive":
            above_mm = _positive(extra, "contour_above_um", CONTOUR_ABOVE_UM) * 1e-3
        if rows != "uniform":
            from .hframe.weighted import TANGENT_WEIGHT  # noqa: PLC0415

            tangent = _positive(extra, "robust_tangent", TANGENT_WEIGHT)
            if tangent > 1.0:
                raise CompensationError(f"robust_tangent must be within 0..1, got {tangent!r}")
        corners = str(extra.get("robust_corners", HFRAME_ROBUST_CORNERS))
        if corners not in ("modes", "joint"):
            raise CompensationError(f"robust_corners must be 'modes' or 'joint', got {corners!r}")
        x_models, theta_models = memo(_racking_models, d, unc, settings, weight, tilt, corners)
        if len(x_models[0]) == 1:  # no uncertainty: the nominal solve (the weighted rows serve the model set)
            tangent = None
        solvers = {"x": _robust_solver(solvers["x"], d.gxx, unc.get("x", ()), weight, rcond, "x", tilt),
                   "y": _robust_solver(solvers["y"], d.gyy, unc.get("y", ()), weight, rcond, "y", tilt)}
    eff = None
    act = _bounds(profile)
    dt = profile.sample_period_s
    if effort:
        from .core.effort import LADDER, AxisBound  # noqa: PLC0415

        xb, yb, y_log, x_log = _belt_bounds(profile, _positive(extra, "y_reserve", Y_RESERVE), _flag(extra, "effort_axes", False))
        if tangent is not None and rows != "adaptive":  # x within its belt bound wherever y's widened bound may take y's plan
            # (adaptive: in the windows of its contour rows, AdaptiveXStream)
            from .core.effort import PLAN_WINDOW  # noqa: PLC0415
            from .hframe.weighted import HeldBeltBound  # noqa: PLC0415

            xb = HeldBeltBound(xb, PLAN_WINDOW)
        eff = (LADDER, xb, yb, y_log, x_log, dt)
        if z_stream is not None:
            z_stream = LtiFbsStream(z_stream.solver, effort=_limiter(z_stream.solver, AxisBound(*act.of("z")), dt))
    stream = DecoupledRackingStream(solvers["x"], solvers["y"], (d.gxtheta.b, d.gxtheta.a), d.pivot_x_mm, lever=lever,
                                    design_lever_mm=_design_lever(extra), rcond=rcond, x_models=x_models, effort=eff,
                                    theta_models=theta_models, tangent_weight=tangent,
                                    contour_x_ba=(d.gxx.b, d.gxx.a) if tangent is not None and rows in ("contour", "adaptive") else None,
                                    contour_above_mm=above_mm if tangent is not None else None,
                                    contour_y_ba=(d.gyy.b, d.gyy.a))
    axes = (0, 1, 2) if z_stream is not None else (0, 1)
    return _wrap(_RackingCore(stream, z_stream), axes, settings, mode, profile)


def build_fbs_racking_robust(profile: Any, options: dict) -> FbsCompensator:
    """``fbs-racking-robust``: :func:`build_fbs_racking` over the uncertainty set (the H-frame default)."""
    return build_fbs_racking(profile, options, "fbs-racking-robust", robust=True)


def _hframe_bands(d: Any, unc: dict) -> tuple[list, list, list]:
    """The declared bands of the x modes, the y modes and the racking mode (the default band where none is)."""
    from .core.robust import DEFAULT_BAND, mode_count  # noqa: PLC0415

    out = []
    for key, plant in (("x", d.gxx), ("y", d.gyy)):
        n = mode_count(plant)
        bands = list(unc.get(key, ())) or [DEFAULT_BAND]
        out.append((bands + [bands[-1]] * n)[:n])
    has_racking = d.racking_mode is not None or mode_count(d.gxtheta)
    out.append((list(unc.get("racking", ())) or [DEFAULT_BAND])[:1] if has_racking else [])
    return tuple(out)


def _joint_variants(d: Any, unc: dict, tilt: float) -> tuple[list, list[float]]:
    """The H-frame at the four corners with every mode off at once (:func:`~.core.robust.joint_corners`) and each
    one's relative weight, its x mode's frequency factor to the minus ``tilt``."""
    from .core.robust import joint_corners, scale_hframe  # noqa: PLC0415

    bx, by, br = _hframe_bands(d, unc)
    variants, rel = [], []
    for c in joint_corners(bx + by + br):
        fx, fy, fr = c[:len(bx)], c[len(bx):len(bx) + len(by)], c[len(bx) + len(by):]
        variants.append(scale_hframe(d, x=fx, y=fy, racking=fr[0] if fr else (1.0, 1.0)))
        rel.append(float(fx[0][0] if fx else c[0][0]) ** -float(tilt))
    return variants, rel


def _racking_models(d: Any, unc: dict, settings: WindowSettings, weight: float, tilt: float = 0.0,
                    which: str = "modes"):
    """(x, theta, y) impulses and weights of the fixed-lever x solve's model set -- the nominal plant and the
    band points of each of the x, y and racking modes alone (``which="modes"``) or the four corners with
    every mode off at once (``"joint"``; :func:`~.core.robust.scale_hframe`) -- and the racking models
    (``Gxθ`` (b, a), weight) whose weighted mean angle the y solve cancels."""
    from .core.robust import DEFAULT_BAND, band_corners, corner_weights, mode_count, scale_hframe  # noqa: PLC0415

    variants = [d]
    rel = [1.0]
    if which == "joint":
        more, w = _joint_variants(d, unc, tilt)
        return _racking_impulses(d, variants + more, rel + w, settings, weight)
    for key in ("x", "y"):
        plant = d.gxx if key == "x" else d.gyy
        n = mode_count(plant)
        if n == 0:
            continue
        bands = list(unc.get(key, ())) or [DEFAULT_BAND]
        bands = (bands + [bands[-1]] * n)[:n]
        corners = band_corners(bands)
        variants += [scale_hframe(d, **{key: f}) for f in corners]
        rel += corner_weights(corners, tilt)
    if d.racking_mode is not None or mode_count(d.gxtheta):
        bands = list(unc.get("racking", ())) or [DEFAULT_BAND]
        corners = band_corners(bands[:1])
        variants += [scale_hframe(d, racking=f[0]) for f in corners]
        rel += corner_weights(corners, tilt)
    return _racking_impulses(d, variants, rel, settings, weight)


def _racking_impulses(d: Any, variants: list, rel: list[float], settings: WindowSettings, weight: float):
    """:func:`_racking_models`'s result for the H-frame ``variants`` (the nominal ``d`` first), relative weights ``rel``."""
    tol = settings.impulse_tolerance
    try:
        xs = [truncate_impulse(v.gxx, tol) for v in variants]
        ts = [truncate_impulse(v.gxtheta, tol) for v in variants]
        ys = [truncate_impulse(v.gyy, tol) for v in variants]
    except ValueError as exc:
        raise CompensationError(f"racking: {exc}") from None
    weights = [1.0] + [weight * r for r in rel[1:]]
    # the racking y predicts: every distinct Gxθ of the set (x's and the racking mode's points)
    thetas = [((v.gxtheta.b, v.gxtheta.a), w) for v, w in zip(variants, weights) if v.gxtheta is not d.gxtheta or v is d]
    return (xs, ts, ys, weights), thetas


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

#: ``lpv-robust``'s default model grid (mm): the window solves of a grid point are reused (measured on
#: the thesis's square at (-80, 0): 2 mm leaves the contour error unchanged to 0.01 um RMS)
ROBUST_GRID_MM = 2.0
#: ``lpv-robust``'s default model set: ``edges`` (the mechanical frequency x(1 -+ tol)) or ``band``
#: (:func:`.core.robust.band_corners`: the band's middle and the damping corners too)
ROBUST_CORNERS = "edges"
#: the delta's corner weight (the nominal's is 1; measured on delta_square_A at x0.9, the band's worst
#: side: max contour error 30.2 um nominal, 27.2 with 0.5, 24.6 with 1)
DELTA_ROBUST_WEIGHT = 1.0
#: the delta's corner tilt (:func:`.core.robust.corner_weights`: ``f ** -tilt``; the lower edge is the harder one:
#: delta_square_A, damping x2, max contour error at x0.9 / x1 / x1.1: 29.6 / 10.4 / 9.1 um with 0, 19.2 / 8.8 / 13.5 with 6)
DELTA_ROBUST_TILT = 6.0


def _delta_robust_set(profile: Any, options: dict) -> list:
    """The delta's robust model set: the mechanical part at each corner of its uncertainty band
    (:func:`.core.robust.band_corners`; scaled as ``simulate --mismatch`` scales it), each weighted."""
    from ..dynamics.mismatch import scale_dynamics  # noqa: PLC0415
    from .core.robust import DEFAULT_BAND, band_corners, corner_weights  # noqa: PLC0415

    bands = tuple(getattr(profile, "uncertainty", {}).get("delta", ())) or (DEFAULT_BAND,)
    weight = _positive(options, "robust_weight", DELTA_ROBUST_WEIGHT)
    which = str(options.get("robust_corners", ROBUST_CORNERS))
    if which not in ("edges", "band"):
        raise CompensationError(f"robust_corners must be 'edges' or 'band', got {which!r}")
    corners = [c for (c,) in band_corners(bands[:1])]
    if which == "edges":  # the frequency band's two ends only (each model costs a past prediction per window)
        tol = float(bands[0].freq_tolerance)
        corners = [c for c in corners if c in ((1.0 - tol, 1.0), (1.0 + tol, 1.0))]
    tilt = _positive(options, "robust_tilt", DELTA_ROBUST_TILT)
    tilted = corner_weights([[c] for c in corners], tilt)  # f ** -tilt: weight towards the lower edge
    return [(scale_dynamics(profile.dynamics, f, sd), weight * t) for (f, sd), t in zip(corners, tilted)]


def build_delta(profile: Any, mode: str, options: dict | None = None, robust: bool = False) -> FbsCompensator:
    """The delta compensator ``mode`` (a CLI name: ``fbs-baseline`` or ``lpv-*``), see :mod:`.delta.lpv`.

    ``lpv`` takes ``effort=on|off`` (default off: the thesis's controller (e)); ``lpv-robust``
    (``robust``) is ``lpv`` over the profile's uncertainty set with the effort bound on."""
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
    bounds = None
    if _flag(options, "effort", robust) if mode == "lpv" else ("effort" in options and _flag(options, "effort", False)):
        if mode != "lpv" or qr_method != "cholesky":
            raise CompensationError("effort=on needs the lpv modes with qr_method=cholesky")
        from .delta.effort import CarriageBound  # noqa: PLC0415

        act = _bounds(profile)
        bounds = [CarriageBound(*act.of(c), act.planned_accel_mm_s2[i], act.planned_velocity_mm_s[i],
                                profile.sample_period_s) for i, c in enumerate("abc")]
    stream = DeltaLpvStream(profile.dynamics, settings, mode, baseline_xyz_mm=base, tail_tol=tail_tol,
                            qr_method=qr_method, bounds=bounds, dt_s=float(profile.sample_period_s),
                            model_grid_mm=_positive(options, "model_grid_mm", ROBUST_GRID_MM if robust else 0.0),
                            robust=_delta_robust_set(profile, options) if robust else ())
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
    """Controller (e): (d) with the window solved by QR (``lpv``, the thesis's controller)."""
    return build_delta(profile, "lpv", options)


def build_lpv_robust(profile: Any, options: dict) -> FbsCompensator:
    """``lpv-robust`` (the delta's ``auto``): ``lpv`` over the uncertainty set, carriage effort bounded."""
    comp = build_delta(profile, "lpv", options, robust=True)
    comp.mode = "lpv-robust"
    return comp
