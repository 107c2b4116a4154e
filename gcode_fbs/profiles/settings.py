"""The loaded, validated profile and its settings groups (frozen dataclasses)."""

from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass, field, replace
from typing import Any

from ..limits import MotionLimits

__all__ = ["Profile", "FbsSettings", "WriterSettings", "SafetySettings", "FirmwareSettings", "ExtruderSettings",
           "ModeUncertainty", "PayloadSettings", "KINDS", "JUNCTIONS", "FIRMWARES", "RESTORES", "PAYLOAD_LAWS"]

KINDS = ("cartesian", "hframe", "delta")
JUNCTIONS = ("deviation", "square-corner", "exact-stop")
RESTORES = ("values", "m501")
FIRMWARES = ("marlin", "klipper", "reprapfirmware")
#: payload laws: "fixed-k-c" keeps stiffness and damping coefficient (f and damping ratio
#: scale with 1/sqrt(m)); "fixed-k-zeta" keeps stiffness and damping ratio (f ~ 1/sqrt(m))
PAYLOAD_LAWS = ("fixed-k-c", "fixed-k-zeta")


@dataclass(frozen=True)
class ModeUncertainty:
    """How well one mode is known (``freq_tolerance``, ``damping_scale`` of a dynamics table).

    Attributes
    ----------
    freq_tolerance : float
        The true natural frequency lies within ``f * (1 +- freq_tolerance)``.
    damping_scale : (float, float)
        The true damping ratio lies within ``[lo * damping, hi * damping]``, ``lo <= 1 <= hi``.
    """

    freq_tolerance: float = 0.10
    damping_scale: tuple[float, float] = (0.5, 2.0)


@dataclass(frozen=True)
class PayloadSettings:
    """``[payload]``: how the modes of one axis move with a mass carried on it (a bed-slinger's print).

    The axis's ``[dynamics.<axis>]`` modes are those of the empty axis, moving mass
    ``empty_mass_kg``; with ``payload_kg`` more, every mode of that axis scales as
    the ``law`` says (see :data:`PAYLOAD_LAWS`).
    """

    axis: str
    empty_mass_kg: float
    law: str = "fixed-k-c"
    #: the empty axis's modes ``(freq_hz, damping, gain)`` and its delay (s), as in ``[dynamics.<axis>]``
    modes: tuple[tuple[float, float, float], ...] = ()
    delay_s: float = 0.0

    def mode_at(self, freq_hz: float, damping: float, payload_kg: float) -> tuple[float, float]:
        """``(freq_hz, damping)`` of one empty-axis mode with ``payload_kg`` on the axis."""
        m = self.empty_mass_kg + payload_kg
        if not (math.isfinite(payload_kg) and m > 0):
            from ..errors import ProfileError

            raise ProfileError(f"payload.empty_mass_kg + payload = {m:g} kg must be > 0 (a mass that is not "
                               f"positive makes the {self.axis} modes unstable)")
        r = math.sqrt(self.empty_mass_kg / m)  # k fixed: w^2 = k/m
        return freq_hz * r, damping * r if self.law == "fixed-k-c" else damping  # c fixed: 2 zeta w m = c

    def modes_at(self, payload_kg: float) -> tuple[tuple[float, float, float], ...]:
        """The axis's ``(freq_hz, damping, gain)`` modes with ``payload_kg`` on it (the gains are static: k fixed)."""
        return tuple((*self.mode_at(f, z, payload_kg), g) for f, z, g in self.modes)

    def plant_at(self, payload_kg: float, dt_s: float) -> Any:
        """The axis's plant (:class:`~gcode_fbs.dynamics.lti.DiscreteLTI`, ZOH) with ``payload_kg`` on it."""
        from ..dynamics.lti import DiscreteLTI  # noqa: PLC0415

        if not self.modes:
            raise ValueError("this PayloadSettings carries no modes (build it with the profile loader)")
        return DiscreteLTI.from_modes(self.modes_at(payload_kg), dt_s, delay_s=self.delay_s)


