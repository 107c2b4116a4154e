"""``gcode-fbs simulate``: plan a file, compensate it with each mode, run the plant simulator, report errors.

The plant simulator is :func:`gcode_fbs.dynamics.simulate.simulate_plant`, independent
of the compensators (the yardstick they are measured with).  Contour error is the
distance of the simulated nozzle from the file's path (its moves as straight
segments, arcs as their chords), over the printing (extruding) samples against the
printing moves, and over all samples against all moves; tracking error is the
distance from the planned sample at the same instant.
"""

from __future__ import annotations

import json
import math
import time

import click
import numpy as np

from .. import compensation as comp_table
from ..errors import GcodeFbsError
from ..gcode.model import MoveKind
from ..metrics import contour_error_mm, summarize_um, tracking_error_mm
from ..pipeline import DEFAULT_PAD_S
from ._options import parse_options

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
             comp=None) -> tuple[np.ndarray, float]:
    """Compensate ``planned`` (N, 3) with ``mode`` in streaming chunks; return the command and the compute time (s).

    ``comp``: a fresh compensator from :func:`build_mode` (built here when None); building
    it is not part of the compute time.
    """
    if comp is None:
        comp = build_mode(profile, mode, options)
    t0 = time.perf_counter()
    parts = [comp.push(planned[i:i + chunk]) for i in range(0, planned.shape[0], chunk)]
    parts.append(comp.finish())
    dt = time.perf_counter() - t0
    cmd = np.concatenate([np.asarray(p, float).reshape(-1, 3) for p in parts])
    if cmd.shape != planned.shape:
        raise GcodeFbsError(f"compensation {mode!r} returned {cmd.shape[0]} samples for {planned.shape[0]}")
    return cmd, dt


def simulate(profile, cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """The independent plant simulation of ``cmd``: nozzle positions (N, 3) and, for a delta, carriage positions."""
    if profile.kind == "delta":
        from ..dynamics.delta_simulate import simulate_delta  # noqa: PLC0415

        sim = simulate_delta(profile.dynamics, profile.kinematics, cmd)
        return np.asarray(sim.xyz_mm, float), np.asarray(sim.joints_mm, float)
    from ..dynamics.simulate import simulate_plant  # noqa: PLC0415

    return simulate_plant(profile, cmd), None


def evaluate(profile, planned: np.ndarray, kind: np.ndarray, segs: dict, cmd: np.ndarray) -> tuple[dict, np.ndarray, np.ndarray]:
    """Simulate ``cmd`` on the profile's plant and measure it.

    Returns the report, the contour error (mm) per sample and the simulated nozzle path.
    For a delta the report also has the per-carriage acceleration figures (Tables 4.4-4.7).
    """
    out, joints = simulate(profile, cmd)
    if segs["start"].shape[0]:
        ce_all = contour_error_mm(out, segs["start"], segs["end"])
    else:
        ce_all = np.zeros(out.shape[0])
    pr = segs["printing"]
    on_print = kind == EXTRUDE
    ce_print = np.zeros(out.shape[0])
    if pr.any() and on_print.any():
        ce_print[on_print] = contour_error_mm(out[on_print], segs["start"][pr], segs["end"][pr])
    track = tracking_error_mm(out, planned)
    corr = tracking_error_mm(cmd, planned)
    rep = {
        "contour_printing_um": summarize_um(ce_print, on_print).as_dict(),
        "contour_all_um": summarize_um(ce_all).as_dict(),
        "tracking_um": summarize_um(track).as_dict(),
        "max_correction_um": float(corr.max() * 1e3) if corr.size else 0.0,
    }
    if joints is not None:
        from ..metrics_delta import carriage_acceleration_stats  # noqa: PLC0415

        rep["carriage_acceleration"] = carriage_acceleration_stats(
            joints, profile.kinematics.to_joints(planned), profile.sample_period_s, names=tuple(profile.kinematics.joint_names))
    return rep, np.where(on_print, ce_print, ce_all), out


def firmware_report(profile, input_path, mode: str, options: dict, firmware: str, segs: dict, pad_s: float) -> dict:
    """Contour error of ``mode``'s timed G-code as executed by ``firmware``'s planner (all samples)."""
    from ..firmware_check import firmware_command  # noqa: PLC0415

    xyz, info = firmware_command(profile, input_path, mode=mode, firmware=firmware, options=options_for(mode, options),
                                 rest_before_s=pad_s)
    out, _ = simulate(profile, xyz)
    ce = contour_error_mm(out, segs["start"], segs["end"]) if segs["start"].shape[0] else np.zeros(out.shape[0])
    return {"firmware": firmware, "contour_all_um": summarize_um(ce).as_dict(), **info}


def surviving_fraction(none_ideal: float, mode_ideal: float, mode_firmware: float) -> float | None:
    """Share of the ideal error reduction that survives the firmware (1 = all, 0 = none, < 0 = worse than none)."""
    gain = none_ideal - mode_ideal
    if not gain > 0:
        return None
    return (none_ideal - mode_firmware) / gain


def _fmt(v: float) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f}"


