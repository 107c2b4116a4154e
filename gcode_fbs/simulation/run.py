"""Simulation as ``gcode-fbs simulate`` runs it: plan a file, compensate it per mode, run the plant, measure.

The plant simulator is :func:`gcode_fbs.dynamics.simulate.simulate_plant`, independent
of the compensators (the yardstick they are measured with).  Contour error is the
distance of the simulated nozzle from the file's path (its moves as straight
segments, arcs as their chords), over the printing (extruding) samples against the
printing moves, and over all samples against all moves; tracking error is the
distance from the planned sample at the same instant.

This module is an edge like :mod:`gcode_fbs.pipeline` (it reads the input file); the
CLI (:mod:`gcode_fbs.cli.cmd_simulate`) only parses options and prints.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import compensation as comp_table
from ..errors import GcodeFbsError
from ..gcode.model import MoveKind
from ..metrics import actuator_positions, contour_error_mm, peak_effort, summarize_um, tracking_error_mm
from ..pipeline import DEFAULT_PAD_S
from .plant import Plant

EXTRUDE = int(MoveKind.EXTRUDE)  # compared with int(move.kind) and the planner's int8 kind array


#: Reference modes that re-solve or re-evaluate the model per window: accurate but far
#: slower than real time on whole prints, so ``--compare`` leaves them out (name them
#: with ``--compensation`` to run them).
SLOW_MODES = frozenset({"fbs-racking-coupled", "lpv-exact", "lpv-param"})


def compare_modes(profile) -> list[str]:
    """``none``, the profile's best input shaper and the FBS modes it supports (slow references left out)."""
    from ..shapers import SHAPER_NAMES  # noqa: PLC0415
    from ..shapers.calibrate import best_shaper_mode  # noqa: PLC0415

    modes = ["none", best_shaper_mode(profile)]
    modes += [s.name for s in comp_table.TABLE
              if profile.kind in s.kinds and s.name not in SHAPER_NAMES and s.name != "none" and s.name not in SLOW_MODES]
    return list(dict.fromkeys(modes))


def _segments(moves) -> dict:
    starts, ends, printing = [], [], []
    for mv in moves:
        a, b = mv.start[:3], mv.end[:3]
        if a == b:
            continue
        starts.append(a)
        ends.append(b)
        printing.append(int(mv.kind) == EXTRUDE)
    return {"start": np.array(starts, float).reshape(-1, 3), "end": np.array(ends, float).reshape(-1, 3),
            "printing": np.array(printing, bool)}


def plan_file(profile, input_path, pad_s: float):
    """Plan ``input_path`` on ``profile`` with ``pad_s`` of rest before and after.

    Returns the trajectory, its positions (N, 3) and the file's path segments
    (:func:`_segments`: start, end, printing), as ``simulate`` measures against them.
    """
    from ..gcode.model import Move  # noqa: PLC0415
    from ..gcode.reader import read_events  # noqa: PLC0415
    from ..planning import plan_trajectory  # noqa: PLC0415

    moves = []

    def events():
        for ev in read_events(input_path, path=str(input_path), home_mm=tuple(profile.home_mm)):
            if isinstance(ev, Move):
                moves.append(ev)
            yield ev

    try:
        traj = plan_trajectory(events(), profile.limits, junction=profile.junction, sample_period_s=profile.sample_period_s,
                               pad_start_s=pad_s, pad_end_s=pad_s, initial_position_mm=(*profile.home_mm, 0.0),
                               keep_pieces=False)
    except GcodeFbsError as exc:
        raise exc.located(str(input_path)) from None
    planned = np.asarray(traj.xyz_mm, float)
    if planned.shape[0] == 0:
        raise GcodeFbsError("the file commands no motion", path=str(input_path))
    return traj, planned, _segments(moves)


def options_for(mode: str, options: dict) -> dict:
    """The options that apply to ``mode``: shaper settings go to the shaper modes only, the rest to the others."""
    from ..shapers import SHAPER_NAMES  # noqa: PLC0415

    if mode == "none":
        return {}
    is_shaper = mode in SHAPER_NAMES
    return {k: v for k, v in options.items() if k.startswith("shaper") == is_shaper}


def build_mode(profile, mode: str, options: dict):
    """``mode``'s compensator for ``profile``, with the options that apply to it."""
    return comp_table.build(mode, profile, options_for(mode, options))


