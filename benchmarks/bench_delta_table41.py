"""Tables 4.1 and 4.2 on ``delta_mp_pro``: every delta FBS mode on the thesis's square and butterfly.

For each trajectory (``sample_gcode/delta_square*.gcode``, ``delta_butterfly*.gcode``: at the
centre and moved 80 mm along each carriage's line of action) and each mode, prints the RMS /
max contour error (Cartesian: forward kinematics of the carriage motion simulated by the
independent point-by-point frozen-model simulator, against the file's path), the total and
per-window compute time (CPU time of this process, one core), the per-carriage acceleration
RMS / max against the desired (the Tables 4.4-4.7 measure), and the thesis's figures beside.

Settings: the profile's (the thesis's m = 5, L_C = 196, n = 44, n_up = 22; L = 5).
The trajectories are planned with the ``square-corner`` junction policy (its centripetal
limit keeps the 4800-chord butterfly within the 20 m/s^2 of Sec. 4.3.1; Marlin's junction
deviation, the profile's policy, reaches ~100 m/s^2 at the chord vertices); ``--junction``
changes it.  The motion starts and ends at rest (``--pad`` s).

Unless ``--no-switch-corners``, the squares are then run again with a window boundary exactly
on each corner in turn (the rest before the motion lengthened), controllers (c) and (d) side
by side, with the boundary mismatch of Eq. 4.10 the switching compensation removes and the
error of (c)'s frozen window model there (``--switch-corners-only``: just this part).

``--real-print`` (or ``--real-print-only``) also runs ``process`` on the real delta print
(default: the repo's ``tests/data/gcode/prusaslicer_cylinder30_delta_offcentre.gcode``;
``--real-print-file`` for another) with ``--compensation lpv`` and ``lpv-robust`` (``auto``)
(with the profile's ``safety.max_correction_mm`` raised to 1 mm: its 0.3 mm is below the
correction this print needs at 20 m/s^2) and prints the real-time factor (print duration / CPU time, and / wall time).

Run: ``OPENBLAS_NUM_THREADS=1 python benchmarks/bench_delta_table41.py [--skip-exact] [--real-print]``
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import re
import tempfile
import time

import numpy as np

from gcode_fbs import compensation as comp_table
from gcode_fbs.dynamics.delta_simulate import simulate_delta
from gcode_fbs.gcode.reader import read_events
from gcode_fbs.metrics import contour_error_mm, polyline_segments, summarize_um
from gcode_fbs.metrics_delta import carriage_acceleration_stats
from gcode_fbs.planning import plan_trajectory
from gcode_fbs.profiles import load_profile

from _data import gcode_file

REAL_PRINT = "prusaslicer_cylinder30_delta_offcentre.gcode"

MODES = ("fbs-baseline", "lpv-exact", "lpv-param", "lpv-single", "lpv-switch", "lpv")
LETTER = {"fbs-baseline": "*", "lpv-exact": "a", "lpv-param": "b", "lpv-single": "c", "lpv-switch": "d", "lpv": "e"}
#: Table 4.1 (square / butterfly at the centre): total time s, RMS contour error um; Table 4.2: s per window.
THESIS = {
    "fbs-baseline": ((0.014, 0.044), (5.94, 11.13), (4.57e-4, 7.04e-4)),
    "lpv-exact": ((671.55, 820.06), (0.32, 0.38), (24.87, 35.52)),
    "lpv-param": ((None, 226.30), (0.32, 0.38), (6.71, 12.27)),
    "lpv-single": ((None, 10.0), (0.64, 3.21), (0.30, 0.41)),
    "lpv-switch": ((12.28, 13.46), (0.34, 0.53), (0.46, 0.52)),
    "lpv": ((9.19, 9.65), (0.34, 0.53), (0.38, 0.41)),
}
TRAJ = [f"delta_{shape}{pos}" for shape in ("square", "butterfly") for pos in ("", "_A", "_B", "_C")]


def thesis_trajectory(path: pathlib.Path, profile, junction: str, pad_s: float):
    """The planned samples from the file's ``G4`` (start at rest) on, with ``pad_s`` of rest before,
    and the path (the G1 vertices from the start point) for the contour error."""
    text = path.read_text().splitlines()
    g4 = next(i + 1 for i, ln in enumerate(text) if ln.strip().startswith("G4"))
    traj = plan_trajectory(read_events(str(path), path=str(path), home_mm=tuple(profile.home_mm)), profile.limits,
                           junction=junction, sample_period_s=profile.sample_period_s, pad_start_s=0.0,
                           pad_end_s=pad_s, initial_position_mm=(*profile.home_mm, 0.0), keep_pieces=False)
    k = int(np.flatnonzero(np.asarray(traj.line) > g4)[0])
    xyz = np.asarray(traj.xyz_mm, float)[k:]
    xyz = np.concatenate([np.repeat(xyz[:1], int(round(pad_s / profile.sample_period_s)), axis=0), xyz])
    verts = [xyz[0, :2]]
    for ln in text[g4:]:
        m = re.match(r"\s*G[01]\s+X(\S+)\s+Y(\S+)", ln)
        if m:
            verts.append((float(m.group(1)), float(m.group(2))))
    v = np.array(verts, float)
    seg = polyline_segments(np.column_stack([v, np.full(v.shape[0], xyz[0, 2])]))
    return xyz, seg


_PLANNED: dict = {}


def planned(name: str, profile, junction: str, pad_s: float):
    """:func:`thesis_trajectory` of ``sample_gcode/<name>.gcode``, planned once per settings."""
    key = (profile.name, name, junction, pad_s)
    if key not in _PLANNED:
        _PLANNED[key] = thesis_trajectory(gcode_file(f"{name}.gcode"), profile, junction, pad_s)
    return _PLANNED[key]


def run_mode(profile, mode: str, xyz: np.ndarray, chunk: int = 4096):
    comp = comp_table.build(mode, profile, {})
    t_cpu, t_wall = time.process_time(), time.perf_counter()
    parts = [comp.push(xyz[i:i + chunk]) for i in range(0, xyz.shape[0], chunk)] + [comp.finish()]
    cpu, wall = time.process_time() - t_cpu, time.perf_counter() - t_wall
    return np.concatenate(parts), cpu, wall, comp.core


def corners_of(xyz: np.ndarray, dt_s: float) -> np.ndarray:
    """Sample indices of the path's corners: the local speed minima below 2/3 of the peak speed."""
    sp = np.linalg.norm(np.diff(xyz[:, :2], axis=0), axis=1) / dt_s
    k = np.flatnonzero((sp[1:-1] < sp[:-2]) & (sp[1:-1] <= sp[2:]) & (sp[1:-1] < sp.max() * 2 / 3)) + 1
    keep = []
    for i in k:  # one per corner (the planner's plateaus give runs of equal minima)
        if not keep or i - keep[-1] > 50:
            keep.append(int(i))
    return np.array(keep, int)