def _table(results: list[dict], duration_s: float) -> str:
    head = ("mode", "print RMS", "print max", "all RMS", "all max", "track RMS", "track max", "max corr", "time s", "x real time")
    rows = [head]
    for r in results:
        rows.append((r["mode"], _fmt(r["contour_printing_um"]["rms_um"]), _fmt(r["contour_printing_um"]["max_um"]),
                     _fmt(r["contour_all_um"]["rms_um"]), _fmt(r["contour_all_um"]["max_um"]),
                     _fmt(r["tracking_um"]["rms_um"]), _fmt(r["tracking_um"]["max_um"]), _fmt(r["max_correction_um"]),
                     f"{r['compute_s']:.3f}", "-" if r["realtime_factor"] is None else f"{r['realtime_factor']:.0f}"))
    w = [max(len(row[i]) for row in rows) for i in range(len(head))]
    lines = [f"errors in um (contour: distance from the file's path; print = extruding samples); motion {duration_s:.2f} s"]
    for k, row in enumerate(rows):
        lines.append("  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(row)))
        if k == 0:
            lines.append("  ".join("-" * x for x in w))
    return "\n".join(lines)


def _carriage_table(results: list[dict]) -> str:
    lines = ["carriage acceleration, simulated minus desired, RMS / max in mm/s^2 (Tables 4.4-4.7 measure)"]
    for r in results:
        stats = r.get("carriage_acceleration") or {}
        cells = [f"{n} {v['error_rms_mm_s2']:.0f}/{v['error_max_mm_s2']:.0f}" for n, v in stats.items()]
        lines.append(f"  {r['mode']:<20} " + "   ".join(cells))
    return "\n".join(lines)


def _firmware_table(results: list[dict], firmware: str) -> str:
    lines = [f"through the {firmware} planner model (the timed G-code as a printer runs it), all samples, um:",
             f"  {'mode':<20} {'ideal max':>10} {'fw RMS':>8} {'fw max':>8} {'survives':>9} {'G1s':>7}"]
    for r in results:
        fw = r["firmware_run"]
        frac = fw.get("surviving_fraction_max")
        lines.append(f"  {r['mode']:<20} {r['contour_all_um']['max_um']:>10.2f} {fw['contour_all_um']['rms_um']:>8.2f} "
                     f"{fw['contour_all_um']['max_um']:>8.2f} {'-' if frac is None else f'{frac:.2f}':>9} {fw['segments']:>7}")
    lines.append(f"the {firmware} per-move rules (a G1 is re-timed when the firmware's time differs from its own):")
    for r in results:
        rules = r["firmware_run"].get("rules")
        if rules:
            lines.extend("  " + ln for ln in rules_lines(r["mode"], rules))
    for r in results:
        lines.extend(cancellation_lines(r["mode"], r["firmware_run"].get("cancellation")))
    return "\n".join(lines)


def cancellation_lines(label: str, check: dict) -> list[str]:
    """The cancellation check (:func:`gcode_fbs.firmware_check.cancellation_check`) in a few lines of text."""
    if not check or not check.get("objects"):
        return []
    out = [f"{label}: each object cancelled in turn (its moves skipped as the firmware does), the jumps the firmware "
           f"then plans itself (normal acceleration {check['normal_accel_mm_s2']:g} mm/s^2):"]
    for o in check["objects"]:
        flag = "ok" if o["peak_accel_mm_s2"] <= check["normal_accel_mm_s2"] else "ABOVE THE NORMAL LIMITS"
        out.append(f"  {o['object']}: {o['jumps']} jumps, longest {o['longest_jump_mm']:.1f} mm, at up to "
                   f"{o['peak_accel_mm_s2']:g} mm/s^2 ({flag}" + (f", line {o['worst_line']})" if o["worst_line"] else ")"))
    return out


def rules_lines(label: str, rules: dict) -> list[str]:
    """The firmware rule check (:func:`gcode_fbs.firmware_check.rule_report`) in a few lines of text."""
    tol_ms = rules["retime_tolerance_s"] * 1e3
    out = [f"{label}: {rules['retimed']} of {rules['g1s']} G1s re-timed by > {tol_ms:g} ms; time planned "
           f"{rules['planned_total_s']:.2f} s, firmware {rules['firmware_total_s']:.2f} s; "
           f"{rules['dropped']} dropped, {rules['e_timed']} timed by E ({rules.get('e_timed_moving', 0)} of them with "
           f"XYZ motion), {rules['extrude_limited']} extrude-limited, "
           f"{rules.get('refused_count', len(rules['refused']))} refused"]
    w = rules.get("worst")
    if w and w["line"] is not None:
        out.append(f"  worst: line {w['line']} {w['text'] or ''!s}: planned {w['planned_s'] * 1e3:.1f} ms, "
                   f"firmware {w['firmware_s'] * 1e3:.1f} ms")
    stop = rules.get("stopped_at")
    if stop:
        out.append(f"  the firmware stops at line {stop['line']}: {stop['message'].splitlines()[0]}")
    return out


def _plot(path: str, planned: np.ndarray, t_s: np.ndarray, curves: dict) -> None:
    try:
        import matplotlib  # noqa: PLC0415

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # noqa: PLC0415
    except ImportError:
        raise GcodeFbsError("--plot needs matplotlib: pip install 'gcode-fbs[plot]'") from None
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(9, 9))
    ax0.plot(planned[:, 0], planned[:, 1], "k-", lw=0.8, label="planned path")
    for mode, (out, ce) in curves.items():
        ax0.plot(out[:, 0], out[:, 1], lw=0.8, label=f"simulated: {mode}")
        ax1.plot(t_s, ce * 1e3, lw=0.8, label=mode)
    ax0.set_xlabel("x [mm]")
    ax0.set_ylabel("y [mm]")
    ax0.set_aspect("equal", adjustable="datalim")
    ax0.legend(fontsize=8)
    ax1.set_xlabel("time [s]")
    ax1.set_ylabel("contour error [um]")
    ax1.set_yscale("symlog", linthresh=1.0)
    ax1.legend(fontsize=8)
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=120)
    except OSError as exc:
        raise GcodeFbsError(f"cannot write the plot: {exc}", path=path) from None
    finally:
        plt.close(fig)


