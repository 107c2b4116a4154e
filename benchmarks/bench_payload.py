"""Bed-slinger payload (issue 19): fbs vs MZV vs fbs-payload early and late in a real print, and the speed.

Error table (``--errors``, default on the PrusaSlicer 50 x 50 x 40 mm solid block of
tests/data/gcode, ~5 h and 124 g on ``cartesian_generic``): each mode compensates the
planned print (``fbs-payload`` given the mass deposited at each sample), the command runs
through the mass-varying plant (:mod:`gcode_fbs.dynamics.payload`), and the printing
contour error is measured over the first and the last tenth of the printing time.
Streamed in chunks (a whole-print ``simulate`` of a 5-hour file needs several GB); the
contour error is computed only on those two tenths (against the path within 1 mm of
their layers: exact, the errors are microns and the layers 0.2 mm apart).  It also
runs the default ``fbs-payload`` (robust, bounded: ``auto``) with four times finer mass
levels (``freq_step=0.0025``): the change is what the plain switch between levels costs;
and prints each mode's peak command acceleration and velocity against the actuator bound.

Speed (``--speed``): ``process`` end to end on the planner benchmark's ~5-hour tiled
cube print with ``cartesian_generic`` (none / fbs / auto = fbs-payload, each in its own
process), and the compensation alone on its planned trajectory (fbs, fbs-robust, the nominal
and the default schedule; per CPU-second including the build, the levels and their ladders).

    python benchmarks/bench_payload.py                 # errors on the block (~20 min on a loaded machine)
    python benchmarks/bench_payload.py --speed --no-errors
    python benchmarks/bench_payload.py --file my_block.gcode --profile my_bedslinger
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core, as the speed targets are stated

import argparse  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from gcode_fbs import compensation  # noqa: E402
from gcode_fbs.dynamics.payload import PayloadPlantStream
from gcode_fbs.gcode.filament import file_extruder
from gcode_fbs.gcode.model import Move, MoveKind
from gcode_fbs.gcode.reader import read_events
from gcode_fbs.metrics import contour_error_mm
from gcode_fbs.planning.deposition import DepositedMass
from gcode_fbs.planning.trajectory import plan_chunks
from gcode_fbs.profiles import load_profile
from gcode_fbs.profiles.actuators import parse_actuators

from _data import gcode_file  # noqa: E402  (benchmarks/ is the script's folder)
from bench_planner import PEAK_RSS_KB, build_tiled_print  # noqa: E402

BLOCK = "prusaslicer_block50x50x40_solid_hframe.gcode"
#: the error table's rows: fixed-model fbs, MZV, the nominal schedule, the default (auto: robust and
#: bounded), and the default with 4x finer levels (what the plain switch between levels costs)
MODES = (("fbs", {}), ("mzv", {}), ("fbs-payload", {"robust": 0, "effort": 0}), ("fbs-payload", {}),
         ("fbs-payload", {"freq_step": 0.0025}))
EXTRUDE = int(MoveKind.EXTRUDE)


def _plan(profile, path, pad_s=0.4):
    moves = []

    def events():
        for ev in read_events(path, path=str(path), home_mm=tuple(profile.home_mm)):
            if isinstance(ev, Move) and ev.start[:3] != ev.end[:3]:
                moves.append(ev)
            yield ev

    chunks = list(plan_chunks(events(), profile.limits, junction=profile.junction, sample_period_s=profile.sample_period_s,
                              pad_start_s=pad_s, pad_end_s=pad_s, initial_position_mm=(*profile.home_mm, 0.0)))
    pr = [mv for mv in moves if int(mv.kind) == EXTRUDE]
    return chunks, np.array([mv.start[:3] for mv in pr], float), np.array([mv.end[:3] for mv in pr], float)


def _number(text: str):
    """An option value as the CLI's --option would pass it: an int or float where it is one (flags: 0/1)."""
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def errors(profile, path, fraction=0.1, modes=MODES) -> None:
    t0 = time.perf_counter()
    chunks, sa, sb = _plan(profile, path)
    kind = np.concatenate([c.kind for c in chunks])
    n = kind.size
    ext = file_extruder(path, profile.extruder, strict=True)
    dep = DepositedMass(ext.filament_diameter_mm, ext.filament_density_g_cm3)
    pays = [dep.push(c.e_mm) for c in chunks]
    pay_all = np.concatenate(pays)
    pl = profile.payload
    f1, _ = pl.mode_at(pl.modes[0][0], pl.modes[0][1], dep.total_kg)
    print(f"{path.name} on {profile.name}: {n / 3.6e6:.2f} h ({n} samples, planned in {time.perf_counter() - t0:.0f} s), "
          f"{dep.total_kg * 1e3:.1f} g deposited: {pl.axis} {pl.modes[0][0]:g} Hz empty -> {f1:.2f} Hz at the end")
    idx = np.flatnonzero(kind == EXTRUDE)
    span = idx[-1] - idx[0]
    parts = {"early": idx[idx <= idx[0] + fraction * span], "late": idx[idx >= idx[-1] - fraction * span]}
    keep = np.sort(np.concatenate(list(parts.values())))
    print(f"max / RMS printing contour error (um), first and last {fraction * 100:g} % of the printing time; "
          "the plant follows the mass")
    act = profile.actuators or parse_actuators({}, profile.kind, profile.limits)
    print(f"  {'mode':<44} {'early max':>9} {'early RMS':>9} {'late max':>9} {'late RMS':>9} {'x real time':>11}"
          f"  peak command |a| x, y (mm/s^2; bound {act.of('x')[0]:.0f}, {act.of('y')[0]:.0f}), |v| x, y (mm/s), "
          "windows over the bound")
    for mode, opts in modes:
        comp = compensation.build(mode, profile, opts)
        takes = getattr(comp, "takes_payload", False)
        plant = PayloadPlantStream(profile)
        kept = np.zeros((keep.size, 3))
        cur = pos = 0
        tc = 0.0

        peaks = np.zeros(4)  # |a| x, y, |v| x, y of the command
        tail = np.zeros((0, 3))

        def consume(cmd, plant=plant, kept=kept, peaks=peaks):
            nonlocal cur, pos, tail
            k = cmd.shape[0]
            if k:
                c = np.concatenate([tail, cmd])
                dt = profile.sample_period_s
                if c.shape[0] > 2:
                    np.maximum(peaks[:2], np.abs(np.diff(c[:, :2], 2, axis=0)).max(axis=0) / dt ** 2, out=peaks[:2])
                    np.maximum(peaks[2:], np.abs(np.diff(c[:, :2], axis=0)).max(axis=0) / dt, out=peaks[2:])
                tail = c[-2:]
                out = plant.push(cmd, pay_all[cur:cur + k])
                w = keep[(keep >= cur) & (keep < cur + k)]
                kept[pos:pos + w.size] = out[w - cur]
                pos += w.size
                cur += k

        for c, p in zip(chunks, pays):
            t1 = time.perf_counter()
            cmd = comp.push(c.xyz_mm, p) if takes else comp.push(c.xyz_mm)
            tc += time.perf_counter() - t1
            consume(cmd)
        t1 = time.perf_counter()
        cmd = comp.finish()
        tc += time.perf_counter() - t1
        consume(cmd)
        cells = []
        for ix in parts.values():
            pts = kept[np.searchsorted(keep, ix)]
            z0, z1 = pts[:, 2].min() - 1.0, pts[:, 2].max() + 1.0
            near = (np.minimum(sa[:, 2], sb[:, 2]) <= z1) & (np.maximum(sa[:, 2], sb[:, 2]) >= z0)
            ce = contour_error_mm(pts, sa[near], sb[near]) * 1e3
            cells += [ce.max(), float(np.sqrt(np.mean(ce ** 2)))]
        label = mode + "".join(f" {k}={v:g}" if isinstance(v, (int, float)) else f" {k}={v}" for k, v in opts.items())
        fails = len(comp.effort_failures()) if hasattr(comp, "effort_failures") else 0
        lv = f"; {comp.levels.built} levels" if takes else ""
        print(f"  {label:<44} {cells[0]:9.2f} {cells[1]:9.2f} {cells[2]:9.2f} {cells[3]:9.2f} "
              f"{n * profile.sample_period_s / tc:11.0f}  {peaks[0]:7.0f} {peaks[1]:7.0f}  {peaks[2]:5.0f} {peaks[3]:5.0f}  "
              f"{fails}{lv}", flush=True)


