"""What survives the printer's own planner: the timed G-code run through a firmware model.

``gcode-fbs simulate --firmware marlin|klipper`` compares the ideal command (the
compensated 1 kHz trajectory fed straight to the plant) with what a printer would
really execute: the timed G-code that ``process`` writes for the same mode, read
back and executed by a model of that firmware's planner (:mod:`gcode_fbs.firmware`),
with the limits the file itself sets (the writer inserts its firmware lines after
the header, and they apply as on a printer).

This module is an edge (it writes a temporary file and reads it back); the models
themselves are pure.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import tempfile
from typing import Any

import numpy as np

from .firmware import firmware_limits, run_timed_gcode

#: The firmware settings the writer's inserted lines establish (M205 B0 for Marlin;
#: SET_VELOCITY_LIMIT MINIMUM_CRUISE_RATIO=0 for Klipper), so the models run with them.
INSERTED_SETTINGS: dict[str, dict[str, float]] = {
    "marlin": {"min_segment_time_s": 0.0},
    "klipper": {"minimum_cruise_ratio": 0.0},
}


def timed_profile(profile: Any, firmware: str) -> Any:
    """``profile`` with its writer set to ``firmware`` (so the inserted lines are that firmware's)."""
    fw = firmware.lower()
    if fw not in INSERTED_SETTINGS:
        raise ValueError(f"unknown firmware {firmware!r}; choose from: {', '.join(INSERTED_SETTINGS)}")
    return dataclasses.replace(profile, writer=dataclasses.replace(profile.writer, firmware=fw))


def execute_timed(profile: Any, events: list, firmware: str, *, rest_before_s: float = 0.25,
                  settings: dict | None = None, accel_mm_s2: float | None = None):
    """Run a timed file's events (written for ``firmware``) through that firmware's planner model.

    The firmware has no path-speed limit of its own beyond the F of each G1 and the
    per-axis maxima the inserted M203 / SET_VELOCITY_LIMIT set; the file's own
    (inserted) limit lines before the first move apply on top.  ``settings`` override
    the model settings the inserted lines establish (:data:`INSERTED_SETTINGS`);
    ``accel_mm_s2`` caps the acceleration below what the file sets (a printer whose
    configuration wins over the file).  Returns the trajectory (N, 3), sampled at the
    profile's period after ``rest_before_s`` at the start, and the firmware's plan.
    """
    from .gcode.writer import INSERTED_VELOCITY_MM_S  # noqa: PLC0415

    fw = firmware.lower()
    limits = firmware_limits(profile.limits, events, velocity_mm_s=INSERTED_VELOCITY_MM_S)
    if accel_mm_s2 is not None:
        limits = limits.with_values(accel_mm_s2=accel_mm_s2, accel_x_mm_s2=accel_mm_s2, accel_y_mm_s2=accel_mm_s2)
    _, xyz, plan = run_timed_gcode(events, fw, limits, dt_s=profile.sample_period_s, rest_before_s=rest_before_s,
                                   **{**INSERTED_SETTINGS[fw], **(settings or {})})
    return np.asarray(xyz, float), plan


def firmware_command(
    profile: Any,
    src: str | os.PathLike,
    *,
    mode: str,
    firmware: str,
    options: dict | None = None,
    rest_before_s: float = 0.25,
) -> tuple[np.ndarray, dict]:
    """The XYZ trajectory (N, 3) a firmware executes for ``process --compensation mode``.

    The file is written for ``firmware`` (the profile's writer setting is replaced for
    this run, so the inserted lines are that firmware's), read back with the reader
    and executed by the firmware model (:func:`execute_timed`) at the profile's sample
    period, preceded by ``rest_before_s`` at the start position.  Returns the trajectory
    and a small dict with the segment count, the firmware's run time and its stall time.
    """
    from .gcode.reader import read_events  # noqa: PLC0415
    from .pipeline import process_file  # noqa: PLC0415

    prof = timed_profile(profile, firmware)
    with tempfile.TemporaryDirectory(prefix="gcode-fbs-fw-") as tmp:
        timed = pathlib.Path(tmp) / "timed.gcode"
        summary = process_file(src, timed, profile=prof, compensation=mode, options=dict(options or {}), force=True)
        events = list(read_events(timed, path=str(timed), home_mm=tuple(profile.home_mm)))
    xyz, plan = execute_timed(profile, events, firmware, rest_before_s=rest_before_s)
    info = {"segments": int(summary.get("segments", 0)), "firmware_s": float(plan.t_end_s),
            "stall_s": float(getattr(plan, "stall_s", 0.0))}
    return xyz, info
