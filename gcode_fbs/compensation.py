"""The table of compensators: one source for the CLI's choices, validation and docs.

A compensator is a streaming object built from a profile: ``push(xyz_mm)`` takes
the next samples of the planned Cartesian nozzle trajectory (shape ``(n, 3)``,
machine coordinates, the profile's sample period) and returns the compensated
command samples that are ready (shape ``(k, 3)``, possibly ``k = 0`` while a
preview window fills); ``finish()`` returns the rest.  Over a whole run the
output has exactly as many samples as the input and sample ``i`` of the output
is the command for instant ``i``.  E is never seen by a compensator.

Entries name their builder as ``"module:function"`` so that importing this table
stays cheap and a mode's numerical code is only imported when it is used.
Builders have the signature ``builder(profile, options: dict) -> Compensator``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from .errors import CompensationError


class Compensator(Protocol):
    """Streaming compensation of a sampled Cartesian trajectory."""

    def push(self, xyz_mm: np.ndarray) -> np.ndarray: ...

    def finish(self) -> np.ndarray: ...


@dataclass(frozen=True, slots=True)
class CompensatorSpec:
    name: str
    kinds: frozenset[str]  #: machine kinds ('cartesian', 'hframe', 'delta') it supports
    builder: str  #: "module:function"
    summary: str


class Identity:
    """``--compensation none``: the planned trajectory is the command."""

    def push(self, xyz_mm: np.ndarray) -> np.ndarray:
        return np.asarray(xyz_mm, dtype=float)

    def finish(self) -> np.ndarray:
        return np.empty((0, 3))


def build_identity(profile: Any, options: dict) -> Identity:
    return Identity()


ALL_KINDS = frozenset({"cartesian", "hframe", "delta"})

TABLE: tuple[CompensatorSpec, ...] = (
    CompensatorSpec("none", ALL_KINDS, "gcode_fbs.compensation:build_identity", "no compensation: the planned motion as is"),
    # Filtered B-splines (Ch. II, App. B/C).
    CompensatorSpec("fbs", frozenset({"cartesian", "hframe"}), "gcode_fbs.fbs.builders:build_fbs", "windowed FBS per axis (on an H-frame: without racking compensation)"),
    CompensatorSpec("fbs-payload", frozenset({"cartesian"}), "gcode_fbs.fbs.payload.builder:build_fbs_payload", "bed-slinger: FBS per axis, the [payload] axis's model scheduled on the mass the print has deposited"),
    CompensatorSpec("fbs-racking", frozenset({"hframe"}), "gcode_fbs.fbs.builders:build_fbs_racking", "H-frame FBS with racking compensation, decoupled (Eq. 2.23/C.4)"),
    CompensatorSpec("fbs-robust", frozenset({"cartesian", "hframe"}), "gcode_fbs.fbs.builders:build_fbs_robust", "fbs solved over the profile's model uncertainty (multi-model least squares; the cartesian default)"),
    CompensatorSpec("fbs-racking-robust", frozenset({"hframe"}), "gcode_fbs.fbs.builders:build_fbs_racking_robust", "fbs-racking solved over the profile's model uncertainty (the H-frame default)"),
    CompensatorSpec("fbs-racking-coupled", frozenset({"hframe"}), "gcode_fbs.fbs.builders:build_fbs_racking_coupled", "H-frame FBS with racking compensation, coupled (Eq. 2.22/C.3; slower)"),
    # Delta LPV FBS (Ch. IV): joint-space windows, Cartesian in and out.
    CompensatorSpec("fbs-baseline", frozenset({"delta"}), "gcode_fbs.fbs.builders:build_fbs_baseline", "delta: LTI FBS with the model frozen at the bed centre (option baseline_at=X,Y,Z)"),
    CompensatorSpec("lpv-exact", frozenset({"delta"}), "gcode_fbs.fbs.builders:build_lpv_exact", "delta LPV FBS (a): direct model at every window point (slow)"),
    CompensatorSpec("lpv-param", frozenset({"delta"}), "gcode_fbs.fbs.builders:build_lpv_param", "delta LPV FBS (b): parameterised model at every window point"),
    CompensatorSpec("lpv-single", frozenset({"delta"}), "gcode_fbs.fbs.builders:build_lpv_single", "delta LPV FBS (c): one (median) configuration per window"),
    CompensatorSpec("lpv-switch", frozenset({"delta"}), "gcode_fbs.fbs.builders:build_lpv_switch", "delta LPV FBS (d): (c) + switching compensation (Eq. 4.10, KKT by LU)"),
    CompensatorSpec("lpv", frozenset({"delta"}), "gcode_fbs.fbs.builders:build_lpv", "delta LPV FBS (e): (d) with the window solved by QR (Eq. 4.25-4.29)"),
    CompensatorSpec("lpv-robust", frozenset({"delta"}), "gcode_fbs.fbs.builders:build_lpv_robust", "delta: lpv over the profile's uncertainty set, carriage acceleration/velocity bounded (options effort, robust_weight, model_grid_mm)"),
    # Firmware-style input shapers (Klipper's definitions), per Cartesian axis before kinematics.
    CompensatorSpec("zv", ALL_KINDS, "gcode_fbs.shapers.compensators:build_shaper_zv", "ZV input shaper per axis (baseline)"),
    CompensatorSpec("mzv", ALL_KINDS, "gcode_fbs.shapers.compensators:build_shaper_mzv", "MZV input shaper per axis (baseline)"),
    CompensatorSpec("zvd", ALL_KINDS, "gcode_fbs.shapers.compensators:build_shaper_zvd", "ZVD input shaper per axis (baseline)"),
    CompensatorSpec("ei", ALL_KINDS, "gcode_fbs.shapers.compensators:build_shaper_ei", "EI input shaper per axis (baseline)"),
    CompensatorSpec("2hump_ei", ALL_KINDS, "gcode_fbs.shapers.compensators:build_shaper_2hump_ei", "2-hump EI input shaper per axis (baseline)"),
    CompensatorSpec("3hump_ei", ALL_KINDS, "gcode_fbs.shapers.compensators:build_shaper_3hump_ei", "3-hump EI input shaper per axis (baseline)"),
)

#: What ``--compensation auto`` picks for each machine kind: the best mode it supports.
AUTO: dict[str, str] = {"cartesian": "fbs-robust", "hframe": "fbs-racking-robust", "delta": "lpv-robust"}
#: ... and for a profile with ``[payload]`` (a bed-slinger: the model follows the print's mass)
AUTO_PAYLOAD: dict[str, str] = {"cartesian": "fbs-payload"}


def spec(name: str) -> CompensatorSpec:
    for s in TABLE:
        if s.name == name:
            return s
    raise CompensationError(f"unknown compensation mode {name!r}; choose from: auto, {', '.join(names())}")


def names() -> list[str]:
    return [s.name for s in TABLE]


def resolve(name: str, kind: str, profile: Any = None) -> str:
    """Turn ``auto`` into a concrete mode and check the mode supports the machine kind.

    With ``profile`` given, ``auto`` on a profile with ``[payload]`` is :data:`AUTO_PAYLOAD`'s mode.
    """
    if name == "auto":
        name = AUTO[kind]
        if getattr(profile, "payload", None) is not None:
            name = AUTO_PAYLOAD.get(kind, name)
    s = spec(name)
    if kind not in s.kinds:
        supported = [t.name for t in TABLE if kind in t.kinds]
        raise CompensationError(
            f"compensation {name!r} does not apply to a {kind} machine; for {kind} choose from: auto, {', '.join(supported)}"
        )
    return name


def build(name: str, profile: Any, options: dict | None = None) -> Compensator:
    """Build the compensator ``name`` (or ``auto``) for ``profile``."""
    name = resolve(name, profile.kind, profile)
    module, func = spec(name).builder.split(":")
    return getattr(importlib.import_module(module), func)(profile, dict(options or {}))
