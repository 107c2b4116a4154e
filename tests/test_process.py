"""`gcode-fbs process` end to end with --compensation none: read the output back and compare."""

from __future__ import annotations

import math

import numpy as np
import pytest
from click.testing import CliRunner

from gcode_fbs import safety
from gcode_fbs.cli import cli
from gcode_fbs.errors import OutputError
from gcode_fbs.gcode.model import Move, Passthrough
from gcode_fbs.gcode.reader import read_events
from gcode_fbs.output.firmware_lines import NORMAL_TAG, is_inserted
from gcode_fbs.output.step_rules import StepRules
from gcode_fbs.pipeline import process_file
from gcode_fbs.profiles import load_profile

from _limits_state import limit_states
from conftest import SLICER_GCODE

CUBE = SLICER_GCODE / "prusaslicer_cube20_marlin2_m83.gcode"
ROUND_MM = 6e-5  # 4 decimals written


def _polyline(moves):
    a = np.array([m.start[:3] for m in moves])
    b = np.array([m.end[:3] for m in moves])
    return a, b


def _dist_to_segments(p, a, b):
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    u = np.where(dd > 0, np.einsum("ij,ij->i", p - a, d) / np.where(dd > 0, dd, 1), 0.0)
    u = np.clip(u, 0, 1)
    q = a + u[:, None] * d
    return np.linalg.norm(q - p, axis=1)


def _path_deviation(out_moves, a, b, piece_mm=0.5, k=16):
    """An upper bound on the distance of the output's G1 end and mid points from the input polyline.

    The input is cut into pieces of at most ``piece_mm`` (z counted 1000-fold); each point is measured
    exactly against the ``k`` pieces with the nearest midpoints (a true distance to
    part of the path, so never less than the distance to the path).
    """
    from scipy.spatial import cKDTree

    zs = np.array([1.0, 1.0, 1000.0])  # candidates from the same layer first (layers are 0.2 mm apart)
    lens = np.linalg.norm((b - a) * zs, axis=1)
    nseg = np.maximum(1, np.ceil(lens / piece_mm)).astype(int)
    rep = np.repeat(np.arange(len(a)), nseg)
    frac0 = np.concatenate([np.arange(n) / n for n in nseg])
    frac1 = np.concatenate([(np.arange(n) + 1) / n for n in nseg])
    pa = a[rep] + (b[rep] - a[rep]) * frac0[:, None]
    pb = a[rep] + (b[rep] - a[rep]) * frac1[:, None]
    tree = cKDTree(0.5 * (pa + pb) * zs)
    ends = np.array([m.end[:3] for m in out_moves])
    starts = np.array([m.start[:3] for m in out_moves])
    pts = np.vstack([ends, 0.5 * (starts + ends)])
    _, idx = tree.query(pts * zs, k=k)
    best = np.full(len(pts), np.inf)
    for c in range(k):
        best = np.minimum(best, _dist_to_segments(pts, pa[idx[:, c]], pb[idx[:, c]]))
    return float(best.max())


@pytest.fixture(scope="module")
def cube_out(tmp_path_factory):
    d = tmp_path_factory.mktemp("proc")
    out = d / "cube_timed.gcode"
    summary = process_file(CUBE, out, profile="cartesian_generic", compensation="none",
                           options={"max_segments_per_s": 1000.0})
    return out, summary


def test_non_motion_lines_verbatim_and_in_order(cube_out):
    out, summary = cube_out
    src_pass = [ev.raw for ev in read_events(str(CUBE)) if isinstance(ev, Passthrough)]
    out_pass = [ev.raw for ev in read_events(str(out)) if isinstance(ev, Passthrough)]
    # Ours: the header (up to its summary line) and the inserted firmware lines.
    head_end = next(i for i, r in enumerate(out_pass) if r.startswith(b"; gcode-fbs result:"))
    assert out_pass[0].startswith(b"; gcode-fbs ")
    body = out_pass[head_end + 1 :]
    rest = [r for r in body if not is_inserted(r)]
    assert rest == src_pass
    assert summary["passthrough_lines"] == len(src_pass)
    assert sum(is_inserted(r) for r in out_pass) == summary["inserted_lines"]
    # Which limits are in force: raised at every timed G1, normal at every line where the
    # firmware moves by itself, after a source limit line met while raised: raised again; normal at the end.
    lines = out.read_text().splitlines()
    states = limit_states(lines)
    body_start = next(i for i, ln in enumerate(lines) if ln.startswith("M220 S100"))
    firmware_moves = {ev.raw.decode().rstrip() for ev in read_events(str(CUBE)) if isinstance(ev, Passthrough) and ev.firmware_moves}
    assert firmware_moves  # the cube homes and ends
    verbatim = {r.decode().rstrip() for r in src_pass}
    n_g1 = 0
    for i in range(body_start, len(lines)):
        ln = lines[i]
        if ln.startswith("G1 ") and ln not in verbatim:
            n_g1 += 1
            assert states[i] == "raised", (i, ln)
        elif ln in firmware_moves:
            assert states[i] == "normal", (i, ln)
    assert n_g1 == summary["segments"]
    last_g1 = max(i for i, ln in enumerate(lines) if ln.startswith("G1 ") and ln not in verbatim)
    # after the last timed G1 only lines that do not move, and the normal limits before the file ends
    assert all(not ln.startswith(("G0", "G1", "G2", "G3")) or ln in verbatim for ln in lines[last_g1 + 1 :])
    assert any(ln.endswith(NORMAL_TAG) for ln in lines[last_g1 + 1 :]) and limit_states(lines + [""])[-1] == "normal"


