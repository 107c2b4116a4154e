"""Batch conversion speed-up: 20 files with --jobs 2 against --jobs 1.

Copies one real slicer file (default: the repo's tests/data PrusaSlicer cube) 20 times
into a temporary folder, converts them with ``gcode_fbs.batch.run_batch`` (the code
behind ``gcode-fbs process ... --out-dir --jobs``) once with one worker and once with
two, checks that both runs produced identical outputs, and prints the wall times and the speed-up (target about 1.7x
on 2 cores).  The machine should be otherwise idle for a meaningful figure.

    python benchmarks/bench_batch.py [--files 20] [--source FILE] [--profile P] [--compensation C]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import pathlib
import shutil
import sys
import tempfile
import time

from gcode_fbs.batch import format_summary, run_batch

from _data import CUBE, gcode_file


def _digest(folder: pathlib.Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=int, default=20)
    ap.add_argument("--source", type=pathlib.Path, default=None,
                    help=f"G-code file to copy (default: tests/data/gcode/{CUBE})")
    ap.add_argument("--profile", default="cartesian_generic")
    ap.add_argument("--compensation", default="auto")
    ap.add_argument("--jobs", type=int, default=2, help="parallel run's worker count")
    args = ap.parse_args(argv)
    args.source = args.source or gcode_file(CUBE)
    if not args.source.is_file():
        print(f"no source file {args.source}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        tmp_p = pathlib.Path(tmp)
        src_dir = tmp_p / "in"
        src_dir.mkdir()
        inputs = []
        for i in range(args.files):
            p = src_dir / f"copy{i:02d}.gcode"
            shutil.copyfile(args.source, p)
            inputs.append(p)
        walls = {}
        digests = {}
        for jobs in (1, args.jobs):
            out = tmp_p / f"out{jobs}"
            t0 = time.perf_counter()
            res = run_batch(inputs, out, jobs=jobs, profile=args.profile, compensation=args.compensation)
            walls[jobs] = time.perf_counter() - t0
            failed = [r for r in res if not r.ok]
            if failed:
                print(format_summary(res, walls[jobs]))
                return 1
            digests[jobs] = _digest(out)
            per_file = sum(r.wall_s for r in res) / len(res)
            print(f"--jobs {jobs}: {args.files} files in {walls[jobs]:.2f} s wall ({per_file:.2f} s per file in its worker)")
        same = digests[1] == digests[args.jobs]
        print(f"outputs identical between runs: {same}")
        speedup = walls[1] / walls[args.jobs]
        print(f"source: {args.source.name} ({args.source.stat().st_size / 1e3:.0f} kB), profile {args.profile}, "
              f"compensation {args.compensation}, {os.cpu_count()} CPUs")
        print(f"speed-up --jobs {args.jobs} vs --jobs 1: {speedup:.2f}x (target about 1.7x on 2 cores)")
        return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
