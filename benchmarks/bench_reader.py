#!/usr/bin/env python3
"""Reading throughput of the full reader against the bare ``gcodeparser.parse_gcode_lines``.

For each file (default: the four slicer files of the repo's tests/data/gcode/
and their concatenation) it times, best of ``--repeat`` runs in this process:

- ``gcodeparser``: ``parse_gcode_lines`` over the file opened as text, all
  lines consumed (no modal state, no moves: the bare parse);
- ``reader``: ``read_events`` with every event consumed (modal state, moves,
  arcs, limits, warnings);
- ``raw lines``: ``iter_raw_lines`` alone (the I/O floor).

It prints MB/s for each and the ratio reader time / gcodeparser time
(target: <= 1.5).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile
import time
from collections import deque

import gcodeparser

from gcode_fbs.gcode.reader import iter_raw_lines, read_events

from _data import slices


def best_time(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bare_parse(path: pathlib.Path) -> None:
    with open(path, encoding="utf-8", errors="surrogateescape", newline="") as f:
        deque(gcodeparser.parse_gcode_lines(f), maxlen=0)


def full_read(path: pathlib.Path) -> None:
    deque(read_events(path), maxlen=0)


def raw_lines(path: pathlib.Path) -> None:
    deque(iter_raw_lines(path), maxlen=0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=pathlib.Path,
                    help="G-code files (default: the four slicer files of tests/data/gcode/)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    files = args.files or slices()
    with tempfile.TemporaryDirectory() as tmp:
        if not args.files:
            joined = pathlib.Path(tmp) / "all_four_concatenated.gcode"
            joined.write_bytes(b"".join(p.read_bytes() for p in files))
            files = files + [joined]
        print(f"{'file':48s} {'MB':>6s} {'gcodeparser':>12s} {'reader':>9s} {'raw lines':>10s} {'ratio':>6s}")
        worst = 0.0
        for path in files:
            mb = path.stat().st_size / 1e6
            t_gp = best_time(lambda p=path: bare_parse(p), args.repeat)
            t_rd = best_time(lambda p=path: full_read(p), args.repeat)
            t_raw = best_time(lambda p=path: raw_lines(p), args.repeat)
            ratio = t_rd / t_gp
            worst = max(worst, ratio)
            print(
                f"{path.name:48s} {mb:6.2f} {mb / t_gp:8.2f} MB/s {mb / t_rd:5.2f} MB/s {mb / t_raw:6.1f} MB/s {ratio:6.2f}"
            )
        print(f"worst ratio reader / gcodeparser: {worst:.2f} (target <= 1.5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
