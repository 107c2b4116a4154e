"""One conversion in its own process: ``python -m gcode_fbs.octoprint_plugin.child JOB_JSON``.

The OctoPrint plugin runs every conversion here rather than in a thread of
OctoPrint's server, for three reasons:

- the numerical settings are the command line's: one BLAS thread, set in the
  environment before numpy is imported (a multithreaded BLAS on a loaded machine is
  5-20x slower, and the thread count changes the floating-point sums and so the G1
  segments written);
- the conversion's CPU time cannot hold OctoPrint's GIL (its web server and serial
  link keep running);
- a conversion can be stopped (OctoPrint shuts down) by ending the process.

The job is ``{"src", "dst", "profile", "compensation"}``; it is converted exactly as
``gcode-fbs process SRC -o DST --profile PROFILE --compensation COMPENSATION`` does.
Progress and the result go to stdout, one JSON object a line:
``{"type": "progress", "done", "total"}``, then ``{"type": "done", "summary"}`` or
``{"type": "failed", "message"}`` (exit 0 either way; no traceback, ever).
"""

from __future__ import annotations

import os

# As gcode_fbs/cli/__init__.py, but forced: the plugin's result must not depend on
# the environment OctoPrint was started in.  Before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import json  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402


def _watch_parent(parent_pid: int) -> None:
    """End this process when OctoPrint dies without stopping it (e.g. SIGKILL)."""
    while True:
        time.sleep(0.5)
        if os.getppid() != parent_pid:
            os._exit(3)


def _emit(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj, default=str) + "\n")
    sys.stdout.flush()


def _count_lines(path: str) -> int:
    n, last = 0, b"\n"
    try:
        with open(path, "rb") as fh:
            while buf := fh.read(1 << 22):
                n += buf.count(b"\n")
                last = buf[-1:]
    except OSError:
        return 0
    return n + (last != b"\n")


def _report_lines_read(report) -> None:
    """Progress while reading and planning, not only per planner chunk (65 s of motion).

    The pipeline reports the last line of each chunk it has written; on a file under
    a minute of motion that is once, at the end.  In this process only, the reader is
    wrapped so that each event's line number is reported as it is read (the output
    is unchanged: the same events, in the same order).
    """
    import gcode_fbs.gcode.reader as reader  # noqa: PLC0415

    original = reader.read_events

    def read_events(*args, **kwargs):
        for ev in original(*args, **kwargs):
            line = getattr(ev, "line", None)
            if line:
                report(int(line))
            yield ev

    reader.read_events = read_events


def run(job: dict) -> dict:
    """Convert one job; returns the final message (``done`` or ``failed``)."""
    _emit({"type": "progress", "done": 0, "total": 0, "phase": "loading"})
    try:
        from gcode_fbs.errors import GcodeFbsError  # noqa: PLC0415
        from gcode_fbs.pipeline import process_file  # noqa: PLC0415
        from gcode_fbs.profiles import load_profile  # noqa: PLC0415
    except Exception as exc:  # noqa: BLE001 - a broken install is reported, not raised
        return {"type": "failed", "message": f"cannot load gcode-fbs: {type(exc).__name__}: {exc}"}
    total = _count_lines(job["src"])
    state = {"last_s": 0.0, "done": 0}

    def report(done: int, final: bool = False) -> None:
        now = time.monotonic()
        if done <= state["done"] and not final:
            return
        state["done"] = max(done, state["done"])
        if not final and now - state["last_s"] < 0.2:
            return
        state["last_s"] = now
        # Lines read lead the written output by at most one planner chunk: capped
        # below the total until the pipeline has returned.
        shown = state["done"] if final else min(state["done"], max(total - 1, 0))
        _emit({"type": "progress", "done": shown, "total": total, "phase": "planning"})

    _report_lines_read(report)
    report(0, final=True)
    try:
        profile = load_profile(job["profile"])
        summary = process_file(job["src"], job["dst"], profile=profile, compensation=job["compensation"],
                               progress=lambda done, _total: report(done))
    except GcodeFbsError as exc:
        return {"type": "failed", "message": str(exc)}
    except MemoryError:
        return {"type": "failed", "message": "out of memory"}
    except Exception as exc:  # noqa: BLE001 - as the CLI's --in-place: one line, no traceback
        reason = str(exc).splitlines()[0] if str(exc) else ""
        return {"type": "failed", "message": f"internal error: {type(exc).__name__}: {reason}"}
    report(total, final=True)
    return {"type": "done", "summary": summary}


def main(argv: list[str]) -> int:
    job = json.loads(sys.stdin.readline() if argv[1:] == ["-"] else argv[1])
    threading.Thread(target=_watch_parent, args=(int(job.get("parent_pid") or os.getppid()),), daemon=True).start()
    _emit(run(job))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
