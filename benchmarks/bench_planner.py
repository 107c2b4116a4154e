"""Planner / `process --compensation none` throughput and peak memory.

Prints print-seconds per wall-second (how many times faster than the print runs)
and peak RSS for: the largest of the repo's slicer files (tests/data/gcode/; ``--file``
for another), and a ~5-hour print made by tiling the PrusaSlicer cube (``--tile-source``;
the copies one after another in the same place, each starting again from its first layer;
built in a temporary folder, never committed).  Each case runs in its own process so
that its peak RSS is its own.  Also measures the decimation tolerance against
segment rate and deviation (the numbers behind the default tolerance).

Usage::

    python benchmarks/bench_planner.py            # everything (a few minutes)
    python benchmarks/bench_planner.py --quick    # the largest slicer file only
    python benchmarks/bench_planner.py --file my_print.gcode --tile-source my_print.gcode
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import tempfile

from _data import CUBE, gcode_file, slices


def build_tiled_print(dst: pathlib.Path, target_s: float = 5 * 3600.0, copy_s: float = 841.5,
                      source: pathlib.Path | None = None) -> int:
    """Write a ~``target_s`` print: copies of ``source`` (default the cube; ``copy_s`` its print
    duration), one after another.

    Copies after the first drop their homing lines; each prints again from its first
    layer (the file's Z is absolute), so the machine stays inside its travel: stacking
    the copies with ``G92 Z0`` would climb past the top of the Z axis, which the
    pipeline's travel check refuses.  Returns the number of copies.
    """
    lines = pathlib.Path(source or gcode_file(CUBE)).read_bytes().splitlines(keepends=True)
    body = [ln for ln in lines if not ln.lstrip().upper().startswith(b"G28")]
    copies = max(1, round(target_s / copy_s))
    with open(dst, "wb") as fh:
        fh.writelines(lines)
        for i in range(1, copies):
            fh.write(b"; ---- tile %d: the same part again, from its first layer\n" % i)
            fh.writelines(body)
    return copies


#: The peak RSS of the process that runs it, kB.  Linux's ``ru_maxrss`` is not that: a child starts with its
#: parent's peak (inherited at fork, kept across exec), so a child of a benchmark that had grown to 330 MB
#: reported 330 MB whatever it used; ``VmHWM`` (/proc/self/status) is the child's own address space's.
PEAK_RSS_KB = r"""
def _peak_rss_kb():
    try:
        with open("/proc/self/status") as fh:
            return next(int(ln.split()[1]) for ln in fh if ln.startswith("VmHWM:"))
    except (OSError, StopIteration, ValueError):
        import resource
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
"""

CHILD = PEAK_RSS_KB + r"""
import json, resource, sys, time
from gcode_fbs.pipeline import process_file
from gcode_fbs.profiles import load_profile
src, dst, stage = sys.argv[1], sys.argv[2], sys.argv[3]
prof = load_profile("cartesian_generic")
t0 = time.perf_counter()
c0 = time.process_time()
if stage == "read":
    from gcode_fbs.gcode.reader import read_events
    n = sum(1 for _ in read_events(src, home_mm=prof.home_mm))
    out = {"events": n}
elif stage == "plan":
    from gcode_fbs.gcode.reader import read_events
    from gcode_fbs.planning import plan_chunks
    dur = 0.0
    for c in plan_chunks(read_events(src, home_mm=prof.home_mm), prof.limits, junction=prof.junction, pad_start_s=0.25, pad_end_s=0.25):
        dur = float(c.t_s[-1])
    out = {"duration_s": dur}
else:
    s = process_file(src, dst, profile=prof, compensation="none", fmt=stage)
    out = {k: s[k] for k in ("duration_s", "samples", "segments", "max_deviation_mm", "moving_time_s")}
out["wall_s"] = time.perf_counter() - t0
out["cpu_s"] = time.process_time() - c0
out["peak_rss_mb"] = _peak_rss_kb() / 1024.0
print(json.dumps(out))
"""


def run(src: pathlib.Path, dst: pathlib.Path, stage: str) -> dict:
    res = subprocess.run([sys.executable, "-c", CHILD, str(src), str(dst), stage], capture_output=True, text=True)
    if res.returncode:
        raise SystemExit(res.stderr)
    return json.loads(res.stdout.strip().splitlines()[-1])


def bench_file(src: pathlib.Path, tmp: pathlib.Path) -> None:
    print(f"\n{src.name} ({src.stat().st_size / 1e6:.1f} MB)")
    full = run(src, tmp / "out.gcode", "gcode")
    dur = full["duration_s"]
    for stage in ("read", "plan"):
        r = run(src, tmp / "x", stage)
        print(f"  {stage:>22}: {r['wall_s']:7.2f} s wall  {dur / r['wall_s']:7.0f}x real time "
              f"({dur / r['cpu_s']:6.0f}x per CPU-second)  peak RSS {r['peak_rss_mb']:6.0f} MB")
    print(
        f"  {'process (none, gcode)':>22}: {full['wall_s']:7.2f} s wall  {dur / full['wall_s']:7.0f}x real time "
        f"({dur / full['cpu_s']:6.0f}x per CPU-second)  "
        f"peak RSS {full['peak_rss_mb']:6.0f} MB   ({dur:.0f} s print, {full['samples']} samples, "
        f"{full['segments']} G1 = {full['segments'] / dur:.0f}/s, max deviation {full['max_deviation_mm'] * 1e3:.1f} um)"
    )


def tolerance_table(tmp: pathlib.Path, src: pathlib.Path) -> None:
    """Segments per second and deviation against the decimation tolerance (cap 400/s and none)."""
    from gcode_fbs.pipeline import process_file

    print(f"\ndecimation tolerance on {src.name} (cartesian_generic):")
    print("  tol_mm   cap/s   G1/s   max_dev_um")
    for cap in (400.0, 1000.0):
        for tol in (0.001, 0.002, 0.005, 0.01, 0.02):
            s = process_file(src, tmp / "t.gcode", profile="cartesian_generic", compensation="none",
                             options={"tolerance_mm": tol, "max_segments_per_s": cap})
            print(f"  {tol:6.3f} {cap:7.0f} {s['segments'] / s['duration_s']:6.0f}   {s['max_deviation_mm'] * 1e3:8.1f}")


def main() -> None:
    import os

    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (wall-clock ratios suffer when it exceeds 1 per core)")
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--file", type=pathlib.Path, default=None,
                    help="the single file to measure (default: the largest of tests/data's four slicer files)")
    ap.add_argument("--tile-source", type=pathlib.Path, default=None,
                    help=f"the file tiled into the ~5-hour print and used for the tolerance table (default: {CUBE})")
    args = ap.parse_args()
    largest = args.file or max(slices(), key=lambda p: p.stat().st_size)
    tile = args.tile_source or gcode_file(CUBE)
    with tempfile.TemporaryDirectory() as td:
        tmp = pathlib.Path(td)
        bench_file(largest, tmp)
        if args.quick:
            return
        tiled = tmp / "tiled_5h.gcode"
        n = build_tiled_print(tiled, source=tile)
        print(f"\n(tiled print: {n} copies of {tile.name})", end="")
        bench_file(tiled, tmp)
        tolerance_table(tmp, tile)


if __name__ == "__main__":
    main()
