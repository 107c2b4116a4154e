"""The text tables of ``gcode-fbs simulate`` (pure string formatting of the result dicts)."""

from __future__ import annotations

import math


def fmt(v: float) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f}"


def mode_table(results: list[dict], duration_s: float) -> str:
    head = ("mode", "print RMS", "print max", "all RMS", "all max", "track RMS", "track max", "max corr", "time s", "x real time")
    rows = [head]
    for r in results:
        rows.append((r["mode"], fmt(r["contour_printing_um"]["rms_um"]), fmt(r["contour_printing_um"]["max_um"]),
                     fmt(r["contour_all_um"]["rms_um"]), fmt(r["contour_all_um"]["max_um"]),
                     fmt(r["tracking_um"]["rms_um"]), fmt(r["tracking_um"]["max_um"]), fmt(r["max_correction_um"]),
                     f"{r['compute_s']:.3f}", "-" if r["realtime_factor"] is None else f"{r['realtime_factor']:.0f}"))
    w = [max(len(row[i]) for row in rows) for i in range(len(head))]
    lines = [f"errors in um (contour: distance from the file's path; print = extruding samples); motion {duration_s:.2f} s"]
    for k, row in enumerate(rows):
        lines.append("  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(row)))
        if k == 0:
            lines.append("  ".join("-" * x for x in w))
    return "\n".join(lines)


def carriage_table(results: list[dict]) -> str:
    lines = ["carriage acceleration, simulated minus desired, RMS / max in mm/s^2 (Tables 4.4-4.7 measure)"]
    for r in results:
        stats = r.get("carriage_acceleration") or {}
        cells = [f"{n} {v['error_rms_mm_s2']:.0f}/{v['error_max_mm_s2']:.0f}" for n, v in stats.items()]
        lines.append(f"  {r['mode']:<20} " + "   ".join(cells))
    return "\n".join(lines)


def firmware_table(results: list[dict], firmware: str) -> str:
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
    """The cancellation check (:func:`gcode_fbs.simulation.firmware_check.cancellation_check`) in a few lines of text."""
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
    """The firmware rule check (:func:`gcode_fbs.simulation.firmware_check.rule_report`) in a few lines of text."""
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


def _num(v: float) -> str:
    """A compact figure: 3 significant digits, no exponent below 1e6."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


def effort_table(results: list[dict]) -> str:
    """Peak actuator velocity / acceleration per mode: of the command, and of the written G1s as a firmware runs them."""
    names = list((results[0].get("command_effort") or {}).get("accel_mm_s2", {})) if results else []
    lines = [f"peak actuator effort (actuators {', '.join(names)}), the largest over them: velocity mm/s, accel mm/s^2"]
    head = ("mode", "cmd v", "cmd a", "G1 v", "G1 a", "G1s run by")
    rows = [head]
    for r in results:
        c = r.get("command_effort") or {}
        w = r.get("written_effort") or {}
        rows.append((r["mode"], _num(c.get("max_velocity_mm_s")), _num(c.get("max_accel_mm_s2")),
                     _num(w.get("max_velocity_mm_s")), _num(w.get("max_accel_mm_s2")), w.get("firmware", "-")))
    w_ = [max(len(row[i]) for row in rows) for i in range(len(head))]
    for row in rows:
        lines.append("  " + "  ".join(c.ljust(w_[i]) if i in (0, 5) else c.rjust(w_[i]) for i, c in enumerate(row)))
    for r in results:
        err = (r.get("written_effort") or {}).get("error")
        if err:
            lines.append(f"  {r['mode']}: no G1s to decode: {err}")
    return "\n".join(lines)


def mismatch_table(sweep: dict) -> str:
    """The mismatch sweep (:func:`gcode_fbs.simulation.mismatch.sweep`): max / RMS contour error in um per mode."""
    fs = sweep["freq_scales"]
    lines = [f"plant mismatch: contour error ({sweep['measured']} samples) max/RMS in um, each mode's command "
             "computed on the nominal model; columns = frequency scale"]
    by = {}
    for row in sweep["rows"]:
        by.setdefault((row["group"], row["damping_scale"]), {})[row["freq_scale"]] = row["modes"]
    for (group, sd), cols in by.items():
        modes = list(next(iter(cols.values())))
        what = "all modes" if group == "all" else f"{group} alone"
        head = [f"{what}, damping x{sd:g}"] + [f"x{f:g}" for f in fs]
        rows = [head]
        for m in modes:
            rows.append([m] + [f"{_num(cols[f][m]['max_um'])}/{_num(cols[f][m]['rms_um'])}" for f in fs])
        w = [max(len(r[i]) for r in rows) for i in range(len(head))]
        for r in rows:
            lines.append("  " + "  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(r)))
    return "\n".join(lines)


def payload_table(results: list[dict], payload: dict) -> str:
    """The bed-slinger's early / late printing contour error per mode (``simulate`` with ``[payload]``)."""
    f0, f1 = payload["freq_hz"]
    z0, z1 = payload["damping"]
    pct = f"{payload['tenth'] * 100:g} %"
    lines = [f"payload on {payload['axis']}: {payload['deposited_kg'] * 1e3:.1f} g deposited on the "
             f"{payload['empty_mass_kg']:g} kg axis ({payload['filament_diameter_mm']:g} mm filament at "
             f"{payload['filament_density_g_cm3']:g} g/cm^3): {f0:.2f} Hz, damping {z0:.3f} empty -> {f1:.2f} Hz, "
             f"{z1:.3f} at the end; the plant follows the mass",
             f"  printing contour error in the first / last {pct} of the print, um:",
             f"  {'mode':<20} {'early RMS':>10} {'early max':>10} {'late RMS':>10} {'late max':>10}"]
    for r in results:
        e, late = r.get("contour_printing_early_um"), r.get("contour_printing_late_um")
        if e and late:
            lines.append(f"  {r['mode']:<20} {fmt(e['rms_um']):>10} {fmt(e['max_um']):>10} {fmt(late['rms_um']):>10} "
                         f"{fmt(late['max_um']):>10}")
    return "\n".join(lines)
