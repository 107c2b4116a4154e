"""``[actuators]``: the acceleration and velocity the emitted command must never exceed (issue 16).

Limits are in each machine's actuator coordinates, in mm of actuator travel:

* cartesian -- per axis ``x``, ``y``, ``z``;
* hframe -- per belt motor ``a = x + y``, ``b = x - y`` (the two motors of Eq. 2.3 times
  the pulley radius, signs dropped), and ``z``;
* delta -- per carriage ``a``, ``b``, ``c``.

Keys (each a number for every actuator, or a list with one per actuator)::

    [actuators]
    accel_mm_s2 = 15000.0          # or [15000.0, 15000.0, 150.0]
    velocity_mm_s = 187.5

Defaults when left out: 1.5x the planned acceleration and 1.25x the planned velocity of
each actuator, where "planned" is the profile's ``[limits]``: the path limit (and for a
Cartesian axis its per-axis limit if lower; for z ``accel_z_mm_s2`` / ``velocity_z_mm_s``).
An H-frame belt's planned value is sqrt(2) times the path limit (what a move at 45 degrees
asks of it); the H-frame's FBS also holds each of x and y within 1.5x / 1.25x the path
limits (what an axis-aligned move asks of a belt).  A limit below the planned one is
an error naming the file and line.  The FBS modes respect these by construction
(:mod:`gcode_fbs.fbs.core.effort`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .schema import check_keys, fail, get_float, get_float_list

#: default factors on the planned limits
ACCEL_FACTOR = 1.5
VELOCITY_FACTOR = 1.25

NAMES = {"cartesian": ("x", "y", "z"), "hframe": ("a", "b", "z"), "delta": ("a", "b", "c")}


@dataclass(frozen=True)
class ActuatorLimits:
    """Per-actuator bounds of the emitted command (mm/s^2, mm/s of actuator travel).

    Attributes
    ----------
    names : tuple of str
        The actuators (see the module doc).
    accel_mm_s2, velocity_mm_s : tuple of float
        One per actuator.
    planned_accel_mm_s2, planned_velocity_mm_s : tuple of float
        What the planner may ask of each (the defaults' base).
    given : bool
        Whether the profile set them (False: the defaults).
    """

    names: tuple[str, ...]
    accel_mm_s2: tuple[float, ...]
    velocity_mm_s: tuple[float, ...]
    planned_accel_mm_s2: tuple[float, ...]
    planned_velocity_mm_s: tuple[float, ...]
    given: bool = False

    def of(self, name: str) -> tuple[float, float]:
        """``(accel_mm_s2, velocity_mm_s)`` of one actuator."""
        i = self.names.index(name)
        return self.accel_mm_s2[i], self.velocity_mm_s[i]


def planned(kind: str, limits) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The planner's acceleration and velocity limit of each actuator (see the module doc)."""
    a, v = float(limits.accel_mm_s2), float(limits.velocity_mm_s)
    az, vz = min(a, float(limits.accel_z_mm_s2)), min(v, float(limits.velocity_z_mm_s))
    if kind == "cartesian":
        return ((min(a, float(limits.accel_x_mm_s2)), min(a, float(limits.accel_y_mm_s2)), az),
                (min(v, float(limits.velocity_x_mm_s)), min(v, float(limits.velocity_y_mm_s)), vz))
    if kind == "hframe":
        # a belt moves x + y or x - y: a move in any direction at the path limits asks up to sqrt(2) of them
        r2 = math.sqrt(2.0)
        return (r2 * a, r2 * a, az), (r2 * v, r2 * v, vz)
    return (a, a, a), (v, v, v)


def _values(sec: dict, key: str, n: int, unit: str, default: tuple[float, ...]) -> tuple[float, ...]:
    if key not in sec:
        return default
    if isinstance(sec[key], list):
        vals = get_float_list(sec, key, "actuators", length=n, min=0.0, min_inclusive=False, unit=unit)
    else:
        vals = [get_float(sec, key, "actuators", min=0.0, min_inclusive=False, unit=unit)] * n
    return tuple(float(x) for x in vals)


def parse_actuators(sec: dict, kind: str, limits) -> ActuatorLimits:
    """Validate ``[actuators]`` (``sec``, possibly empty) against the planned limits."""
    check_keys(sec, ("accel_mm_s2", "velocity_mm_s"), "actuators")
    names = NAMES[kind]
    pa, pv = planned(kind, limits)
    da = tuple(ACCEL_FACTOR * x for x in pa)
    dv = tuple(VELOCITY_FACTOR * x for x in pv)
    acc = _values(sec, "accel_mm_s2", len(names), "mm/s^2", da)
    vel = _values(sec, "velocity_mm_s", len(names), "mm/s", dv)
    for key, vals, plan in (("accel_mm_s2", acc, pa), ("velocity_mm_s", vel, pv)):
        for name, x, p in zip(names, vals, plan):
            if math.isfinite(p) and x < p:
                raise fail("actuators", key, f"= {x:g} for actuator {name} is below the planned {p:g} "
                                             f"([limits]): the planned motion itself would break it")
    return ActuatorLimits(names, acc, vel, pa, pv, given=bool(sec))
