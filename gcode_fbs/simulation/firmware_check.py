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

from ..firmware import firmware_limits, run_timed_gcode

#: A G1 counts as re-timed when the firmware's time for it differs from its own by more than this.
RETIME_TOLERANCE_S = 0.005
#: At most this many refused moves are listed (all are counted).
MAX_LISTED = 50

#: The firmware settings the writer's inserted lines establish (M205 B0 for Marlin;
#: SET_VELOCITY_LIMIT MINIMUM_CRUISE_RATIO=0 for Klipper), so the models run with them.
INSERTED_SETTINGS: dict[str, dict[str, float]] = {
    "marlin": {"min_segment_time_s": 0.0},
    "klipper": {"minimum_cruise_ratio": 0.0},
}


def settings_from_profile(profile: Any, firmware: str) -> dict[str, Any]:
    """The firmware-model settings a profile determines (the one place that builds them).

    Marlin: the motor map and steps per mm of the profile's kinematics
    (:func:`gcode_fbs.output.steps.profile_motors`): Cartesian motors = axes; an H-frame is
    Marlin's COREXY (|motor| = |x +- y| times steps_per_rad / r); a delta's carriages
    through the profile's inverse kinematics; E from ``steps_per_mm_e``.  Klipper: the
    extruder's nozzle and filament diameters (``[extruder]``; 0.4 / 1.75 mm until
    the profile has them) and ``[printer]`` max_velocity / max_accel (the profile's
    limits, from which Klipper derives the extrude-only limits).
    """
    fw = firmware.lower()
    if fw == "marlin":
        from ..output.steps import profile_motors  # noqa: PLC0415

        kin = profile.kinematics
        _, _, spu, _ = profile_motors(profile, np.zeros((1, 3)), np.zeros(1))
        out: dict[str, Any] = {"steps_per_mm_e": float(spu[-1])}
        if profile.kind == "hframe":
            per_mm = float(spu[0]) * abs(float(np.asarray(kin.jacobian(np.zeros(3)))[0, 0]))  # steps of phi1 per mm of x
            out.update(kinematics="corexy", steps_per_mm=(per_mm, per_mm, float(spu[2])))
        elif profile.kind == "delta":
            out.update(kinematics="delta", steps_per_mm=tuple(float(v) for v in spu[:3]),
                       joint_map=lambda xyz: profile_motors(profile, np.asarray(xyz, float))[1])
        else:
            out.update(kinematics="cartesian", steps_per_mm=tuple(float(v) for v in spu[:3]))
        return out
    if fw == "klipper":
        extruder = getattr(profile, "extruder", None)  # the [extruder] section, once profiles have it
        lim = profile.limits
        # printer.cfg's max_extrude_only_velocity / _accel: the profile's E limits where it has them (the shipped
        # printer.cfg does so; the writer times E-only G1s as trapezoids at accel_e_mm_s2: output/trapezoids.py)
        e_only = {k: float(v) for k, v in (("max_extrude_only_velocity_mm_s", lim.velocity_e_mm_s),
                                            ("max_extrude_only_accel_mm_s2", lim.accel_e_mm_s2))
                  if np.isfinite(v) and v > 0}
        return {**e_only,
            "nozzle_diameter_mm": float(getattr(extruder, "nozzle_diameter_mm", 0.4)),
            "filament_diameter_mm": float(getattr(extruder, "filament_diameter_mm", 1.75)),
            "printer_velocity_mm_s": float(profile.limits.velocity_mm_s),
            "printer_accel_mm_s2": float(profile.limits.accel_mm_s2),
        }
    raise ValueError(f"unknown firmware {firmware!r}; choose from: {', '.join(INSERTED_SETTINGS)}")


def own_times_s(moves: list, start_mm, trapezoid_accel_mm_s2: tuple[float, float] | None = None,
                rules: Any = None) -> np.ndarray:
    """Each timed G1's own duration: its XYZ length (|E| for an E-only move) over its feed.

    ``trapezoid_accel_mm_s2`` (Z, E; 0 for none): a Z-only or E-only G1 is the rest-to-rest
    trapezoid at that acceleration with its F as cruise speed (the writer's Klipper files:
    :mod:`gcode_fbs.output.trapezoids`).  ``rules`` (a ``StepRules`` with ``axis_steps_per_mm``: the
    writer's Marlin files): the XYZ length between the targets rounded to whole steps, which the writer
    sets F for, as Marlin times the move (``StepRules.marlin_lengths_mm``; the exact length where that
    rounds to no step).
    """
    if not moves:
        return np.zeros(0)
    ends = np.array([m[0] for m in moves], float)
    pts = np.vstack([np.asarray(start_mm, float)[None, :], ends])
    d = np.diff(pts, axis=0)
    xyz = np.linalg.norm(d, axis=1)
    if rules is not None and getattr(rules, "axis_steps_per_mm", None) is not None:
        rounded = rules.marlin_lengths_mm(pts)
        xyz = np.where(rounded > 0, rounded, xyz)
    de = np.array([m[2] if len(m) > 2 else 0.0 for m in moves], float)
    e = np.abs(de)
    feed = np.array([m[1] for m in moves], float)
    own = np.where(xyz > 0, xyz, e) / feed
    if trapezoid_accel_mm_s2 is not None:
        from ..output.trapezoids import trapezoid_time_s  # noqa: PLC0415

        xy = (d[:, 0] != 0) | (d[:, 1] != 0)
        for sel, length, acc in ((~xy & (d[:, 2] != 0) & (de == 0), np.abs(d[:, 2]), trapezoid_accel_mm_s2[0]),
                                 (~xy & (d[:, 2] == 0) & (de != 0), e, trapezoid_accel_mm_s2[1])):
            if sel.any() and np.isfinite(acc) and acc > 0:
                own[sel] = trapezoid_time_s(length[sel], feed[sel], acc)
    return own