def test_path_within_tolerance_and_positive_e_preserved(cube_out):
    out, summary = cube_out
    src = [m for m in read_events(str(CUBE)) if isinstance(m, Move)]
    got = [m for m in read_events(str(out)) if isinstance(m, Move)]
    a, b = _polyline(src)
    tol = summary["tolerance_mm"]
    # Marlin's MIN_STEPS_PER_SEGMENT: a corner closer than a segment of min_steps + 1 steps to the kept
    # point before it is cut (as Marlin itself does when it drops a short block): by less than such a segment
    rules = StepRules.from_profile(load_profile("cartesian_generic"))
    cut_mm = rules.xyz_threshold / min(rules.steps_per_unit[:2])
    assert summary["max_deviation_mm"] <= max(tol, cut_mm) + 1e-12
    assert _path_deviation(got, a, b) <= max(tol, cut_mm) + ROUND_MM
    e_src = sum(max(m.end[3] - m.start[3], 0) for m in src)
    e_out = sum(max(m.end[3] - m.start[3], 0) for m in got)
    assert e_out == pytest.approx(e_src, rel=1e-6)  # 5-decimal E on ~1e5 segments
    assert got[-1].end[3] == pytest.approx(src[-1].end[3], abs=2e-5)


def test_implied_durations_add_up_to_the_planned_motion(cube_out):
    """Each G1's length over its F is its planned time: for Marlin (cartesian_generic's firmware) the length
    between its targets rounded to whole steps, as planner.cpp _populate_block times it (LROUND per axis,
    here 80 / 80 / 400 steps per mm, computed here on its own); the exact length would be 0.1 % long."""
    out, summary = cube_out
    got = [m for m in read_events(str(out)) if isinstance(m, Move)]
    spm = (80.0, 80.0, 400.0)
    assert load_profile("cartesian_generic").kinematics.steps_per_unit == pytest.approx(spm)
    implied = exact = 0.0
    for m in got:
        d = np.subtract(m.end, m.start)
        lxyz = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
        r = [(math.floor(m.end[c] * spm[c] + 0.5) - math.floor(m.start[c] * spm[c] + 0.5)) / spm[c] for c in range(3)]
        lr = math.sqrt(r[0] ** 2 + r[1] ** 2 + r[2] ** 2)  # positions >= 0 here: floor(x + 1/2) is lround
        implied += (lr if lr > 0 else lxyz if lxyz > 0 else abs(d[3])) / m.feed_mm_s
        exact += (lxyz if lxyz > 0 else abs(d[3])) / m.feed_mm_s
    assert implied == pytest.approx(summary["moving_time_s"], rel=2e-4)
    assert abs(exact / summary["moving_time_s"] - 1.0) > 5e-4
    assert summary["moving_time_s"] <= summary["duration_s"]
    # Only rests (padding, stops, dwells the file makes itself) are not written as motion.
    assert summary["duration_s"] - summary["moving_time_s"] < 5.0


def test_default_rate_cap_and_samples_formats(tmp_path):
    part = tmp_path / "part.gcode"  # the first layers keep this test quick
    part.write_bytes(b"".join(CUBE.read_bytes().splitlines(keepends=True)[:1200]))
    out = tmp_path / "cube.gcode"
    s = process_file(part, out, profile="cartesian_generic", compensation="none")
    assert s["segments"] / s["duration_s"] < 400
    csv = tmp_path / "cube.csv"
    s2 = process_file(part, csv, profile="cartesian_generic", compensation="none", fmt="samples")
    with open(csv) as fh:
        assert fh.readline().strip() == "t_s,x_mm,y_mm,z_mm,e_mm"
        first = np.array(fh.readline().split(","), dtype=float)
    assert first[0] == 0.0
    assert s2["samples"] == s["samples"] == round(s["duration_s"] / 1e-3) + 1
    npz = tmp_path / "cube.npz"
    process_file(part, npz, profile="cartesian_generic", compensation="none", fmt="samples")
    with np.load(npz) as z:
        t = z["t_s"]
        assert t.shape == (s["samples"],)
        np.testing.assert_array_equal(t, np.arange(t.size) * 1e-3)
        data = np.loadtxt(csv, delimiter=",", skiprows=1, max_rows=5000)
        np.testing.assert_allclose(z["x_mm"][:5000], data[:, 1], atol=6e-6)