@click.command("simulate")
@click.argument("input_path", metavar="INPUT", type=click.Path(exists=True, dir_okay=False))
@click.option("--profile", "profile_name", required=True, help="Machine profile: a shipped name or a .toml path.")
@click.option("--compensation", "modes_csv", default="auto", show_default=True,
              help="Comma-separated modes to simulate (auto = the best for the machine).")
@click.option("--compare", is_flag=True, help="Simulate none, the best input shaper and every FBS mode the profile supports.")
@click.option("--option", "option_pairs", multiple=True, metavar="KEY=VALUE",
              help="Setting for the compensators (e.g. knot_spacing=4, window_points=auto); repeatable.")
@click.option("--shaper-freq", default=None, metavar="X[,Y]",
              help="Input-shaper frequencies in Hz for the shaper modes (default: the profile's modes).")
@click.option("--shaper-damping", type=float, default=None, help="Input-shaper design damping ratio.")
@click.option("--baseline-at", default=None, metavar="X,Y,Z",
              help="Delta fbs-baseline: where the frozen model is taken (default the bed centre).")
@click.option("--firmware", type=click.Choice(["marlin", "klipper"]), default=None,
              help="Also run each mode's timed G-code through a model of this firmware's planner and report "
                   "the contour error that survives.")
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON.")
@click.option("--plot", "plot_path", default=None, type=click.Path(dir_okay=False),
              help="Draw the path and the contour error along it per mode (needs matplotlib).")
