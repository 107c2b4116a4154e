"""The one streaming FBS compensator of every machine kind (the protocol of :mod:`gcode_fbs.compensation`).

:class:`FbsCompensator` takes the planned Cartesian samples, maps them to the
core's coordinates with a **joint map**, streams their deviations from the first
sample (the machine is at rest there) through the core (a window stream per
axis, the H-frame's racking pair, or the delta's three carriages), and maps the
committed command back.  It returns exactly as many samples as it was given.
At the end the remaining windows are solved with the final position held; the
correction still left on the trailing rest samples (normally far below a
nanometre) is faded out with a raised-cosine over at most one window so that the
command ends exactly at the final rest position.

Joint maps:

* :class:`IdentityMap` -- Cartesian axes as they are (``fbs``, ``fbs-racking``,
  ``fbs-racking-coupled``); unmodelled axes pass through.
* :class:`DeltaJointMap` -- the delta's IK in, FK out (``fbs-baseline``,
  ``lpv-*``), so that the firmware's own IK turns the output into exactly the
  compensated carriage commands.

Safety: a planned sample out of the delta's reach stops the run here, naming
its time; every check of the command itself (correction bound, travel, reach)
is :func:`gcode_fbs.safety.check_command`'s, which the pipeline applies to every
chunk before it is written, for every machine kind alike.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from ..errors import CompensationError

__all__ = ["FbsCompensator", "IdentityMap", "DeltaJointMap", "planned_samples", "fade_into_final_rest"]


class JointMap(Protocol):
    """Planned Cartesian samples to the core's coordinates and back; ``first`` is the absolute
    index of the first sample (for messages).  ``fade_deviations``: whether the end fade is
    computed on the deviations from the start or on the absolute coordinates (the same fade
    to rounding; each map keeps the form its outputs were defined with, bit for bit)."""

    fade_deviations: bool

    def to_joints(self, xyz: np.ndarray, first: int) -> np.ndarray: ...

    def from_joints(self, q: np.ndarray, planned: np.ndarray, first: int) -> np.ndarray: ...


class IdentityMap:
    """The Cartesian columns ``axes`` are the core's coordinates; the other columns pass through."""

    #: the end fade acts on the absolute coordinates (see :class:`FbsCompensator`)
    fade_deviations = False

    def __init__(self, axes: tuple[int, ...]):
        self.axes = tuple(axes)
        self._cols = list(self.axes)

    def to_joints(self, xyz: np.ndarray, first: int) -> np.ndarray:
        return xyz[:, self._cols]

    def from_joints(self, q: np.ndarray, planned: np.ndarray, first: int) -> np.ndarray:
        out = planned.copy()
        out[:, self._cols] = q
        return out


