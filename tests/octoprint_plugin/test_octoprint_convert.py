"""The plugin's conversion process (no OctoPrint needed): the CLI's settings and bytes, failures, stopping."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import threading
import time

import pytest

from gcode_fbs.errors import GcodeFbsError
from gcode_fbs.octoprint_plugin.convert import (
    CHILD_ENV,
    convert_in_child,
    mode_choices,
    resolve_profile,
    validate,
)
from gcode_fbs.octoprint_plugin.jobs import Cancelled

REPO = pathlib.Path(__file__).resolve().parents[2]


def part_gcode(layers: int) -> bytes:
    lines = ["; test part", "G21", "G90", "M83", "G28", "G1 Z0.3 F600"]
    for layer in range(layers):
        lines.append(f"G1 Z{0.3 + 0.2 * layer:.2f} F600")
        for i in range(10):
            a, b = 20 + 2 * i, 120 - 2 * i
            lines += [f"G1 X{a} Y{a} F6000", f"G1 X{b} Y{a} E2.0 F3000", f"G1 X{b} Y{b} E2.0", f"G1 X{a} Y{b} E2.0",
                      f"G1 X{a} Y{a} E2.0"]
    return ("\n".join(lines) + "\nM84\n").encode()


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    return env


def test_child_forces_one_blas_thread_before_numpy():
    code = ("import os; os.environ['OPENBLAS_NUM_THREADS'] = os.environ['MKL_NUM_THREADS'] = '4'; "
            "import sys; import gcode_fbs.octoprint_plugin.child; "
            "print(os.environ['OPENBLAS_NUM_THREADS'], os.environ['MKL_NUM_THREADS'], 'numpy' in sys.modules)")
    env = {**_env(), "GCODE_FBS_OCTOPRINT_CHILD": "1"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120, check=True)
    assert out.stdout.split() == ["1", "1", "False"]
    assert CHILD_ENV["OPENBLAS_NUM_THREADS"] == CHILD_ENV["MKL_NUM_THREADS"] == "1"


def test_child_gives_the_cli_bytes_and_progress(tmp_path, monkeypatch):
    src = tmp_path / "part.gcode"
    src.write_bytes(part_gcode(2))
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "4")  # OctoPrint's environment: the child must not inherit it
    calls = []
    summary = convert_in_child(str(src), str(tmp_path / "plugin.gcode"), profile="cartesian_generic",
                               compensation="fbs", progress=lambda d, t: calls.append((d, t)))
    env = {k: v for k, v in _env().items() if k not in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    subprocess.run([sys.executable, "-c", "from gcode_fbs.cli import main; main()", "process", str(src), "-o",
                    str(tmp_path / "cli.gcode"), "--profile", "cartesian_generic", "--compensation", "fbs", "-q"],
                   check=True, env=env, timeout=300)
    assert (tmp_path / "plugin.gcode").read_bytes() == (tmp_path / "cli.gcode").read_bytes()
    assert summary["compensation"] == "fbs" and summary["segments"] > 0 and summary["duration_s"] > 0
    total = part_gcode(2).count(b"\n")
    assert calls[0] == (0, 0) and calls[-1] == (total, total)  # at once, then each line read, then the end
    assert all(d < total for d, t in calls[:-1])
    assert [d for d, t in calls] == sorted(d for d, t in calls)
    assert set(os.listdir(tmp_path)) == {"part.gcode", "plugin.gcode", "cli.gcode"}  # no temporary left


def test_child_failure_is_one_line(tmp_path):
    src = tmp_path / "bad.gcode"
    src.write_bytes(part_gcode(1).replace(b"M84\n", b"G1 X900 Y20 F6000\nM84\n"))
    with pytest.raises(GcodeFbsError) as info:
        convert_in_child(str(src), str(tmp_path / "out.gcode"), profile="cartesian_generic", compensation="none",
                         progress=lambda d, t: None)
    message = str(info.value)
    assert "outside the machine's travel" in message and "\n" not in message and "Traceback" not in message
    assert not (tmp_path / "out.gcode").exists()
    with pytest.raises(GcodeFbsError, match="unknown profile 'hframe_ender6'"):
        convert_in_child(str(src), str(tmp_path / "out.gcode"), profile="hframe_ender6", compensation="auto",
                         progress=lambda d, t: None)


def test_stopping_ends_the_child(tmp_path):
    src = tmp_path / "long.gcode"
    src.write_bytes(part_gcode(30))
    stop = threading.Event()
    procs = []
    result = {}

    def run():
        try:
            convert_in_child(str(src), str(tmp_path / "out.gcode"), profile="cartesian_generic", compensation="fbs",
                             progress=lambda d, t: None, stop=stop, on_start=procs.append)
        except Cancelled:
            result["cancelled"] = True

    t = threading.Thread(target=run)
    t.start()
    deadline = time.monotonic() + 60
    while not procs and time.monotonic() < deadline:
        time.sleep(0.05)
    stop.set()
    t.join(60)
    assert result == {"cancelled": True} and procs[0].poll() is not None
    assert not (tmp_path / "out.gcode").exists()


def test_choices_and_validation(tmp_path):
    assert validate("", "auto", None) == "no machine profile chosen"
    assert "unknown profile 'hframe_ender6'" in validate("hframe_ender6", "auto", None)
    assert "does not apply to a hframe machine" in validate("hframe_ender5", "lpv", None)
    assert "unknown compensation mode 'fbz'" in validate("cartesian_generic", "fbz", None)
    assert "choose a shipped profile" in validate("/etc/hosts", "auto", None)
    assert validate("hframe_ender5", "fbs-racking", None) is None
    hframe = [m["value"] for m in mode_choices("hframe")]
    assert hframe[0] == "auto" and "fbs-racking" in hframe and "lpv" not in hframe
    assert "fbs-racking" not in [m["value"] for m in mode_choices("cartesian")]
    (tmp_path / "mine.toml").write_text("x = 1\n")
    assert resolve_profile("mine.toml", tmp_path) == str(tmp_path / "mine.toml")
    assert resolve_profile("hframe_ender5", tmp_path) == "hframe_ender5"
    assert validate("mine.toml", "auto", tmp_path) is not None  # a broken user profile is refused


def test_auto_label_and_profile_choice_say_what_auto_runs():
    """A bed-slinger profile's auto is the payload schedule, not the kind's default (the label said the latter)."""
    cart = mode_choices("cartesian")[0]["label"]
    assert "fbs-payload on a profile with [payload]" in cart
    assert "payload" not in mode_choices("hframe")[0]["label"]
    from gcode_fbs.octoprint_plugin.convert import profile_choices

    by_name = {c["value"]: c for c in profile_choices(None)}
    assert by_name["cartesian_generic"]["auto"] == "fbs-payload"
    assert by_name["hframe_ender5"]["auto"] == "fbs-racking-robust"
