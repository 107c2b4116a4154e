"""How much of the ideal error reduction survives the printer's own firmware planner.

For each shipped H-frame sample (``sample_gcode/hframe_rectangle_*.gcode``):

1. *ideal*: the planned 1 kHz trajectory, compensated (or not) and fed straight
   to the plant simulator: the numbers ``gcode-fbs simulate`` reports;
2. *firmware*: the timed G-code ``gcode-fbs process`` writes for the same mode and
   that firmware (its inserted limit lines included), read back, executed by a model
   of the firmware's planner (:mod:`gcode_fbs.firmware`) with the limits the file
   sets, and that 1 kHz trajectory fed to the same plant: what
   ``gcode-fbs simulate --firmware`` reports, with the firmware settings below
   open to "what if" changes.

Contour error is the distance of the simulated nozzle from the file's path (all
samples: the rectangles do not extrude).  The surviving fraction of a mode is
``(E_none_ideal - E_mode_firmware) / (E_none_ideal - E_mode_ideal)`` on the RMS and
on the maximum contour error (1.0 = everything survives, 0 = nothing, < 0 = worse than
none; issue 15's target: 0.9 on both).  The *file* columns are the written G1s as a command of
their own (each at one speed for its own time, G4s as rests; ``firmware.base.written_plan``)
through the same plant: what the file itself keeps, before any firmware plans it.

Defaults are what the inserted lines establish (Marlin M205 B0; Klipper
MINIMUM_CRUISE_RATIO=0 and the file's SQUARE_CORNER_VELOCITY) and the Marlin model's
serial line rate, as ``simulate --firmware`` uses them; the flags change them as a
printer that ignores or overrides those lines (or reads from SD) would:

    python benchmarks/bench_firmware.py [--mode auto] [--accel-mm-s2 A] [--klipper-cruise-ratio C]
        [--klipper-scv V] [--marlin-min-segment-time-s T] [--marlin-line-rate R]
        [--tolerance-mm X] [--max-segments-per-s Y] [--samples FILE ...]
        [--rules-only] [--rules-samples PROFILE=FILE ...]

A second table is the firmwares' per-move rule check (``firmware_check.rule_report``,
what ``simulate --firmware`` prints): for each shipped profile and a shipped sample of
its kind (extruding ones, so E rules apply), and for each firmware, how many timed
G1s the firmware re-times by more than 5 ms (Marlin's MIN_STEPS_PER_SEGMENT rules,
E limits; Klipper's extrude-only limits), the worst one, the total time planned (the G1s'
own times and the G4s the writer puts where Marlin would drop a G1) vs executed and the
moves Klipper refuses.  ``--rules-samples hframe_ender5=cube.gcode``
adds files (a real slicer file, for instance; a ``.gz`` one is decompressed into a temporary
folder first).  ``--rules-all`` checks every shipped sample and every slicer file in
``tests/data/gcode`` on every shipped profile whose writer is Marlin, Marlin only (a file
outside a profile's travel or reach is reported as not processed).
"""

from __future__ import annotations

import argparse
import gzip
import math
import pathlib
import sys
import tempfile

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]

from gcode_fbs import compensation as comp_table  # noqa: E402
from gcode_fbs.errors import GcodeFbsError  # noqa: E402
from gcode_fbs.firmware import timed_dwells, timed_moves  # noqa: E402
from gcode_fbs.firmware.base import sample_plan, written_plan  # noqa: E402
from gcode_fbs.gcode.reader import read_events  # noqa: E402
from gcode_fbs.metrics import contour_error_mm  # noqa: E402
from gcode_fbs.output.step_rules import StepRules  # noqa: E402
from gcode_fbs.pipeline import (
    DEFAULT_PAD_S,  # noqa: E402
    process_file,  # noqa: E402
)
from gcode_fbs.profiles import load_profile  # noqa: E402
from gcode_fbs.simulation import build_mode, plan_file, run_mode, simulate, surviving_fraction  # noqa: E402
from gcode_fbs.simulation.firmware_check import (  # noqa: E402
    execute_timed,
    firmware_command,
    own_times_s,
    timed_profile,
)
from gcode_fbs.simulation.report import rules_lines  # noqa: E402