@dataclass(frozen=True)
class FbsSettings:
    """Filtered B-spline settings (Sec. 2.3, 2.5.2); None means "derive from the plant".

    Attributes
    ----------
    degree : int or None
        B-spline degree m (default 5).
    knot_spacing : int or None
        L, samples between knots.
    window_points : int or None
        L_C, samples in one window.
    coefficients : int or None
        n_C, B-spline coefficients solved per window.
    update : int or None
        n_up, coefficients kept per window.
    impulse_tolerance : float or None
        Relative threshold at which the plant's impulse response is truncated.
    """

    degree: int | None = 5
    knot_spacing: int | None = None
    window_points: int | None = None
    coefficients: int | None = None
    update: int | None = None
    impulse_tolerance: float | None = None


@dataclass(frozen=True)
class WriterSettings:
    """How the compensated command is written back as G-code.

    Attributes
    ----------
    firmware : str
        "marlin", "klipper" or "reprapfirmware".
    tolerance_mm : float
        Largest deviation allowed when decimating the 1 kHz command into G1 segments.
    max_segments_per_s : float
        Upper bound on segments per second the firmware is fed.
    """

    firmware: str = "marlin"
    tolerance_mm: float = 0.005
    max_segments_per_s: float = 400.0


@dataclass(frozen=True)
class FirmwareSettings:
    """What the printer's firmware does with moves it plans itself, and its per-move rules.

    The *normal* limits are what the writer restores before every line where the
    firmware moves by itself (homing, probing, parking, pauses, filament change,
    unknown macros, a cancelled object's jump, the end of the file); ``None`` means
    "the profile's planned value" (``[limits]``).  A limit line of the source file
    overrides them from that line on.

    Attributes
    ----------
    accel_mm_s2, travel_accel_mm_s2 : float or None
        Marlin ``M204 P`` / ``T``, Klipper ``SET_VELOCITY_LIMIT ACCEL``.
    axis_accel_mm_s2 : float or None
        Marlin / RepRapFirmware ``M201 X Y`` (per-axis maximum acceleration).
    axis_accel_z_mm_s2 : float or None
        Marlin / RepRapFirmware ``M201 Z``; None: the planned ``accel_z_mm_s2``, or where the
        profile has no Z limit (a delta: M201 Z is the third tower's) ``axis_accel_mm_s2``.
    velocity_mm_s : float or None
        Marlin ``M203 X Y``, Klipper ``VELOCITY``.
    square_corner_velocity_mm_s : float
        Klipper ``SQUARE_CORNER_VELOCITY`` (its default 5).
    minimum_cruise_ratio : float
        Klipper ``MINIMUM_CRUISE_RATIO`` (its default 0.5).
    min_segment_time_us : float
        Marlin ``M205 B`` (its default ``DEFAULT_MINSEGMENTTIME`` 20000 us).
    restore : str
        ``"values"``: restore with the limit lines above; ``"m501"`` (Marlin): ``M501``,
        the EEPROM's settings (also undoes any other setting the file changed).
    min_steps_per_segment : int
        Marlin's ``MIN_STEPS_PER_SEGMENT`` (6): a block under it on every XYZ motor is
        timed by its E distance, and under it on every axis it is dropped.
    max_extrude_cross_section_mm2 : float or None
        Klipper's ``max_extrude_cross_section``; None: its default 4 x nozzle^2.
    """

    accel_mm_s2: float | None = None
    travel_accel_mm_s2: float | None = None
    axis_accel_mm_s2: float | None = None
    axis_accel_z_mm_s2: float | None = None
    velocity_mm_s: float | None = None
    square_corner_velocity_mm_s: float = 5.0
    minimum_cruise_ratio: float = 0.5
    min_segment_time_us: float = 20000.0
    restore: str = "values"
    min_steps_per_segment: int = 6
    max_extrude_cross_section_mm2: float | None = None

    def resolved(self, planned: Any) -> FirmwareSettings:
        """A copy with every unset normal limit taken from the planned ``MotionLimits``."""
        accel = self.accel_mm_s2 if self.accel_mm_s2 is not None else planned.accel_mm_s2
        travel = planned.travel_accel_mm_s2 if planned.travel_accel_mm_s2 < float("inf") else accel
        axis = self.axis_accel_mm_s2 if self.axis_accel_mm_s2 is not None else max(accel, travel)
        z = planned.accel_z_mm_s2 if planned.accel_z_mm_s2 < float("inf") else axis
        return replace(
            self,
            accel_mm_s2=accel,
            travel_accel_mm_s2=self.travel_accel_mm_s2 if self.travel_accel_mm_s2 is not None else travel,
            axis_accel_mm_s2=axis,
            axis_accel_z_mm_s2=self.axis_accel_z_mm_s2 if self.axis_accel_z_mm_s2 is not None else z,
            velocity_mm_s=self.velocity_mm_s if self.velocity_mm_s is not None else planned.velocity_mm_s,
        )


