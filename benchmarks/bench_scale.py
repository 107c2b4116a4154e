"""Scale benchmark (issue 8): peak memory flat with file size, time linear in it.

Builds inputs of increasing size in a temporary folder by tiling a real slicer
file (default: the repo's tests/data PrusaSlicer cube; the later copies without
their G28: one continuous, very long valid job), runs
``gcode-fbs process`` on each in a fresh subprocess and prints, per
compensation mode and size: wall time, time per MB, the time ratio to the
previous size over the size ratio (linear: <= 1.1, i.e. 2x the file at most
2.2x the time), and the subprocess's peak RSS.

Not part of the test suite (it takes minutes).  Examples::

    python benchmarks/bench_scale.py                       # none: 10 20 50 100 MB; auto: 1 2 4 MB
    python benchmarks/bench_scale.py --none-mb 2 4 8 --auto-mb 0.5 1 2
    python benchmarks/bench_scale.py --source my_print.gcode --profile cartesian_generic
"""

from __future__ import annotations

import argparse
import pathlib
import subprocess
import sys
import tempfile
import time

from _data import CUBE, gcode_file
from bench_planner import PEAK_RSS_KB

# Runs the CLI in this process and reports its own peak RSS (kB on Linux: VmHWM, as bench_planner.PEAK_RSS_KB;
# ru_maxrss would start at this script's peak) on the last stderr line.
_RUNNER = PEAK_RSS_KB + r"""
import resource, sys
from gcode_fbs.cli import main
code = 0
try:
    main(sys.argv[1:])
except SystemExit as exc:
    code = exc.code or 0
ru = resource.getrusage(resource.RUSAGE_SELF)
print(f"PEAK_RSS_KB {_peak_rss_kb()} CPU_S {ru.ru_utime + ru.ru_stime}", file=sys.stderr)
sys.exit(code)
"""


def build_tiled(source: pathlib.Path, dst: pathlib.Path, size_mb: float) -> int:
    """Write copies of ``source`` until ``dst`` holds ``size_mb`` MB; return the number of copies.

    Only the first G28 of the first copy is kept (the others are commented out), so
    the job is one continuous print (each copy starts with a travel from where
    the previous one ended and resets E itself): a long valid job without
    re-homing, which a compensator may stream across.
    """
    data = source.read_bytes()
    if not data.endswith(b"\n"):
        data += b"\n"
    lines = data.splitlines(keepends=True)
    homes = [i for i, s in enumerate(lines) if s.lstrip().upper().startswith(b"G28")]
    later = b"".join(b"; (tiled) " + s if i in homes else s for i, s in enumerate(lines))
    first = b"".join(b"; (tiled) " + s if i in homes[1:] else s for i, s in enumerate(lines))
    copies = max(1, -(-int(size_mb * 1e6) // len(data)))
    with open(dst, "wb") as fh:
        fh.write(first)
        for _ in range(copies - 1):
            fh.write(later)
    return copies


def run(src: pathlib.Path, profile: str, mode: str) -> tuple[float, float, int, int]:
    dst = src.with_name(src.stem + f"_{mode}_out.gcode")
    t0 = time.perf_counter()
    r = subprocess.run(
        [sys.executable, "-c", _RUNNER, "process", str(src), "-o", str(dst), "--profile", profile,
         "--compensation", mode, "-q"],
        capture_output=True, text=True,
    )
    wall = time.perf_counter() - t0
    rss, cpu = -1, float("nan")
    for s in r.stderr.splitlines():
        if s.startswith("PEAK_RSS_KB"):
            f = s.split()
            rss, cpu = int(f[1]), float(f[3])
    if dst.exists():
        dst.unlink()
    if r.returncode != 0:
        print(r.stderr, file=sys.stderr)
    return wall, cpu, rss, r.returncode


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", type=pathlib.Path, default=None,
                    help=f"G-code file to tile (default: tests/data/gcode/{CUBE})")
    ap.add_argument("--profile", default="cartesian_generic")
    ap.add_argument("--none-mb", type=float, nargs="*", default=[10, 20, 50, 100])
    ap.add_argument("--auto-mb", type=float, nargs="*", default=[1, 2, 4])
    ap.add_argument("--zero-moves", type=int, nargs="*", default=[100_000, 1_000_000],
                    help="also: files of this many zero-length moves in a row (all at one instant)")
    args = ap.parse_args(argv)
    args.source = args.source or gcode_file(CUBE)
    print(f"source: {args.source.name}; profile: {args.profile}")
    print("time ratio: (t / t_prev) / (size / size_prev), on CPU time (wall time on a shared machine varies)")
    print(f"{'mode':6} {'size MB':>8} {'copies':>6} {'wall s':>8} {'CPU s':>8} {'CPU s/MB':>9} {'ratio':>6} {'peak RSS MB':>12} rc")
    with tempfile.TemporaryDirectory() as d:
        for mode, sizes in (("none", args.none_mb), ("auto", args.auto_mb)):
            prev = None
            for mb in sorted(sizes):
                src = pathlib.Path(d) / f"tiled_{mb:g}MB.gcode"
                copies = build_tiled(args.source, src, mb)
                real_mb = src.stat().st_size / 1e6
                wall, cpu, rss, rc = run(src, args.profile, mode)
                ratio = "" if prev is None else f"{(cpu / prev[1]) / (real_mb / prev[0]):.2f}"
                print(f"{mode:6} {real_mb:8.1f} {copies:6d} {wall:8.1f} {cpu:8.1f} {cpu / real_mb:9.2f} {ratio:>6} "
                      f"{rss / 1024:12.0f} {rc}", flush=True)
                prev = (real_mb, cpu)
                src.unlink()
        for n in args.zero_moves:
            src = pathlib.Path(d) / f"zero_{n}.gcode"
            with open(src, "wb") as fh:
                fh.write(b"G28\nG1 X10 Y10 F1200\n" + b"G1 X10 Y10\n" * n + b"G1 X20 Y10\n")
            wall, cpu, rss, rc = run(src, args.profile, "none")
            print(f"zero-length moves: {n:>9d} lines: wall {wall:.1f} s, CPU {cpu:.1f} s, peak RSS {rss / 1024:.0f} MB, rc {rc}",
                  flush=True)
            src.unlink()

if __name__ == "__main__":
    main()