def _peak_rate(plan) -> float:
    """Most segments started in any 0.1 s window, per second."""
    t = plan.t_start_s
    if t.size < 2:
        return float(t.size)
    k = np.searchsorted(t, t + 0.1, side="left") - np.arange(t.size)
    return float(k.max() / 0.1)


def _rms_max(e: np.ndarray) -> tuple[float, float]:
    return float(np.sqrt(np.mean(e * e))), float(e.max())


def _ideal(profile, src: pathlib.Path, modes: list[str]):
    """(RMS, max) contour error (mm) of each mode's ideal command, the path segments and the rest used (s)."""
    comps = {m: build_mode(profile, m, {}) for m in modes}
    pad_s = max([DEFAULT_PAD_S] + [float(getattr(c, "pad_s", 0.0) or 0.0) for c in comps.values()])
    _, planned, segs = plan_file(profile, src, pad_s)
    err = {}
    floor = {}
    for m in modes:
        cmd, _ = run_mode(profile, m, planned, {}, comp=comps[m])
        out, _ = simulate(profile, cmd)
        err[m] = _rms_max(contour_error_mm(out, segs["start"], segs["end"]))
        for fw, xyz in _step_floors(profile, cmd).items():
            out, _ = simulate(profile, xyz)
            floor[m, fw] = _rms_max(contour_error_mm(out, segs["start"], segs["end"]))
    return err, segs, pad_s, floor


def _step_floors(profile, cmd: np.ndarray) -> dict:
    """The mode's ideal command, clamped onto the travel, as each firmware's steps can carry it (the step
    floor, no G1s written):
    Marlin: block ends where an axis crosses a whole step, targets rounded to whole steps, blocks of fewer than
    MIN_STEPS_PER_SEGMENT XYZ motor steps dropped (firmware.marlin_steps.marlin_step_floor); Klipper: each motor
    stepped at its half-step crossings and decoded through them, as klippy's steps are
    (firmware.klippy_steps.klipper_step_floor; corexy only)."""
    from gcode_fbs.firmware.klippy_steps import klipper_step_floor  # noqa: PLC0415
    from gcode_fbs.firmware.marlin import MarlinSettings  # noqa: PLC0415
    from gcode_fbs.firmware.marlin_steps import marlin_step_floor  # noqa: PLC0415
    from gcode_fbs.safety import clamp_to_travel  # noqa: PLC0415
    from gcode_fbs.simulation.firmware_check import settings_from_profile  # noqa: PLC0415

    # onto the travel as the writer clamps it (safety.guard_chunk): no file can command outside it
    cmd, _ = clamp_to_travel(cmd, profile.travel_min_mm, profile.travel_max_mm,
                             epsilon_mm=float(profile.safety.max_correction_mm))
    st = settings_from_profile(profile, "marlin")
    min_steps = int(getattr(profile.firmware, "min_steps_per_segment", MarlinSettings.min_steps_per_segment))
    spm = np.asarray(st["steps_per_mm"], float)
    out = {"marlin": marlin_step_floor(cmd, spm, min_steps, st["kinematics"]),
           # what sets it: the same with blocks of one step (no MIN_STEPS_PER_SEGMENT), and with 4x finer steps
           "marlin 1 step": marlin_step_floor(cmd, spm, 1, st["kinematics"]),
           "marlin steps/4": marlin_step_floor(cmd, 4 * spm, min_steps, st["kinematics"])}
    if st["kinematics"] == "corexy":
        out["klipper"] = klipper_step_floor(cmd, profile.sample_period_s, spm[0], spm[2], tuple(profile.home_mm))[0]
        out["klipper steps/4"] = klipper_step_floor(cmd, profile.sample_period_s, 4 * spm[0], 4 * spm[2],
                                                    tuple(profile.home_mm))[0]
    return out


