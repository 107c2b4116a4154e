"""Batch conversion: isolation of failures, outputs, ordering, summary."""

from __future__ import annotations

import os
import pathlib
import time

import pytest

from gcode_fbs.batch import (
    BatchResult,
    exit_code,
    format_summary,
    output_path,
    plan_outputs,
    progress_line,
    run_batch,
)
from gcode_fbs.errors import GcodeError, OutputError

from conftest import slicer_gcode_files


def fake_process(src, dst, *, profile, compensation, fmt, limits_mode, junction, options):
    """Stand-in for process_file: a checksum of the input written atomically, or a failure."""
    data = pathlib.Path(src).read_bytes()
    if b"FAIL" in data:
        raise GcodeError("cannot read this", path=src, line=2)
    if b"BUG" in data:
        raise ZeroDivisionError("division by zero")
    if b"CRASH" in data:
        os._exit(3)  # the worker process dies
    if b"SLOW" in data:
        time.sleep(0.3)
    tmp = pathlib.Path(dst).with_name("." + pathlib.Path(dst).name + ".tmp")
    tmp.write_bytes(data.upper() + f"; profile={profile} comp={compensation}\n".encode())
    os.replace(tmp, dst)
    return {"lines": data.count(b"\n"), "profile": profile, "pid": os.getpid()}


def _inputs(tmp_path, contents):
    src_dir = tmp_path / "in"
    src_dir.mkdir()
    paths = []
    for i, text in enumerate(contents):
        p = src_dir / f"f{i:02d}.gcode"
        p.write_bytes(text.encode())
        paths.append(p)
    return paths


@pytest.mark.parametrize("jobs", [1, 2])
def test_failures_are_isolated(tmp_path, jobs):
    contents = ["G1 X1\n", "G1 X2\nFAIL\n", "G1 X3\n", "BUG\n", "G1 X5\nG1 Y1\n"]
    inputs = _inputs(tmp_path, contents)
    seen = []
    res = run_batch(inputs, tmp_path / "out", jobs=jobs, profile="hframe_ender5", compensation="none",
                    on_progress=lambda r, d, n: seen.append((r.src, d, n)), processor=fake_process)
    assert [r.src for r in res] == [str(p) for p in inputs]  # input order
    assert [r.status for r in res] == ["ok", "failed", "ok", "failed", "ok"]
    assert res[1].error.endswith("f01.gcode:2: cannot read this")
    assert res[3].error == "ZeroDivisionError: division by zero"
    assert sorted(d for _, d, _ in seen) == [1, 2, 3, 4, 5] and all(n == 5 for *_, n in seen)
    out = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert out == ["f00.gcode", "f02.gcode", "f04.gcode"]  # nothing for the failed ones, no temp files
    for r, text in zip(res, contents):
        if r.ok:
            assert pathlib.Path(r.dst).read_bytes() == text.upper().encode() + b"; profile=hframe_ender5 comp=none\n"
            assert r.summary["lines"] == text.count("\n") and r.wall_s >= 0
    assert exit_code(res) == 1
    assert exit_code([r for r in res if r.ok]) == 0


def test_parallel_uses_several_processes(tmp_path):
    inputs = _inputs(tmp_path, ["SLOW\n"] * 4)
    res = run_batch(inputs, tmp_path / "out", jobs=2, profile="p", processor=fake_process)
    assert all(r.ok for r in res)
    pids = {r.summary["pid"] for r in res}
    assert len(pids) == 2 and os.getpid() not in pids


def test_crashed_worker_only_fails_its_file(tmp_path):
    contents = ["G1 X1\n", "SLOW\n", "CRASH\n", "G1 X4\n", "SLOW\n", "G1 X6\n"]
    inputs = _inputs(tmp_path, contents)
    res = run_batch(inputs, tmp_path / "out", jobs=2, profile="p", processor=fake_process)
    assert [r.status for r in res] == ["ok", "ok", "failed", "ok", "ok", "ok"]
    assert "worker" in res[2].error
    for r, text in zip(res, contents):
        if r.ok:
            assert pathlib.Path(r.dst).read_bytes().startswith(text.upper().encode())


def test_output_planning(tmp_path):
    assert output_path("a/b/part.gcode", tmp_path, "samples") == tmp_path / "part.csv"
    assert output_path("part.gco", tmp_path, "steps") == tmp_path / "part.npz"
    with pytest.raises(OutputError):
        output_path("x.gcode", tmp_path, "pdf")
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    with pytest.raises(OutputError, match="both be written"):
        plan_outputs([tmp_path / "a" / "x.gcode", tmp_path / "b" / "x.gcode"], tmp_path / "out")
    src = tmp_path / "a" / "x.gcode"
    src.write_text("G1 X1\n")
    with pytest.raises(OutputError, match="overwrite an input"):
        plan_outputs([src], tmp_path / "a")
    assert src.read_text() == "G1 X1\n"
    with pytest.raises(ValueError):
        run_batch([src], tmp_path / "o", jobs=0, profile="p", processor=fake_process)


def test_summary_table_and_progress_line():
    res = [
        BatchResult("in/a.gcode", "out/a.gcode", "ok", None, 1.5),
        BatchResult("in/bb.gcode", "out/bb.gcode", "failed", "in/bb.gcode:3: bad", 0.25),
    ]
    text = format_summary(res, wall_s=1.6)
    lines = text.splitlines()
    assert lines[0].split() == ["file", "status", "time_s", "output", "/", "error"]
    assert lines[2].split() == ["a.gcode", "ok", "1.50", "out/a.gcode"]
    assert lines[3].split()[:3] == ["bb.gcode", "failed", "0.25"] and lines[3].endswith("in/bb.gcode:3: bad")
    assert lines[-1] == "1 of 2 converted, 1 failed; 1.75 s of conversion in 1.60 s wall"
    assert progress_line(res[0], 1, 20) == "[ 1/20] ok     in/a.gcode -> out/a.gcode (1.50 s)"
    assert progress_line(res[1], 2, 2) == "[2/2] failed in/bb.gcode: in/bb.gcode:3: bad"


def _pipeline_ready():
    try:
        from gcode_fbs.pipeline import process_file  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not _pipeline_ready(), reason="gcode_fbs.pipeline.process_file not available yet")
def test_real_pipeline_batch(tmp_path):
    files = slicer_gcode_files()[:2]
    if not files:
        pytest.skip("no slicer G-code in tests/data")
    bad = tmp_path / "broken.gcode"
    bad.write_bytes(b"G1 X10 Y10 F3000\nG1 X1e999 Y0\n")
    res = run_batch([*files, bad], tmp_path / "out", jobs=2, profile="cartesian_generic",
                    compensation="none")
    for r in res[:-1]:
        assert r.ok, r.error
        assert pathlib.Path(r.dst).stat().st_size > 0
    if not res[-1].ok:  # a broken file fails alone and leaves no output
        assert not pathlib.Path(res[-1].dst).exists()
