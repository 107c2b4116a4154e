"""Motion limits shared by profiles, the file's own M201/M203/M204/M205 and the planner."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from .errors import ProfileError

AXES = ("x", "y", "z", "e")


@dataclass(frozen=True, slots=True)
class MotionLimits:
    """Kinematic limits of the commanded nozzle path (all > 0; ``inf`` where unlimited).

    Path limits apply along the path; per-axis limits to each Cartesian axis's
    component.  Units are in the names.
    """

    velocity_mm_s: float = 300.0
    accel_mm_s2: float = 3000.0
    jerk_mm_s3: float = 1.0e6
    # Per-axis limits (Cartesian machine axes).
    velocity_x_mm_s: float = math.inf
    velocity_y_mm_s: float = math.inf
    velocity_z_mm_s: float = math.inf
    velocity_e_mm_s: float = math.inf
    accel_x_mm_s2: float = math.inf
    accel_y_mm_s2: float = math.inf
    accel_z_mm_s2: float = math.inf
    accel_e_mm_s2: float = math.inf
    # Junction policy parameters.
    junction_deviation_mm: float = 0.013
    square_corner_velocity_mm_s: float = 5.0
    # Separate acceleration for travel and retraction moves (M204 T / R); inf = same as accel_mm_s2.
    travel_accel_mm_s2: float = math.inf
    retract_accel_mm_s2: float = math.inf

    def validate(self, where: str = "limits") -> MotionLimits:
        """Raise :class:`ProfileError` naming the field if a value is not > 0."""
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or math.isnan(v) or v <= 0:
                raise ProfileError(f"{where}: {f.name} = {v!r} must be a number > 0 (inf for unlimited)")
        return self

    def with_values(self, **values: float) -> MotionLimits:
        """A copy with some fields replaced (unknown names rejected)."""
        names = {f.name for f in fields(self)}
        unknown = set(values) - names
        if unknown:
            raise ProfileError(f"unknown motion limit(s): {', '.join(sorted(unknown))}")
        return replace(self, **values).validate()

    def stricter(self, other: MotionLimits) -> MotionLimits:
        """Field-wise minimum of two limit sets (the default ``--limits min``).

        An unset (``inf``) travel or retraction acceleration means "the print acceleration of
        that set", so those two compare what each set really allows, not ``inf`` against a value.
        """
        vals = {f.name: min(getattr(self, f.name), getattr(other, f.name)) for f in fields(self)}
        for name in ("travel_accel_mm_s2", "retract_accel_mm_s2"):
            if math.isfinite(vals[name]):
                vals[name] = min(_or(getattr(self, name), self.accel_mm_s2), _or(getattr(other, name), other.accel_mm_s2))
        return MotionLimits(**vals)


def _or(value: float, default: float) -> float:
    """``value`` if it is set (finite), else ``default``."""
    return value if math.isfinite(value) else default
