"""Streaming delta compensators (the protocol of :mod:`gcode_fbs.compensation`): Cartesian in, Cartesian out.

``push(xyz_mm)``: the planned nozzle samples go through the inverse kinematics
to desired carriage positions, the joint-space LPV FBS of :mod:`.delta_lpv`
computes the carriage commands, and these go back through the forward
kinematics, so that the firmware's own IK turns the output into exactly the
compensated carriage commands.

Modes (``--compensation``): ``fbs-baseline`` (LTI, the model frozen at the bed
centre, option ``baseline_at="X,Y,Z"``), ``lpv-exact`` (a), ``lpv-param`` (b),
``lpv-single`` (c), ``lpv-switch`` (d), ``lpv`` (e, the default for delta).

Options (all optional): the FBS settings ``degree``, ``knot_spacing``,
``window_points``, ``coefficients``, ``update``, ``impulse_tolerance`` (each may be
``"auto"``: derived by :func:`derive_delta_settings`), ``switch_coefficients``
(past coefficients per carriage the switching compensation moves, default
``m + 1``; at least 2; measured on the square at (-80, 0): 2 to 4 amplify the boundary
mismatch (2: the command leaves the workspace, 3: ~0.8 mm contour error, 4: +10 %),
12 or more leave the correction negligible), ``tail_tol`` (bound on the neglected model tail, default 1e-9),
``qr_method`` (``cholesky`` or ``householder``), ``baseline_at``, ``max_correction_mm``
(overrides the profile's safety bound).

Safety: a compensated command outside the reachable workspace (by more than half a
carriage step, which the step resolution rounds onto the boundary), or further than
the profile's ``safety.max_correction_mm`` from the planned sample, stops the
run with :class:`~gcode_fbs.errors.CompensationError` naming the sample and its
time from the start of the stream.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import CompensationError
from .delta_lpv import DeltaLpvStream
from .delta_window import WindowGeometry
from .windowed import fade_into_final_rest, planned_samples

__all__ = ["DeltaCompensator", "derive_delta_settings", "window_length_procedure", "build_fbs_baseline",
           "build_lpv_exact", "build_lpv_param", "build_lpv_single", "build_lpv_switch", "build_lpv"]

SETTINGS = ("degree", "knot_spacing", "window_points", "coefficients", "update", "impulse_tolerance")
EXTRA = ("switch_coefficients", "tail_tol", "qr_method", "baseline_at", "max_correction_mm")
SETTLE_TOLERANCE = 1e-3  #: Sec. 4.3.1's example truncation threshold
GRID_SPACING_MM = 5.0  #: Sec. 4.3.1's grid


def window_length_procedure(model, tol: float = SETTLE_TOLERANCE, spacing_mm: float = GRID_SPACING_MM,
                            n_max: int = 4000) -> tuple[int, np.ndarray]:
    """Sec. 4.3.1's offline window length: the worst impulse-response settling over a workspace grid.

    Parameters
    ----------
    model : DeltaModel
    tol : float
        The impulse response counts as settled once every later sample is below
        ``tol`` times its peak (the thesis's example: 1e-3).
    spacing_mm : float
        Grid spacing over the printable disc (the thesis: 5 mm).

    Returns
    -------
    (int, ndarray (3,))
        Settling length in samples (the window length ``L_C`` before rounding to
        knot spans) and the configuration where it is worst.
    """
    from ..dynamics.delta_param import worst_settling_samples  # noqa: PLC0415

    return worst_settling_samples(model, tol=tol, spacing_mm=spacing_mm, n_max=n_max)


def derive_delta_settings(profile: Any, options: dict | None = None) -> dict:
    """The profile's ``[fbs]`` settings, with unset (or ``"auto"``) ones derived.

    * ``knot_spacing`` L: knots at least at the highest modal frequency over the
      workspace (Sec. 4.3.1: "higher than any resonance mode"), ``floor(1 / (Ts f_max))``;
    * ``window_points`` L_C: :func:`window_length_procedure` at ``impulse_tolerance``
      (default 1e-3), rounded up to whole knot spans;
    * ``coefficients`` n = L_C / L + m (every basis function reaching into the window);
    * ``update`` n_up = n / 2 (the thesis's 22 of 44).
    """
    given = getattr(profile, "fbs", None)
    vals = {k: getattr(given, k, None) for k in SETTINGS}
    for k, v in (options or {}).items():
        if k in SETTINGS:
            vals[k] = None if (isinstance(v, str) and v.lower() == "auto") else v
    model = profile.dynamics
    dt = float(profile.sample_period_s)
    m = int(vals["degree"]) if vals["degree"] is not None else 5
    tol = float(vals["impulse_tolerance"]) if vals["impulse_tolerance"] is not None else SETTLE_TOLERANCE
    L = vals["knot_spacing"]
    if L is None:
        from .delta_lpv import _grid  # noqa: PLC0415

        poles = model.parameterised().discrete_poles(_grid(model.kinematics))
        f_max = float(np.max(np.abs(np.angle(poles))) / (2 * math.pi * dt))
        L = max(1, int(math.floor(1.0 / (dt * f_max)))) if f_max > 0 else 5
    L = int(L)
    LC = vals["window_points"]
    if LC is None:
        settle, _ = window_length_procedure(model, tol)
        LC = max(-(-settle // L), 2 * (m + 1)) * L
    LC = int(LC)
    n = int(vals["coefficients"]) if vals["coefficients"] is not None else LC // L + m
    nup = int(vals["update"]) if vals["update"] is not None else max(1, n // 2)
    for name, v, lo in (("degree", m, 1), ("knot_spacing", L, 1), ("window_points", LC, 2), ("coefficients", n, 1),
                        ("update", nup, 1)):
        if int(v) != v or v < lo:
            raise CompensationError(f"delta FBS {name} must be an integer >= {lo}, got {v!r}")
    if nup * L > LC:
        raise CompensationError(f"delta FBS: the window advance n_up L = {nup * L} exceeds the window L_C = {LC}")
    if not 0 < tol < 1:
        raise CompensationError(f"delta FBS impulse_tolerance must be in (0, 1), got {tol!r}")
    return {"degree": m, "knot_spacing": L, "window_points": LC, "coefficients": n, "update": nup,
            "impulse_tolerance": tol}


def _parse_xyz(v: Any) -> tuple[float, float, float]:
    if isinstance(v, str):
        parts = [p for p in v.replace(";", ",").split(",") if p.strip()]
    else:
        parts = list(v)
    try:
        xyz = tuple(float(p) for p in parts)
    except (TypeError, ValueError):
        raise CompensationError(f"baseline_at must be 'X,Y,Z' in mm, got {v!r}") from None
    if len(xyz) != 3 or not all(math.isfinite(c) for c in xyz):
        raise CompensationError(f"baseline_at must be three finite numbers 'X,Y,Z' in mm, got {v!r}")
    return xyz  # type: ignore[return-value]


class DeltaCompensator:
    """Cartesian streaming wrapper of :class:`~.delta_lpv.DeltaLpvStream` with the safety checks.

    Parameters
    ----------
    profile : Profile
        A delta profile (``kind == 'delta'``).
    mode : str
        ``baseline``, ``exact``, ``param``, ``single``, ``switch`` or ``qr`` (see :mod:`.delta_lpv`).
    options : dict
        See the module doc.

    Attributes
    ----------
    pad_s : float
        Rest the pipeline should add before and after the motion.
    settings : dict
        The FBS settings used.
    stream : DeltaLpvStream
        The joint-space core (``windows``, ``switch_mismatch_mm`` for benchmarks).
    """

    def __init__(self, profile: Any, mode: str, options: dict | None = None):
        if getattr(profile, "kind", None) != "delta":
            raise CompensationError(f"the delta LPV FBS applies to a delta machine, not {getattr(profile, 'kind', None)}")
        options = dict(options or {})
        unknown = set(options) - set(SETTINGS) - set(EXTRA)
        if unknown:
            raise CompensationError(f"unknown delta FBS option(s) {', '.join(sorted(unknown))}; "
                                    f"choose from {', '.join(SETTINGS + EXTRA)}")
        self.profile = profile
        self.kin = profile.kinematics
        self.settings = derive_delta_settings(profile, options)
        s = self.settings
        nsw = int(options.get("switch_coefficients", s["degree"] + 1))
        if nsw < 2:
            # Eq. 4.17: C (position and velocity of the 3 carriages, 6 rows) needs independent rows,
            # so at least 6 unknowns (measured: 1 gives a singular KKT system and a runaway command)
            raise CompensationError(f"switch_coefficients must be >= 2 (the 6 boundary conditions of Eq. 4.10 "
                                    f"need at least 6 past coefficients), got {nsw}")
        self.geom = WindowGeometry(s["degree"], s["knot_spacing"], s["window_points"], s["coefficients"], s["update"],
                                   nsw)
        base = _parse_xyz(options.get("baseline_at", (0.0, 0.0, float(np.clip(30.0, *self.kin.z_range_mm)))))
        if not bool(self.kin.reachable(np.array(base))):
            raise CompensationError(f"baseline_at {base} mm is outside the reachable workspace")
        qr_method = str(options.get("qr_method", "cholesky"))
        if qr_method not in ("cholesky", "householder"):
            raise CompensationError(f"qr_method must be 'cholesky' or 'householder', got {qr_method!r}")
        tail_tol = float(options.get("tail_tol", 1e-9))
        if not 0 < tail_tol < 1e-3:
            raise CompensationError(f"tail_tol must be in (0, 1e-3), got {tail_tol!r}")
        self.mode = mode
        self.stream = DeltaLpvStream(profile.dynamics, self.geom, mode, baseline_xyz_mm=base, tail_tol=tail_tol,
                                     qr_method=qr_method)
        dt = float(profile.sample_period_s)
        self.dt_s = dt
        self.pad_s = 1.5 * (s["window_points"] + self.geom.advance) * dt
        self.max_correction_mm = float(options.get("max_correction_mm",
                                                   getattr(getattr(profile, "safety", None), "max_correction_mm", 0.3)))
        if not self.max_correction_mm > 0:
            raise CompensationError(f"max_correction_mm must be > 0, got {self.max_correction_mm!r}")
        self._slack_mm = 0.5 / max(float(v) for v in self.kin.steps_per_unit)  # half a carriage step
        self._q0: np.ndarray | None = None
        self._planned = np.zeros((0, 3))  # planned samples not yet returned
        self._n_in = 0
        self._n_out = 0
        self._done = False

    # ---- checks ------------------------------------------------------------------------
    def _reachable(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``kinematics.reachable`` with a slack of half a carriage step on the z range and the printable
        radius (e.g. the pre-actuation of the first move down from the home position at the top of the
        towers).  Returns ``(ok, projected)``: samples within the slack are moved onto the boundary
        (by at most half a step, what the step resolution does anyway)."""
        ok = np.asarray(self.kin.reachable(xyz), dtype=bool)
        if ok.all():
            return ok, xyz
        bad = np.flatnonzero(~ok)
        p = xyz[bad].copy()
        z0, z1 = self.kin.z_range_mm
        p[:, 2] = np.clip(p[:, 2], z0, z1)
        r = np.hypot(p[:, 0], p[:, 1])
        rmax = self.kin.printable_radius_mm
        f = np.where(r > rmax, rmax / np.where(r > 0, r, 1.0), 1.0)
        p[:, :2] *= f[:, None]
        near = (np.linalg.norm(p - xyz[bad], axis=1) <= self._slack_mm) & np.asarray(self.kin.reachable(p), dtype=bool)
        ok[bad] = near
        out = xyz.copy()
        out[bad[near]] = p[near]
        return ok, out

    def _check(self, xyz_cmd: np.ndarray, planned: np.ndarray, first: int) -> np.ndarray:
        """Raise if a command leaves the workspace or the correction bound; return the (projected) commands."""
        ok, projected = self._reachable(xyz_cmd)
        if not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            x, y, z = xyz_cmd[i]
            k = first + i
            raise CompensationError(
                f"compensated command at t = {k * self.dt_s:.3f} s (sample {k}) leaves the reachable workspace "
                f"(X{x:.3f} Y{y:.3f} Z{z:.3f}; planned X{planned[i, 0]:.3f} Y{planned[i, 1]:.3f} Z{planned[i, 2]:.3f})")
        corr = np.linalg.norm(projected - planned, axis=1)
        bad = corr > self.max_correction_mm
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            k = first + i
            raise CompensationError(
                f"compensated command at t = {k * self.dt_s:.3f} s (sample {k}) moves {corr[i]:.3f} mm from the planned "
                f"path, more than safety.max_correction_mm = {self.max_correction_mm:g} mm; lower the speed or "
                f"acceleration of that move, or raise the bound in the profile")
        return projected

    def _out(self, v_cmd: np.ndarray) -> np.ndarray:
        k = v_cmd.shape[0]
        planned = self._planned[:k]
        self._planned = self._planned[k:]
        if k == 0:
            return np.zeros((0, 3))
        xyz = self.kin.from_joints(self._q0 + v_cmd)
        xyz = self._check(xyz, planned, self._n_out)
        self._n_out += k
        return xyz

    # ---- protocol ------------------------------------------------------------------------
    def push(self, xyz_mm: np.ndarray) -> np.ndarray:
        """Take the next planned samples (n, 3); return the command samples that are ready (k, 3)."""
        xyz = planned_samples(xyz_mm, self._done)
        if xyz.shape[0] == 0:
            return np.zeros((0, 3))
        q = np.atleast_2d(self.kin.to_joints(xyz))
        if not np.all(np.isfinite(q)):
            i = int(np.flatnonzero(~np.all(np.isfinite(q), axis=1))[0])
            k = self._n_in + i
            raise CompensationError(f"planned sample at t = {k * self.dt_s:.3f} s (sample {k}) "
                                    f"X{xyz[i, 0]:.3f} Y{xyz[i, 1]:.3f} Z{xyz[i, 2]:.3f} is out of the arms' reach")
        if self._q0 is None:
            self._q0 = q[0].copy()
        self._planned = np.concatenate([self._planned, xyz])
        self._n_in += xyz.shape[0]
        return self._out(self.stream.push(q - self._q0, xyz))

    def finish(self) -> np.ndarray:
        """Solve the remaining windows (final position held) and return the rest of the command."""
        if self._done or self._q0 is None:
            self._done = True
            return np.zeros((0, 3))
        self._done = True
        v = self.stream.finish()
        planned = self._planned.copy()
        if v.shape[0] != planned.shape[0]:
            raise CompensationError(f"internal error: {self._n_out + v.shape[0]} command samples for {self._n_in} planned")
        # fade the residual correction out over the trailing rest (exact final rest position)
        q_end = np.atleast_2d(self.kin.to_joints(planned[-1:]))[0] - self._q0
        return self._out(fade_into_final_rest(v, planned, q_end, self.geom.window_points))


# ---- builders (``gcode_fbs.compensation`` table) -------------------------------------------

def build_fbs_baseline(profile: Any, options: dict) -> DeltaCompensator:
    """LTI FBS with the model frozen at the bed centre (``--compensation fbs-baseline``)."""
    return DeltaCompensator(profile, "baseline", options)


def build_lpv_exact(profile: Any, options: dict) -> DeltaCompensator:
    """Controller (a): the direct model at every window row (``lpv-exact``; slow)."""
    return DeltaCompensator(profile, "exact", options)


def build_lpv_param(profile: Any, options: dict) -> DeltaCompensator:
    """Controller (b): the parameterised model at every window row (``lpv-param``)."""
    return DeltaCompensator(profile, "param", options)


def build_lpv_single(profile: Any, options: dict) -> DeltaCompensator:
    """Controller (c): one (median) configuration per window (``lpv-single``)."""
    return DeltaCompensator(profile, "single", options)


def build_lpv_switch(profile: Any, options: dict) -> DeltaCompensator:
    """Controller (d): (c) plus switching compensation, KKT by LU (``lpv-switch``)."""
    return DeltaCompensator(profile, "switch", options)


def build_lpv(profile: Any, options: dict) -> DeltaCompensator:
    """Controller (e): (d) with the window solved by QR (``lpv``, the delta default)."""
    return DeltaCompensator(profile, "qr", options)
