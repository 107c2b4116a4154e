"""Convert many G-code files in parallel worker processes.

``run_batch`` sends each input to :func:`gcode_fbs.pipeline.process_file` in a pool
of processes (``concurrent.futures.ProcessPoolExecutor``).  Each file is converted
on its own: an error in one is caught in its worker and reported in its result,
the others carry on, and because ``process_file`` writes through a temporary file
renamed into place, a failed file leaves no partial output.  ``format_summary``
renders the results as a table; ``exit_code`` says whether any failed.
"""

from __future__ import annotations

import concurrent.futures as cf
import importlib
import os
import pathlib
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from .errors import GcodeFbsError, OutputError

#: File suffix of each output format.
FORMAT_SUFFIX = {"gcode": ".gcode", "samples": ".csv", "steps": ".npz"}

DEFAULT_PROCESSOR = "gcode_fbs.pipeline:process_file"


@dataclass(frozen=True)
class BatchResult:
    """The outcome of one file.

    Attributes
    ----------
    src, dst : str
        Input and output paths.
    status : str
        ``"ok"`` or ``"failed"``.
    error : str or None
        One-line reason when failed.
    wall_s : float
        Wall time the conversion took in its worker, s.
    summary : dict
        What ``process_file`` returned (empty when failed).
    worker_pid : int
        The process that converted it.
    """

    src: str
    dst: str
    status: str
    error: str | None = None
    wall_s: float = 0.0
    summary: dict = field(default_factory=dict)
    worker_pid: int = 0

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def output_path(src: str | os.PathLike, out_dir: str | os.PathLike, fmt: str = "gcode") -> pathlib.Path:
    """Where ``src`` goes in ``out_dir``: same stem, the format's suffix."""
    try:
        suffix = FORMAT_SUFFIX[fmt]
    except KeyError:
        raise OutputError(f"unknown output format {fmt!r}; known: {', '.join(FORMAT_SUFFIX)}") from None
    return pathlib.Path(out_dir) / (pathlib.Path(src).stem + suffix)


def plan_outputs(
    inputs: Iterable[str | os.PathLike], out_dir: str | os.PathLike, fmt: str = "gcode"
) -> list[tuple[pathlib.Path, pathlib.Path]]:
    """Pair every input with its output, refusing collisions and overwriting an input.

    Raises
    ------
    OutputError
        When two inputs would write the same output, or an output is one of the inputs.
    """
    pairs = [(pathlib.Path(s), output_path(s, out_dir, fmt)) for s in inputs]
    resolved_inputs = {p.resolve() for p, _ in pairs}
    seen: dict[pathlib.Path, pathlib.Path] = {}
    for src, dst in pairs:
        key = dst.resolve()
        if key in seen:
            raise OutputError(f"{seen[key]} and {src} would both be written to {dst}")
        if key in resolved_inputs:
            raise OutputError(f"output {dst} would overwrite an input; choose another --out-dir")
        seen[key] = src
    return pairs


def _resolve(processor: str | Callable) -> Callable:
    if callable(processor):
        return processor
    module, _, name = processor.partition(":")
    return getattr(importlib.import_module(module), name)


def _convert_one(processor: str | Callable, src: str, dst: str, kwargs: Mapping[str, Any]) -> BatchResult:
    """Worker body: never raises for a conversion error, reports it instead."""
    t0 = time.perf_counter()
    try:
        fn = _resolve(processor)
        summary = fn(src, dst, **kwargs)
        status, error = "ok", None
        summary = dict(summary) if isinstance(summary, Mapping) else {}
    except GcodeFbsError as exc:
        status, error, summary = "failed", str(exc), {}
    except MemoryError:
        status, error, summary = "failed", "out of memory", {}
    except Exception as exc:  # noqa: BLE001 - one file's bug must not stop the batch
        status, error, summary = "failed", f"{type(exc).__name__}: {exc}", {}
    wall = time.perf_counter() - t0
    return BatchResult(src, dst, status, error, wall, summary, os.getpid())


def run_batch(
    inputs: Sequence[str | os.PathLike],
    out_dir: str | os.PathLike,
    *,
    jobs: int = 1,
    profile: Any,
    compensation: str = "auto",
    fmt: str = "gcode",
    limits_mode: str = "min",
    junction: str | None = None,
    options: Mapping[str, Any] | None = None,
    on_progress: Callable[[BatchResult, int, int], None] | None = None,
    processor: str | Callable = DEFAULT_PROCESSOR,
) -> list[BatchResult]:
    """Convert ``inputs`` into ``out_dir`` with ``jobs`` worker processes.

    Parameters
    ----------
    inputs : sequence of path-like
    out_dir : path-like
        Created if missing.  Each output is ``<stem><format suffix>``.
    jobs : int
        Worker processes (1: convert in this process, one file after the other).
    profile, compensation, fmt, limits_mode, junction, options
        Passed to ``process_file`` for every file (``profile`` a name or path, so it
        can be sent to the workers).
    on_progress : callable(result, done, total), optional
        Called in this process as each file finishes, in completion order.
    processor : "module:function" or callable
        What converts one file (default :func:`gcode_fbs.pipeline.process_file`); a
        callable must be picklable (module level) when ``jobs > 1``.

    Returns
    -------
    list of BatchResult
        In input order.

    Raises
    ------
    OutputError
        Before converting anything, if outputs collide or ``out_dir`` cannot be made.
    """
    if jobs < 1:
        raise ValueError("jobs must be >= 1")
    pairs = plan_outputs(inputs, out_dir, fmt)
    try:
        pathlib.Path(out_dir).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create output folder: {exc.strerror or exc}", path=str(out_dir)) from exc
    kwargs = {
        "profile": profile,
        "compensation": compensation,
        "fmt": fmt,
        "limits_mode": limits_mode,
        "junction": junction,
        "options": dict(options) if options else None,
    }
    results = _Results(len(pairs), on_progress)
    if jobs == 1 or len(pairs) <= 1:
        for k, (src, dst) in enumerate(pairs):
            results.finish(k, _convert_one(processor, str(src), str(dst), kwargs))
        return results.in_order()
    broken = _run_pool(pairs, min(jobs, len(pairs)), processor, kwargs, results)
    _retry_alone(broken, pairs, processor, kwargs, results)
    return results.in_order()