def run_mode(profile, mode: str, planned: np.ndarray, options: dict, chunk: int = 65536,
             comp=None, payload_kg: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Compensate ``planned`` (N, 3) with ``mode`` in streaming chunks; return the command and the compute time (s).

    ``comp``: a fresh compensator from :func:`build_mode` (built here when None); building
    it is not part of the compute time.  ``payload_kg`` (N,): the deposited mass, for a
    compensator that ``takes_payload`` (``fbs-payload``).
    """
    if comp is None:
        comp = build_mode(profile, mode, options)
    t0 = time.perf_counter()
    if payload_kg is not None and getattr(comp, "takes_payload", False):
        parts = [comp.push(planned[i:i + chunk], payload_kg[i:i + chunk]) for i in range(0, planned.shape[0], chunk)]
    else:
        parts = [comp.push(planned[i:i + chunk]) for i in range(0, planned.shape[0], chunk)]
    parts.append(comp.finish())
    dt = time.perf_counter() - t0
    cmd = np.concatenate([np.asarray(p, float).reshape(-1, 3) for p in parts])
    if cmd.shape != planned.shape:
        raise GcodeFbsError(f"compensation {mode!r} returned {cmd.shape[0]} samples for {planned.shape[0]}")
    return cmd, dt


def simulate(profile, cmd: np.ndarray, plant=None) -> tuple[np.ndarray, np.ndarray | None]:
    """The independent plant simulation of ``cmd``: nozzle positions (N, 3) and, for a delta, carriage positions.

    ``plant``: a :class:`~gcode_fbs.simulation.plant.Plant` (default: ``profile``'s own).
    """
    if plant is None:
        plant = Plant(profile, profile.name)
    return plant.simulate(cmd)


def effort(profile, xyz_mm: np.ndarray) -> dict:
    """Peak actuator velocity and acceleration of a trajectory (:func:`~gcode_fbs.metrics.peak_effort`)."""
    names, q = actuator_positions(profile, xyz_mm)
    return peak_effort(q, profile.sample_period_s, names).as_dict()


def contour_errors(out: np.ndarray, kind: np.ndarray, segs: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contour error (mm) of ``out`` over all samples, over the printing samples (0 elsewhere), and the printing mask."""
    if segs["start"].shape[0]:
        ce_all = contour_error_mm(out, segs["start"], segs["end"])
    else:
        ce_all = np.zeros(out.shape[0])
    pr = segs["printing"]
    on_print = kind == EXTRUDE
    ce_print = np.zeros(out.shape[0])
    if pr.any() and on_print.any():
        ce_print[on_print] = contour_error_mm(out[on_print], segs["start"][pr], segs["end"][pr])
    return ce_all, ce_print, on_print


def evaluate(profile, planned: np.ndarray, kind: np.ndarray, segs: dict, cmd: np.ndarray,
             plant=None) -> tuple[dict, np.ndarray, np.ndarray]:
    """Simulate ``cmd`` on ``plant`` (default the profile's own) and measure it.

    Returns the report, the contour error (mm) per sample and the simulated nozzle path.
    For a delta the report also has the per-carriage acceleration figures (Tables 4.4-4.7).
    """
    out, joints = simulate(profile, cmd, plant)
    ce_all, ce_print, on_print = contour_errors(out, kind, segs)
    track = tracking_error_mm(out, planned)
    corr = tracking_error_mm(cmd, planned)
    rep = {
        "contour_printing_um": summarize_um(ce_print, on_print).as_dict(),
        "contour_all_um": summarize_um(ce_all).as_dict(),
        "tracking_um": summarize_um(track).as_dict(),
        "max_correction_um": float(corr.max() * 1e3) if corr.size else 0.0,
        "command_effort": effort(profile, cmd),
    }
    if joints is not None:
        from ..metrics_delta import carriage_acceleration_stats  # noqa: PLC0415

        kin = (plant.profile if plant is not None else profile).kinematics
        rep["carriage_acceleration"] = carriage_acceleration_stats(
            joints, kin.to_joints(planned), profile.sample_period_s, names=tuple(kin.joint_names))
    return rep, np.where(on_print, ce_print, ce_all), out


def firmware_report(profile, input_path, mode: str, options: dict, firmware: str, segs: dict, pad_s: float,
                    plant=None) -> dict:
    """Contour error of ``mode``'s timed G-code as executed by ``firmware``'s planner (all samples).

    ``written_effort``: the peak actuator velocity / acceleration of that execution (the written G1s
    decoded back into a trajectory by the firmware model).
    """
    from .firmware_check import firmware_command  # noqa: PLC0415

    xyz, info = firmware_command(profile, input_path, mode=mode, firmware=firmware, options=options_for(mode, options),
                                 rest_before_s=pad_s)
    out, _ = simulate(profile, xyz, plant)
    ce = contour_error_mm(out, segs["start"], segs["end"]) if segs["start"].shape[0] else np.zeros(out.shape[0])
    return {"firmware": firmware, "contour_all_um": summarize_um(ce).as_dict(), "written_effort": effort(profile, xyz),
            **info}


def written_effort(profile, input_path, mode: str, options: dict, pad_s: float, firmware: str | None = None) -> dict:
    """Peak actuator velocity / acceleration of ``mode``'s written G1s as ``firmware`` (default the profile's writer's) runs them.

    When ``process`` refuses the file, ``{"firmware", "error"}``: the simulation itself still runs.
    """
    from .firmware_check import INSERTED_SETTINGS, firmware_command  # noqa: PLC0415

    fw = firmware or str(getattr(profile.writer, "firmware", "marlin")).lower()
    if fw not in INSERTED_SETTINGS:
        fw = "marlin"
    try:
        xyz, _ = firmware_command(profile, input_path, mode=mode, firmware=fw, options=options_for(mode, options),
                                  rest_before_s=pad_s)
    except GcodeFbsError as exc:  # process refuses the file (e.g. a move outside the travel): no G1s to decode
        return {"firmware": fw, "error": str(exc)}
    return {"firmware": fw, **effort(profile, xyz)}


def surviving_fraction(none_ideal: float, mode_ideal: float, mode_firmware: float) -> float | None:
    """Share of the ideal error reduction that survives the firmware (1 = all, 0 = none, < 0 = worse than none)."""
    gain = none_ideal - mode_ideal
    if not gain > 0:
        return None
    return (none_ideal - mode_firmware) / gain


def pad_for(comps) -> float:
    """The rest before and after the motion: the default, or more if a compensator asks for it."""
    pad_s = DEFAULT_PAD_S
    for comp in comps:
        pad_s = max(pad_s, float(getattr(comp, "pad_s", 0.0) or 0.0))
    return pad_s


@dataclass
class SimulationRun:
    """What :func:`simulate_file` computed.

    ``report``: the ``simulate --json`` document (``input``, ``profile``, ``plant``, ``samples``,
    ``duration_s``, ``modes``: one report per mode); ``planned`` (N, 3), ``kind`` (N,) and ``segs``
    (the file's path) as measured against; ``commands``: mode -> command (N, 3); ``curves``
    (with ``keep_curves``): mode -> (simulated nozzle (N, 3), contour error (N,) mm); ``plant``: the
    plant the commands ran on (on a ``[payload]`` profile carrying the print's deposited mass).
    """

    report: dict
    planned: np.ndarray
    kind: np.ndarray
    segs: dict
    commands: dict = field(default_factory=dict)
    curves: dict = field(default_factory=dict)
    plant: Any = None


def simulate_file(profile, input_path, modes: list[str], options: dict, *, firmware: str | None = None,
                  keep_curves: bool = False, plant=None, written: bool = True) -> SimulationRun:
    """Plan ``input_path``, compensate it with each of ``modes`` (resolved names), simulate and measure.

    ``plant``: where the commands run (:func:`~gcode_fbs.simulation.plant.plant_of`; default
    ``profile``'s own).  ``written``: also decode each mode's written G1s through a firmware
    model (``firmware``, else the profile's writer's) for their peak actuator effort.
    """
    plant = plant if plant is not None else Plant(profile, profile.name)
    comps = {m: build_mode(profile, m, options) for m in modes}  # each run once, below
    pad_s = pad_for(comps.values())
    traj, planned, segs = plan_file(profile, input_path, pad_s)
    kind = np.asarray(traj.kind)
    duration_s = planned.shape[0] * profile.sample_period_s
    run = SimulationRun({}, planned, kind, segs)
    payload_kg, pay_doc = payload_schedule(profile, input_path, np.asarray(traj.e_mm), plant)
    if payload_kg is not None and getattr(plant.profile, "payload", None) is not None:
        plant = plant.with_payload(payload_kg)  # the bed carries the print: the mass-varying plant
    run.plant = plant
    results = []
    for m in modes:
        cmd, dt = run_mode(profile, m, planned, options, comp=comps.pop(m), payload_kg=payload_kg)
        rep, ce, out = evaluate(profile, planned, kind, segs, cmd, plant)
        rep = {"mode": m, **rep, "compute_s": dt,
               "realtime_factor": (duration_s / dt) if (m != "none" and dt > 0) else None}
        if pay_doc is not None:
            rep.update(early_late_um(ce, kind, pay_doc["tenth"]))
        if firmware:
            rep["firmware_run"] = firmware_report(profile, input_path, m, options, firmware, segs, pad_s, plant)
            rep["written_effort"] = {"firmware": firmware, **rep["firmware_run"]["written_effort"]}
        elif written:
            rep["written_effort"] = written_effort(profile, input_path, m, options, pad_s)
        results.append(rep)
        run.commands[m] = cmd
        if keep_curves:
            run.curves[m] = (out, ce)
    if firmware:
        none_rep = next((r for r in results if r["mode"] == "none"), None)
        if none_rep is None:  # the yardstick: the uncompensated ideal error
            _, ce_none, _ = evaluate(profile, planned, kind, segs, planned, plant)
            none_max_um = float(ce_none.max() * 1e3)
        else:
            none_max_um = none_rep["contour_all_um"]["max_um"]
        for r in results:
            r["firmware_run"]["surviving_fraction_max"] = surviving_fraction(
                none_max_um, r["contour_all_um"]["max_um"], r["firmware_run"]["contour_all_um"]["max_um"])
    run.report.update({"input": str(input_path), "profile": profile.name, "plant": plant.label,
                       "samples": int(planned.shape[0]), "duration_s": duration_s, "modes": results})
    if pay_doc is not None:
        run.report["payload"] = pay_doc
    return run


def payload_schedule(profile, input_path, e_mm: np.ndarray, plant=None) -> tuple[np.ndarray | None, dict | None]:
    """The mass the print deposits on the ``[payload]`` axis at each sample (kg), and what the report says of it.

    The filament is the file header's, else the profile's (:func:`gcode_fbs.gcode.filament.file_extruder`;
    a bad density in the header is an error naming its line).  ``(None, None)`` without ``[payload]``.
    """
    pay = getattr(profile, "payload", None)
    if pay is None or e_mm.size == 0:
        return None, None
    from ..gcode.filament import file_extruder  # noqa: PLC0415
    from ..planning.deposition import deposited_mass_kg  # noqa: PLC0415

    ext = file_extruder(input_path, profile.extruder, strict=True)
    kg = deposited_mass_kg(e_mm, ext.filament_diameter_mm, ext.filament_density_g_cm3)
    ppay = getattr(getattr(plant, "profile", profile), "payload", None) or pay
    f0, z0, _ = ppay.modes[0] if ppay.modes else (float("nan"), float("nan"), 0.0)
    f1, z1 = ppay.mode_at(f0, z0, float(kg[-1]))
    return kg, {"axis": pay.axis, "empty_mass_kg": pay.empty_mass_kg, "deposited_kg": float(kg[-1]),
                "filament_diameter_mm": ext.filament_diameter_mm, "filament_density_g_cm3": ext.filament_density_g_cm3,
                "freq_hz": [f0, f1], "damping": [z0, z1], "tenth": EARLY_LATE_FRACTION}


#: the part of the printing time "early" and "late" in the print cover (first / last tenth)
EARLY_LATE_FRACTION = 0.1


def early_late_um(ce_mm: np.ndarray, kind: np.ndarray, fraction: float = EARLY_LATE_FRACTION) -> dict:
    """Printing contour error (um) over the first and the last ``fraction`` of the printing time span."""
    idx = np.flatnonzero(kind == EXTRUDE)
    if idx.size == 0:
        return {}
    span = idx[-1] - idx[0]
    early = idx[idx <= idx[0] + fraction * span]
    late = idx[idx >= idx[-1] - fraction * span]
    return {"contour_printing_early_um": summarize_um(ce_mm[early]).as_dict(),
            "contour_printing_late_um": summarize_um(ce_mm[late]).as_dict()}