class DeltaJointMap:
    """The delta's carriages as the core's coordinates (IK in, FK out).

    A planned sample out of the arms' reach stops the run here (its IK has no
    solution).  A command within half a carriage step outside the reachable
    workspace is moved onto its boundary (what the step resolution does anyway);
    whether the command is reachable and within ``safety.max_correction_mm`` of the
    plan is checked in one place for every machine kind,
    :func:`gcode_fbs.safety.check_command` (the pipeline's guard, with the G-code line).

    Parameters
    ----------
    kinematics : DeltaKinematics
    sample_period_s : float
    """

    #: the end fade acts on the carriage deviations from the start (see :class:`FbsCompensator`)
    fade_deviations = True

    def __init__(self, kinematics: Any, sample_period_s: float):
        self.kin = kinematics
        self.dt_s = float(sample_period_s)
        self._slack_mm = 0.5 / max(float(v) for v in kinematics.steps_per_unit)  # half a carriage step

    def to_joints(self, xyz: np.ndarray, first: int) -> np.ndarray:
        q = np.atleast_2d(self.kin.to_joints(xyz))
        if not np.all(np.isfinite(q)):
            i = int(np.flatnonzero(~np.all(np.isfinite(q), axis=1))[0])
            k = first + i
            raise CompensationError(f"planned sample at t = {k * self.dt_s:.3f} s (sample {k}) "
                                    f"X{xyz[i, 0]:.3f} Y{xyz[i, 1]:.3f} Z{xyz[i, 2]:.3f} is out of the arms' reach")
        return q

    def from_joints(self, q: np.ndarray, planned: np.ndarray, first: int) -> np.ndarray:
        return self.reachable(self.kin.from_joints(q))[1]

    def reachable(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``kinematics.reachable`` with a slack of half a carriage step on the z range and the printable
        radius (e.g. the pre-actuation of the first move down from the home position at the top of the
        towers).  Returns ``(ok, projected)``: samples within the slack are moved onto the boundary
        (by at most half a step, what the step resolution does anyway); the others are left as they are."""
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


class FbsCompensator:
    """A streaming compensator: ``push(xyz_mm) -> (k, 3)``, ``finish() -> (r, 3)``.

    Parameters
    ----------
    core : object
        ``push(dev (n, k), xyz_mm (n, 3)) -> (m, k)`` and ``finish() -> (r, k)``: the command
        deviations in the joint map's coordinates (``xyz_mm``: the planned samples, for
        position-dependent models).
    joint_map : IdentityMap or DeltaJointMap
    settings : WindowSettings
        The FBS settings used (the end fade lasts at most ``window_points`` samples).
    mode : str
        The compensation mode (CLI name).
    pad_s : float
        Rest (s) the pipeline should add before and after the motion so the
        windows settle and the end fade acts on a negligible correction.
    """

    def __init__(self, core: Any, joint_map: JointMap, settings: Any, mode: str, pad_s: float):
        self.core = core
        self.map = joint_map
        self.settings = settings
        self.mode = mode
        self.pad_s = float(pad_s)
        self._q0: np.ndarray | None = None  # the core's coordinates at the first (rest) sample
        self._pending = np.zeros((0, 3))  # planned samples not yet returned
        self._n_in = 0
        self._n_out = 0
        self._done = False

    def _out(self, v_cmd: np.ndarray, fade: bool = False) -> np.ndarray:
        k = v_cmd.shape[0]
        planned = self._pending[:k]
        self._pending = self._pending[k:]
        if k == 0:
            return np.zeros((0, 3))
        q = self._fade(v_cmd, planned) if fade else self._q0 + v_cmd
        out = self.map.from_joints(q, planned, self._n_out)
        self._n_out += k
        return out

    def _fade(self, v_cmd: np.ndarray, planned: np.ndarray) -> np.ndarray:
        """``q0 + v_cmd`` with the residual correction faded out over the trailing rest (the command
        ends exactly at the final rest position)."""
        end = self.map.to_joints(planned[-1:], self._n_in - 1)[0]
        n = self.settings.window_points
        if self.map.fade_deviations:
            return self._q0 + fade_into_final_rest(v_cmd, planned, end - self._q0, n)
        return fade_into_final_rest(self._q0 + v_cmd, planned, end, n)

    def effort_failures(self) -> list[tuple[str, Any]]:
        """``(axis, EffortFailure)`` of every window whose command could not meet the actuator bound
        even at the effort ladder's last rung (:mod:`.core.effort`), in stream order per axis; the
        failure's ``sample`` counts from this compensator's first sample."""
        lim = getattr(self.core, "limiters", None)
        if lim is None:
            return []
        return [(axis, f) for axis, e in lim().items() for f in e.failures]

    def push(self, xyz_mm: np.ndarray) -> np.ndarray:
        """Take the next planned samples (n, 3); return the command samples that are ready (k, 3)."""
        xyz = planned_samples(xyz_mm, self._done)
        if xyz.shape[0] == 0:
            return np.zeros((0, 3))
        q = self.map.to_joints(xyz, self._n_in)
        if self._q0 is None:
            self._q0 = q[0].copy()
        self._pending = np.concatenate([self._pending, xyz])
        self._n_in += xyz.shape[0]
        return self._out(self.core.push(q - self._q0, xyz))

    def finish(self) -> np.ndarray:
        """Solve the remaining windows (final position held) and return the rest of the command."""
        if self._done or self._q0 is None:
            self._done = True
            return np.zeros((0, 3))
        self._done = True
        v = self.core.finish()
        if v.shape[0] != self._pending.shape[0]:
            raise CompensationError(f"internal error: {self._n_out + v.shape[0]} command samples for {self._n_in} planned")
        return self._out(v, fade=True)


def planned_samples(xyz_mm: np.ndarray, done: bool) -> np.ndarray:
    """The samples a compensator's ``push`` takes, as a float (n, 3) array, checked.

    Raises :class:`~gcode_fbs.errors.CompensationError` after ``finish`` or on a
    non-finite sample.
    """
    if done:
        raise CompensationError("push() after finish()")
    xyz = np.asarray(xyz_mm, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(xyz)):
        raise CompensationError("non-finite sample in the planned trajectory")
    return xyz


def fade_into_final_rest(values: np.ndarray, planned: np.ndarray, target: np.ndarray, max_samples: int) -> np.ndarray:
    """Fade ``values`` onto ``target`` over the trailing samples where ``planned`` rests at its end.

    The last windows leave a residual correction on the final rest; a raised-cosine
    fade over at most ``max_samples`` of that rest (a window) makes the command end
    exactly at ``target``, the final rest position.  ``values`` is changed in place
    and returned.
    """
    same = np.all(planned == planned[-1], axis=1)
    run = planned.shape[0] if same.all() else int(np.argmin(same[::-1]))
    t = min(run, int(max_samples))
    if t > 0:
        w = 0.5 * (1.0 + np.cos(np.pi * np.arange(1, t + 1) / t))
        values[-t:] = target + (values[-t:] - target) * w[:, None]
    return values
