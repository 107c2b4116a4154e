"""The plugin's conversion queue, independent of OctoPrint's objects.

The OctoPrint plugin (``__init__.py``) hands this worker four small functions that
talk to OctoPrint (where a stored file is on disk, whether a file is in use by the
printer, how to add the result, how to tell the page); everything else — the
queue, the never-twice rules, refusing files being printed, progress throttling,
the background thread — lives here and is tested with OctoPrint's real file
manager and without it.

Rules
-----
- A file is converted once: results are named ``<stem>_fbs<ext>`` and carry the
  ``gcode_fbs`` metadata key; an upload whose name has the suffix, or whose first
  line is a gcode-fbs header, is skipped; a path already queued is not queued again.
- A file the printer is printing (or has paused) is refused, both when it is
  queued and again just before it is converted; a result whose destination is the
  file being printed is not written.
- While the printer prints, conversions wait (``defer_while_printing``) so the
  converter's CPU use cannot starve the serial link.
"""

from __future__ import annotations

import math
import os
import pathlib
import queue
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from ..gcode.header import already_processed

TAG_SUFFIX = "_fbs"
METADATA_KEY = "gcode_fbs"
GCODE_EXTENSIONS = (".gcode", ".gco", ".g")


def result_name(name: str) -> str:
    """``part.gcode`` -> ``part_fbs.gcode``."""
    p = pathlib.PurePosixPath(name)
    return f"{p.stem}{TAG_SUFFIX}{p.suffix or '.gcode'}"


def is_tagged_name(name: str) -> bool:
    """True for a name this plugin produced (``*_fbs.gcode``)."""
    return pathlib.PurePosixPath(name).stem.endswith(TAG_SUFFIX)


def is_gcode_name(name: str) -> bool:
    return pathlib.PurePosixPath(name).suffix.lower() in GCODE_EXTENSIONS


#: True when the file starts with a gcode-fbs header (it is already converted).
has_fbs_header = already_processed


@dataclass
class Job:
    """One queued conversion: a file in one of OctoPrint's storages."""

    location: str
    path: str
    queued_at_s: float = field(default_factory=time.time)


@dataclass
class JobResult:
    """What happened to a job: ``done``, ``failed``, ``refused`` or ``skipped``."""

    job: Job
    status: str
    message: str = ""
    output_path: str | None = None
    summary: dict = field(default_factory=dict)
    wall_s: float = 0.0