def rule_report(plan: Any, moves: list, start_mm, lines: list[int], *, refusals: list | None = None,
                line_text: Any = None, tolerance_s: float = RETIME_TOLERANCE_S,
                trapezoid_accel_mm_s2: tuple[float, float] | None = None, rules: Any = None,
                dwells: Any = ()) -> dict:
    """How the firmware's per-move rules re-time a timed file: the numbers ``simulate --firmware`` reports.

    Each queued block is compared with the G1s it executes (Marlin: a dropped move's
    distance joins the next block, so the block is compared with both moves' own
    times).  ``refusals``: ``[(move index, message), ...]`` of every move the firmware
    would refuse; ``line_text(line) -> str`` gives a line's text for the worst one.
    ``dwells`` (``(moves before it, s)`` per G4): a move Marlin drops right after a G4 is the
    writer's kept G1 to a point a line needs, whose time that G4 already holds
    (``TimedGcodeWriter._marlin_drops``, ``keep_rows``): it counts no time of its own.
    """
    own = own_times_s(moves, start_mm, trapezoid_accel_mm_s2, rules)
    dropped = np.asarray(plan.info.get("dropped", ()), np.int64)
    if dropped.size and len(dwells):
        after_g4 = np.isin(dropped, np.asarray([int(m) for m, _ in dwells], np.int64))
        own[dropped[after_g4]] = 0.0
    geom = plan.geometry
    dur = plan.duration_s if len(geom) else np.zeros(0)
    src = np.asarray(geom.source, np.int64)
    first = np.concatenate(([0], src[:-1] + 1)) if src.size else np.zeros(0, np.int64)
    cum = np.concatenate(([0.0], np.cumsum(own)))
    planned = cum[src + 1] - cum[first] if src.size else np.zeros(0)
    diff = dur - planned
    retimed = np.abs(diff) > tolerance_s
    worst = None
    if diff.size:
        k = int(np.argmax(np.abs(diff)))
        ln = lines[int(src[k])] if lines else None
        worst = {"line": ln, "text": (line_text(ln) if (line_text and ln) else None),
                 "planned_s": float(planned[k]), "firmware_s": float(dur[k])}
    info = plan.info
    stopped = info.get("refused")
    rep = {
        "g1s": len(moves),
        "retimed": int(retimed.sum()),
        "retime_tolerance_s": tolerance_s,
        "worst": worst,
        "planned_total_s": float(own.sum()) + float(info.get("dwell_s", 0.0)),  # the G1s' times and the G4s'
        "dwell_s": float(info.get("dwell_s", 0.0)),
        "firmware_total_s": float(plan.t_end_s),
        "firmware_moving_s": float(dur.sum()),
        "dropped": int(np.size(info.get("dropped", ()))),
        "e_timed": int(np.sum(info.get("e_timed", np.zeros(0, bool)))),
        "e_timed_moving": int(np.sum(np.asarray(info.get("e_timed", np.zeros(len(geom), bool)), bool)
                                     & ~geom.extrude_only)) if len(geom) else 0,
        "extrude_limited": int(np.sum(info.get("extrude_limited", np.zeros(0, bool)))),
        "refused": [{"line": lines[i] if lines else None, "message": m} for i, m in (refusals or [])[:MAX_LISTED]],
        "refused_count": len(refusals or []),
        "stopped_at": stopped,
    }
    return rep


def timed_profile(profile: Any, firmware: str) -> Any:
    """``profile`` with its writer set to ``firmware`` (so the inserted lines are that firmware's)."""
    fw = firmware.lower()
    if fw not in INSERTED_SETTINGS:
        raise ValueError(f"unknown firmware {firmware!r}; choose from: {', '.join(INSERTED_SETTINGS)}")
    return dataclasses.replace(profile, writer=dataclasses.replace(profile.writer, firmware=fw))


