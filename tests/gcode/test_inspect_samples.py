"""The generated thesis paths in sample_gcode/: up to date, readable, and the shapes the thesis specifies."""

from __future__ import annotations

import importlib.util
import math

import pytest

from gcode_fbs.gcode.inspect import summarize
from gcode_fbs.gcode.model import Move, Stop
from gcode_fbs.gcode.reader import read_events

from conftest import SAMPLE_GCODE


def _generator():
    spec = importlib.util.spec_from_file_location("sample_generate", SAMPLE_GCODE / "generate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


GEN = _generator()
NAMES = sorted(GEN.files())


def test_committed_samples_are_what_the_generator_writes(tmp_path):
    assert GEN.main(["--check"]) == 0
    # And the generator is deterministic: a second run writes the same bytes.
    GEN.main(["--out", str(tmp_path)])
    for name in NAMES:
        assert (tmp_path / name).read_bytes() == (SAMPLE_GCODE / name).read_bytes()


@pytest.mark.parametrize("name", NAMES)
def test_samples_read_cleanly(name):
    events = list(read_events(SAMPLE_GCODE / name))
    s = summarize(events)
    assert s["warnings"] == [] and s["barriers"] == []
    assert s["motion_moves"] > 3


def path_moves(name, feed_mm_s):
    return [e for e in read_events(SAMPLE_GCODE / name) if isinstance(e, Move) and e.feed_mm_s == feed_mm_s]


@pytest.mark.parametrize("name, feed", [("hframe_rectangle_baseline.gcode", 60.0), ("hframe_rectangle_highspeed.gcode", 150.0)])
def test_hframe_rectangle(name, feed):
    moves = path_moves(name, feed)
    corners = [m.start[:2] for m in moves] + [moves[-1].end[:2]]
    assert corners == [(80, 140), (200, 140), (200, 160), (80, 160), (80, 140)]
    # Counter-clockwise: positive signed area.
    area = sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(corners, corners[1:])) / 2
    assert area == pytest.approx(120 * 20)
    events = list(read_events(SAMPLE_GCODE / name))
    stops = [e for e in events if isinstance(e, Stop) and e.reason == "dwell"]
    assert len(stops) == 5  # at the start and at every corner


def test_hframe_print():
    s = summarize(read_events(SAMPLE_GCODE / "hframe_rectangle_print.gcode"))
    assert s["path_length_extruding_mm"] == pytest.approx(20 * 280.0)
    assert s["bbox_extruding_mm"] == pytest.approx([80, 140, 0.2, 200, 160, 4.0])
    assert s["e_positive_mm"] == pytest.approx(2 + 20 * 280 * GEN.E_PER_MM, rel=1e-5)


def test_delta_square_and_butterfly_at_origin():
    sq = path_moves("delta_square.gcode", 150.0)
    assert [m.end[:2] for m in sq] == [(70, -70), (70, 70), (-70, 70), (-70, -70)]
    assert all(m.end[2] == 30.0 for m in sq)
    bf = path_moves("delta_butterfly.gcode", 150.0)
    assert len(bf) == GEN.BUTTERFLY_SEGMENTS
    xs = [m.end[0] for m in bf]
    ys = [m.end[1] for m in bf]
    # The path's own vertices come within the sampling of the exact span.
    assert min(xs) == pytest.approx(-82, abs=0.05) and max(xs) == pytest.approx(82, abs=0.05)
    assert min(ys) == pytest.approx(-77, abs=0.05) and max(ys) == pytest.approx(23, abs=0.05)
    assert bf[-1].end[:2] == bf[0].start[:2]
    length = sum(math.dist(m.start[:2], m.end[:2]) for m in bf)
    assert 4.0 < length / 150.0 < 7.0  # "about 5 s" at 150 mm/s
    assert max(math.dist(m.start[:2], m.end[:2]) for m in bf) < 2.0  # short segments


@pytest.mark.parametrize("shape", ["square", "butterfly"])
@pytest.mark.parametrize("carriage", ["A", "B", "C"])
def test_delta_moved_copies(shape, carriage):
    centre = GEN.DELTA_CENTRES_MM[carriage]
    # 80 mm from the origin on the far side of the carriage (towers A 0, B 120, C 240 degrees),
    # as published (rounded to whole mm: (40, 69) is 79.76 mm out).
    tower_deg = {"A": 0.0, "B": 120.0, "C": 240.0}[carriage]
    far = math.radians(tower_deg + 180.0)
    assert centre == pytest.approx((80 * math.cos(far), 80 * math.sin(far)), abs=0.3)
    base = path_moves(f"delta_{shape}.gcode", 150.0)
    moved = path_moves(f"delta_{shape}_{carriage}.gcode", 150.0)
    assert len(base) == len(moved)
    text = (SAMPLE_GCODE / f"delta_{shape}_{carriage}.gcode").read_text()
    scale = float(text.split("scaled by ")[1].split()[0])
    for a, b in zip(base, moved):
        for i in range(2):
            assert b.end[i] == pytest.approx(centre[i] + scale * a.end[i], abs=1.5e-3)
        assert math.hypot(b.end[0], b.end[1]) <= GEN.DELTA_REACH_MM + 1e-3
    # The scale is the largest hundredth that fits.
    assert max(math.hypot(centre[0] + (scale + 0.01) * a.end[0], centre[1] + (scale + 0.01) * a.end[1]) for a in base) > GEN.DELTA_REACH_MM