def test_refuses_to_overwrite_the_input(tmp_path):
    src = tmp_path / "in.gcode"
    src.write_bytes(b"G1 X10 F600\n")
    with pytest.raises(OutputError):
        process_file(src, src, profile="cartesian_generic", compensation="none")
    assert src.read_bytes() == b"G1 X10 F600\n"
    r = CliRunner().invoke(cli, ["process", str(src), "-o", str(src), "--profile", "cartesian_generic", "-q"])
    assert r.exit_code != 0
    assert src.read_bytes() == b"G1 X10 F600\n"


def test_cli_process_writes_timed_gcode(tmp_path):
    src = tmp_path / "in.gcode"
    src.write_text("G28\nG1 Z0.3 F600\nG1 X20 Y10 E1 F1800\n;comment\nG1 X40 Y10 E2\nM107\n")
    out = tmp_path / "out.gcode"
    r = CliRunner().invoke(cli, ["process", str(src), "-o", str(out), "--profile", "cartesian_generic",
                                 "--compensation", "none", "--junction", "exact-stop", "--limits", "profile",
                                 "--option", "pad_s=0.1"])
    assert r.exit_code == 0, r.output
    text = out.read_text()
    assert text.startswith("; gcode-fbs")
    assert "SHAPER" in text or "M593" in text
    lines = text.splitlines()
    assert lines.index(";comment") < lines.index("M107")
    assert any(ln.startswith("G1 X40") or ln.startswith("G1 X40.0000") for ln in lines)
    moves = [m for m in read_events(str(out)) if isinstance(m, Move)]
    np.testing.assert_allclose(moves[-1].end, (40, 10, 0.3, 2), atol=ROUND_MM)


def test_cli_rejects_unknown_choices(tmp_path):
    src = tmp_path / "in.gcode"
    src.write_text("G1 X1 F600\n")
    r = CliRunner().invoke(cli, ["process", str(src), "-o", str(tmp_path / "o.gcode"), "--profile", "cartesian_generic",
                                 "--junction", "bogus"])
    assert r.exit_code == 2


class _Delay:
    """A compensator that delays by 37 samples (output length == input length)."""

    pad_s = 0.05

    def __init__(self):
        self.buf = np.empty((0, 3))
        self.first = True

    def push(self, xyz):
        if self.first:
            self.buf = np.repeat(xyz[:1], 37, axis=0)
            self.first = False
        self.buf = np.vstack([self.buf, xyz])
        out, self.buf = self.buf[: len(xyz)], self.buf[len(xyz) :]
        return out

    def finish(self):
        return np.empty((0, 3))  # the last 37 inputs fall beyond the end (at rest anyway)


def test_pipeline_realigns_a_lagging_compensator(tmp_path, monkeypatch):
    from gcode_fbs import compensation

    part = tmp_path / "part.gcode"
    part.write_bytes(b"".join(CUBE.read_bytes().splitlines(keepends=True)[:400]))
    ref = process_file(part, tmp_path / "ref.npz", profile="cartesian_generic", compensation="none", fmt="samples",
                       options={"pad_s": 0.05})
    monkeypatch.setattr(compensation, "build", lambda name, profile, options=None: _Delay())
    # A 37-sample lag is a "correction" far above safety.max_correction_mm: not what this test is about.
    monkeypatch.setattr(safety, "guard_chunk", lambda chunk, profile: 0)
    got = process_file(part, tmp_path / "lag.npz", profile="cartesian_generic", compensation="none", fmt="samples",
                       options={"pad_s": 0.01})  # the compensator's own pad_s (0.05) wins
    assert got["samples"] == ref["samples"]
    with np.load(tmp_path / "ref.npz") as a, np.load(tmp_path / "lag.npz") as b:
        np.testing.assert_array_equal(b["x_mm"][37:], a["x_mm"][:-37])
        np.testing.assert_array_equal(b["e_mm"], a["e_mm"])  # E bypasses the compensator


def test_progress_reports_lines_up_to_the_total(tmp_path):
    part = tmp_path / "part.gcode"
    lines = CUBE.read_bytes().splitlines(keepends=True)[:3000]
    part.write_bytes(b"".join(lines))
    calls = []
    process_file(part, tmp_path / "p.gcode", profile="cartesian_generic", compensation="none",
                 progress=lambda done, total: calls.append((done, total)))
    assert calls[-1] == (len(lines), len(lines))
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)