def _firmware_run(profile, src: pathlib.Path, mode: str, firmware: str, segs: dict, pad_s: float, tmp: str,
                  writer_opts: dict, settings: dict, accel_mm_s2: float | None):
    prof = timed_profile(profile, firmware)
    timed = pathlib.Path(tmp) / f"{src.stem}_{mode}_{firmware}.gcode"
    summary = process_file(src, timed, profile=prof, compensation=mode, options=dict(writer_opts), force=True)
    events = list(read_events(timed, path=str(timed), home_mm=tuple(profile.home_mm)))
    xyz, plan = execute_timed(profile, events, firmware, rest_before_s=pad_s, settings=settings,
                              accel_mm_s2=accel_mm_s2)
    out, _ = simulate(profile, xyz)
    info = {"segments": int(summary["segments"]), "stall_s": float(plan.stall_s),
            "slowed": int(np.sum(plan.info.get("slowed", np.zeros(0, bool)))), "peak_rate_per_s": _peak_rate(plan)}
    out_f, _ = simulate(profile, _file_command(profile, prof, events, pad_s))
    info["file"] = _rms_max(contour_error_mm(out_f, segs["start"], segs["end"]))
    return _rms_max(contour_error_mm(out, segs["start"], segs["end"])), info


def _file_command(profile, prof, events, pad_s: float) -> np.ndarray:
    """The written G1s as a command of their own: each G1 at one speed for its own time (its step-rounded
    length over its F for Marlin, a Z-only / E-only G1's trapezoid for Klipper), each G4 a rest, ``pad_s`` of
    rest before and after (firmware.base.written_plan): what survives the file before any firmware plans it."""
    rules = StepRules.from_profile(prof)
    moves, start, _ = timed_moves(events)
    own = own_times_s(moves, start, (rules.trapezoid_accel_z_mm_s2, rules.trapezoid_accel_e_mm_s2), rules)
    _, xyz = sample_plan(written_plan(moves, own, start, timed_dwells(events)), profile.sample_period_s)
    n = int(round(pad_s / profile.sample_period_s))
    return np.vstack([np.repeat(xyz[:1], n, axis=0), xyz, np.repeat(xyz[-1:], n, axis=0)])


def _floor_frac(ideal: dict, mode: str, v) -> list[float]:
    """Surviving fractions (RMS, max) of a floor ``v`` (nan where there is none or no reduction)."""
    fr = [None if v is None else surviving_fraction(ideal["none"][k], ideal[mode][k], v[k]) for k in (0, 1)]
    return [float("nan") if x is None else x for x in fr]


#: (profile, shipped sample) pairs of the rule table: each profile with an extruding sample of its kind.
RULE_CASES = [("hframe_ender5", "hframe_rectangle_print.gcode"), ("cartesian_generic", "hframe_rectangle_print.gcode"),
              ("delta_mp_pro", "delta_square_print.gcode")]


def _plain(src: pathlib.Path, tmp: str) -> pathlib.Path:
    """``src``, or a decompressed copy of it in ``tmp`` when it ends in ``.gz``."""
    if src.suffix != ".gz":
        return src
    out = pathlib.Path(tmp) / src.stem
    if not out.exists():
        with gzip.open(src, "rb") as f:
            out.write_bytes(f.read())
    return out


def all_marlin_cases() -> list[tuple[str, pathlib.Path]]:
    """Every shipped sample and slicer test file on every shipped profile written for Marlin."""
    files = sorted((ROOT / "sample_gcode").glob("*.gcode")) + sorted((ROOT / "tests" / "data" / "gcode").glob("*.gcode*"))
    names = sorted(p.stem for p in (ROOT / "profiles").glob("*.toml"))
    return [(n, f) for f in files for n in names if load_profile(n).writer.firmware == "marlin"]


def rules_table(cases: list[tuple[str, pathlib.Path]], mode: str, writer_opts: dict,
                firmwares: tuple[str, ...] = ("marlin", "klipper")) -> None:
    """Print the firmware rule check of each (profile, file) for each firmware."""
    print("firmware per-move rules (timed G-code of `process --compensation " + mode + "`):")
    with tempfile.TemporaryDirectory(prefix="bench-fw-gz-") as tmp:
        for prof_name, src in cases:
            _rules_case(prof_name, _plain(src, tmp), mode, writer_opts, firmwares)


