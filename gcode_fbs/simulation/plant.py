"""The machine a command is simulated on, built per run: a profile's plant, possibly another's, possibly scaled.

``simulate`` runs each mode's command on a :class:`Plant`.  By default it is the
command profile's own model; ``--plant PROFILE`` takes another profile's model (of the
same machine kind); ``--mismatch`` builds one per grid point with
:func:`gcode_fbs.dynamics.mismatch.scale_dynamics`.  A plant that varies along the print
(e.g. a bed-slinger whose moving mass changes) implements the same two members:
``profile`` (kinematics, sample period, kind: what the measures need) and
``simulate(command) -> (nozzle (N, 3), joints (N, 3) or None)``.

Actuator coordinates for the effort figures: :func:`gcode_fbs.metrics.actuator_positions`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

import numpy as np

from ..dynamics.mismatch import scale_dynamics
from ..errors import ProfileError
from ..metrics import actuator_positions  # noqa: F401  (re-exported)

__all__ = ["Plant", "PlantLike", "actuator_positions", "plant_of"]


class PlantLike(Protocol):
    """What ``simulate`` needs of a plant (a plant varying along the print implements this too)."""

    profile: Any
    label: str

    def simulate(self, command_xyz_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]: ...

    def scaled(self, freq_scale: float = 1.0, damping_scale: float = 1.0,
               plant_mode: str | None = None) -> PlantLike: ...


@dataclasses.dataclass(frozen=True)
class Plant:
    """A linear plant: ``profile``'s kinematics with ``profile.dynamics`` (already scaled if scaled).

    Attributes
    ----------
    profile : Profile
        The profile whose kinematics and dynamics simulate (its ``dynamics`` replaced when scaled).
    label : str
        What it is, for reports (``hframe_ender5``, ``hframe_ender5 x*1.10 damping*0.5``).
    freq_scale, damping_scale : float
        The scales applied (1: nominal).
    plant_mode : str or None
        The plant mode scaled alone (None: all together).
    """

    profile: Any
    label: str
    freq_scale: float = 1.0
    damping_scale: float = 1.0
    plant_mode: str | None = None
    #: the mass on the profile's ``[payload]`` axis at each sample (kg): that axis then runs
    #: the mass-varying plant of :mod:`gcode_fbs.dynamics.payload` (None: the fixed model)
    payload_kg: np.ndarray | None = dataclasses.field(default=None, compare=False, repr=False)

    def simulate(self, command_xyz_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Nozzle positions (N, 3) for a command (N, 3) and, for a delta, the carriage positions."""
        prof = self.profile
        if prof.kind == "delta":
            from ..dynamics.delta_simulate import simulate_delta  # noqa: PLC0415

            sim = simulate_delta(prof.dynamics, prof.kinematics, command_xyz_mm)
            return np.asarray(sim.xyz_mm, float), np.asarray(sim.joints_mm, float)
        if self.payload_kg is not None and getattr(prof, "payload", None) is not None:
            from ..dynamics.payload import simulate_payload_plant  # noqa: PLC0415

            return simulate_payload_plant(prof, command_xyz_mm, self.payload_kg), None
        from ..dynamics.simulate import simulate_plant  # noqa: PLC0415

        return simulate_plant(prof, command_xyz_mm), None

    def with_payload(self, payload_kg: np.ndarray | None) -> Plant:
        """This plant with the ``[payload]`` axis carrying ``payload_kg`` (kg per sample)."""
        return dataclasses.replace(self, payload_kg=None if payload_kg is None else np.asarray(payload_kg, float))

    def scaled(self, freq_scale: float = 1.0, damping_scale: float = 1.0, plant_mode: str | None = None) -> Plant:
        """This plant with plant mode ``plant_mode`` (None: all) scaled (:mod:`gcode_fbs.dynamics.mismatch`)."""
        try:
            dyn = scale_dynamics(self.profile.dynamics, freq_scale, damping_scale, plant_mode)
        except ValueError as exc:
            raise ProfileError(f"{self.profile.name}: {exc}") from None
        what = plant_mode or "all"
        label = f"{self.label} {what} freq*{freq_scale:g} damping*{damping_scale:g}"
        prof = dataclasses.replace(self.profile, dynamics=dyn)
        pay = getattr(prof, "payload", None)
        if pay is not None and plant_mode in (None, pay.axis) and pay.modes:  # the empty axis's modes, scaled alike
            prof = dataclasses.replace(prof, payload=dataclasses.replace(
                pay, modes=tuple((f * freq_scale, z * damping_scale, g) for f, z, g in pay.modes)))
        return Plant(prof, label, freq_scale, damping_scale, plant_mode, self.payload_kg)


def plant_of(command_profile, plant_profile=None) -> Plant:
    """The plant to run ``command_profile``'s commands on: its own, or ``plant_profile``'s (same kind)."""
    prof = command_profile if plant_profile is None else plant_profile
    if prof.kind != command_profile.kind:
        raise ProfileError(f"--plant {prof.name} is a {prof.kind} machine; the commands are for a "
                           f"{command_profile.kind} machine ({command_profile.name}): choose a {command_profile.kind} profile")
    if prof.sample_period_s != command_profile.sample_period_s:
        raise ProfileError(f"--plant {prof.name} samples at {prof.sample_period_s} s, the commands at "
                           f"{command_profile.sample_period_s} s ({command_profile.name})")
    return Plant(prof, prof.name)
