"""Table 2.4 and Fig. 2.7 of the dissertation on the reference H-frame (``hframe_ender5``).

* Table 2.4: RMS / max contour error (µm) of the thesis rectangle (120 x 20 mm, CCW,
  stopping at every corner, x 80..200, y 140..160) at the baseline (60 mm/s,
  1e3 mm/s^2) and high-speed (150 mm/s, 1e4 mm/s^2) limits, jerk 5e7 mm/s^3, for no
  compensation, FBS without racking compensation and FBS with racking compensation
  (decoupled, and coupled), beside the thesis's numbers.  The decoupled row
  "(x B.3)" solves x by Eq. (B.3) alone, as the thesis does; ``fbs-racking``
  solves it by Eq. (C.3) at a fixed design lever (``gcode_fbs.fbs.hframe.xsolve``).  Three FBS settings:
  the thesis's literally (m=5, L=20, L_C=220, n_C=22, n_up=11), the thesis's with a
  window long enough to see the coefficients it commits (L_C=440), and the
  profile's defaults.  Every error is measured on the independent plant simulator.
* Fig. 2.7: full-preview coupled (Eq. 2.22) vs decoupled (Eq. 2.16 + 2.23) racking
  FBS: RMS contour error and solve time against the number of basis functions
  n = [0.01, 0.05, 0.1, 0.15, 0.2, 0.25] E.
* ``--speed``: compensation throughput on a long trajectory, and end-to-end
  ``process`` on the planner benchmark's ~5-hour tiled print (none / fbs / fbs-racking).

Usage::

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_hframe_table24.py [--speed] [--no-fig]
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
from gcode_fbs.dynamics.simulate import simulate_plant  # noqa: E402
from gcode_fbs.errors import CompensationError  # noqa: E402
from gcode_fbs.fbs.hframe.racking import racking_full  # noqa: E402
from gcode_fbs.metrics import contour_error_mm, polyline_segments, summarize_um  # noqa: E402
from gcode_fbs.paths import thesis_rectangle  # noqa: E402
from gcode_fbs.profiles import load_profile  # noqa: E402

from bench_planner import PEAK_RSS_KB, build_tiled_print  # noqa: E402  (benchmarks/ is the script's folder)

THESIS = {  # Table 2.4, RMS / max µm
    ("none", "baseline"): (127.39, 341.85), ("none", "high"): (180.01, 1374.3),
    ("fbs", "baseline"): (94.02, 257.84), ("fbs", "high"): (117.53, 516.04),
    ("fbs-racking", "baseline"): (0.16, 1.92), ("fbs-racking", "high"): (3.24, 28.21),
}
B3 = "fbs-racking (x B.3)"  # the decoupled controller with the thesis's x solve
CASES = {"baseline": (60.0, 1e3), "high": (150.0, 1e4)}
SETTINGS = {
    "thesis (L=20, L_C=220, n_C=22, n_up=11)": {"knot_spacing": 20, "window_points": 220, "coefficients": 22, "update": 11},
    "thesis, L_C=440": {"knot_spacing": 20, "window_points": 440, "coefficients": 22, "update": 11},
    "profile defaults": {},
}


def contour(profile, cmd, verts):
    a, b = polyline_segments(verts)
    return summarize_um(contour_error_mm(simulate_plant(profile, cmd)[:, :2], a, b))


def run(profile, mode, traj, opts):
    if mode == B3:  # the thesis's decoupled x solve, Eq. (B.3), in place of Eq. (C.3) at the design lever
        comp = compensation.build("fbs-racking", profile, {**opts, "design_lever_mm": 0.0})
    else:
        comp = compensation.build(mode, profile, opts if mode != "none" else {})
    t0 = time.process_time()  # CPU time: the machine is shared
    out = [comp.push(c) for c in np.array_split(traj, 4)] + [comp.finish()]
    return np.concatenate(out), time.process_time() - t0


def table24(profile) -> None:
    print("Table 2.4: contour error on the rectangle, RMS / max um (this plant | thesis)")
    trajs = {k: thesis_rectangle(v, a, 5e7) for k, (v, a) in CASES.items()}
    for label, opts in SETTINGS.items():
        try:
            st = compensation.build("fbs-racking", profile, opts).settings
            desc = f"m={st.degree} L={st.knot_spacing} L_C={st.window_points} n_C={st.coefficients} n_up={st.update}"
        except CompensationError as exc:
            desc = "refused: " + str(exc).split(":")[0]
        print(f"\n[{label}] {desc}")
        print(f"  {'mode':22s} {'baseline':>22s} {'thesis':>16s}   {'high speed':>22s} {'thesis':>16s}  {'CPU s (hs)':>11s}")
        ref = {}
        for mode in ("none", "fbs", B3, "fbs-racking", "fbs-racking-coupled"):
            cells = []
            t_hs = float("nan")
            for case in ("baseline", "high"):
                traj, verts = trajs[case]
                try:
                    cmd, dt = run(profile, mode, traj, opts)
                    s = contour(profile, cmd, verts)
                    cell = f"{s.rms_um:9.3f} / {s.max_um:9.3f}"
                    ref[(mode, case)] = s
                    if case == "high":
                        t_hs = dt
                except CompensationError as exc:
                    cell = "unstable" if "unstable" in str(exc) else "error"
                th = THESIS.get((mode if mode not in ("fbs-racking-coupled", B3) else "-", case))
                cells.append((cell, "-" if th is None else f"{th[0]:.2f} / {th[1]:.2f}"))
            print(f"  {mode:22s} {cells[0][0]:>22s} {cells[0][1]:>16s}   {cells[1][0]:>22s} {cells[1][1]:>16s}  {t_hs:11.4f}")
        if ("fbs", "high") in ref and ("fbs-racking", "high") in ref:
            r = ref[("fbs-racking", "high")].max_um / ref[("fbs", "high")].max_um
            line = f"  high speed: racking/fbs max = {100 * r:.1f} % (thesis 5.5 %)"
            if ("fbs-racking-coupled", "high") in ref:
                c = ref[("fbs-racking-coupled", "high")]
                d = ref[("fbs-racking", "high")]
                line += f"; coupled/decoupled RMS {c.rms_um / d.rms_um:.2f}, max {c.max_um / d.max_um:.2f}"
                if (B3, "high") in ref:
                    b = ref[(B3, "high")]
                    line += f" (with x by Eq. B.3: RMS {c.rms_um / b.rms_um:.2f}, max {c.max_um / b.max_um:.2f})"
            print(line)


def fig27(profile) -> None:
    d = profile.dynamics
    traj, verts = thesis_rectangle(150.0, 1e4, 5e7)  # 0.3 s rest before, 0.5 s after
    e = traj.shape[0] - 1
    x0 = traj[0]
    print(f"\nFig. 2.7: full-preview racking FBS on the high-speed rectangle (E + 1 = {e + 1}; thesis 1944)")
    print(f"  {'n/E':>5s} {'n':>5s}  {'decoupled RMS um':>16s} {'coupled RMS um':>15s}  {'decoupled s':>11s} {'coupled s':>10s} {'ratio':>6s}")
    for frac in (0.01, 0.05, 0.1, 0.15, 0.2, 0.25):
        n = max(6, int(round(frac * e)))
        row = []
        for coupled in (False, True):
            cx, cy, dt = racking_full((d.gxx.b, d.gxx.a), (d.gxtheta.b, d.gxtheta.a), (d.gyy.b, d.gyy.a),
                                      traj[:, 0] - x0[0], traj[:, 1] - x0[1], traj[:, 0] - d.pivot_x_mm, n,
                                      coupled=coupled)
            cmd = traj.copy()
            cmd[:, 0] = cx + x0[0]
            cmd[:, 1] = cy + x0[1]
            row.append((contour(profile, cmd, verts).rms_um, dt))
        print(f"  {frac:5.2f} {n:5d}  {row[0][0]:16.2f} {row[1][0]:15.2f}  {row[0][1]:11.3f} {row[1][1]:10.3f} "
              f"{row[1][1] / row[0][1]:6.1f}")


def speed(profile) -> None:
    print("\nSpeed (one core):")
    traj, _ = thesis_rectangle(150.0, 1e4, 5e7, rest_before_s=0.0, rest_after_s=0.0)
    big = np.tile(traj, (300, 1))
    for mode in ("fbs", "fbs-racking", "fbs-racking-robust"):
        comp = compensation.build(mode, profile, {})
        t0 = time.perf_counter()
        for i in range(0, big.shape[0], 65536):
            comp.push(big[i:i + 65536])
        comp.finish()
        dt = time.perf_counter() - t0
        print(f"  compensation only, {mode:12s}: {big.shape[0] * profile.sample_period_s / dt:8.0f} x real time "
              f"({big.shape[0]} samples in {dt:.3f} s)")
    with tempfile.TemporaryDirectory() as tmp:
        src = pathlib.Path(tmp) / "tiled.gcode"
        copies = build_tiled_print(src)
        print(f"  end to end on the ~5-hour print ({copies} copies; each mode in its own process, so its peak RSS is its own):")
        for mode in ("none", "fbs", "fbs-racking", "fbs-racking-robust"):
            res = subprocess.run([sys.executable, "-c", _CHILD, str(src), str(pathlib.Path(tmp) / "out.gcode"), mode],
                                 capture_output=True, text=True)
            if res.returncode:
                raise SystemExit(res.stderr)
            r = json.loads(res.stdout.strip().splitlines()[-1])
            print(f"  process --compensation {mode:12s}: {r['duration_s'] / r['wall_s']:7.0f} x real time "
                  f"({r['duration_s'] / r['cpu_s']:6.0f} x per CPU-second; {r['duration_s'] / 3600:.2f} h print in "
                  f"{r['wall_s']:.1f} s; {r['segments']} G1 = {r['segments'] / r['duration_s']:.0f}/s; "
                  f"peak RSS {r['peak_rss_mb']:.0f} MB; load {os.getloadavg()[0]:.1f})", flush=True)


_CHILD = PEAK_RSS_KB + r"""
import json, sys, time
from gcode_fbs.pipeline import process_file
from gcode_fbs.profiles import load_profile
src, dst, mode = sys.argv[1:4]
prof = load_profile("hframe_ender5")
t0, c0 = time.perf_counter(), time.process_time()
s = process_file(src, dst, profile=prof, compensation=mode)
out = {k: s[k] for k in ("duration_s", "segments")}
out["wall_s"] = time.perf_counter() - t0
out["cpu_s"] = time.process_time() - c0
out["peak_rss_mb"] = _peak_rss_kb() / 1024.0
print(json.dumps(out))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--speed", action="store_true", help="also measure throughput (the 5-hour print takes minutes)")
    ap.add_argument("--no-fig", action="store_true", help="skip Fig. 2.7")
    args = ap.parse_args()
    profile = load_profile("hframe_ender5")
    table24(profile)
    if not args.no_fig:
        fig27(profile)
    if args.speed:
        speed(profile)


if __name__ == "__main__":
    sys.exit(main())