class ConversionWorker:
    """A queue of conversions run one at a time in a background thread.

    Parameters
    ----------
    convert : callable(src_on_disk, dst_on_disk, progress) -> dict
        Converts one file (``progress(done_lines, total_lines)``); the plugin passes
        ``gcode_fbs.pipeline.process_file`` with the configured profile.
    path_on_disk : callable(location, path) -> str
        Where a stored file is.
    publish : callable(job, tmp_file, output_name, summary) -> str
        Adds the converted file to the storage next to the source and tags it;
        returns its storage path.
    in_use : callable(location, path) -> bool
        True when the printer is printing (or paused in) that file.
    printer_busy : callable() -> bool
        True while a print runs (conversions wait then, see ``defer_while_printing``).
    notify : callable(dict)
        Sends a message to the page (``type``: queued, started, progress, done,
        failed, refused, skipped).
    defer_while_printing : bool
    temp_dir : str, optional
        Where results are written before they are published (default: system temp).
    progress_interval_s : float
        At most one progress message per interval (plus the first and the last).
    poll_s : float
        How often a deferred job re-checks the printer.
    """

    def __init__(
        self,
        *,
        convert: Callable[[str, str, Callable[[int, int], None]], dict],
        path_on_disk: Callable[[str, str], str],
        publish: Callable[[Job, str, str, dict], str],
        in_use: Callable[[str, str], bool],
        printer_busy: Callable[[], bool] = lambda: False,
        notify: Callable[[dict], None] = lambda message: None,
        defer_while_printing: bool = True,
        temp_dir: str | None = None,
        progress_interval_s: float = 0.5,
        poll_s: float = 2.0,
    ):
        self._convert = convert
        self._path_on_disk = path_on_disk
        self._publish = publish
        self._in_use = in_use
        self._printer_busy = printer_busy
        self._notify = notify
        self.defer_while_printing = defer_while_printing
        self._temp_dir = temp_dir
        self._progress_interval_s = progress_interval_s
        self._poll_s = poll_s
        self._queue: queue.Queue[Job | None] = queue.Queue()
        self._pending: set[tuple[str, str]] = set()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._idle = threading.Event()
        self._idle.set()
        self.results: list[JobResult] = []

    # ------------------------------------------------------------------ queueing

    def submit(self, location: str, path: str) -> JobResult | None:
        """Queue a file.  Returns None when queued, else the ``skipped``/``refused`` result."""
        job = Job(location, path)
        name = pathlib.PurePosixPath(path).name
        reason = None
        status = "skipped"
        if not is_gcode_name(name):
            reason = "not a G-code file"
        elif is_tagged_name(name):
            reason = "already converted by gcode-fbs (name ends in _fbs)"
        else:
            try:
                on_disk = self._path_on_disk(location, path)
            except Exception as exc:  # noqa: BLE001 - e.g. an SD-card file has no local path
                on_disk = None
                reason = f"not a local file ({exc})"
            if on_disk is not None and has_fbs_header(on_disk):
                reason = "already converted by gcode-fbs (it has a gcode-fbs header)"
            elif on_disk is not None and self._in_use(location, path):
                status, reason = "refused", "the printer is printing this file"
        if reason is not None:
            return self._record(JobResult(job, status, reason))
        with self._lock:
            duplicate = (location, path) in self._pending
            if not duplicate:
                self._pending.add((location, path))
                self._idle.clear()
        if duplicate:
            return self._record(JobResult(job, "skipped", "already queued"))
        self._queue.put(job)
        self._notify({"type": "queued", "path": path, "queue": self._queue.qsize()})
        return None

    def _record(self, result: JobResult) -> JobResult:
        with self._lock:
            self.results.append(result)
        msg = {"type": result.status, "path": result.job.path, "message": result.message}
        if result.output_path:
            msg["output"] = result.output_path
        self._notify(msg)
        return result

    # ------------------------------------------------------------------ the thread

    def start(self) -> None:
        """Start the background thread (idempotent)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="gcode-fbs-converter", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float | None = 10.0) -> None:
        """Finish the job in progress, drop the rest, and end the thread."""
        self._stop.set()
        self._queue.put(None)
        if self._thread is not None:
            self._thread.join(timeout_s)

    def wait_idle(self, timeout_s: float | None = None) -> bool:
        """Block until the queue is empty and nothing is converting; False on timeout."""
        return self._idle.wait(timeout_s)

    def _run(self) -> None:
        while not self._stop.is_set():
            job = self._queue.get()
            if job is None:
                break
            try:
                self.process(job)
            finally:
                with self._lock:
                    self._pending.discard((job.location, job.path))
                    if not self._pending:
                        self._idle.set()

    # ------------------------------------------------------------------ one job

    def process(self, job: Job) -> JobResult:
        """Convert one job now (the thread calls this; tests may call it directly)."""
        while self.defer_while_printing and self._printer_busy() and not self._stop.is_set():
            time.sleep(self._poll_s)
        if self._stop.is_set():
            return self._record(JobResult(job, "skipped", "plugin stopped"))
        name = pathlib.PurePosixPath(job.path).name
        out_name = result_name(name)
        out_path = str(pathlib.PurePosixPath(job.path).with_name(out_name))
        if self._in_use(job.location, job.path):
            return self._record(JobResult(job, "refused", "the printer is printing this file"))
        if self._in_use(job.location, out_path):
            return self._record(JobResult(job, "refused", f"the printer is printing {out_name}; not overwriting it"))
        try:
            src = self._path_on_disk(job.location, job.path)
        except Exception as exc:  # noqa: BLE001
            return self._record(JobResult(job, "failed", f"cannot find the file: {exc}"))
        if not os.path.isfile(src):
            return self._record(JobResult(job, "failed", "the file is gone"))
        tmp_dir = tempfile.mkdtemp(prefix="gcode-fbs-", dir=self._temp_dir)
        tmp_out = os.path.join(tmp_dir, out_name)
        self._notify({"type": "started", "path": job.path})
        last = [-math.inf]

        def progress(done: int, total: int) -> None:
            now = time.monotonic()
            if done < total and now - last[0] < self._progress_interval_s:
                return
            last[0] = now
            frac = (done / total) if total else 1.0
            self._notify({"type": "progress", "path": job.path, "done": int(done), "total": int(total),
                          "fraction": round(frac, 4)})

        t0 = time.perf_counter()
        try:
            summary = self._convert(src, tmp_out, progress)
            summary = dict(summary) if isinstance(summary, dict) else {}
            if not os.path.isfile(tmp_out):
                raise RuntimeError("the converter wrote no output")
            if self._in_use(job.location, out_path):  # a print may have started meanwhile
                return self._record(JobResult(job, "refused", f"the printer is printing {out_name}; not overwriting it"))
            stored = self._publish(job, tmp_out, out_name, summary)
        except Exception as exc:  # noqa: BLE001 - report, never kill the thread
            return self._record(JobResult(job, "failed", str(exc) or type(exc).__name__, wall_s=time.perf_counter() - t0))
        finally:
            shutil.rmtree(tmp_dir, ignore_errors=True)
        return self._record(JobResult(job, "done", "converted", stored, summary, time.perf_counter() - t0))


def metadata_for(job: Job, summary: dict, *, profile: str, compensation: str, version: str) -> dict[str, Any]:
    """The metadata stored under :data:`METADATA_KEY` on a converted file."""
    keep = ("compensation", "duration_s", "samples", "segments", "max_deviation_mm", "warnings", "wall_s")
    return {
        "source": job.path,
        "profile": profile,
        "requested_compensation": compensation,
        "version": version,
        **{k: summary[k] for k in keep if k in summary},
    }
