"""Issue 16 item 5: how each mode holds up when the machine is not the model, read like a shaper's sensitivity curve.

For each shipped sample (its profile), every mode the compensation table offers for the
machine (slow references left out; the mode list comes from ``gcode_fbs.compensation``,
so new modes appear here when they land) is compensated once on the nominal model and
its command run on plants whose frequencies are scaled (all plant modes together, damping
x1).  Printed per sample:

- max / RMS contour error (um) at each frequency scale of the grid (default x0.8..x1.2);
- the frequency-error band: the range of frequency scales (interpolated on a finer grid,
  default x0.5..x1.5 in steps of 0.025) around x1 within which the mode's max contour
  error stays under each ``--limit-um`` (``-`` = over the limit already at x1; a band
  that reaches the end of the fine grid is shown as ``<=0.5`` / ``>=1.5``);
- the damping sensitivity: max error at damping x0.5 and x2 (frequency x1).

The delta's plant simulation (the frozen LPV model, Sec. 4.3.1) costs ~10 s per run on the
sample square, so ``--delta`` adds it with a coarse grid only (``--delta-grid``).

A mode may carry options as ``name:key=value:...`` (``--modes mzv,fbs-robust,fbs-robust:robust_path=on``),
and ``--cartesian-file`` runs the Cartesian case on another file (a real slicer print, e.g. a cut of
tests/data/gcode/prusaslicer_cube20_marlin2_m83.gcode) with the damping grid x0.5, x1, x2.

Usage: ``python benchmarks/bench_robustness.py [--limit-um 20,50,100] [--delta] [--modes a,b] [--cartesian-file F]``
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

from gcode_fbs import compensation
from gcode_fbs.errors import CompensationError
from gcode_fbs.profiles import load_profile
from gcode_fbs.shapers import SHAPER_NAMES
from gcode_fbs.simulation import SLOW_MODES, build_mode, plan_file, run_mode
from gcode_fbs.simulation.mismatch import DEFAULT_FREQ_SCALES, error_band, sweep
from gcode_fbs.simulation.plant import Plant
from gcode_fbs.simulation.run import pad_for

SAMPLES = pathlib.Path(__file__).resolve().parents[1] / "sample_gcode"
CASES = [  # (profile, sample file)
    ("hframe_ender5", "hframe_rectangle_highspeed.gcode"),
    ("cartesian_generic", "hframe_rectangle_highspeed.gcode"),
]
DELTA_CASE = ("delta_mp_pro", "delta_square_A.gcode")
#: option variants shown beside a profile's modes: label -> (mode, options) (the H-frame's contour-weighted rows,
#: everywhere; auto's adaptive rows use them near the fast corners only, see gcode_fbs/fbs/hframe/weighted.py)
VARIANTS = {"hframe_ender5": {"fbs-racking-robust[contour]": ("fbs-racking-robust", {"robust_rows": "contour"}),
                              "fbs-racking-robust[uniform]": ("fbs-racking-robust", {"robust_rows": "uniform"})},
            "cartesian_generic": {"fbs-robust[path]": ("fbs-robust", {"robust_path": "on"})}}
#: the shapers shown beside the FBS modes (the others with --all-shapers)
SHAPERS = ("zv", "mzv", "ei", "2hump_ei")


def modes_for(kind: str, all_shapers: bool, only: list[str] | None) -> list[str]:
    names = [s.name for s in compensation.TABLE if kind in s.kinds and s.name not in SLOW_MODES]
    if only:  # the named modes that apply to this machine (another kind's are left to its own samples)
        out = []
        for m in only:
            name, *opts = m.split(":")
            try:
                out.append(":".join([compensation.resolve(name, kind), *opts]))
            except CompensationError:
                continue
        return out
    return [m for m in names if m not in SHAPER_NAMES or all_shapers or m in SHAPERS]


def _spec(label: str) -> tuple[str, dict]:
    """``name:key=value:...`` -> (name, options)."""
    name, *kv = label.split(":")
    return name, dict(x.split("=", 1) for x in kv)


def fmt(v: float) -> str:
    return f"{v:.3g}" if v < 1000 else f"{v:.0f}"


def band_text(band, lo_end: float, hi_end: float) -> str:
    if band is None:
        return "-"
    lo = f"<={lo_end:g}" if band[0] <= lo_end + 1e-12 else f"{band[0]:.3f}"
    hi = f">={hi_end:g}" if band[1] >= hi_end - 1e-12 else f"{band[1]:.3f}"
    return f"{lo}..{hi}"


def run_case(profile_name: str, sample: str, modes_arg, args, grid, fine, damping=(0.5, 1.0, 2.0)) -> None:
    prof = load_profile(profile_name)
    modes = modes_for(prof.kind, args.all_shapers, modes_arg)
    t0 = time.perf_counter()
    runs = {m: _spec(m) for m in modes}
    if not modes_arg:
        runs.update(VARIANTS.get(profile_name, {}))
    modes = list(runs)
    comps = {m: build_mode(prof, *runs[m]) for m in modes}
    traj, planned, segs = plan_file(prof, SAMPLES / sample, pad_for(comps.values()))  # as simulate plans it
    kind = np.asarray(traj.kind)
    cmds = {m: run_mode(prof, runs[m][0], planned, runs[m][1], comp=comps[m])[0] for m in modes}
    plant = Plant(prof, prof.name)
    coarse = sweep(plant, cmds, kind, segs, freq_scales=grid, damping_scales=damping, groups=["all"])
    band_grid = sorted(set(fine) | set(grid))
    dense = coarse if list(band_grid) == list(grid) and tuple(damping) == (1.0,) else sweep(plant, cmds, kind, segs, freq_scales=band_grid,
                                                               damping_scales=(1.0,), groups=["all"])
    elapsed = time.perf_counter() - t0
    rows = {(r["freq_scale"], r["damping_scale"]): r["modes"] for r in coarse["rows"]}
    drows = {r["freq_scale"]: r["modes"] for r in dense["rows"]}
    print(f"\n{sample} on {profile_name} ({prof.kind}): contour error ({coarse['measured']} samples) max/RMS um, "
          f"all plant modes' frequencies scaled, damping x1; {len(modes)} modes, "
          f"{len(coarse['rows']) + (0 if dense is coarse else len(dense['rows']))} grid points, {elapsed:.0f} s")
    head = ["mode"] + [f"x{f:g}" for f in grid]
    table = [head]
    for m in modes:
        table.append([m] + [f"{fmt(rows[(f, 1.0)][m]['max_um'])}/{fmt(rows[(f, 1.0)][m]['rms_um'])}" for f in grid])
    w = [max(len(r[i]) for r in table) for i in range(len(head))]
    for r in table:
        print("  " + "  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(r)))
    print("  max um at every frequency x damping scale (all plant modes together):")
    for m in modes:
        cells = "  ".join(f"f x{f:g}: " + "/".join(fmt(rows[(f, d)][m]["max_um"]) for d in damping) for f in grid)
        print(f"    {m} (damping {'/'.join(f'x{d:g}' for d in damping)}): {cells}")
    print("  frequency band (scale of the plant's frequencies) within which max error <= limit; "
          "damping x0.5 / x2 at frequency x1 (max um):")
    head = ["mode"] + [f"<= {lim:g} um" for lim in args.limits] + ["damping x0.5", "damping x2"]
    table = [head]
    for m in modes:
        errs = [drows[f][m]["max_um"] for f in band_grid]
        bands = [band_text(error_band(band_grid, errs, lim), band_grid[0], band_grid[-1]) for lim in args.limits]
        damp = [fmt(rows[(1.0, d)][m]["max_um"]) if (1.0, d) in rows else "-" for d in (0.5, 2.0)]
        table.append([m] + bands + damp)
    w = [max(len(r[i]) for r in table) for i in range(len(head))]
    for r in table:
        print("  " + "  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(r)))


def _scales(text: str) -> list[float]:
    if ":" in text:
        lo, hi, step = (float(v) for v in text.split(":"))
        return [round(lo + i * step, 10) for i in range(int(round((hi - lo) / step)) + 1)]
    return [float(v) for v in text.split(",")]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--limit-um", default="20,50,100", help="max contour error limits for the band (um)")
    ap.add_argument("--fine", default="0.5:1.5:0.025", help="frequency scales for the band (LO:HI:STEP or a list)")
    ap.add_argument("--modes", default=None, help="comma-separated modes (default: every fast mode of the machine)")
    ap.add_argument("--all-shapers", action="store_true", help="every input shaper, not only ZV/MZV/EI/2HUMP_EI")
    ap.add_argument("--delta", action="store_true", help="also the delta sample (slow: coarse grid)")
    ap.add_argument("--delta-only", action="store_true", help="only the delta sample")
    ap.add_argument("--delta-grid", default="0.9,1.0,1.1", help="frequency scales for the delta (damping x1 only)")
    ap.add_argument("--cartesian-file", default=None, help="the Cartesian case's file instead of the sample (damping x0.5, x1, x2)")
    args = ap.parse_args(argv)
    args.limits = [float(v) for v in args.limit_um.split(",")]
    only = [m.strip() for m in args.modes.split(",")] if args.modes else None
    print("plant mismatch: each mode's command computed once on the nominal model, run on scaled plants")
    for prof, sample in ([] if args.delta_only else CASES):
        if args.cartesian_file and prof == "cartesian_generic":
            sample = pathlib.Path(args.cartesian_file).resolve()
        run_case(prof, sample, only, args, list(DEFAULT_FREQ_SCALES), _scales(args.fine))
    if args.delta or args.delta_only:
        grid = _scales(args.delta_grid)
        run_case(*DELTA_CASE, only, args, grid, grid, damping=(1.0,))
    return 0


if __name__ == "__main__":
    sys.exit(main())
