"""What the compensators cost in CPU seconds: the build, a rebuild (the pipeline's at a mid-file G28)
and the streaming solve (the effort ladder's rungs built as needed included), per mode (issues 16/19 speed).

The streaming solve runs on the high-speed thesis rectangle tiled (the effort ladder's worst case:
many windows re-solved) or, with ``--print``, on the ~5-hour tiled print's planned trajectory
(benchmarks/bench_planner.py; the pipeline's own input, recorded once).  Figures are CPU seconds
(``time.process_time``: the machine is shared), one core.

Usage::

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_compensation_cost.py [--reps 100] [--print [--copies 2]] [--modes a,b]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core, as the speed targets are stated

import argparse  # noqa: E402
import pathlib  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from gcode_fbs import compensation  # noqa: E402
from gcode_fbs.paths import thesis_rectangle  # noqa: E402
from gcode_fbs.profiles import load_profile  # noqa: E402

MODES = ("fbs", "fbs-racking", "fbs-robust", "fbs-racking-robust")
#: option variants timed beside them: label -> (mode, options) (the H-frame's row weights, gcode_fbs/fbs/hframe/weighted.py:
#: the default adaptive, the contour rows everywhere, the uniform rows everywhere)
VARIANTS = {"fbs-racking-robust[contour]": ("fbs-racking-robust", {"robust_rows": "contour"}),
            "fbs-racking-robust[uniform]": ("fbs-racking-robust", {"robust_rows": "uniform"})}


def cpu(f, *args):
    c0 = time.process_time()
    out = f(*args)
    return out, time.process_time() - c0


def stream(comp, part: np.ndarray) -> list[np.ndarray]:
    return [comp.push(part[i:i + 65536]) for i in range(0, part.shape[0], 65536)] + [comp.finish()]


def planned_print(profile, copies: float) -> list[np.ndarray]:
    """The samples ``process_file`` pushes into the compensator on the tiled print, one array per
    compensator (a mid-file G28 starts the next)."""
    import gcode_fbs.pipeline_stages as stages  # noqa: PLC0415
    from gcode_fbs.pipeline import process_file  # noqa: PLC0415

    from bench_planner import build_tiled_print  # noqa: PLC0415  (benchmarks/ is the script's folder)

    segs: list[list[np.ndarray]] = [[]]

    class Record:
        def __init__(self, c):
            self.c = c

        def push(self, x, *a):
            segs[-1].append(np.array(x))
            return self.c.push(x, *a)

        def finish(self):
            segs.append([])
            return self.c.finish()

        def __getattr__(self, k):
            return getattr(self.c, k)

    orig = stages.Realigner.__init__

    def init(self, comp, rebuild=None, deposit=None):
        orig(self, Record(comp), (lambda: Record(rebuild())) if rebuild else None, deposit)

    stages.Realigner.__init__ = init
    try:
        with tempfile.TemporaryDirectory() as tmp:
            src = pathlib.Path(tmp) / "tiled.gcode"
            build_tiled_print(src, target_s=copies * 841.5)
            process_file(str(src), str(pathlib.Path(tmp) / "out.gcode"), profile=profile, compensation="fbs")
    finally:
        stages.Realigner.__init__ = orig
    return [np.concatenate(s) for s in segs if s]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=100, help="copies of the high-speed rectangle (default 100)")
    ap.add_argument("--print", dest="use_print", action="store_true", help="stream the tiled print's trajectory")
    ap.add_argument("--copies", type=float, default=2.0, help="copies of the cube in the tiled print (default 2)")
    ap.add_argument("--modes", default=None, help="comma-separated labels to time (default: every mode and variant)")
    args = ap.parse_args()
    profile = load_profile("hframe_ender5")
    if args.use_print:
        parts = planned_print(profile, args.copies)
        what = f"the tiled print ({args.copies:g} copies, {len(parts)} compensator(s))"
    else:
        traj, _ = thesis_rectangle(150.0, 1e4, 5e7, rest_before_s=0.0, rest_after_s=0.0)
        parts = [np.tile(traj, (args.reps, 1))]
        what = f"the high-speed rectangle x{args.reps}"
    n = sum(p.shape[0] for p in parts)
    print(f"Compensation cost on {what}: {n * profile.sample_period_s:.0f} s of motion, CPU seconds, one core")
    runs = [(m, m, {}) for m in MODES] + [(label, m, o) for label, (m, o) in VARIANTS.items()]
    if args.modes:
        runs = [r for r in runs if r[0] in args.modes.split(",")]
    for label, mode, opts in runs:
        comp, t_build = cpu(compensation.build, mode, profile, dict(opts))
        _, t_rebuild = cpu(compensation.build, mode, profile, dict(opts))
        t_stream = 0.0
        ladders = []
        for k, part in enumerate(parts):
            if k:
                comp = compensation.build(mode, profile, dict(opts))
            _, t = cpu(stream, comp, part)
            t_stream += t
            lim = comp.core.limiters() if hasattr(comp.core, "limiters") else {}
            ladders.append({ax: (sum(e.rungs.values()), len(e.failures)) for ax, e in lim.items()})
        print(f"  {label:27s} build {t_build:5.2f} s, rebuild {t_rebuild:5.2f} s; streaming {t_stream:6.2f} s = "
              f"{n * profile.sample_period_s / t_stream:6.0f}x per CPU-second; windows re-solved under the bound (the bounded solve, its ladder behind it) "
              f"(axis: windows, failures) {ladders}", flush=True)


if __name__ == "__main__":
    main()