def switch_at_corners(profile, names: list[str], junction: str, pad_s: float) -> list[tuple[str, float, float]]:
    """Controllers (c) and (d) with a window boundary exactly on each corner in turn.

    The stream's window ``J`` starts at sample ``J L + 1`` and advances ``n_up L``; the rest
    before the motion is lengthened by the ``s`` samples that put the corner on a window's
    first row.  Returns (case, single RMS, switch RMS) per corner and prints the RMS over
    the whole path and over the window that starts at the corner, the max there, and what
    the switching compensation has to correct: the boundary mismatch ``|r|`` of Eq. 4.10
    (model 1's predicted carriage position minus model 2's, at the corner window and the
    median over all windows), how far it moves the motion (max over the corner window of
    the simulated nozzle's distance between (d) and (c)), and how wrong (c)'s model is there:
    the carriage motion the window's model (frozen at the window's median) predicts for
    (c)'s command against the point-by-point plant, max over the window's first 5 rows
    (where the switch's position/velocity match acts) and over rows 10-59.
    """
    adv = profile.fbs.update * profile.fbs.knot_spacing
    out = []
    print(f"\nswitching compensation with a window boundary on a corner (window advance {adv} samples):")
    print(f"  {'trajectory':<18}{'corner':>7}{'shift':>6}   RMS um single/switch (whole)   "
          f"RMS um single/switch (window at corner)   max um single/switch (window)   "
          f"|r| um corner/median   |d - c| um   (c) model err um rows 0-4/10-59")
    for name in names:
        xyz0, (a, b) = planned(name, profile, junction, pad_s)
        for c in corners_of(xyz0, profile.sample_period_s):
            shift = int((1 - c) % adv)
            xyz = np.concatenate([np.repeat(xyz0[:1], shift, axis=0), xyz0])
            k0 = c + shift
            res, sims = {}, {}
            for mode in ("lpv-single", "lpv-switch"):
                cmd, _, _, stream = run_mode(profile, mode, xyz)
                sim = simulate_delta(profile.dynamics, profile.kinematics, cmd)
                sims[mode] = sim.xyz_mm
                if mode == "lpv-single":  # what (c) predicts there: the window's model (at its median) frozen
                    mid = np.repeat(xyz[k0 + profile.fbs.window_points // 2][None], xyz.shape[0], axis=0)
                    frozen = simulate_delta(profile.dynamics, profile.kinematics, cmd, configuration_xyz_mm=mid)
                    dev = np.linalg.norm(frozen.joints_mm - sim.joints_mm, axis=1) * 1e3
                    model_err = (dev[k0:k0 + 5].max(), dev[k0 + 10:k0 + 60].max())
                else:  # the boundary mismatches the switching compensation saw (entry i: window i + 1)
                    jump = np.frombuffer(stream.switch_mismatch_mm, dtype=float) * 1e3
                ce = contour_error_mm(sims[mode], a, b)
                whole, win = summarize_um(ce), summarize_um(ce[k0:k0 + adv])
                res[mode] = (whole.rms_um, win.rms_um, win.max_um)
            i = (k0 - stream.geom.row0) // adv - 1  # k0 is a window's first row
            r_corner = f"{jump[i]:.4f}" if 0 <= i < jump.size else "-"
            moved = np.linalg.norm(sims["lpv-switch"][k0:k0 + adv] - sims["lpv-single"][k0:k0 + adv], axis=1).max()
            s1, s2 = res["lpv-single"], res["lpv-switch"]
            print(f"  {name:<18}{c:7d}{shift:6d}   {s1[0]:8.4f} / {s2[0]:8.4f} ({s2[0] / s1[0]:.3f})       "
                  f"{s1[1]:8.4f} / {s2[1]:8.4f} ({s2[1] / s1[1]:.3f})               {s1[2]:6.2f} / {s2[2]:6.2f}"
                  f"                 {r_corner:>7} / {np.median(jump):.4f}       {moved * 1e3:.4f}"
                  f"       {model_err[0]:.3f} / {model_err[1]:.3f}",
                  flush=True)
            out.append((f"{name}@{c}", s1[0], s2[0]))
    return out


def report_switch_corners(profile, squares: list[str], junction: str, pad_s: float) -> None:
    rows = switch_at_corners(profile, squares, junction, pad_s)
    if not rows:
        return
    better = sum(1 for _, s1, s2 in rows if s2 < s1)
    worst = max(s2 / s1 for _, s1, s2 in rows)
    best = min(s2 / s1 for _, s1, s2 in rows)
    print(f"  lpv-switch better than lpv-single with a boundary on a corner: {better} of {len(rows)} cases "
          f"(switch/single RMS {best:.3f} .. {worst:.3f}; {'ok' if better == len(rows) else 'FAIL'})")


def real_print(profile_name: str, src: pathlib.Path | None = None) -> None:
    from gcode_fbs.pipeline import process_file  # noqa: PLC0415

    src = src or gcode_file(REAL_PRINT)
    if not src.is_file():
        print(f"real print: {src} not found")
        return
    prof = load_profile(profile_name)
    # the profile's safety bound (0.3 mm) is below the correction this print needs at 20 m/s^2
    prof = dataclasses.replace(prof, safety=dataclasses.replace(prof.safety, max_correction_mm=1.0))
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ("none", "lpv", "lpv-robust"):
            t_cpu, t_wall = time.process_time(), time.perf_counter()
            summ = process_file(src, pathlib.Path(tmp) / f"out_{mode}.gcode", profile=prof, compensation=mode)
            cpu, wall = time.process_time() - t_cpu, time.perf_counter() - t_wall
            dur = summ["duration_s"]
            print(f"real print {src.name}: --compensation {mode}: {dur:.1f} s of motion, CPU {cpu:.2f} s "
                  f"({dur / cpu:.0f}x real time), wall {wall:.2f} s ({dur / wall:.0f}x); "
                  f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="delta_mp_pro")
    ap.add_argument("--junction", default="square-corner")
    ap.add_argument("--pad", type=float, default=0.4)
    ap.add_argument("--skip-exact", action="store_true", help="leave out lpv-exact (the slow controller (a))")
    ap.add_argument("--only", default=None, help="comma-separated trajectory names (default all 8)")
    ap.add_argument("--real-print", action="store_true")
    ap.add_argument("--real-print-only", action="store_true")
    ap.add_argument("--real-print-file", type=pathlib.Path, default=None,
                    help=f"the delta print for --real-print (default: tests/data/gcode/{REAL_PRINT})")
    ap.add_argument("--switch-corners-only", action="store_true",
                    help="only the runs with a window boundary on each corner of the squares")
    ap.add_argument("--no-switch-corners", action="store_true",
                    help="leave out the runs with a window boundary on each corner of the squares")
    args = ap.parse_args()
    profile = load_profile(args.profile)
    if args.real_print_only:
        real_print(args.profile, args.real_print_file)
        return
    names = args.only.split(",") if args.only else TRAJ
    if args.switch_corners_only:
        report_switch_corners(profile, [n for n in names if n.startswith("delta_square")], args.junction, args.pad)
        return
    f = profile.fbs
    print(f"profile {profile.name}: m = {f.degree}, L = {f.knot_spacing}, L_C = {f.window_points}, n = {f.coefficients}, "
          f"n_up = {f.update}; junction {args.junction}; contour error: independent frozen-model simulator, FK")
    modes = [m for m in MODES if not (args.skip_exact and m == "lpv-exact")]
    summary = []
    for name in names:
        xyz, (a, b) = planned(name, profile, args.junction, args.pad)
        qd = profile.kinematics.to_joints(xyz)
        dur = xyz.shape[0] * profile.sample_period_s
        print(f"\n{name}: {xyz.shape[0]} samples ({dur:.2f} s)")
        print(f"  {'mode':<13}{'RMS um':>8}{'max um':>8}{'CPU s':>9}{'ms/window':>10}{'x RT':>7}   "
              f"{'acc RMS A/B/C m/s^2 (desired)':<34}{'acc max A/B/C':<22} thesis: RMS um, s, s/window")
        res = {}
        for mode in modes:
            cmd, cpu, wall, stream = run_mode(profile, mode, xyz)
            nwin = stream.windows
            sim = simulate_delta(profile.dynamics, profile.kinematics, cmd)
            ce = contour_error_mm(sim.xyz_mm, a, b)
            s = summarize_um(ce)
            rms, mx = s.rms_um, s.max_um
            acc = carriage_acceleration_stats(sim.joints_mm, qd, profile.sample_period_s)
            res[mode] = rms
            th = ""
            if name in ("delta_square", "delta_butterfly"):
                j = 0 if name == "delta_square" else 1
                tt, te, tw = (v[j] for v in THESIS[mode])
                th = f"{te:.2f}, {'-' if tt is None else f'{tt:g}'}, {tw:.3g}"
            arms = "/".join(f"{acc[c]['rms_mm_s2'] / 1e3:.2f}" for c in "ABC")
            drms = "/".join(f"{acc[c]['desired_rms_mm_s2'] / 1e3:.2f}" for c in "ABC")
            amax = "/".join(f"{acc[c]['max_mm_s2'] / 1e3:.1f}" for c in "ABC")
            print(f"  ({LETTER[mode]}) {mode:<9}{rms:8.3f}{mx:8.2f}{cpu:9.3f}{cpu / max(nwin, 1) * 1e3:10.3f}"
                  f"{dur / cpu:7.0f}   {arms + ' (' + drms + ')':<34}{amax:<22} {th}", flush=True)
        summary.append((name, res))
    print("\nmust hold (independent simulator):")
    for name, res in summary:
        checks = []
        if "lpv-exact" in res:
            r = res["lpv"] / res["lpv-exact"]
            checks.append(f"lpv/lpv-exact = {r:.2f} ({'ok' if r <= 1.5 else 'FAIL'} <= 1.5)")
        if name.endswith(("_A", "_B", "_C")):
            r = res["fbs-baseline"] / res["lpv"]
            bound = (f"; baseline/lpv-exact = {res['fbs-baseline'] / res['lpv-exact']:.1f}, what the exact model "
                     "reaches with these basis settings" if "lpv-exact" in res else "")
            checks.append(f"baseline/lpv = {r:.1f} ({'ok' if r >= 5 else 'FAIL'} >= 5{bound})")
        checks.append(f"switch/single = {res['lpv-switch'] / res['lpv-single']:.3f}")
        print(f"  {name:<20}" + "; ".join(checks))
    squares = [n for n in names if n.startswith("delta_square")]
    if squares and not args.no_switch_corners:
        report_switch_corners(profile, squares, args.junction, args.pad)
    if args.real_print:
        print()
        real_print(args.profile, args.real_print_file)


if __name__ == "__main__":
    main()
