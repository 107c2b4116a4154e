"""What the writer's firmware step rules cost end to end (issue 15).

Runs ``process`` on a real slicer file (default: the PrusaSlicer cube of
``tests/data/gcode``, the file the 5-hour benchmark print tiles) with the profile's
step rules (Marlin's MIN_STEPS_PER_SEGMENT, E at rest written E-only) and without
them (the writer given no rules), each mode in its own process, and prints CPU
seconds, real time per CPU-second and the share of the rules; with the rules on, also the
CPU seconds spent inside the rule functions themselves (E hold, settle edges, the motor
columns, lengthening, the merge), a figure less exposed to the neighbours than a difference
of two whole runs.  CPU time, not wall
time: on a shared machine wall time says more about the neighbours than the code.

    python benchmarks/bench_step_rules.py [--modes none fbs-racking] [--profile hframe_ender5] [FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = pathlib.Path(__file__).resolve().parents[1]

_CHILD = r"""
import json, sys, tempfile, time, pathlib
import gcode_fbs.output.writer as W
from gcode_fbs.pipeline import process_file
from gcode_fbs.profiles import load_profile
src, prof_name, mode, rules = sys.argv[1:5]
inside = [0.0]
if rules == "off":
    init = W.TimedGcodeWriter.__init__
    def no_rules(self, *a, **k):
        k["rules"] = None
        init(self, *a, **k)
    W.TimedGcodeWriter.__init__ = no_rules
else:  # CPU seconds inside the rule functions the writer calls
    import gcode_fbs.output.step_rules as SR
    inside, depth = [0.0], [0]
    def timed(f):
        def g(*a, **k):
            depth[0] += 1
            c = time.process_time()
            try:
                return f(*a, **k)
            finally:
                depth[0] -= 1
                if depth[0] == 0:  # the outermost call only (motor_columns also runs inside the rules)
                    inside[0] += time.process_time() - c
        return g
    for name in ("hold_xyz_during_e_at_rest", "settle_edges", "lengthen_short_segments", "merge_short_segments"):
        setattr(W, name, timed(getattr(W, name)))
    SR.StepRules.motor_columns = timed(SR.StepRules.motor_columns)
prof = load_profile(prof_name)
with tempfile.TemporaryDirectory() as tmp:
    c0 = time.process_time()
    s = process_file(src, pathlib.Path(tmp) / "out.gcode", profile=prof, compensation=mode)
    cpu = time.process_time() - c0
print(json.dumps({"cpu_s": cpu, "duration_s": s["duration_s"], "segments": s["segments"],
                  "rules_cpu_s": inside[0] if rules == "on" else 0.0}))
"""


def run(src: pathlib.Path, profile: str, mode: str, rules: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run([sys.executable, "-c", _CHILD, str(src), profile, mode, rules], capture_output=True,
                         text=True, env=env, cwd=ROOT)  # python -c puts the cwd first on sys.path: this checkout's package
    if res.returncode:
        raise SystemExit(res.stderr)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", nargs="?", default=str(ROOT / "tests" / "data" / "gcode" / "prusaslicer_cube20_marlin2_m83.gcode"))
    ap.add_argument("--profile", default="hframe_ender5")
    ap.add_argument("--modes", nargs="*", default=["none", "fbs-racking"])
    args = ap.parse_args(argv)
    src = pathlib.Path(args.file)
    if not src.exists():
        print(f"bench_step_rules: {src} not found (give a G-code file)")
        return 1
    print(f"{src.name} on {args.profile}; CPU seconds (load {os.getloadavg()[0]:.1f})")
    for mode in args.modes:
        off = run(src, args.profile, mode, "off")
        on = run(src, args.profile, mode, "on")
        d = on["duration_s"]
        print(f"  {mode:12s} rules off {off['cpu_s']:6.2f} s ({d / off['cpu_s']:5.0f} x per CPU-s, {off['segments']} G1)  "
              f"on {on['cpu_s']:6.2f} s ({d / on['cpu_s']:5.0f} x, {on['segments']} G1)  "
              f"rules {100 * (on['cpu_s'] / off['cpu_s'] - 1):+.0f} %, inside them {on['rules_cpu_s']:.2f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
