"""What the H-frame's motor step leaves of the ideal error reduction, and where (issue 15).

For each file, on ``hframe_ender5`` (2 mrad per motor step: 10.3 um of belt, nozzle rows 7.28 um
apart across each belt's direction): the ideal 1 kHz command of ``--mode`` and of ``none`` through the
plant; that command clamped onto the travel and stepped as Klipper steps a motion
(:func:`gcode_fbs.firmware.klippy_steps.klipper_step_floor`: each motor at its half-step crossings,
no G-code and no planner in between: the best any file can do through Klipper's steps), and its
surviving fraction of the ideal reduction ``(none - floor) / (none - ideal)`` (issue 15's target 0.9).

The floor's squared contour error is split by the planned motion: at rest (< 0.5 mm/s), slow (0.5-5 mm/s),
near 45 degrees (moving, one belt under 2 mm/s: that belt stands on a whole step, so the nozzle runs on
a lattice row up to half a row, 3.64 um, off the path; a belt that stands at a uniform fraction of a
step gives an RMS of 7.28 / sqrt(12) = 2.10 um there), and both belts moving (where the plant filters
the step rate).  Then what sub-step averaging could do: each motor's command first-order sigma-delta
modulated onto whole steps at knots every 1 / 2 / 3 ms (one G1 per knot, 1000 / 500 / 333 G1 per second,
linear between, stepped the same way); and the floor with 4x finer steps (what the step costs).

    python benchmarks/bench_step_resolution.py [--mode fbs-racking] [--lines 2000] [--files F ...]

Defaults: the shipped baseline rectangle and the first ``--lines`` lines of the PrusaSlicer cube and
of the Cura prism (the cut files of the byte checks).  Takes a few minutes per file.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
import tempfile

import numpy as np

from gcode_fbs.firmware.klippy_steps import corexy_motor_steps, corexy_xy_mm, klipper_step_floor
from gcode_fbs.metrics import contour_error_mm
from gcode_fbs.pipeline import DEFAULT_PAD_S
from gcode_fbs.profiles import load_profile
from gcode_fbs.safety import clamp_to_travel
from gcode_fbs.simulation import build_mode, plan_file, run_mode, simulate

from _data import SAMPLES, gcode_file

#: The motion classes of the split: (name, test on planned speed and the slower belt's speed, mm/s).
CLASSES = (
    ("at rest (< 0.5 mm/s)", lambda v, slow: v < 0.5),
    ("slow (0.5-5 mm/s)", lambda v, slow: (v >= 0.5) & (v < 5.0)),
    ("near 45 deg (a belt < 2 mm/s)", lambda v, slow: (v >= 5.0) & (slow < 2.0)),
    ("both belts moving", lambda v, slow: (v >= 5.0) & (slow >= 2.0)),
)


def sigma_delta_knots(u_steps: np.ndarray, every: int) -> np.ndarray:
    """Each column of ``u_steps`` (N, J) modulated onto whole steps at every ``every``-th sample (first-order
    sigma-delta: the rounding error carried to the next knot), linear between knots, at the N samples."""
    idx = np.arange(0, u_steps.shape[0], every)
    q = np.empty((idx.size, u_steps.shape[1]))
    carry = np.zeros(u_steps.shape[1])
    for i, k in enumerate(idx):
        v = u_steps[k] + carry
        q[i] = np.rint(v)
        carry = v - q[i]
    t = np.arange(u_steps.shape[0])
    return np.column_stack([np.interp(t, idx, q[:, j]) for j in range(u_steps.shape[1])])


def _err_um(profile, xyz: np.ndarray, segs: dict) -> np.ndarray:
    out, _ = simulate(profile, xyz)
    return 1e3 * contour_error_mm(out, segs["start"], segs["end"])


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e * e))) if e.size else 0.0


def run_file(profile, src: pathlib.Path, mode: str) -> None:
    comps = {m: build_mode(profile, m, {}) for m in ("none", mode)}
    pad_s = max([DEFAULT_PAD_S] + [float(getattr(c, "pad_s", 0.0) or 0.0) for c in comps.values()])
    _, planned, segs = plan_file(profile, src, pad_s)
    kin = profile.kinematics
    spm_xy = kin.steps_per_rad / kin.pulley_radius_mm  # motor steps per mm of belt
    spm_z = kin.steps_per_mm_z
    home = tuple(profile.home_mm)
    e_none = _err_um(profile, run_mode(profile, "none", planned, {}, comp=comps["none"])[0], segs)
    cmd, _ = run_mode(profile, mode, planned, {}, comp=comps[mode])
    e_ideal = _err_um(profile, cmd, segs)
    cmd, _ = clamp_to_travel(cmd, profile.travel_min_mm, profile.travel_max_mm,
                             epsilon_mm=float(profile.safety.max_correction_mm))
    e_floor = _err_um(profile, klipper_step_floor(cmd, profile.sample_period_s, spm_xy, spm_z, home)[0], segs)
    none = (_rms(e_none), float(e_none.max()))
    ideal = (_rms(e_ideal), float(e_ideal.max()))

    def line(name: str, e: np.ndarray) -> str:
        r, m = _rms(e), float(e.max())
        fr = [(none[i] - x) / (none[i] - ideal[i]) for i, x in enumerate((r, m))]
        return f"  {name:44s} {r:7.3f} / {m:7.2f}   fraction {fr[0]:6.3f} / {fr[1]:6.3f}"

    print(f"\n{src.name}: {planned.shape[0] * profile.sample_period_s:.1f} s, mode {mode}; contour error "
          f"RMS / max um (none {none[0]:.3f} / {none[1]:.2f}, ideal {ideal[0]:.3f} / {ideal[1]:.2f})")
    print(line("Klipper step floor", e_floor))
    need = none[0] - 0.9 * (none[0] - ideal[0])
    print(f"  a fraction of 0.9 needs the RMS <= {need:.3f} um over the whole file")
    v = np.gradient(planned[:, :2], profile.sample_period_s, axis=0)
    speed = np.hypot(v[:, 0], v[:, 1])
    slow_belt = np.minimum(np.abs(v[:, 0] + v[:, 1]), np.abs(v[:, 0] - v[:, 1]))
    total = float(np.sum(e_floor ** 2))
    for name, test in CLASSES:
        sel = test(speed, slow_belt)
        part = e_floor[sel]
        print(f"    {name:32s} {100 * sel.mean():5.1f} % of the time, {100 * np.sum(part ** 2) / total:5.1f} % of the "
              f"floor's squared error: RMS {_rms(part):5.2f} um (none {_rms(e_none[sel]):5.2f}), alone an RMS over the "
              f"file of {math.sqrt(np.sum(part ** 2) / e_floor.size):5.2f} um")
    row_um = 1e3 / spm_xy / math.sqrt(2.0)
    print(f"    a belt standing at a uniform fraction of a step: RMS {row_um / math.sqrt(12.0):.2f} um "
          f"(rows {row_um:.2f} um apart)")
    u = corexy_motor_steps(cmd, spm_xy, spm_z, home)
    for every in (1, 2, 3):
        uq = sigma_delta_knots(u, every)
        xyz = np.column_stack([corexy_xy_mm(uq[:, 0], uq[:, 1], spm_xy, home[:2]), home[2] + uq[:, 2] / spm_z])
        e = _err_um(profile, klipper_step_floor(xyz, profile.sample_period_s, spm_xy, spm_z, home)[0], segs)
        print(line(f"sigma-delta, a knot every {every} ms ({1000 // every} G1/s)", e))
    e4 = _err_um(profile, klipper_step_floor(cmd, profile.sample_period_s, 4 * spm_xy, 4 * spm_z, home)[0], segs)
    print(line("Klipper step floor, 4x finer steps", e4), flush=True)


def _head(src: pathlib.Path, lines: int, tmp: str) -> pathlib.Path:
    dst = pathlib.Path(tmp) / f"cut{lines}_{src.name}"
    with open(src, "rb") as f:
        dst.write_bytes(b"".join(f.readline() for _ in range(lines)))
    return dst


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mode", default="fbs-racking")
    ap.add_argument("--lines", type=int, default=2000, help="lines of each slicer file (default 2000)")
    ap.add_argument("--files", nargs="*", type=pathlib.Path, default=None)
    args = ap.parse_args(argv)
    profile = load_profile("hframe_ender5")
    with tempfile.TemporaryDirectory() as tmp:
        files = args.files or [SAMPLES / "hframe_rectangle_baseline.gcode"] + [
            _head(gcode_file(n), args.lines, tmp)
            for n in ("prusaslicer_cube20_marlin2_m83.gcode", "cura_prism120x20_ender5_m82.gcode")]
        for src in files:
            run_file(profile, src, args.mode)
    return 0


if __name__ == "__main__":
    sys.exit(main())
