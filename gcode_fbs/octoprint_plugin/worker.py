"""The plugin's conversion queue, independent of OctoPrint's objects.

The OctoPrint plugin (``__init__.py``) hands this worker small functions that talk
to OctoPrint (where a stored file is on disk, whether a file is in use by the
printer, how to add the result, how to tell the page and the log); everything else
— the queue and its file on disk, the never-twice rules, refusing files being
printed and retrying them later, progress throttling, the background thread —
lives here and is tested with OctoPrint's real file manager and without it.

Rules
-----
- A file is converted once: results are named ``<stem>_fbs<ext>`` and carry the
  ``gcode_fbs`` metadata key; a file whose name has the suffix, or whose first line
  is a gcode-fbs header, is skipped; a path already queued is not queued again.
- A file the printer is printing (or has paused) is refused, both when it is queued
  and again just before it is converted; a result whose destination is the file
  being printed is not written.  A refused file is *held* and queued again by
  :meth:`ConversionWorker.retry_held` (the plugin calls it when a print ends and
  when the settings change).
- While the printer prints, conversions wait (``defer_while_printing``, read at
  each job) so the converter's CPU use cannot starve the serial link.
- The queue (queued, running and held jobs) is kept in ``state_file``: a job
  interrupted by a shutdown is converted at the next start (:meth:`restore`).
- Every outcome (done, failed, refused, skipped, interrupted) goes to ``on_result``
  (the plugin logs it) and to the page; :meth:`status` lists them for the API.
- No temporary file outlives its job: results are written in a folder of their own
  under ``temp_dir``, removed when the job ends; :meth:`sweep_temp` removes what a
  killed server left.
"""

from __future__ import annotations

import collections
import json
import math
import os
import pathlib
import queue
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from typing import Any

from .jobs import (
    Cancelled,
    Job,
    JobResult,
    done_message,
    has_fbs_header,
    is_gcode_name,
    is_tagged_name,
    result_name,
    result_path,
)

TEMP_PREFIX = "gcode-fbs-"
#: How many finished results :meth:`ConversionWorker.status` keeps.
KEEP_RESULTS = 50


def _as_callable(value: Any) -> Callable[[], Any]:
    return value if callable(value) else (lambda: value)


