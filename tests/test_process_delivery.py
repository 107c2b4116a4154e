"""`gcode-fbs process` delivery paths: step tables, --in-place, batch, shaper flags, firmware lines, G92."""

from __future__ import annotations

import hashlib
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from gcode_fbs.cli import main
from gcode_fbs.gcode.model import Move, Passthrough
from gcode_fbs.gcode.reader import read_events
from gcode_fbs.output.firmware_lines import HEADER_TAG, NORMAL_TAG, is_inserted
from gcode_fbs.output.steps import profile_motors, read_step_table
from gcode_fbs.output.writer import FIRMWARE_LINES, INSERTED_TAG, firmware_lines
from gcode_fbs.pipeline import already_processed, process_file
from gcode_fbs.profiles import load_profile

from _limits_state import limit_states
from conftest import SLICER_GCODE

CUBE = SLICER_GCODE / "prusaslicer_cube20_marlin2_m83.gcode"


def run(args, env=None):
    """Run the console entry point in-process; (exit code, stdout, stderr)."""
    runner = CliRunner()
    code = 0
    with runner.isolation(env=env) as streams:
        try:
            main(list(args))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        out = streams[0].getvalue().decode()
        err = streams[1].getvalue().decode() if len(streams) > 1 and streams[1] is not None else ""
    return code, out, err