@dataclass(frozen=True)
class ExtruderSettings:
    """The nozzle and filament (a slicer's header overrides them for its file).

    Attributes
    ----------
    nozzle_diameter_mm, filament_diameter_mm : float
    filament_density_g_cm3 : float
        The filament's density (the deposited mass on a ``[payload]`` axis).
    """

    nozzle_diameter_mm: float = 0.4
    filament_diameter_mm: float = 1.75
    #: g/cm^3: what a bed-slinger's deposited mass is computed with (PLA's 1.24 by default)
    filament_density_g_cm3: float = 1.24

    def max_extrude_cross_section_mm2(self, firmware: FirmwareSettings) -> float:
        """Klipper's limit on E per mm of XY motion times the filament area (default 4 x nozzle^2)."""
        x = firmware.max_extrude_cross_section_mm2
        return 4.0 * self.nozzle_diameter_mm ** 2 if x is None else x


@dataclass(frozen=True)
class SafetySettings:
    """Bounds that stop compensation from doing harm.

    Attributes
    ----------
    max_correction_mm : float
        Largest allowed ``|command - planned|`` (mm).
    """

    max_correction_mm: float = 0.3


@dataclass(frozen=True, eq=False)
class Profile:
    """A machine profile, validated, with its models built (see ``profiles/*.toml``).

    Attributes
    ----------
    name, path, kind, description, assumptions
        Identity; ``kind`` is one of "cartesian", "hframe", "delta";
        ``assumptions`` says which values are assumed rather than measured.
    sample_period_s : float
        The period the planner samples at and the dynamics are discretised at.
    limits : MotionLimits
        The machine's motion limits.
    junction : str
        Corner policy: "deviation", "square-corner" or "exact-stop".
    home_mm : tuple of 3 floats
        Cartesian position after G28.
    travel_min_mm, travel_max_mm : tuple of 3 floats
        The travel box (delta: the bounding box of the printable cylinder).
    kinematics : Kinematics
        ``CartesianKinematics``, ``HFrameKinematics`` or ``DeltaKinematics``.
    dynamics : CartesianDynamics or HFrameDynamics or DeltaModel
        Discretised at ``sample_period_s`` (ZOH) when loaded.
    fbs, writer, safety, firmware, extruder
        Settings groups.
    uncertainty : dict
        ``freq_tolerance``/``damping_scale`` of each dynamics table (defaults 0.10 and [0.5, 2.0]).
    payload : PayloadSettings or None
        ``[payload]``: the payload law of one axis.

    Profiles compare and hash by identity (their models hold arrays), so one can
    key a cache; ``load_profile`` returns the same object while the file is unchanged.
    """

    name: str
    path: pathlib.Path
    kind: str
    description: str
    assumptions: str
    sample_period_s: float
    limits: MotionLimits
    junction: str
    home_mm: tuple[float, float, float]
    travel_min_mm: tuple[float, float, float]
    travel_max_mm: tuple[float, float, float]
    kinematics: Any
    dynamics: Any
    fbs: FbsSettings
    writer: WriterSettings
    safety: SafetySettings
    firmware: FirmwareSettings = FirmwareSettings()
    extruder: ExtruderSettings = ExtruderSettings()
    #: per dynamics table ("x", "y", "z", "racking", "delta"): one ModeUncertainty per mode
    #: of a ``modes`` table, one for the whole table otherwise (the delta: every mode anywhere)
    uncertainty: dict[str, tuple[ModeUncertainty, ...]] = field(default_factory=dict)
    payload: PayloadSettings | None = None
    #: ``[actuators]``: the command's acceleration / velocity bounds (:mod:`.actuators`; defaults if absent)
    actuators: Any = None

    @property
    def sample_rate_hz(self) -> float:
        """``1 / sample_period_s``."""
        return 1.0 / self.sample_period_s