_CHILD = PEAK_RSS_KB + r"""
import json, sys, time
from gcode_fbs.pipeline import process_file
from gcode_fbs.profiles import load_profile
src, dst, mode, prof = sys.argv[1:5]
prof = load_profile(prof)
t0, c0 = time.perf_counter(), time.process_time()
s = process_file(src, dst, profile=prof, compensation=mode)
out = {k: s[k] for k in ("duration_s", "segments", "compensation")}
out["wall_s"] = time.perf_counter() - t0
out["cpu_s"] = time.process_time() - c0
out["peak_rss_mb"] = _peak_rss_kb() / 1024.0
print(json.dumps(out))
"""


def speed(profile) -> None:
    print(f"\nSpeed on {profile.name} (one core):")
    with tempfile.TemporaryDirectory() as tmp:
        src = pathlib.Path(tmp) / "tiled.gcode"
        copies = build_tiled_print(src)
        chunks, _, _ = _plan(profile, src)
        n = sum(len(c) for c in chunks)
        ext = file_extruder(src, profile.extruder)
        dep = DepositedMass(ext.filament_diameter_mm, ext.filament_density_g_cm3)
        pays = [dep.push(c.e_mm) for c in chunks]
        # fbs-robust last: its solvers are fbs-payload's x axis and empty level, cached by then
        for mode, opts in (("fbs", {}), ("fbs-payload", {"robust": 0, "effort": 0}), ("fbs-payload", {}),
                           ("fbs-robust", {})):
            c0 = time.process_time()
            comp = compensation.build(mode, profile, opts)
            takes = getattr(comp, "takes_payload", False)
            t0 = time.perf_counter()
            for c, p in zip(chunks, pays):
                comp.push(c.xyz_mm, p) if takes else comp.push(c.xyz_mm)
            comp.finish()
            dt = time.perf_counter() - t0
            cpu = time.process_time() - c0
            extra = f"; {comp.levels.built} mass levels, {sum(comp.levels.rungs.values())} windows re-solved" if takes else ""
            label = mode + "".join(f" {k}={v:g}" for k, v in opts.items())
            print(f"  compensation only, {label:32s}: {n * profile.sample_period_s / dt:7.0f} x real time, "
                  f"{n * profile.sample_period_s / cpu:7.0f} x per CPU-second with its build "
                  f"({n / 3.6e6:.2f} h in {dt:.2f} s; {dep.total_kg * 1e3:.0f} g deposited{extra})", flush=True)
        del chunks
        print(f"  end to end on the ~5-hour print ({copies} copies; each mode in its own process):")
        for mode in ("none", "fbs", "auto"):
            res = subprocess.run([sys.executable, "-c", _CHILD, str(src), str(pathlib.Path(tmp) / "out.gcode"), mode,
                                  str(profile.path)], capture_output=True, text=True)
            if res.returncode:
                raise SystemExit(res.stderr)
            r = json.loads(res.stdout.strip().splitlines()[-1])
            print(f"  process --compensation {mode:5s} ({r['compensation']:11s}): {r['duration_s'] / r['wall_s']:6.0f} x real "
                  f"time ({r['duration_s'] / r['cpu_s']:6.0f} x per CPU-second; {r['duration_s'] / 3600:.2f} h in "
                  f"{r['wall_s']:.1f} s; peak RSS {r['peak_rss_mb']:.0f} MB; load {os.getloadavg()[0]:.1f})", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--file", type=pathlib.Path, default=None, help=f"the print for the error table (default {BLOCK})")
    ap.add_argument("--profile", default="cartesian_generic", help="a profile with [payload]")
    ap.add_argument("--no-errors", action="store_true", help="skip the error table")
    ap.add_argument("--speed", action="store_true", help="also measure throughput on the ~5-hour print")
    ap.add_argument("--modes", default=None, help="the error table's rows, e.g. 'fbs,fbs-payload:robust=0:effort=0' "
                                                  "(default: fbs, mzv, the nominal and default schedules, finer levels)")
    args = ap.parse_args()
    profile = load_profile(args.profile)
    if profile.payload is None:
        raise SystemExit(f"profile {profile.name} has no [payload]")
    if not args.no_errors:
        modes = MODES
        if args.modes:
            modes = []
            for spec in args.modes.split(","):
                name, *kv = spec.split(":")
                modes.append((name, {k: _number(v) for k, v in (x.split("=") for x in kv)}))
        errors(profile, args.file or gcode_file(BLOCK), modes=modes)
    if args.speed:
        speed(profile)


if __name__ == "__main__":
    main()
