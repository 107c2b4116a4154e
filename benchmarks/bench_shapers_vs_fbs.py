"""Issue 9's comparison: firmware input shapers vs FBS on one machine model.

Runs the thesis's high-speed rectangle (120 x 20 mm, 150 mm/s, 10 m/s^2, jerk
5e7 mm/s^3, exact stops, x 80..200 / y 140..160) of ``hframe_ender5`` through
each compensation mode's streaming compensator, simulates the plant, and prints:

- RMS / max contour error of the simulated nozzle (distance from the rectangle,
  over the samples from the start of the motion to the end of the run);
- the command's own corner smoothing: max distance of the command from the path;
- added delay: the least-squares time shift of the command against the plan,
  and the preview the streaming compensator holds back (samples of look-ahead
  before its first output);
- compute time of the compensator (push + finish, wall clock);
- the command's peak actuator velocity and acceleration (the effort it asks of the motors).

Modes: none, the shaper Klipper's calibration would pick for the profile
(:func:`gcode_fbs.shapers.calibrate.best_shaper_mode`), every other shaper, and
the FBS modes the compensation table offers for the machine (``fbs``,
``fbs-racking`` or whatever their names are: every non-shaper mode).  Then
checks issue 9's claims: the best shaper leaves tens of µm RMS and hundreds of
µm max contour error; FBS with racking is at least 20x better in max.

Usage: ``python benchmarks/bench_shapers_vs_fbs.py [--profile hframe_ender5] [--all-shapers] [--coupled]``
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from gcode_fbs import compensation
from gcode_fbs.dynamics.simulate import simulate_plant
from gcode_fbs.errors import GcodeFbsError
from gcode_fbs.metrics import actuator_positions, contour_error_mm, peak_effort, summarize_um
from gcode_fbs.paths import thesis_rectangle
from gcode_fbs.profiles import load_profile
from gcode_fbs.shapers.calibrate import best_shaper_mode
from gcode_fbs.shapers.defs import SHAPER_NAMES


def run_mode(mode: str, profile, traj: np.ndarray, chunk: int = 100) -> dict:
    comp = compensation.build(mode, profile)
    pieces = []
    first_out_after = None
    pushed = 0
    t0 = time.perf_counter()
    for lo in range(0, traj.shape[0], chunk):
        out = comp.push(traj[lo : lo + chunk])
        pushed += min(chunk, traj.shape[0] - lo)
        if first_out_after is None and out.shape[0]:
            first_out_after = pushed - out.shape[0]
        pieces.append(out)
    pieces.append(comp.finish())
    elapsed = time.perf_counter() - t0
    command = np.concatenate(pieces)
    if command.shape != traj.shape:
        raise GcodeFbsError(f"{mode}: {command.shape[0]} output samples for {traj.shape[0]} input samples")
    return {"command": command, "compute_s": elapsed, "preview_samples": first_out_after if first_out_after is not None else traj.shape[0]}


def command_delay_s(command: np.ndarray, plan: np.ndarray, dt_s: float) -> float:
    """Least-squares time shift ``d`` of ``command(t) ~ plan(t - d)`` (first order in ``d``).

    Positive: the command lags the plan.  A time-centred shaper gives 0 (its
    deviation from the plan is even about each corner); a causal one its mean
    impulse time.
    """
    v = np.gradient(plan[:, :2], dt_s, axis=0)
    return float(-np.sum((command[:, :2] - plan[:, :2]) * v) / np.sum(v * v))


def without_racking(profile, command: np.ndarray, seg_a: np.ndarray, seg_b: np.ndarray, mask: np.ndarray) -> str:
    """Contour error of the same command on the H-frame plant with racking removed (x/y vibration only)."""
    dyn = profile.dynamics
    if not hasattr(dyn, "gxx"):
        return "-"
    out = np.column_stack([dyn.gxx.simulate_from_rest(command[:, 0]), dyn.gyy.simulate_from_rest(command[:, 1])])
    e = summarize_um(contour_error_mm(out, seg_a, seg_b), mask)
    return f"{e.rms_um:.2f}/{e.max_um:.1f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="hframe_ender5")
    ap.add_argument("--all-shapers", action="store_true", help="also every shaper, not only the best one")
    ap.add_argument("--coupled", action="store_true", help="also the coupled racking FBS (slow: about a minute)")
    args = ap.parse_args(argv)

    profile = load_profile(args.profile)
    dt = profile.sample_period_s
    traj, verts = thesis_rectangle(150.0, 10000.0, 5e7, sample_period_s=dt)
    seg_a, seg_b = verts[:-1], verts[1:]
    moving = np.flatnonzero(np.any(np.abs(np.diff(traj, axis=0)) > 0, axis=1))
    mask = np.zeros(traj.shape[0], bool)
    mask[moving[0] :] = True

    best = best_shaper_mode(profile)
    shapers = [best] + ([s for s in SHAPER_NAMES if s != best] if args.all_shapers else [])
    fbs_modes = [
        s.name
        for s in compensation.TABLE
        if s.name != "none" and s.name not in SHAPER_NAMES and profile.kind in s.kinds
        and (args.coupled or "coupled" not in s.name)
    ]
    modes = ["none"] + shapers + fbs_modes

    print(f"profile {profile.name}: high-speed rectangle, {traj.shape[0]} samples at {1 / dt:.0f} Hz; "
          f"best shaper (Klipper calibration rule): {best}")
    head = (f"{'mode':<20} {'RMS um':>9} {'max um':>9} {'cmd corner um':>14} {'delay ms':>9} {'preview':>8} "
            f"{'compute ms':>11} {'no-rack RMS/max um':>19} {'peak v/a':>16}")
    print(head)
    print("-" * len(head))
    rows = {}
    for mode in modes:
        try:
            res = run_mode(mode, profile, traj)
        except GcodeFbsError as exc:
            print(f"{mode:<20} failed: {exc}")
            continue
        out = simulate_plant(profile, res["command"])
        err = summarize_um(contour_error_mm(out[:, :2], seg_a, seg_b), mask)
        cmd = summarize_um(contour_error_mm(res["command"][:, :2], seg_a, seg_b), mask)
        delay_ms = 1e3 * command_delay_s(res["command"], traj, dt)
        norack = without_racking(profile, res["command"], seg_a, seg_b, mask)
        names, q = actuator_positions(profile, res["command"])
        pe = peak_effort(q, dt, names)
        rows[mode] = (err, cmd)
        label = mode + (" *" if mode == best else "")
        delay = f"{delay_ms:.2f}".replace("-0.00", "0.00")
        print(f"{label:<20} {err.rms_um:>9.2f} {err.max_um:>9.2f} {cmd.max_um:>14.1f} {delay:>9} "
              f"{res['preview_samples']:>8d} {1e3 * res['compute_s']:>11.1f} {norack:>19} "
              f"{pe.max_velocity_mm_s:>6.0f}/{pe.max_accel_mm_s2:<9.0f}")
    print("* = best shaper; delay = least-squares time shift of the command vs the plan; preview = samples held back;")
    print("no-rack = the same command on the plant without racking (x/y vibration alone); peak v/a = the command's")
    print("peak actuator velocity (mm/s) / acceleration (mm/s^2), the largest over the actuators (metrics.peak_effort)")

    ok = True
    if best in rows:
        e = rows[best][0]
        tens = 10.0 <= e.rms_um < 100.0
        hundreds = 100.0 <= e.max_um < 1000.0
        print(f"check: best shaper RMS {e.rms_um:.1f} um is tens of um: {'yes' if tens else 'NO'}; "
              f"max {e.max_um:.1f} um is hundreds of um: {'yes' if hundreds else 'NO'}")
        ok &= tens and hundreds
        racking = [m for m in fbs_modes if "rack" in m]
        if racking:
            for m in racking:
                if m in rows:
                    ratio = e.max_um / rows[m][0].max_um
                    print(f"check: {m} max {rows[m][0].max_um:.2f} um, {ratio:.1f}x better than {best}: "
                          f"{'yes' if ratio >= 20 else 'NO'} (issue: >= 20x)")
                    ok &= ratio >= 20
                else:
                    print(f"check: {m} did not run; not compared")
                    ok = False
        else:
            print("check: no racking FBS mode in the compensation table yet; not compared")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