def _rules_case(prof_name: str, src: pathlib.Path, mode: str, writer_opts: dict, firmwares: tuple[str, ...]) -> None:
    profile = load_profile(prof_name)
    try:
        m = comp_table.resolve(mode, profile.kind)
    except GcodeFbsError as exc:  # e.g. fbs-racking on a Cartesian profile
        print(f"  {src.name} on {prof_name}: {exc}", flush=True)
        return
    for fw in firmwares:
        try:
            _, info = firmware_command(profile, src, mode=m, firmware=fw, options=dict(writer_opts))
        except GcodeFbsError as exc:
            print(f"  {src.name} on {prof_name} ({m}), {fw}: not processed: {exc}", flush=True)
            break
        for ln in rules_lines(f"{src.name} on {prof_name} ({m}), {fw}", info["rules"]):
            print("  " + ln, flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", default="auto", help="compensation mode compared against none")
    ap.add_argument("--accel-mm-s2", type=float, default=None,
                    help="cap the firmware's acceleration below what the file sets (default: the file's)")
    ap.add_argument("--klipper-cruise-ratio", type=float, default=None,
                    help="Klipper minimum_cruise_ratio (default: the inserted 0)")
    ap.add_argument("--klipper-scv", type=float, default=None,
                    help="Klipper square_corner_velocity, mm/s (default: the file's SET_VELOCITY_LIMIT)")
    ap.add_argument("--marlin-min-segment-time-s", type=float, default=None,
                    help="Marlin M205 B (default: the inserted 0)")
    ap.add_argument("--marlin-line-rate", type=float, default=None,
                    help="lines/s reaching Marlin's planner (default: the model's 115200-baud serial, 360; inf: SD card)")
    ap.add_argument("--tolerance-mm", type=float, default=None, help="writer decimation tolerance (default: profile)")
    ap.add_argument("--max-segments-per-s", type=float, default=None, help="writer segment-rate cap (default: profile)")
    ap.add_argument("--samples", nargs="*", default=None)
    ap.add_argument("--rules-only", action="store_true", help="print the firmware rule table only")
    ap.add_argument("--no-rules", action="store_true", help="leave the firmware rule table out")
    ap.add_argument("--rules-all", action="store_true",
                    help="rule table only: every shipped sample and slicer test file on every Marlin profile, Marlin")
    ap.add_argument("--rules-samples", nargs="*", default=[], metavar="PROFILE=FILE",
                    help="more (profile, file) pairs for the rule table")
    args = ap.parse_args(argv)
    profile = load_profile("hframe_ender5")
    mode = comp_table.resolve(args.mode, profile.kind)
    files = [pathlib.Path(s) for s in args.samples] if args.samples else sorted((ROOT / "sample_gcode").glob("hframe_rectangle_*.gcode"))
    writer_opts = {}
    if args.tolerance_mm is not None:
        writer_opts["tolerance_mm"] = args.tolerance_mm
    if args.max_segments_per_s is not None:
        writer_opts["max_segments_per_s"] = args.max_segments_per_s
    cases = [(p, ROOT / "sample_gcode" / f) for p, f in RULE_CASES]
    for pair in args.rules_samples:
        prof_name, _, path = pair.partition("=")
        cases.append((prof_name, pathlib.Path(path)))
    if args.rules_all:
        rules_table(all_marlin_cases() + cases[len(RULE_CASES):], args.mode, writer_opts, ("marlin",))
        return 0
    if args.rules_only:
        rules_table(cases, args.mode, writer_opts)
        return 0
    fw_settings = {"marlin": {}, "klipper": {}}
    if args.marlin_line_rate is not None:
        fw_settings["marlin"]["max_segments_per_s"] = args.marlin_line_rate
    if args.marlin_min_segment_time_s is not None:
        fw_settings["marlin"]["min_segment_time_s"] = args.marlin_min_segment_time_s
    if args.klipper_cruise_ratio is not None:
        fw_settings["klipper"]["minimum_cruise_ratio"] = args.klipper_cruise_ratio
    if args.klipper_scv is not None:
        fw_settings["klipper"]["square_corner_velocity_mm_s"] = args.klipper_scv
    print(f"profile {profile.name}; mode {mode} vs none; firmware acceleration "
          f"{'the file' + chr(39) + 's' if args.accel_mm_s2 is None else f'capped at {args.accel_mm_s2:g} mm/s^2'}; "
          f"settings over the inserted ones: {fw_settings}; "
          f"writer tolerance {writer_opts.get('tolerance_mm', profile.writer.tolerance_mm):g} mm, "
          f"cap {writer_opts.get('max_segments_per_s', profile.writer.max_segments_per_s):g} segments/s")
    print("contour error RMS / max, um (ideal = planned trajectory straight into the plant); surviving RMS / max")
    print("step floor: the mode's ideal command (clamped onto the travel) as the firmware's steps carry it, no G1s "
          "written (Marlin: whole-step targets, blocks of >= MIN_STEPS_PER_SEGMENT motor steps; Klipper: half-step crossings, decoded as "
          "klippy's steps); its fraction is the best any file can keep")
    head = (f"{'sample':<28} {'firmware':<8} {'none ideal':>13} {mode + ' ideal':>18} {'step floor':>13} {'(floor)':>11} "
            f"{'none fw':>13} {mode + ' fw':>15} "
            f"{'surviving':>11} {mode + ' file':>15} {'(file)':>11}  notes")
    print(head)
    print("-" * len(head))
    worst = math.inf
    with tempfile.TemporaryDirectory(prefix="bench-fw-") as tmp:
        for src in files:
            ideal, segs, pad_s, floor = _ideal(profile, src, ["none", mode])
            for fw in ("marlin", "klipper"):
                run = (segs, pad_s, tmp, writer_opts, fw_settings[fw], args.accel_mm_s2)
                f_none, _ = _firmware_run(profile, src, "none", fw, *run)
                f_mode, info = _firmware_run(profile, src, mode, fw, *run)
                fr = [surviving_fraction(ideal["none"][k], ideal[mode][k], f_mode[k]) for k in (0, 1)]
                fr = [float("nan") if v is None else v for v in fr]
                ff = [surviving_fraction(ideal["none"][k], ideal[mode][k], info["file"][k]) for k in (0, 1)]
                ff = [float("nan") if v is None else v for v in ff]
                worst = min(worst, *fr)
                fl = floor.get((mode, fw))

                flf = _floor_frac(ideal, mode, fl)
                detail = "; ".join(f"floor {k.split(' ', 1)[1]} {'%.2f/%.2f' % tuple(_floor_frac(ideal, mode, v))}"
                                   for (m_, k), v in floor.items() if m_ == mode and k.startswith(fw + " "))
                notes = (f"{info['segments']} segs (peak {info['peak_rate_per_s']:.0f}/s), stall {info['stall_s']:.2f} s"
                         + (f"; {detail}" if detail else ""))
                if info["slowed"]:
                    notes += f", {info['slowed']} slowed"
                um = lambda v: f"{v[0] * 1e3:.1f}/{v[1] * 1e3:.1f}"  # noqa: E731
                print(f"{src.stem:<28} {fw:<8} {um(ideal['none']):>13} {um(ideal[mode]):>18} "
                      f"{'-' if fl is None else um(fl):>13} {flf[0]:>5.2f}/{flf[1]:<5.2f} "
                      f"{um(f_none):>13} {um(f_mode):>15} {fr[0]:>5.2f}/{fr[1]:<5.2f} {um(info['file']):>15} "
                      f"{ff[0]:>5.2f}/{ff[1]:<5.2f}  {notes}", flush=True)
    print(f"worst surviving fraction: {worst:.2f} (target >= 0.90, RMS and max)")
    if not args.no_rules:
        rules_table(cases, args.mode, writer_opts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