class ConversionWorker:
    """A queue of conversions run one at a time in a background thread.

    Parameters
    ----------
    convert : callable(src_on_disk, dst_on_disk, progress, stop) -> dict
        Converts one file (``progress(done_lines, total_lines)``; ``stop`` a
        :class:`threading.Event` set when the worker stops, upon which it raises
        :class:`Cancelled`).  The plugin runs the pipeline in a child process.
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
        failed, refused, skipped, interrupted).
    on_result : callable(JobResult)
        Called with every outcome (the plugin logs it).
    ready : callable() -> str or None
        None when conversions can run, else why not (e.g. no machine chosen): the
        job is then held.
    defer_while_printing : bool or callable() -> bool
        Read at each job, so a change applies at once.
    temp_dir : str, optional
        Where results are written before they are published (default: system temp).
    state_file : str, optional
        Where the queue is kept across restarts.
    progress_interval_s : float
        At most one progress message per interval (plus the first and the last).
    poll_s : float
        How often a deferred job re-checks the printer.
    retry_s : float
        How often held jobs are retried while the printer is idle and the settings work.
    """

    def __init__(
        self,
        *,
        convert: Callable[..., dict],
        path_on_disk: Callable[[str, str], str],
        publish: Callable[[Job, str, str, dict], str],
        in_use: Callable[[str, str], bool],
        printer_busy: Callable[[], bool] = lambda: False,
        notify: Callable[[dict], None] = lambda message: None,
        on_result: Callable[[JobResult], None] = lambda result: None,
        ready: Callable[[], str | None] = lambda: None,
        defer_while_printing: bool | Callable[[], bool] = True,
        temp_dir: str | None = None,
        state_file: str | None = None,
        progress_interval_s: float = 0.5,
        poll_s: float = 1.0,
        retry_s: float = 5.0,
    ):
        self._convert = convert
        self._path_on_disk = path_on_disk
        self._publish = publish
        self._in_use = in_use
        self._printer_busy = printer_busy
        self._notify = notify
        self._on_result = on_result
        self._ready = ready
        self._defer = _as_callable(defer_while_printing)
        self._temp_dir = temp_dir
        self._state_file = state_file
        self._progress_interval_s = progress_interval_s
        self._poll_s = poll_s
        self._retry_s = retry_s
        self._queue: queue.Queue[Job | None] = queue.Queue()
        self._pending: dict[tuple[str, str], Job] = {}  # queued or running, in order
        self._held: dict[tuple[str, str], tuple[Job, str]] = {}
        self._interrupted: list[tuple[str, str]] = []
        self._again: set[tuple[str, str]] = set()
        self._running: dict | None = None
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._idle = threading.Event()
        self._idle.set()
        self.results: collections.deque[JobResult] = collections.deque(maxlen=KEEP_RESULTS)
        #: The jobs the previous run's shutdown interrupted (read by :meth:`restore`).
        self.last_interrupted: list[tuple[str, str]] = []
        if temp_dir is not None:
            os.makedirs(temp_dir, exist_ok=True)

    @property
    def defer_while_printing(self) -> bool:
        return bool(self._defer())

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
                return self._hold(job, "the printer is printing this file")
        if reason is not None:
            return self._record(JobResult(job, status, reason))
        with self._lock:
            duplicate = job.key in self._pending
            running = self._running is not None and (self._running["location"], self._running["path"]) == job.key
            if duplicate and running:
                self._again.add(job.key)  # the file changed under its conversion: once more after it
            if not duplicate:
                self._held.pop(job.key, None)
                self._pending[job.key] = job
                self._idle.clear()
                self._save_state()
        if duplicate and running:
            return self._record(JobResult(job, "skipped", "being converted now; converting it again afterwards"))
        if duplicate:
            return self._record(JobResult(job, "skipped", "already queued"))
        self._queue.put(job)
        self._notify({"type": "queued", "path": path, "queue": self._queue.qsize()})
        return None

    def _hold(self, job: Job, reason: str) -> JobResult:
        """Refuse now, keep the job to retry (:meth:`retry_held`)."""
        with self._lock:
            self._held[job.key] = (job, reason)
            self._save_state()
        return self._record(JobResult(job, "refused", f"{reason}; will retry when possible"))

    def retry_held(self) -> int:
        """Queue the held jobs again (a print ended, the settings changed); returns how many."""
        with self._lock:
            held = [job for job, _ in self._held.values()]
            self._held.clear()
            self._save_state()
        for job in held:
            self.submit(job.location, job.path)
        return len(held)

    def forget(self, location: str, path: str) -> None:
        """Drop a held job (its file was removed)."""
        with self._lock:
            if self._held.pop((location, path), None) is not None:
                self._save_state()

    def _record(self, result: JobResult) -> JobResult:
        with self._lock:
            self.results.append(result)
        msg = {"type": result.status, "path": result.job.path, "message": result.message}
        if result.output_path:
            msg["output"] = result.output_path
        try:
            self._on_result(result)
        finally:
            self._notify(msg)
        return result

    # ------------------------------------------------------------------ state on disk

    def _save_state(self) -> None:
        if self._state_file is None:
            return
        state = {
            "queued": [[j.location, j.path] for j in self._pending.values()],
            "held": [{"location": j.location, "path": j.path, "reason": r} for j, r in self._held.values()],
        }
        if self._interrupted:
            state["interrupted"] = [list(k) for k in self._interrupted]
        tmp = f"{self._state_file}.{os.getpid()}.tmp"
        try:
            with open(tmp, "w", encoding="utf-8") as fh:
                json.dump(state, fh)
            os.replace(tmp, self._state_file)
        except OSError:
            try:
                os.unlink(tmp)
            except OSError:
                pass

    def restore(self) -> list[tuple[str, str]]:
        """Queue again what the state file holds (the last run's queue); returns those paths."""
        if self._state_file is None:
            return []
        try:
            with open(self._state_file, encoding="utf-8") as fh:
                state = json.load(fh)
        except (OSError, ValueError):
            return []
        self.last_interrupted = [tuple(k) for k in state.get("interrupted", [])]
        keys = [tuple(k) for k in state.get("queued", [])]
        keys += [(h["location"], h["path"]) for h in state.get("held", [])]
        seen = []
        for location, path in keys:
            if (location, path) in seen:
                continue
            seen.append((location, path))
            try:
                exists = os.path.isfile(self._path_on_disk(location, path))
            except Exception:  # noqa: BLE001
                exists = False
            if exists:
                self.submit(location, path)
            else:
                self._record(JobResult(Job(location, path), "skipped", "queued before a restart, but the file is gone"))
        with self._lock:
            self._save_state()
        return seen

    def sweep_temp(self) -> int:
        """Remove temporary folders a previous run left (killed mid-conversion); returns how many."""
        if self._temp_dir is None:
            return 0
        n = 0
        for p in pathlib.Path(self._temp_dir).glob(TEMP_PREFIX + "*"):
            shutil.rmtree(p, ignore_errors=True)
            n += 1
        return n

    # ------------------------------------------------------------------ status

    def status(self) -> dict:
        """Queued, running, held and finished jobs (newest last), for the plugin's API."""
        with self._lock:
            running = dict(self._running) if self._running else None
            queued = [j.path for k, j in self._pending.items() if not running or k != (running["location"], running["path"])]
            held = [{"path": j.path, "reason": r} for j, r in self._held.values()]
            results = [r.as_dict() for r in self.results]
        if running:
            running["elapsed_s"] = round(time.time() - running.pop("started_at"), 1)
        return {
            "queued": queued,
            "running": running,
            "held": held,
            "done": [r for r in results if r["status"] == "done"],
            "failed": [r for r in results if r["status"] == "failed"],
            "results": results,
        }

    # ------------------------------------------------------------------ the thread

    def start(self) -> None:
        """Start the background thread (idempotent)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="gcode-fbs-converter", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float | None = 10.0) -> None:
        """Stop the job in progress (it stays queued in the state file) and end the thread."""
        self._stop.set()
        self._queue.put(None)
        if self._thread is not None:
            self._thread.join(timeout_s)

    def wait_idle(self, timeout_s: float | None = None) -> bool:
        """Block until the queue is empty and nothing is converting; False on timeout."""
        return self._idle.wait(timeout_s)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                job = self._queue.get(timeout=self._retry_s)
            except queue.Empty:
                # Held jobs go through once nothing stands in their way (the plugin also
                # retries on the events that end a print and on a settings change).
                if self._held and not self._printer_busy() and not self._ready():
                    self.retry_held()
                continue
            if job is None or self._stop.is_set():
                break
            finished = True
            try:
                finished = self.process(job).status != "interrupted"
                if not finished:
                    with self._lock:
                        self._interrupted.append(job.key)
                        self._save_state()
            except Exception as exc:  # noqa: BLE001 - never kill the thread
                self._record(JobResult(job, "failed", f"internal error: {type(exc).__name__}: {exc}"))
            finally:
                with self._lock:
                    if finished:
                        self._pending.pop(job.key, None)
                        self._save_state()
                    again = job.key in self._again
                    self._again.discard(job.key)
                    if (not self._pending and not again) or self._stop.is_set():
                        self._idle.set()
                if again and finished and not self._stop.is_set():
                    self.submit(job.location, job.path)

    # ------------------------------------------------------------------ one job

    def process(self, job: Job) -> JobResult:
        """Convert one job now (the thread calls this; tests may call it directly)."""
        try:
            return self._process(job)
        finally:
            with self._lock:
                self._running = None

    def _process(self, job: Job) -> JobResult:
        with self._lock:
            self._running = {"location": job.location, "path": job.path, "phase": "waiting", "fraction": 0.0,
                             "started_at": time.time()}
        while self.defer_while_printing and self._printer_busy() and not self._stop.is_set():
            self._stop.wait(self._poll_s)
        if self._stop.is_set():
            return self._record(JobResult(job, "interrupted", "OctoPrint stopped; will convert at the next start"))
        name = pathlib.PurePosixPath(job.path).name
        out_name = result_name(name)
        out_path = result_path(job.path)
        not_ready = self._ready()
        if not_ready:
            return self._hold(job, not_ready)
        if self._in_use(job.location, job.path):
            return self._hold(job, "the printer is printing this file")
        if self._in_use(job.location, out_path):
            return self._hold(job, f"the printer is printing {out_name}; not overwriting it")
        try:
            src = self._path_on_disk(job.location, job.path)
        except Exception as exc:  # noqa: BLE001
            return self._record(JobResult(job, "failed", f"cannot find the file: {exc}"))
        if not os.path.isfile(src):
            return self._record(JobResult(job, "failed", "the file is gone"))
        tmp_dir = tempfile.mkdtemp(prefix=TEMP_PREFIX, dir=self._temp_dir)
        tmp_out = os.path.join(tmp_dir, out_name)
        with self._lock:
            self._running.update(phase="converting", started_at=time.time())
        self._notify({"type": "started", "path": job.path, "fraction": 0.0})
        last = [-math.inf]

        def progress(done: int, total: int) -> None:
            frac = (done / total) if total else 0.0
            with self._lock:
                if self._running is not None:
                    self._running.update(done=int(done), total=int(total), fraction=round(frac, 4))
            now = time.monotonic()
            if (done < total or not total) and now - last[0] < self._progress_interval_s:
                return
            last[0] = now
            self._notify({"type": "progress", "path": job.path, "done": int(done), "total": int(total),
                          "fraction": round(frac, 4)})

        def clean(message: str) -> str:
            """No server paths in what the user reads: the storage's names instead."""
            return (message.replace(tmp_out, out_path).replace(tmp_dir, "").replace(src, job.path)
                    .replace(os.path.dirname(src) + os.sep, ""))

        t0 = time.perf_counter()
        try:
            summary = self._convert(src, tmp_out, progress, self._stop)
            summary = dict(summary) if isinstance(summary, dict) else {}
            if not os.path.isfile(tmp_out):
                raise RuntimeError("the converter wrote no output")
            in_bytes, out_bytes = os.path.getsize(src), os.path.getsize(tmp_out)
            summary.update(input_bytes=in_bytes, output_bytes=out_bytes,
                           size_ratio=round(out_bytes / in_bytes, 1) if in_bytes else None)
            if self._in_use(job.location, out_path):  # a print may have started meanwhile
                return self._hold(job, f"the printer is printing {out_name}; not overwriting it")
            stored = self._publish(job, tmp_out, out_name, summary)
        except Cancelled:
            return self._record(JobResult(job, "interrupted", "OctoPrint stopped during the conversion; will convert "
                                          "at the next start", wall_s=time.perf_counter() - t0))
        except Exception as exc:  # noqa: BLE001 - report, never kill the thread
            if self._stop.is_set():
                return self._record(JobResult(job, "interrupted", "OctoPrint stopped during the conversion; will "
                                              "convert at the next start", wall_s=time.perf_counter() - t0))
            return self._record(JobResult(job, "failed", clean(str(exc) or type(exc).__name__),
                                          wall_s=time.perf_counter() - t0))
        finally:
            shutil.rmtree(tmp_dir, ignore_errors=True)
        return self._record(JobResult(job, "done", done_message(stored, summary), stored, summary,
                                      time.perf_counter() - t0))
