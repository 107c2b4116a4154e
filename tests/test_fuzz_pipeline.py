"""Property-based fuzzing of reader -> planner -> compensator -> writer (issue 8).

Random mixtures of valid and invalid G-code lines go through the real
``process_file``.  Either the run is refused with a documented error naming a
line of the file, or:

- every non-motion line survives verbatim and in order;
- the written path stays within a bound of the input path (writer tolerance
  without compensation; plus ``safety.max_correction_mm`` with FBS), both ways;
- E is conserved (filament fed and retracted);
- without compensation the timed output, read back through the reader, is the
  planned trajectory: positions at the planned samples' moving time agree within
  the writer's tolerance.

Examples per test: ``GCODE_FBS_FUZZ_EXAMPLES`` (default 40 without compensation,
a tenth of it, at least 4, per FBS profile: an FBS run costs ~1 s).  The number
of cases that ran is printed at the end of the module (and appended to
``$GCODE_FBS_FUZZ_REPORT`` when set).
"""

from __future__ import annotations

import collections
import contextlib
import os
import pathlib
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from gcode_fbs.errors import GcodeFbsError
from gcode_fbs.gcode.inspect import summarize
from gcode_fbs.gcode.model import Move, Passthrough
from gcode_fbs.gcode.reader import iter_raw_lines, read_events
from gcode_fbs.pipeline import process_file
from gcode_fbs.profiles import load_profile

from _reliability import readback