def execute_timed(profile: Any, events: list, firmware: str, *, rest_before_s: float = 0.25,
                  settings: dict | None = None, accel_mm_s2: float | None = None, line_text: Any = None):
    """Run a timed file's events (written for ``firmware``) through that firmware's planner model.

    The firmware has no path-speed limit of its own beyond the F of each G1 and the
    per-axis maxima the inserted M203 / SET_VELOCITY_LIMIT set; the file's own
    (inserted) limit lines before the first move apply on top.  ``settings`` override
    the model settings the profile (:func:`settings_from_profile`) and the inserted
    lines establish (:data:`INSERTED_SETTINGS`); ``accel_mm_s2`` caps the acceleration
    below what the file sets (a printer whose configuration wins over the file).
    Returns the trajectory (N, 3), sampled at the profile's period after
    ``rest_before_s`` at the start, and the firmware's plan, whose
    ``info["rules"]`` is the :func:`rule_report` (``line_text(line) -> str`` names the
    worst line's text).
    """
    from ..output.writer import INSERTED_VELOCITY_MM_S  # noqa: PLC0415

    fw = firmware.lower()
    limit_events = events
    if fw == "klipper":  # Klipper has no M201 / M203 / M205 ("Unknown command"): its limits are printer.cfg's
        limit_events = [ev for ev in events if getattr(ev, "command", None) in (None, "M204", "SET_VELOCITY_LIMIT")]
    limits = firmware_limits(profile.limits, limit_events, velocity_mm_s=INSERTED_VELOCITY_MM_S)
    if accel_mm_s2 is not None:
        limits = limits.with_values(accel_mm_s2=accel_mm_s2, accel_x_mm_s2=accel_mm_s2, accel_y_mm_s2=accel_mm_s2)
    cfg = {**settings_from_profile(profile, fw), **INSERTED_SETTINGS[fw], **(settings or {})}
    _, xyz, plan = run_timed_gcode(events, fw, limits, dt_s=profile.sample_period_s, rest_before_s=rest_before_s,
                                   **cfg)
    (moves, start), lines = plan.info["timed_moves"], plan.info["lines"]  # as timed_moves(events) gives them
    dwells = plan.info["dwells"] if fw == "marlin" else ()
    refusals = None
    if fw == "klipper":
        from ..firmware.klipper import KlipperSettings, extrusion_refusals  # noqa: PLC0415

        refusals = extrusion_refusals(moves, limits, KlipperSettings(**cfg), start_mm=start)
    from ..output.step_rules import StepRules  # noqa: PLC0415

    rules = StepRules.from_profile(timed_profile(profile, fw))  # the Z / E trapezoids the writer made (Klipper)
    plan.info["rules"] = rule_report(plan, moves, start, lines, refusals=refusals, line_text=line_text,
                                     trapezoid_accel_mm_s2=(rules.trapezoid_accel_z_mm_s2,
                                                            rules.trapezoid_accel_e_mm_s2), rules=rules,
                                     dwells=dwells)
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
    and a small dict with the segment count, the firmware's run time, its stall time
    and ``rules``: the :func:`rule_report` of the file (re-timed G1s, refusals).
    """
    from ..gcode.reader import read_events  # noqa: PLC0415
    from ..pipeline import process_file  # noqa: PLC0415

    prof = timed_profile(profile, firmware)
    with tempfile.TemporaryDirectory(prefix="gcode-fbs-fw-") as tmp:
        timed = pathlib.Path(tmp) / "timed.gcode"
        summary = process_file(src, timed, profile=prof, compensation=mode, options=dict(options or {}), force=True)
        events = list(read_events(timed, path=str(timed), home_mm=tuple(profile.home_mm)))
        text = timed.read_bytes().split(b"\n")
    xyz, plan = execute_timed(profile, events, firmware, rest_before_s=rest_before_s,
                              line_text=lambda ln: text[ln - 1].decode("utf-8", "replace").strip())
    info = {"segments": int(summary.get("segments", 0)), "firmware_s": float(plan.t_end_s),
            "stall_s": float(getattr(plan, "stall_s", 0.0)), "rules": plan.info["rules"],
            "cancellation": cancellation_check(prof, events, text)}
    return xyz, info


def cancellation_check(profile: Any, events: list, text: list[bytes]) -> dict:
    """Drop each object of the timed file as the firmware would: the jumps it then plans, at which limits.

    Returns ``objects`` (:func:`gcode_fbs.cancellation.cancellation_report`), the file's
    ``normal_accel_mm_s2`` and ``ok``: every jump at no more than the normal limits.
    """
    from ..cancellation import cancellation_report, object_regions  # noqa: PLC0415
    from ..gcode.model import ObjectMark  # noqa: PLC0415

    normal = profile.firmware.resolved(profile.limits)
    regions = object_regions(ev for ev in events if isinstance(ev, ObjectMark))
    lines = [b.decode("utf-8", "replace") for b in text]
    normal_accel = max(normal.accel_mm_s2, normal.travel_accel_mm_s2)
    objects = cancellation_report(lines, regions, normal_accel) if regions else []
    return {"normal_accel_mm_s2": normal_accel, "objects": objects,
            "ok": all(o["peak_accel_mm_s2"] <= normal_accel for o in objects)}