class _Results:
    """The results by input index, and the progress callback as each arrives."""

    def __init__(self, total: int, on_progress: Callable[[BatchResult, int, int], None] | None):
        self.total = total
        self.on_progress = on_progress
        self.results: list[BatchResult | None] = [None] * total
        self.done = 0

    def finish(self, k: int, res: BatchResult) -> None:
        self.results[k] = res
        self.done += 1
        if self.on_progress is not None:
            self.on_progress(res, self.done, self.total)

    def in_order(self) -> list[BatchResult]:
        return [r for r in self.results if r is not None]


def _run_pool(pairs: Sequence[tuple[pathlib.Path, pathlib.Path]], workers: int, processor: str | Callable,
              kwargs: Mapping[str, Any], results: _Results) -> list[int]:
    """Convert every pair in a pool of ``workers`` processes; the indices stranded by a worker that died."""
    broken: list[int] = []
    with cf.ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {
            pool.submit(_convert_one, processor, str(src), str(dst), kwargs): k for k, (src, dst) in enumerate(pairs)
        }
        try:
            for fut in cf.as_completed(futures):
                k = futures[fut]
                try:
                    res = fut.result()
                except cf.process.BrokenProcessPool:
                    broken.append(k)  # some worker died: every file still in that pool is retried alone
                    continue
                except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable result
                    src, dst = pairs[k]
                    res = BatchResult(str(src), str(dst), "failed", f"worker failed: {type(exc).__name__}: {exc}")
                results.finish(k, res)
        except KeyboardInterrupt:
            for fut in futures:
                fut.cancel()
            raise
    return broken


def _retry_alone(broken: Sequence[int], pairs: Sequence[tuple[pathlib.Path, pathlib.Path]], processor: str | Callable,
                 kwargs: Mapping[str, Any], results: _Results) -> None:
    """A crashed worker takes its whole pool down; convert the files it stranded one per
    fresh process so only the file that crashes fails."""
    for k in sorted(broken):
        src, dst = pairs[k]
        with cf.ProcessPoolExecutor(max_workers=1) as solo:
            try:
                res = solo.submit(_convert_one, processor, str(src), str(dst), kwargs).result()
            except Exception as exc:  # noqa: BLE001
                reason = "the worker process died" if isinstance(exc, cf.process.BrokenProcessPool) else str(exc)
                res = BatchResult(str(src), str(dst), "failed", f"worker failed: {reason}")
        results.finish(k, res)


def exit_code(results: Sequence[BatchResult]) -> int:
    """0 when every file converted, 1 when any failed."""
    return 0 if all(r.ok for r in results) else 1


def progress_line(result: BatchResult, done: int, total: int) -> str:
    """One line per finished file: ``[ 3/20] ok      a.gcode -> out/a.gcode (1.23 s)``."""
    width = len(str(total))
    head = f"[{done:>{width}}/{total}] {result.status:<6}"
    if result.ok:
        return f"{head} {result.src} -> {result.dst} ({result.wall_s:.2f} s)"
    return f"{head} {result.src}: {result.error}"


def format_summary(results: Sequence[BatchResult], wall_s: float | None = None) -> str:
    """A plain-text table of the results, one row per file, and a totals line."""
    rows = [("file", "status", "time_s", "output / error")]
    for r in results:
        rows.append((pathlib.Path(r.src).name, r.status, f"{r.wall_s:.2f}", r.dst if r.ok else (r.error or "")))
    widths = [max(len(row[i]) for row in rows) for i in range(3)]
    lines = []
    for i, row in enumerate(rows):
        lines.append(f"{row[0]:<{widths[0]}}  {row[1]:<{widths[1]}}  {row[2]:>{widths[2]}}  {row[3]}")
        if i == 0:
            lines.append("-" * (sum(widths) + 6 + max(len(r[3]) for r in rows)))
    n_ok = sum(r.ok for r in results)
    cpu = sum(r.wall_s for r in results)
    tail = f"{n_ok} of {len(results)} converted, {len(results) - n_ok} failed; {cpu:.2f} s of conversion"
    if wall_s is not None:
        tail += f" in {wall_s:.2f} s wall"
    lines.append(tail)
    return "\n".join(lines)