def command(input_path, profile_name, modes_csv, compare, option_pairs, shaper_freq, shaper_damping, baseline_at,
            firmware, as_json, plot_path):
    """Simulate INPUT on the profile's machine with each compensation mode and report the errors."""
    from ..profiles import load_profile  # noqa: PLC0415
    from ..shapers import shaper_options_from_cli  # noqa: PLC0415

    profile = load_profile(profile_name)
    options = parse_options(option_pairs)
    options.update(shaper_options_from_cli(shaper_freq, shaper_damping))
    if baseline_at is not None:
        options["baseline_at"] = baseline_at
    if compare:
        modes = compare_modes(profile)
    else:
        modes = [m.strip() for m in modes_csv.split(",") if m.strip()]
        if not modes:
            raise click.BadParameter("no mode given", param_hint="--compensation")
    modes = list(dict.fromkeys(comp_table.resolve(m, profile.kind, profile) for m in modes))
    comps = {m: build_mode(profile, m, options) for m in modes}  # each run once, below
    pad_s = DEFAULT_PAD_S
    for comp in comps.values():  # the compensators may ask for more rest around the motion
        pad_s = max(pad_s, float(getattr(comp, "pad_s", 0.0) or 0.0))

    traj, planned, segs = plan_file(profile, input_path, pad_s)
    duration_s = planned.shape[0] * profile.sample_period_s
    results, curves = [], {}
    for m in modes:
        cmd, dt = run_mode(profile, m, planned, options, comp=comps.pop(m))
        rep, ce, out = evaluate(profile, planned, np.asarray(traj.kind), segs, cmd)
        rep = {"mode": m, **rep, "compute_s": dt,
               "realtime_factor": (duration_s / dt) if (m != "none" and dt > 0) else None}
        if firmware:
            rep["firmware_run"] = firmware_report(profile, input_path, m, options, firmware, segs, pad_s)
        results.append(rep)
        if plot_path:
            curves[m] = (out, ce)
    if firmware:
        none_rep = next((r for r in results if r["mode"] == "none"), None)
        if none_rep is None:  # the yardstick: the uncompensated ideal error
            _, ce_none, _ = evaluate(profile, planned, np.asarray(traj.kind), segs, planned)
            none_max_um = float(ce_none.max() * 1e3)
        else:
            none_max_um = none_rep["contour_all_um"]["max_um"]
        for r in results:
            r["firmware_run"]["surviving_fraction_max"] = surviving_fraction(
                none_max_um, r["contour_all_um"]["max_um"], r["firmware_run"]["contour_all_um"]["max_um"])
    if plot_path:
        _plot(plot_path, planned, np.arange(planned.shape[0]) * profile.sample_period_s, curves)
    if as_json:
        click.echo(json.dumps({"input": str(input_path), "profile": profile.name, "samples": int(planned.shape[0]),
                               "duration_s": duration_s, "modes": results}, indent=2))
    else:
        click.echo(f"{input_path}: profile {profile.name} ({profile.kind}), {planned.shape[0]} samples")
        click.echo(_table(results, duration_s))
        if profile.kind == "delta":
            click.echo(_carriage_table(results))
        if firmware:
            click.echo(_firmware_table(results, firmware))
