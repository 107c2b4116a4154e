"""The OctoPrint plugin against the command line: time and bytes on the same file.

Starts a real OctoPrint (127.0.0.1, a private base folder under tmp, the same
set-up as ``tests/octoprint_plugin/test_octoprint_served.py``), chooses the profile, then for each
round uploads the file (under a new name) and runs ``gcode-fbs process`` on it,
alternating which goes first so both see the same load.  Prints per round the
plugin's conversion time (the child process, imports included), its time from the
upload's reply to the result being listed, the CLI's wall time (a fresh process,
imports included), and whether the bytes are equal; then the medians and the ratio
(target: plugin at most 1.5x the CLI, bytes equal).

    python benchmarks/bench_octoprint.py [--source FILE] [--profile P] [--compensation C] [--rounds 3]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

from _data import CUBE, gcode_file

REPO = pathlib.Path(__file__).resolve().parents[1]


def _served():
    spec = importlib.util.spec_from_file_location("served", REPO / "tests" / "octoprint_plugin" / "test_octoprint_served.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _cli(src: pathlib.Path, dst: pathlib.Path, profile: str, mode: str) -> float:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "from gcode_fbs.cli import main; main()", "process", str(src), "-o", str(dst),
                    "--profile", profile, "--compensation", mode, "-q"], check=True, env=env)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", type=pathlib.Path, default=None,
                    help=f"G-code file to convert (default: tests/data/gcode/{CUBE})")
    ap.add_argument("--profile", default="cartesian_generic")
    ap.add_argument("--compensation", default="auto")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    args.source = args.source or gcode_file(CUBE)
    served = _served()
    data = args.source.read_bytes()
    with tempfile.TemporaryDirectory(prefix="bench-octoprint-") as tmp:
        tmp = pathlib.Path(tmp)
        server = served.Server(tmp / "srv")
        server.start()
        try:
            assert server.set_plugin(profile=args.profile, compensation=args.compensation)["profile"] == args.profile
            rows = []
            for i in range(args.rounds):
                name = f"round{i}.gcode"
                src, dst = tmp / name, tmp / f"round{i}_cli.gcode"
                src.write_bytes(data)
                cli_first = i % 2 == 1
                cli_s = _cli(src, dst, args.profile, args.compensation) if cli_first else None
                t0 = time.time()
                server.upload(name, data)
                result = server.wait_result(name, after=t0 - 1, timeout_s=1800)
                latency_s = result["at"] - t0
                if not cli_first:
                    cli_s = _cli(src, dst, args.profile, args.compensation)
                same = result["status"] == "done" and server.file_bytes(result["output"]) == dst.read_bytes()
                rows.append((result["wall_s"], latency_s, cli_s, same))
                print(f"round {i}: plugin {result['wall_s']:.2f} s (upload to listed {latency_s:.2f} s), "
                      f"CLI {cli_s:.2f} s, bytes equal: {same}  [{result['status']}: {result['message']}]", flush=True)
        finally:
            server.stop()
    plugin_s = statistics.median(r[0] for r in rows)
    latency_s = statistics.median(r[1] for r in rows)
    cli_s = statistics.median(r[2] for r in rows)
    print(f"{args.source.name} ({len(data) / 1e3:.0f} kB), {args.profile}/{args.compensation}, {args.rounds} rounds, "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"median: plugin {plugin_s:.2f} s, upload to listed {latency_s:.2f} s, CLI {cli_s:.2f} s; "
          f"plugin/CLI {plugin_s / cli_s:.2f} (target <= 1.5), listed/CLI {latency_s / cli_s:.2f}; "
          f"bytes equal in {sum(r[3] for r in rows)}/{len(rows)}")


if __name__ == "__main__":
    main()