N_NONE = int(os.environ.get("GCODE_FBS_FUZZ_EXAMPLES", "40"))
N_FBS = max(4, N_NONE // 10)
COUNTS: collections.Counter = collections.Counter()

#: Documented refusals: a GcodeFbsError naming a line, with one of these in its message.
REFUSALS = ("CR-only", "usable coordinate", "not a number a move can go to", "machine coordinates",
            "extra circles", "travel", "reach", "max_correction_mm")

coord = st.integers(2000, 18000).map(lambda i: i / 100)  # 20..180 mm: inside every profile's travel
inner = st.integers(6000, 12000).map(lambda i: i / 100)  # arcs of radius <= 20 mm stay inside the travel
radius = st.integers(100, 2000).map(lambda i: i / 100)
feed = st.sampled_from(["", " F600", " F1800", " F6000", " F12000"])
valid = st.one_of(
    st.builds(lambda x, y, f: f"G0 X{x} Y{y}{f}", coord, coord, feed),
    st.builds(lambda x, y, e, f: f"G1 X{x} Y{y} E{e}{f}", coord, coord, st.integers(0, 300).map(lambda i: i / 100), feed),
    st.builds(lambda e: f"G1 E{e} F1800", st.integers(-200, 200).map(lambda i: i / 100)),
    st.builds(lambda z: f"G1 Z{z} F600", st.integers(20, 500).map(lambda i: i / 100)),
    # arcs from a known start, on a circle inside the travel (half and full circles)
    st.builds(lambda x, y, r: f"G1 X{x} Y{y}\nG2 X{x + 2 * r:.2f} Y{y} I{r} J0", inner, inner, radius),
    st.builds(lambda x, y, r: f"G1 X{x} Y{y}\nG3 X{x} Y{y} I0 J{r}", inner, inner, radius),
    # a spiral (end point off the circle): warned, drawn as a spiral
    st.builds(lambda x, y, r: f"G1 X{x} Y{y}\nG2 X{x + r:.2f} Y{y + r:.2f} I{r / 2:.2f} J0", inner, inner, radius),
    st.sampled_from(["M104 S200", "; a comment", ";TYPE:WALL-OUTER", "M117 hello", "G4 P5", "M400", "T0", "T1",
                     "G92 E0", "M82", "M83", "M106 S255", "M204 S2000", "M205 X8", "G21", "G90", "M220 S100"]),
)
invalid = st.sampled_from([
    "G1 Xabc Y10", "G1 X", "FOO_MACRO A=1", "M9999", "G1 X10 Y", "G2 X30 Y30", "G1 F-5 X33", "G1 F0",
    "G123", "M600", "G29", "T?", "G1 X20 Y20 H1", "G1 X40 Y40 S1", "(unclosed", "\"quoted", "G1 X1e-3 Y50",
    "N10 G1 X50 Y50*99", "G92", "G10", "G11", "\xe9\u2713",
])
#: Lines the reader refuses (the run must stop naming them).
refused = st.sampled_from(["G1 Xnan", "G1 X1e9", "G1 Y-inf E1", "G1 X50\rG1 X60", "G2 X50 Y50 I5 J0 P5000"])
line = st.one_of(valid, valid, valid, invalid)


@st.composite
def programs(draw):
    body = draw(st.lists(line, min_size=1, max_size=30))
    if draw(st.integers(0, 4)) == 0:
        body.insert(draw(st.integers(0, len(body))), draw(refused))
    text = "G21\nG90\nM82\nG28\nG1 Z1 F600\n" + "\n".join(body) + "\n"
    return text.encode("utf-8", "surrogateescape")


def _polyline(path) -> np.ndarray:
    pts, *_ = readback(path)
    return pts


def _dist_to_polyline(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of each point to the polyline (segments of consecutive vertices)."""
    if len(poly) == 1:
        return np.linalg.norm(points - poly[0], axis=1)
    a, b = poly[:-1], poly[1:]
    ab = b - a
    l2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-30)
    out = np.empty(len(points))
    for i, p in enumerate(points):
        u = np.clip(np.einsum("ij,ij->i", p - a, ab) / l2, 0.0, 1.0)
        out[i] = np.sqrt(((a + u[:, None] * ab - p) ** 2).sum(axis=1)).min()
    return out


def _moving_time(t: np.ndarray, xyze: np.ndarray) -> np.ndarray:
    """Cumulative time of the planned samples with the rests removed, as the writer removes them.

    The writer writes an interval when a coordinate changes at the written
    precision; a rest is a run of at least 3 such unchanged intervals (a single
    one inside a motion is merged into a longer G1 by the decimation).
    """
    r = np.concatenate([np.round(xyze[:, :3], 4), np.round(xyze[:, 3:], 5)], axis=1)
    still = np.all(np.diff(r, axis=0) == 0.0, axis=1)
    rest = still.copy()
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        if b - a < 3:
            rest[a:b] = False
    return np.concatenate([[0.0], np.cumsum(np.diff(t) * ~rest)])


def _run(data: bytes, profile, compensation: str, check_timing: bool) -> None:
    with tempfile.TemporaryDirectory() as d:
        src = pathlib.Path(d) / "in.gcode"
        src.write_bytes(data)
        dst = pathlib.Path(d) / "out.gcode"
        n_lines = len(list(iter_raw_lines(str(src))))
        try:
            # without Marlin's per-move rules: this checks the timed output against the plan exactly;
            # the rules (which merge segments on purpose) are checked in test_step_rules.py
            summary = process_file(src, dst, profile=profile, compensation=compensation, options={"step_rules": 0})
        except GcodeFbsError as exc:
            assert exc.line is not None and 1 <= exc.line <= n_lines, exc
            assert any(r in exc.message for r in REFUSALS), exc
            raw_line = list(iter_raw_lines(str(src)))[exc.line - 1]
            assert any(r.encode() in raw_line for r in ("nan", "inf", "1e9", "\r", "P5000")) or "travel" in exc.message \
                or "reach" in exc.message or "max_correction" in exc.message, (exc, raw_line)
            assert not dst.exists()
            COUNTS[f"refused ({compensation})"] += 1
            return
        COUNTS[f"converted ({compensation})"] += 1
        src_events = list(read_events(str(src), home_mm=tuple(profile.home_mm)))
        # 1. non-motion lines survive, in order
        needles = [e.raw for e in src_events if isinstance(e, Passthrough)]
        it = iter(iter_raw_lines(str(dst)))
        assert all(any(n == h for h in it) for n in needles)
        # 2. path within a bound, both ways (vertices of one against the polyline of the other)
        moves = [e for e in src_events if isinstance(e, Move)]
        out = _polyline(dst)
        if not moves:
            return
        inp = np.array([moves[0].start[:3]] + [m.end[:3] for m in moves])
        # the writer's own report of its deviation (above its tolerance where the segment-rate cap binds)
        bound = max(profile.writer.tolerance_mm, summary["max_deviation_mm"]) + 2e-4
        if compensation != "none":
            bound += profile.safety.max_correction_mm
        assert _dist_to_polyline(out, inp).max() <= bound
        # input vertices: the 1 kHz sampling cuts a corner passed at speed v by up to v Ts / 2
        assert _dist_to_polyline(inp[1:], out).max() <= bound + 0.5 * profile.sample_period_s * profile.limits.velocity_mm_s
        # 3. E conserved
        a = summarize(iter(src_events))
        b = summarize(read_events(str(dst)))
        net_in = a["e_positive_mm"] + a["e_negative_mm"]
        net_out = b["e_positive_mm"] + b["e_negative_mm"]
        assert net_out == pytest.approx(net_in, abs=1e-4 * (1 + len(moves)))
        # Gross E too: the planner marks every E turning point passed at speed (ETurn) and the
        # writer ends a segment there, so neither the fed nor the retracted filament shrinks.
        assert b["e_positive_mm"] == pytest.approx(a["e_positive_mm"], abs=1e-4 * (1 + len(moves)))
        assert b["e_negative_mm"] == pytest.approx(a["e_negative_mm"], abs=1e-4 * (1 + len(moves)))
        if not check_timing:
            return
        # 4. the timed output is the planned trajectory (positions at equal moving time)
        csv = pathlib.Path(d) / "samples.csv"
        process_file(src, csv, profile=profile, compensation=compensation, fmt="samples", options={"step_rules": 0})
        s = np.loadtxt(csv, delimiter=",", comments=("#", "t"), ndmin=2)
        tau_plan = _moving_time(s[:, 0], s[:, 1:5])
        pts, t_out, *_ = readback(dst)
        ts = profile.sample_period_s
        # The rests the writer drops are recognised here only up to the written precision (a
        # jerk-limited start moves less than 0.1 um per sample for a few samples): allow a few
        # samples of time shift per move, and compare positions with that shift at the local speed.
        shift = abs(t_out[-1] - tau_plan[-1])
        assert shift <= ts * (3 + 3 * len(moves))
        speed = np.linalg.norm(np.gradient(s[:, 1:4], s[:, 0], axis=0), axis=1)
        allowed = bound + (2 * ts + shift) * speed
        for c in range(3):
            x_out = np.interp(tau_plan, t_out, pts[:, c])
            assert (np.abs(x_out - s[:, 1 + c]) <= allowed).all(), c


PROFILES = {name: load_profile(name) for name in ("cartesian_generic", "hframe_ender5")}
BASE = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large], derandomize=True)


@settings(max_examples=N_NONE, **BASE)
@given(programs())
def test_fuzz_pipeline_without_compensation(data):
    _run(data, PROFILES["cartesian_generic"], "none", check_timing=True)


@settings(max_examples=N_FBS, **BASE)
@given(programs())
def test_fuzz_pipeline_fbs_cartesian(data):
    _run(data, PROFILES["cartesian_generic"], "fbs", check_timing=False)


@settings(max_examples=N_FBS, **BASE)
@given(programs())
def test_fuzz_pipeline_fbs_hframe(data):
    _run(data, PROFILES["hframe_ender5"], "fbs", check_timing=False)


@pytest.fixture(scope="module", autouse=True)
def _report(request):
    yield
    text = "fuzz cases run: " + ", ".join(f"{k}: {v}" for k, v in sorted(COUNTS.items())) + f" (total {sum(COUNTS.values())})"
    capman = request.config.pluginmanager.get_plugin("capturemanager")
    ctx = capman.global_and_fixture_disabled() if capman is not None else contextlib.nullcontext()
    with ctx:
        print("\n" + text)
    path = os.environ.get("GCODE_FBS_FUZZ_REPORT")
    if path:
        with open(path, "a") as fh:
            fh.write(text + "\n")
