"""Planner properties on the real slicer files of tests/data/ (streamed, chunk by chunk)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from gcode_fbs.gcode.model import Move
from gcode_fbs.gcode.reader import read_events
from gcode_fbs.planning import Planner
from gcode_fbs.profiles import load_profile

from conftest import SLICER_GCODE, slicer_gcode_files

REL = 1e-6
MAX_LINES = 15000  # the long Cura file is cut to its first layers to keep the suite fast
# The four slicer kinds, and the labelled plate (M486 lines, its M600 barrier at mid-height, inside the cut)
FILES = [*slicer_gcode_files(), SLICER_GCODE / "prusaslicer_plate2_hframe_labels_m600_m486.gcode"]


def _source(path):
    lines = path.read_bytes().splitlines(keepends=True)
    return io.BytesIO(b"".join(lines[:MAX_LINES]))


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
@pytest.mark.parametrize("policy", ["deviation", "exact-stop"])
def test_slicer_file_respects_profile_limits(path, policy):
    prof = load_profile("cartesian_generic")
    lim = prof.limits
    events = list(read_events(_source(path), path=path.name, home_mm=prof.home_mm))
    moves = [ev for ev in events if isinstance(ev, Move)]
    feed_by_line: dict[int, float] = {}
    for m in moves:
        feed_by_line[m.line] = max(feed_by_line.get(m.line, 0.0), m.feed_mm_s)
    planner = Planner(lim, junction=policy, limits_mode="profile", derivatives=True, pad_start_s=0.25, pad_end_s=0.25)
    vax = np.array([lim.velocity_x_mm_s, lim.velocity_y_mm_s, lim.velocity_z_mm_s, lim.velocity_e_mm_s])
    aax = np.array([lim.accel_x_mm_s2, lim.accel_y_mm_s2, lim.accel_z_mm_s2, lim.accel_e_mm_s2])
    k_next = 0
    e_prev = None
    e_pos = 0.0
    for ev in events + [None]:
        chunks = planner.feed(ev) if ev is not None else planner.finish()
        for c in chunks:
            # The clock: contiguous, t = k Ts.
            assert c.start_index == k_next
            np.testing.assert_array_equal(c.t_s, (k_next + np.arange(len(c))) * prof.sample_period_s)
            k_next += len(c)
            d = c.derivatives
            moving = c.kind >= 0
            feed = np.array([feed_by_line.get(int(x), np.inf) for x in c.line])
            assert np.all(d["speed_mm_s"] <= np.minimum(lim.velocity_mm_s, feed) * (1 + REL) + 1e-12)
            assert np.all(np.abs(d["accel_mm_s2"][moving]) <= lim.accel_mm_s2 * (1 + REL))
            assert np.all(np.abs(d["jerk_mm_s3"]) <= lim.jerk_mm_s3 * (1 + REL))
            assert np.all(np.abs(d["vel_mm_s"]) <= vax * (1 + REL))
            assert np.all(np.abs(d["acc_mm_s2"]) <= aax * (1 + REL))
            e = c.e_mm if e_prev is None else np.r_[e_prev, c.e_mm]
            de = np.diff(e)
            e_pos += de[de > 0].sum()
            e_prev = c.e_mm[-1]
    expected = sum(max(m.end[3] - m.start[3], 0.0) for m in moves)
    assert e_pos == pytest.approx(expected, rel=1e-9)