def sha(p: pathlib.Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def cube_part(tmp_path_factory):
    """The first layers of the PrusaSlicer cube (tests/data) (quick to compensate)."""
    d = tmp_path_factory.mktemp("part")
    p = d / "cube_part.gcode"
    p.write_bytes(b"".join(CUBE.read_bytes().splitlines(keepends=True)[:700]))
    return p


# --------------------------------------------------------------------------- --format steps


@pytest.mark.parametrize("profile_name", ["hframe_ender5", "cartesian_generic"])
def test_step_table_reproduces_the_compensated_joint_trajectory(cube_part, tmp_path, profile_name):
    prof = load_profile(profile_name)
    dst = tmp_path / "steps"  # .npz is appended
    code, _, err = run(["process", str(cube_part), "-o", str(dst), "--profile", profile_name, "--format", "steps", "-q"])
    assert code == 0, err
    table = read_step_table(tmp_path / "steps.npz")
    assert table.header["compensation"] == ("fbs-racking-robust" if profile_name == "hframe_ender5" else "fbs-payload")
    assert table.header["source"] == cube_part.name
    samples = tmp_path / "s.npz"
    code, _, err = run(["process", str(cube_part), "-o", str(samples), "--profile", profile_name, "--format", "samples", "-q"])
    assert code == 0, err
    with np.load(samples) as z:
        t = z["t_s"]
        xyz = np.stack([z["x_mm"], z["y_mm"], z["z_mm"]], axis=1)
        e = z["e_mm"]
    names, q, spu, _ = profile_motors(prof, xyz, e)
    assert list(table.motors) == names
    assert table.header["n_samples"] == t.size
    got = table.positions(t, in_steps=True)
    # within one step of the joint trajectory at every sample (the samples file rounds to 1e-5 mm)
    err_steps = np.abs(got - q * spu)
    assert err_steps.max() <= 1.0 + 1e-5 * spu.max()
    assert all(table.times_s[m].size > 0 for m in names if m != "z")  # every planar motor moved


# --------------------------------------------------------------------------- --in-place


def test_in_place_replaces_the_file_and_refuses_a_second_run(cube_part, tmp_path):
    f = tmp_path / "job.gcode"
    f.write_bytes(cube_part.read_bytes())
    ref = tmp_path / "ref.gcode"
    assert run(["process", str(cube_part), "-o", str(ref), "--profile", "cartesian_generic", "--compensation",
                "none", "-q"])[0] == 0
    f.chmod(0o640)
    code, _, err = run(["process", "--in-place", "--profile", "cartesian_generic", "--compensation", "none", "-q", str(f)])
    assert code == 0, err
    assert f.read_bytes() == ref.read_bytes()
    assert f.stat().st_mode & 0o777 == 0o640  # the input's mode is kept
    assert sorted(p.name for p in tmp_path.iterdir()) == ["job.gcode", "ref.gcode"]
    assert already_processed(f) and not already_processed(cube_part)
    # never compensate twice: refused with one line, the file untouched
    digest = sha(f)
    code, _, err = run(["process", "--in-place", "--profile", "cartesian_generic", str(f)])
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "already written by gcode-fbs" in lines[0] and "--force" in lines[0]
    assert sha(f) == digest
    code, _, err = run(["process", "--in-place", "--profile", "cartesian_generic", "--compensation", "none",
                        "--force", "-q", str(f)])
    assert code == 0, err
    assert sha(f) != digest


def test_in_place_failure_leaves_the_file_byte_identical(tmp_path):
    f = tmp_path / "bad.gcode"
    f.write_bytes(b"G28\nG1 Z1 F600\nG1 X10 Y10 F3000\nG1 X500 Y10\nG1 X10 Y10\n")  # X500: outside the travel
    digest = sha(f)
    code, _, err = run(["process", "--in-place", "--profile", "cartesian_generic", str(f)])
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gcode-fbs: error: ") and f"{f}:4:" in lines[0], err
    assert sha(f) == digest
    assert [p.name for p in tmp_path.iterdir()] == ["bad.gcode"]


def test_in_place_profile_and_output_name_from_the_environment(tmp_path):
    f = tmp_path / "job.gcode.pp"
    f.write_text("G28\nG1 Z0.3 F600\nG1 X20 Y10 E1 F1800\n")
    env = {"GCODE_FBS_PROFILE": "cartesian_generic", "SLIC3R_PP_OUTPUT_NAME": str(tmp_path / "final name.gcode"),
           "SLIC3R_GCODE_FLAVOR": "klipper"}
    code, _, err = run(["process", "--in-place", "--compensation", "none", "-q", str(f)], env=env)
    assert code == 0, err
    assert "warning" in err and "klipper" in err and "marlin" in err  # cartesian_generic writes for Marlin
    head = f.read_text().split("G28", 1)[0]
    assert "profile: cartesian_generic" in head and "slicer output name: final name.gcode" in head
    assert "slicer G-code flavor: klipper" in head
    # no profile at all: a usage error
    g = tmp_path / "other.gcode"
    g.write_text("G1 X1 F600\n")
    code, _, err = run(["process", "--in-place", str(g)], env={"GCODE_FBS_PROFILE": ""})
    assert code == 2 and "GCODE_FBS_PROFILE" in err
    assert g.read_text() == "G1 X1 F600\n"


@pytest.mark.parametrize("extra", [[], ["-o", "x.gcode", "--in-place"], ["-o", "x.gcode", "--out-dir", "d"],
                                   ["--in-place", "--out-dir", "d"]])
def test_exactly_one_destination(tmp_path, extra):
    f = tmp_path / "a.gcode"
    f.write_text("G1 X1 F600\n")
    code, _, err = run(["process", str(f), "--profile", "cartesian_generic", *[str(tmp_path / e) if e in ("x.gcode", "d")
                                                                              else e for e in extra]])
    assert code == 2 and "exactly one of" in err
    assert f.read_text() == "G1 X1 F600\n"


# --------------------------------------------------------------------------- batch


def test_batch_converts_the_good_files_and_names_the_bad_one(tmp_path):
    good = []
    for k in range(2):
        p = tmp_path / f"good{k}.gcode"
        p.write_text(f"G28\nG1 Z0.3 F600\nG1 X{20 + k} Y10 E1 F1800\nG1 X40 Y{10 + k} E2\nM107\n")
        good.append(p)
    bad = tmp_path / "broken.gcode"
    bad.write_text("G28\nG1 X10 Y10 F3000\nG1 Xnan Y0\n")
    out = tmp_path / "out"
    code, stdout, stderr = run(["process", str(good[0]), str(bad), str(good[1]), "--out-dir", str(out), "--jobs", "2",
                                "--profile", "cartesian_generic", "--compensation", "none"])
    assert code == 1
    assert sorted(p.name for p in out.iterdir()) == ["good0.gcode", "good1.gcode"]
    for p in good:
        moves = [m for m in read_events(str(out / p.name)) if isinstance(m, Move)]
        src_end = [m for m in read_events(str(p)) if isinstance(m, Move)][-1].end
        np.testing.assert_allclose(moves[-1].end, src_end, atol=1e-4)
    assert len([ln for ln in stderr.splitlines() if ln.startswith("[")]) == 3  # one progress line per file
    row = next(ln for ln in stdout.splitlines() if ln.startswith("broken.gcode"))
    assert "failed" in row and ":3:" in row
    assert "2 of 3 converted, 1 failed" in stdout


# --------------------------------------------------------------------------- shaper flags


def _samples(src, dst, *args):
    code, _, err = run(["process", str(src), "-o", str(dst), "--profile", "cartesian_generic", "--format", "samples",
                        "-q", *args])
    assert code == 0, err
    with np.load(dst) as z:
        return np.stack([z["x_mm"], z["y_mm"]], axis=1)


def test_shaper_flags_reach_the_shaper(tmp_path):
    src = tmp_path / "sq.gcode"
    src.write_text("G28\nG1 Z1 F600\nG1 X60 Y20 F9000\nG1 X60 Y60\nG1 X20 Y60\nG1 X20 Y20\n")
    planned = _samples(src, tmp_path / "n.npz", "--compensation", "none")
    off = _samples(src, tmp_path / "off.npz", "--compensation", "zv", "--shaper-freq", "0,0")
    np.testing.assert_allclose(off, planned, atol=1e-9)  # 0 Hz: shaping off on both axes
    x_only = _samples(src, tmp_path / "x.npz", "--compensation", "zv", "--shaper-freq", "40,0")
    np.testing.assert_allclose(x_only[:, 1], planned[:, 1], atol=1e-9)
    assert np.abs(x_only[:, 0] - planned[:, 0]).max() > 0.01
    d1 = _samples(src, tmp_path / "d1.npz", "--compensation", "zv", "--shaper-freq", "40", "--shaper-damping", "0.3")
    assert np.abs(d1[:, 0] - x_only[:, 0]).max() > 1e-4  # the damping changes the shaper
    code, _, err = run(["process", str(src), "-o", str(tmp_path / "e.npz"), "--profile", "cartesian_generic",
                        "--compensation", "zv", "--shaper-freq", "40,abc"])
    assert code == 1 and "--shaper-freq" in err


# --------------------------------------------------------------------------- firmware lines


def test_klipper_firmware_lines_and_turning_them_off(tmp_path):
    text = (pathlib.Path(__file__).resolve().parents[1] / "profiles" / "cartesian_generic.toml").read_text()
    klipper = tmp_path / "klipper.toml"
    klipper.write_text(text.replace('firmware = "marlin"', 'firmware = "klipper"'))
    src = tmp_path / "job.gcode"
    src.write_text("G28\nSET_VELOCITY_LIMIT ACCEL=3000\nG1 Z1 F600\nG1 X30 Y20 F6000\nM204 S500\nG1 X40 Y20\n")
    out = tmp_path / "out.gcode"
    code, _, err = run(["process", str(src), "-o", str(out), "--profile", str(klipper), "--compensation", "none", "-q"])
    assert code == 0, err
    lines = out.read_text().splitlines()
    block = firmware_lines("klipper")
    assert len(block) == len(FIRMWARE_LINES["klipper"]) and block[0].startswith("SET_VELOCITY_LIMIT VELOCITY=1000 ")
    first = lines.index(block[0])
    # raised only after the start's G28 and the file's own limit line, right before the first G1
    assert lines.index("G28") < lines.index("SET_VELOCITY_LIMIT ACCEL=3000") < first
    assert lines[first : first + len(block)] == block and lines[first + len(block)].startswith("G1 ")
    i = lines.index("M204 S500")  # verbatim while raised, raised again before the next G1
    assert lines[i + 1 : i + 1 + len(block)] == block and lines[i + 1 + len(block)].startswith("G1 ")
    assert sum(INSERTED_TAG in ln for ln in lines) == 2 * len(block)
    # the end: Klipper's normal limits (the profile's planned ones), then the file's own last lines replayed
    tail = lines[lines.index(block[0], i) + len(block):]
    normal = [ln for ln in tail if ln.endswith(NORMAL_TAG)]
    lim = load_profile(klipper).limits
    assert normal == [f"SET_VELOCITY_LIMIT VELOCITY={lim.velocity_mm_s:g} ACCEL={lim.accel_mm_s2:g} MINIMUM_CRUISE_RATIO=0.5 "
                      f"SQUARE_CORNER_VELOCITY=5{NORMAL_TAG}", "SET_VELOCITY_LIMIT ACCEL=3000" + NORMAL_TAG,
                      "M204 S500" + NORMAL_TAG]
    assert lines[0].startswith(";") and any("virtual SD" in ln for ln in lines[:first])
    assert lines.count("M220 S100" + HEADER_TAG) == 1
    out2 = tmp_path / "out2.gcode"
    code, _, err = run(["process", str(src), "-o", str(out2), "--profile", str(klipper), "--compensation", "none", "-q",
                        "--no-firmware-lines"])
    assert code == 0, err
    assert INSERTED_TAG.strip() not in out2.read_text().split("; gcode-fbs result:", 1)[1]
    # the planned limits still follow the file's own lines (the planner reads them, not the firmware lines)
    assert [ln for ln in out2.read_text().splitlines() if not ln.startswith(("G1 ", ";"))] == \
        [ln for ln in src.read_text().splitlines() if not ln.startswith("G1 ")]


def test_output_ends_with_the_source_last_line(cube_part, tmp_path):
    # slicers end with their configuration block and read it back from the end of the file
    src = tmp_path / "s.gcode"
    src.write_bytes(cube_part.read_bytes() + b"; prusaslicer_config = begin\n; a = 1\n; prusaslicer_config = end\n")
    out = tmp_path / "o.gcode"
    s = process_file(src, out, profile="cartesian_generic", compensation="none")
    src_last = src.read_bytes().splitlines()[-1]
    body = out.read_bytes().splitlines()
    assert body[-1] == src_last
    summary = next(ln for ln in body[:40] if ln.startswith(b"; gcode-fbs result:"))
    assert f"{s['segments']} G1 segments".encode() in summary


# --------------------------------------------------------------------------- G92 with compensation


def test_g92_xyz_executes_at_the_planned_position_under_compensation(tmp_path):
    src = tmp_path / "g92.gcode"
    src.write_text("G28\nG1 Z1 F600\nG1 X60 Y40 F9000\nG1 X120 Y40\nG92 X0 Y0\nG1 X-60 Y20\nG1 X-30 Y-10\n")
    out = tmp_path / "out.gcode"
    code, _, err = run(["process", str(src), "-o", str(out), "--profile", "hframe_ender5", "-q"])
    assert code == 0, err
    ev = list(read_events(str(out)))
    k = next(i for i, e in enumerate(ev) if isinstance(e, Passthrough) and e.raw.startswith(b"G92 X0 Y0"))
    before = [e for e in ev[:k] if isinstance(e, Move)][-1]
    np.testing.assert_allclose(before.end[:3], (120, 40, 1), atol=1e-4)  # at rest on the planned vertex
    moves = [e for e in ev if isinstance(e, Move)]
    # in machine terms the job ends where the source does (G92 moved the origin to (120, 40))
    np.testing.assert_allclose(moves[-1].end[:3], (90, 30, 1), atol=1e-4)
    src_moves = [e for e in read_events(str(src)) if isinstance(e, Move)]
    np.testing.assert_allclose(src_moves[-1].end[:3], (90, 30, 1), atol=1e-9)


# --------------------------------------------------------------------------- python -m gcode_fbs


def test_python_m_gcode_fbs(tmp_path):
    r = subprocess.run([sys.executable, "-m", "gcode_fbs", "process", "--help"], capture_output=True, text=True,
                       timeout=120, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr
    for opt in ("--in-place", "--out-dir", "--jobs", "--shaper-freq", "--shaper-damping", "--no-firmware-lines",
                "--force", "steps"):
        assert opt in r.stdout


def test_written_rates_are_checked_against_the_inserted_firmware_limits(tmp_path, monkeypatch):
    from gcode_fbs.output import writer as W

    src = tmp_path / "job.gcode"
    src.write_text("G28\nG1 Z1 F600\nG1 X50 Y50 F3000\nG1 X100 Y50 F6000\nG1 X120 Y60 F1200\n")
    s = process_file(src, tmp_path / "ok.gcode", profile="cartesian_generic", compensation="none")
    assert 99.0 < s["peak_speed_mm_s"] <= 100.0 * 1.001  # the F6000 move
    monkeypatch.setattr(W, "INSERTED_VELOCITY_MM_S", 80.0)
    code, _, err = run(["process", str(src), "-o", str(tmp_path / "o.gcode"), "--profile", "cartesian_generic",
                        "--compensation", "none", "-q"])
    assert code == 1 and f"{src}:4:" in err and "firmware lines allow" in err, err
    assert not (tmp_path / "o.gcode").exists()
    code, _, err = run(["process", str(src), "-o", str(tmp_path / "o.gcode"), "--profile", "cartesian_generic",
                        "--compensation", "none", "-q", "--no-firmware-lines"])
    assert code == 0, err


def test_step_table_on_the_delta_profile(tmp_path):
    prof = load_profile("delta_mp_pro")
    src = tmp_path / "d.gcode"
    src.write_text("G28\nG1 Z5 F600\nG1 X30 Y10 F3000\nG1 X-20 Y40 E1\nG1 X-30 Y-30 E2\nG1 X0 Y0 Z2 E2.5\n")
    for fmt, dst in (("steps", tmp_path / "d.npz"), ("samples", tmp_path / "s.npz")):
        code, _, err = run(["process", str(src), "-o", str(dst), "--profile", "delta_mp_pro", "--format", fmt,
                            "--compensation", "none", "-q"])
        assert code == 0, err
    table = read_step_table(tmp_path / "d.npz")
    with np.load(tmp_path / "s.npz") as z:
        t = z["t_s"]
        names, q, spu, _ = profile_motors(prof, np.stack([z["x_mm"], z["y_mm"], z["z_mm"]], axis=1), z["e_mm"])
    assert list(table.motors) == names and len(names) == 4
    assert np.abs(table.positions(t, in_steps=True) - q * spu).max() <= 1.0 + 1e-5 * spu.max()


def test_mid_file_g28_settles_and_restarts_the_compensation(tmp_path):
    src = tmp_path / "rehome.gcode"
    src.write_text("G28\nG1 Z1 F600\nG1 X100 Y100 F6000\nG1 X120 Y100\nG1 X120 Y120\n"
                   "G28 X0\nG1 X20 Y120 F6000\nG1 X20 Y140\n")
    out = tmp_path / "out.gcode"
    code, _, err = run(["process", str(src), "-o", str(out), "--profile", "hframe_ender5", "-q"])
    assert code == 0, err
    ev = list(read_events(str(out)))
    k = next(i for i, e in enumerate(ev) if isinstance(e, Passthrough) and e.raw.startswith(b"G28 X0"))
    before = [e for e in ev[:k] if isinstance(e, Move)][-1]
    np.testing.assert_allclose(before.end[:3], (120, 120, 1), atol=1e-4)  # at rest on the planned vertex
    after = [e for e in ev[k:] if isinstance(e, Move)]
    bound = load_profile("hframe_ender5").safety.max_correction_mm
    assert np.linalg.norm(np.subtract(after[0].end[:3], (0, 120, 1))) <= bound
    np.testing.assert_allclose(after[-1].end[:3], (20, 140, 1), atol=1e-4)


def test_limit_lines_inside_a_run_of_lines_at_one_vertex(tmp_path):
    """Lines at one instant travel through the planner joined; the limit lines among them are
    still found one by one and each met while raised is followed by the raised block (the last one
    unterminated); the restore at the end replays the latest of each."""
    src = tmp_path / "job.gcode"
    run_of_lines = "".join(f"; note {i}\n" for i in range(500))
    src.write_bytes((
        "G28\nG1 Z1 F600\nG1 X30 Y20 F6000\n" + run_of_lines + "M204 S500\n" + run_of_lines + "M201 X800\n"
        + run_of_lines + "G1 X40 Y20\n" + run_of_lines + "M203 X200"
    ).encode())
    out = tmp_path / "out.gcode"
    code, _, err = run(["process", str(src), "-o", str(out), "--profile", "cartesian_generic", "--compensation", "none", "-q"])
    assert code == 0, err
    lines = out.read_text().splitlines()
    block = firmware_lines("marlin")
    states = limit_states(lines)
    assert all(states[i] == "raised" for i, ln in enumerate(lines) if ln.startswith("G1 "))
    j = lines.index("M201 X800")
    i = next(k for k in range(j, len(lines)) if lines[k].startswith("G1 "))  # raised again once, right before it
    assert lines[i - len(block) : i] == block
    assert sum(INSERTED_TAG in ln for ln in lines) == 2 * len(block)
    normal = [ln for ln in lines if ln.endswith(NORMAL_TAG)]
    assert normal[-2:] == ["M204 S500" + NORMAL_TAG, "M201 X800" + NORMAL_TAG]  # the trailing M203 came after
    assert limit_states(lines + [""])[-1] == "normal"
    body = [ln for ln in lines if not ln.startswith("G1 ") and not is_inserted(ln)]

    src_body = [ln for ln in src.read_text().splitlines() if not ln.startswith("G1 ")]
    assert body[-len(src_body):] == src_body  # every line, in order
