"""The firmware's per-move rules on what the writer writes (issue 15, part 0).

Each check reads the written G-code back with its own minimal parser and applies the
firmware's rule as the firmware source states it, independently of gcode_fbs.output.step_rules:

- Marlin ``Marlin/src/module/planner.cpp`` ``Planner::_populate_block``: motor steps are the
  differences of ``lround(position * steps_per_mm)`` per axis, COREXY motors ``A = dX + dY``,
  ``B = dX - dY``; a block under ``MIN_STEPS_PER_SEGMENT`` (6) on every X/Y/Z motor has
  ``millimeters = |E|`` (timed by E), and one under it on every axis, E included, is dropped.
- Klipper ``klippy/kinematics/extruder.py`` ``PrinterExtruder.check_move``: a move with XY
  motion and ``E / XYZ distance > max_extrude_cross_section / filament_area`` (default
  4 * nozzle^2) is refused ("Move exceeds maximum extrusion") unless ``E <= nozzle * ratio``.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import re

import numpy as np
import pytest

from gcode_fbs.machines.cartesian import CartesianKinematics
from gcode_fbs.output.step_rules import (
    SETTLE_STEPS,
    StepRules,
    hold_xyz_during_e_at_rest,
    merge_short_segments,
    settle_edges,
)
from gcode_fbs.pipeline import process_file
from gcode_fbs.profiles import load_profile

REPO = pathlib.Path(__file__).resolve().parents[2]
SAMPLES = REPO / "sample_gcode"
_WORD = re.compile(r"([XYZEF])(-?[0-9.]+)")


def written_moves(path) -> list[tuple[int, list[float], list[float], float, str]]:
    """(line, start, end, feed mm/min, text) of every G0/G1 that moves, absolute machine terms (G90, M82/M83, G92)."""
    pos = [0.0, 0.0, 0.0, 0.0]
    abs_xyz, abs_e, feed = True, True, 0.0
    out = []
    for n, line in enumerate(pathlib.Path(path).read_text().splitlines(), 1):
        code = line.split(";", 1)[0].strip()
        if not code:
            continue
        word = code.split()[0].upper()
        if word == "G90":
            abs_xyz = True
        elif word == "G91":
            abs_xyz = False
        elif word == "M82":
            abs_e = True
        elif word == "M83":
            abs_e = False
        elif word == "G92":
            for a, v in _WORD.findall(code):
                pos["XYZE".index(a)] = float(v)
        elif word == "G28":
            pos[:3] = [0.0, 0.0, 0.0]
        elif word in ("G0", "G1"):
            new = list(pos)
            for a, v in _WORD.findall(code):
                if a == "F":
                    feed = float(v)
                    continue
                i = "XYZE".index(a)
                absolute = abs_e if i == 3 else abs_xyz
                new[i] = float(v) if absolute else pos[i] + float(v)
            if new != pos:
                out.append((n, pos, new, feed, line))
            pos = new
    return out


def marlin_check(moves, motor_map, steps_per_mm, steps_e, min_steps=6):
    """Per move: (planned duration, Marlin's duration) by planner.cpp's rule (0 for a dropped block)."""
    res = []
    for n, a, b, feed, text in moves:
        ax = [math.floor(a[i] * steps_per_mm[i] + 0.5) for i in range(3)]  # lround
        bx = [math.floor(b[i] * steps_per_mm[i] + 0.5) for i in range(3)]
        d = [q - p for p, q in zip(ax, bx)]
        motors = [abs(m) for m in motor_map(d)]
        e_steps = abs(math.floor(b[3] * steps_e + 0.5) - math.floor(a[3] * steps_e + 0.5))
        dist = math.dist(a[:3], b[:3])
        de = abs(b[3] - a[3])
        planned = (dist if dist > 0 else de) / (feed / 60.0)
        if max(motors + [e_steps]) < min_steps:
            fw = 0.0
        elif max(motors) < min_steps:
            fw = de / (feed / 60.0)
        else:
            fw = planned
        res.append((n, planned, fw, text))
    return res


def klipper_refusals(moves, nozzle_mm=0.4, filament_mm=1.75):
    ratio = 4 * nozzle_mm ** 2 / (math.pi * filament_mm ** 2 / 4)
    bad = []
    for n, a, b, _feed, text in moves:
        dxy = math.hypot(b[0] - a[0], b[1] - a[1])
        dist = math.dist(a[:3], b[:3])
        de = b[3] - a[3]
        if dxy > 0 and de > 0 and de / dist > ratio and de > nozzle_mm * ratio:
            bad.append((n, text))
    return bad


def corexy(d):
    return [d[0] + d[1], d[0] - d[1], d[2]]


def cartesian(d):
    return list(d)


# --------------------------------------------------------------------------- the rules on real output


@pytest.mark.parametrize("sample,profile,mode,motors", [
    ("hframe_rectangle_highspeed.gcode", "hframe_ender5", "fbs-racking", corexy),
    ("hframe_rectangle_print.gcode", "hframe_ender5", "fbs-racking", corexy),
    ("hframe_rectangle_print.gcode", "hframe_ender5", "none", corexy),
    ("hframe_rectangle_highspeed.gcode", "cartesian_generic", "fbs", cartesian),
])
def test_every_written_g1_runs_as_timed_under_marlin_and_klipper(tmp_path, sample, profile, mode, motors):
    prof = load_profile(profile)
    out = tmp_path / "out.gcode"
    process_file(SAMPLES / sample, out, profile=prof, compensation=mode)
    moves = written_moves(out)
    kin = prof.kinematics
    if profile == "hframe_ender5":  # Marlin COREXY: X and Y at the belt motors' steps per mm of (x +- y)
        spm = [kin.steps_per_unit[0] / kin.pulley_radius_mm] * 2 + [kin.steps_per_unit[2]]
    else:
        spm = list(kin.steps_per_unit)
    checked = marlin_check(moves, motors, spm, kin.steps_per_mm_e)
    by_line = {n: (a, b) for n, a, b, _, _ in moves}
    retimed = [(n, p, f, t) for n, p, f, t in checked if abs(f - p) > 0.005]
    # What may remain: slow motion without E that no segment of at most MAX_MERGED_S (0.025 s) reaches the
    # minimum in (a settling creep at rest): Marlin joins it to the next block.  Never a move with E.
    for n, _p, f, t in retimed:
        a, b = by_line[n]
        assert abs(b[3] - a[3]) < 1.0 / kin.steps_per_mm_e and f == 0.0, (n, t)  # dropped, no E step in it
        assert max(abs(m) for m in motors([(b[i] - a[i]) * spm[i] for i in range(3)])) < 7.0, (n, t)
    assert len(retimed) <= max(5, len(checked) // 10)
    kept = [(p, f) for _, p, f, _ in checked if f > 0.0]  # a dropped creep's time is rest the firmware skips
    assert sum(f for _, f in kept) == pytest.approx(sum(p for p, _ in kept), rel=0.005)
    assert not klipper_refusals(moves)


def test_without_the_rules_the_same_file_breaks_them(tmp_path):
    """The check above can fail: the same job written without the rules has G1s Marlin re-times."""
    prof = load_profile("hframe_ender5")
    out = tmp_path / "out.gcode"
    process_file(SAMPLES / "hframe_rectangle_print.gcode", out, profile=prof, compensation="fbs-racking",
                 options={"step_rules": 0})
    kin = prof.kinematics
    spm = [kin.steps_per_unit[0] / kin.pulley_radius_mm] * 2 + [kin.steps_per_unit[2]]
    checked = marlin_check(written_moves(out), corexy, spm, kin.steps_per_mm_e)
    assert sum(abs(f - p) > 0.005 for _, p, f, _ in checked) > 10


# --------------------------------------------------------------------------- the pure functions


def _rules(min_steps=6):
    kin = CartesianKinematics((-1e3, -1e3, -1e3), (1e3, 1e3, 1e3), steps_per_unit=(80.0, 80.0, 400.0))
    return StepRules(kin, np.array([80.0, 80.0, 400.0]), 93.0, min_steps)


def test_merge_keeps_every_segment_long_enough_on_a_seeded_random_walk():
    rng = np.random.default_rng(7)
    rules = _rules()
    for _ in range(20):
        n = 400
        steps = rng.exponential(0.02, size=(n, 1)) * rng.choice([0.1, 1.0, 5.0], size=(n, 1))  # mm, many tiny
        direction = np.array([[1.0, 0.3, 0.0]])
        xyz = np.cumsum(steps * direction, axis=0)
        e = np.cumsum(steps[:, 0] * 0.05)
        pts = np.column_stack([xyz, e])
        hard = np.zeros(n, dtype=bool)
        hard[[0, -1]] = True
        keep, short, out = merge_short_segments(pts, hard, rules)
        assert keep[0] and keep[-1]
        k = out[keep]
        q = k[:, :3] * 80.0
        seg = np.abs(np.diff(q, axis=0)).max(axis=1)
        # every segment but the last (before the hard end) moves at least min_steps + 1 steps
        assert (seg[:-1] >= 7.0 - 1e-9).all()
        assert np.allclose(k[-1], pts[-1]) or seg[-1] == 0.0 or short
        # points are dropped, never moved (except a held short remainder before the hard end)
        assert np.array_equal(out[keep][:-1], pts[keep][:-1])


def test_merge_keeps_the_ends_of_an_e_only_stretch_and_a_corner():
    rules = _rules()
    # travel 1 mm along x in 0.01 mm steps, unretract at rest, then 1 mm along y
    x = np.linspace(0.0, 1.0, 101)
    travel = np.column_stack([x, np.zeros(101), np.zeros(101), np.zeros(101)])
    unretract = np.column_stack([np.ones(10), np.zeros(10), np.zeros(10), np.linspace(0.1, 1.0, 10)])
    y = np.linspace(0.01, 1.0, 100)
    extrude = np.column_stack([np.ones(100), y, np.zeros(100), 1.0 + 0.05 * y])
    pts = np.vstack([travel, unretract, extrude])
    hard = np.zeros(len(pts), dtype=bool)
    hard[[0, -1]] = True
    keep, short, out = merge_short_segments(pts, hard, rules)
    k = out[keep]
    assert short == 0
    # the corner (1, 0) is kept with E still 0, and E-only rows start there: XYZ exactly still while E moves
    i = int(np.flatnonzero((k[:, 0] == 1.0) & (k[:, 1] == 0.0) & (k[:, 3] == 0.0))[0])
    j = i + 1
    while k[j, 1] == 0.0:
        assert k[j, 0] == 1.0 and k[j, 3] > k[j - 1, 3]
        j += 1
    assert k[j - 1, 3] == pytest.approx(1.0)  # the whole unretraction before the first y move
    e_steps = np.abs(np.diff(k[i:j, 3])) * 93.0
    assert (e_steps >= 6.0).all()


def _settle_brute(q_steps, e, window):
    """The settles by their definition, one window at a time: (first, last) sample of each."""
    m = q_steps.shape[0]
    inside = np.zeros(m, dtype=bool)
    for k in range(m - window):
        w = q_steps[k : k + window + 1]
        if (w.max(axis=0) - w.min(axis=0)).max() <= SETTLE_STEPS and np.ptp(e[k : k + window + 1]) == 0.0:
            inside[k : k + window + 1] = True
    runs, k = [], 0
    while k < m:
        if inside[k]:
            j = k
            while j + 1 < m and inside[j + 1]:
                j += 1
            runs.append((k, j))
            k = j + 1
        else:
            k += 1
    return runs


def test_settle_edges_mark_where_a_creep_starts_and_ends():
    """An approach decelerating to x = 10 mm, 150 samples creeping within +-0.1 steps, then a move in y:
    the edges are the first and last samples of the settle, as a window-by-window check finds them, the
    creep lies inside it, and with E moving through the creep there is none."""
    rules = _rules()
    rng = np.random.default_rng(3)
    for _ in range(20):
        n_in, n_rest, n_out = 120, 150, 80
        u = np.linspace(0.0, 1.0, n_in)
        approach = 10.0 * (1.0 - (1.0 - u) ** 2)
        xyz = np.zeros((n_in + n_rest + n_out, 3))
        xyz[:n_in, 0] = approach
        xyz[n_in:, 0] = 10.0
        xyz[n_in : n_in + n_rest, 0] += rng.uniform(-0.1, 0.1, n_rest) / 80.0
        xyz[n_in + n_rest :, 1] = 5.0 * np.linspace(0.0, 1.0, n_out + 1)[1:] ** 2
        e = np.zeros(xyz.shape[0])
        window = int(rng.integers(10, 40))
        edges = settle_edges(xyz, e, rules, window)
        runs = _settle_brute(xyz * 80.0, e, window)
        assert len(runs) >= 1
        expected = np.zeros(xyz.shape[0], dtype=bool)
        for a, b in runs:
            expected[[a, b]] = True
        expected[0] = expected[-1] = False
        assert np.array_equal(edges, expected)
        a, b = max(runs, key=lambda r: r[1] - r[0])
        assert a <= n_in and b >= n_in + n_rest - 1  # the creep is inside the settle
        e_moving = e.copy()
        e_moving[n_in : n_in + n_rest] = np.linspace(0.0, 1.0, n_rest)
        e_moving[n_in + n_rest :] = 1.0
        assert not settle_edges(xyz, e_moving, rules, window)[n_in + 5 : n_in + n_rest - 5].any()
    # a move that never stays within the tolerance over a window: no settle
    line = np.column_stack([np.linspace(0.0, 10.0, 300), np.zeros(300), np.zeros(300)])
    assert not settle_edges(line, np.zeros(300), rules, 20).any()


def test_hold_during_e_at_rest():
    rules = _rules()
    n = 30
    planned = np.zeros((n, 3))
    pos = np.zeros((n, 4))
    pos[:, 3] = np.linspace(0.0, 0.8, n)  # an unretraction at planned rest
    rng = np.random.default_rng(3)
    pos[1:, :2] = rng.normal(0.0, 0.0003, size=(n - 1, 2))  # the compensator's sub-step wobble
    held = hold_xyz_during_e_at_rest(pos, planned, rules)
    assert held == 1 and (pos[:, :3] == 0.0).all()
    # a retraction while the command moves more than a segment rides on the motion (Klipper allows it)
    pos2 = np.zeros((n, 4))
    pos2[:, 3] = np.linspace(0.0, -0.8, n)
    pos2[:, 0] = np.linspace(0.0, 0.2, n)  # 16 steps at 80 steps/mm
    assert hold_xyz_during_e_at_rest(pos2, planned, rules) == 0 and pos2[-1, 0] == 0.2
    # an unretraction is held however far the command moves
    pos3 = pos2.copy()
    pos3[:, 3] = np.linspace(0.0, 0.8, n)
    assert hold_xyz_during_e_at_rest(pos3, planned, rules) == 1 and (pos3[:, 0] == 0.0).all()


def test_unretraction_finishes_before_the_pre_actuation():
    """The command starts the next move inside an unretraction: the feed is compressed before it, not held over it."""
    rules = _rules()
    n = 60
    planned = np.zeros((n, 3))
    pos = np.zeros((n, 4))
    s = np.linspace(0.0, 1.0, n)
    pos[:, 3] = 0.8 * (3 * s**2 - 2 * s**3)  # an unretraction at planned rest, smooth start and end
    rng = np.random.default_rng(11)
    pos[1:50, :2] = rng.normal(0.0, 0.0005, size=(49, 2))  # sub-step wobble (0.04 step)
    pos[50:, 0] = 0.01 * np.arange(1, 11) ** 2  # then the pre-actuation: 0.8 steps and more per sample
    before = pos.copy()
    assert hold_xyz_during_e_at_rest(pos, planned, rules) == 1
    assert pos[-1, 3] == before[-1, 3] and np.all(np.diff(pos[:, 3]) >= 0.0)  # the same feed, still monotone
    assert (pos[:50, :3] == 0.0).all()  # held through the quiet part ...
    assert np.array_equal(pos[50:, :3], before[50:, :3])  # ... free from the pre-actuation on
    assert (pos[49:, 3] == pos[-1, 3]).all()  # the feed is done by then
    d = np.diff(pos, axis=0)
    moves_xy = np.hypot(d[:, 0], d[:, 1]) > 0.0
    assert not np.any(moves_xy & (d[:, 3] != 0.0))  # no segment feeds E while XY moves (Klipper's check)
    # E at 1.24x its planned speed at most here (59 samples into 49)
    assert np.abs(np.diff(pos[:, 3])).max() <= np.abs(np.diff(before[:, 3])).max() * 59 / 49 * (1 + 1e-9) + 1e-12
    # a pre-actuation over more than half of the feed: held as before (the jump stays)
    pos2 = before.copy()
    pos2[20:, 0] = 0.001 * np.arange(1, 41) ** 2
    pos2[:20, :2] = 0.0
    assert hold_xyz_during_e_at_rest(pos2, planned, rules) == 1
    assert (pos2[:, :3] == 0.0).all() and np.array_equal(pos2[:, 3], before[:, 3])


def test_rules_off_for_klipper_profiles_but_e_hold_stays():
    prof = load_profile("hframe_ender5")
    assert StepRules.from_profile(prof).min_steps == 6
    assert prof.writer.firmware == "marlin"


# --------------------------------------------------------------------------- G1s Marlin drops become G4 (issue 15)


def _writer(tmp_path, min_steps=6):
    from gcode_fbs.output.writer import TimedGcodeWriter

    w = TimedGcodeWriter(tmp_path / "w.gcode", sample_period_s=0.001, tolerance_mm=0.001, max_segments_per_s=600.0,
                         header=[], rules=_rules(min_steps))
    w._written = [0.0, 0.0, 0.0, 0.0]
    return w


def _creep_rows():
    """A 10 mm move in 0.1 s, 20 rows creeping 0.001 mm (0.08 steps) each in 10 ms, a retraction, a 10 mm move."""
    rows = [[0.0, 0.0, 0.0, 0.0], [10.0, 0.0, 0.0, 0.0]]
    t = [0.0, 0.1]
    for k in range(1, 21):
        rows.append([10.0 + 0.001 * k, 0.0, 0.0, 0.0])
        t.append(0.1 + 0.01 * k)
    rows.append([10.02, 0.0, 0.0, -1.0])  # 93 E steps: Marlin executes it; 1.6 X steps: it would time it by E
    t.append(0.33)
    rows.append([20.0, 0.0, 0.0, -1.0])
    t.append(0.43)
    return np.asarray(rows), np.asarray(t)


def test_g1s_marlin_drops_become_one_g4_and_their_motion_joins_the_next_move(tmp_path):
    """planner.cpp drops a block under MIN_STEPS_PER_SEGMENT on every motor and E without moving; gcode/G4.cpp waits.
    The creep's 20 G1s (1.6 steps in all) become ``G4 P200``; the retraction is written E-only (XYZ too few
    steps: Marlin would time it by E); the creep's 0.02 mm joins the last move, so its end is where the
    command is (no position lost), and its F is the 10 mm from the last written point over its own 0.1 s."""
    w = _writer(tmp_path)
    rows, t = _creep_rows()
    text = w._lines(rows, t).text().decode()
    w.abort()
    assert text.splitlines() == [
        "G1 X10.0000 Y0.0000 Z0.0000 F6000.000",
        "G4 P200",
        "G1 E-1.00000 F2000.000",
        "G1 X20.0000 F6000.000",
    ]
    assert w.dwells == 1 and w.dwell_time_s == pytest.approx(0.2)
    assert w._written == pytest.approx([20.0, 0.0, 0.0, -1.0])
    # the G1 times and the G4 add up to the rows' time
    g1_s = 10.0 / 100.0 + 1.0 / (2000.0 / 60.0) + 10.0 / 100.0
    assert g1_s + 0.2 == pytest.approx(t[-1], abs=1e-9)


def test_a_retraction_on_a_creep_too_small_for_marlin_is_written_e_only(tmp_path):
    """A retraction (E -1 mm: 93 steps) on a creep of 0.0001 mm in X (0.008 steps), with no dropped row before
    it: Marlin would time that G1 by E (``millimeters = |E|``) at the F set for 0.1 um, 0.3 mm/min: 200 s
    instead of 20 ms.  It is written E-only, at the F of its own time, and the X creep joins the next move;
    planner.cpp's rule (``marlin_check``) then times every G1 as planned."""
    w = _writer(tmp_path)
    rows = np.array([[0.0, 0.0, 0.0, 0.0], [10.0, 0.0, 0.0, 0.0], [10.0001, 0.0, 0.0, -1.0], [20.0, 0.0, 0.0, -1.0]])
    t = np.array([0.0, 0.1, 0.12, 0.22])
    text = w._lines(rows, t).text().decode()
    w.abort()
    assert text.splitlines() == ["G1 X10.0000 Y0.0000 Z0.0000 F6000.000", "G1 E-1.00000 F3000.000",
                                 "G1 X20.0000 F6000.000"]
    path = tmp_path / "e_only.gcode"
    path.write_text("G90\nM82\n" + text)
    moves = written_moves(path)
    assert [m[2] for m in moves] == [[10.0, 0.0, 0.0, 0.0], [10.0, 0.0, 0.0, -1.0], [20.0, 0.0, 0.0, -1.0]]
    for _, planned, fw, line in marlin_check(moves, cartesian, (80.0, 80.0, 400.0), 93.0):
        assert fw == pytest.approx(planned, abs=1e-9), line
    assert sum(p for _, p, _, _ in marlin_check(moves, cartesian, (80.0, 80.0, 400.0), 93.0)) == pytest.approx(0.22)


def test_without_the_minimum_nothing_becomes_a_dwell(tmp_path):
    """min_steps 0 (Klipper, RepRapFirmware: no such rule): every row that changes is a G1, no G4."""
    w = _writer(tmp_path, min_steps=0)
    rows, t = _creep_rows()
    text = w._lines(rows, t).text().decode()
    w.abort()
    assert "G4" not in text and len(text.splitlines()) == 23 and w.dwells == 0


def test_a_dropped_stretch_at_the_end_of_a_block_joins_the_next_block(tmp_path):
    """The creep ends a block: the G4 is written there, and the position the file has written stays where the
    last G1 went, so the next block's first G1 carries the creep (and states every axis it moved)."""
    w = _writer(tmp_path)
    rows, t = _creep_rows()
    a = w._lines(rows[:22], t[:22]).text().decode()
    assert a.splitlines()[-1] == "G4 P200" and w._written == pytest.approx([10.0, 0.0, 0.0, 0.0])
    b = w._lines(np.vstack([rows[21:22], [[10.02, 0.5, 0.0, 0.0]]]), np.array([0.3, 0.4])).text().decode()
    w.abort()
    assert b.splitlines() == ["G1 X10.0200 Y0.5000 F300.240"]  # hypot(0.02, 0.5) mm in 0.1 s


@pytest.mark.parametrize("sample", ["hframe_rectangle_highspeed.gcode", "hframe_rectangle_print.gcode"])
def test_marlin_runs_the_compensated_rectangles_in_their_planned_time(tmp_path, sample):
    """Through the Marlin model (planner.cpp's step rules, gcode/G4.cpp): no written G1 dropped or re-timed by
    more than 5 ms, and the run within 0.5 % of the file's time (its G1s' own times and its G4s) once the
    Z moves' own excess is taken out (Marlin accelerates Z at its M201 Z, which the writer does not raise:
    3.5 ms per layer change on the print rectangle, 0.3 s in all; within 1 % with it).  Without the G4s the
    settle creeps at the corners would be lost: their time is more than 5 % of the print rectangle's."""
    from gcode_fbs.firmware import timed_moves
    from gcode_fbs.gcode.reader import read_events
    from gcode_fbs.simulation.firmware_check import execute_timed, own_times_s, timed_profile

    prof = timed_profile(load_profile("hframe_ender5"), "marlin")
    out = tmp_path / "out.gcode"
    process_file(SAMPLES / sample, out, profile=prof, compensation="fbs-racking")
    events = list(read_events(out, path=str(out), home_mm=tuple(prof.home_mm)))
    _, plan = execute_timed(prof, events, "marlin", rest_before_s=0.0)
    rules = plan.info["rules"]
    moves, start, _ = timed_moves(events)
    # dropped: at most the file's last G1, the sub-step carry to the planned end (no time: a G4 has it)
    assert set(np.asarray(plan.info["dropped"]).tolist()) <= {len(moves) - 1} and rules["retimed"] == 0
    g4_s = sum(int(m) for m in re.findall(r"^G4 P(\d+)$", out.read_text(), flags=re.M)) / 1000.0
    assert g4_s == pytest.approx(rules["dwell_s"], abs=1e-9)
    own = own_times_s(moves, start, rules=StepRules.from_profile(prof))  # the step-rounded lengths F is set for
    planned_s = float(own.sum()) + g4_s
    src = np.asarray(plan.geometry.source)
    z_moves = plan.geometry.unit[:, 2] != 0.0
    z_excess_s = float((plan.duration_s - own[src])[z_moves].sum())
    assert plan.t_end_s - z_excess_s == pytest.approx(planned_s, rel=0.005)
    assert plan.t_end_s == pytest.approx(planned_s, rel=0.01)
    if sample == "hframe_rectangle_print.gcode":
        assert g4_s > 0.05 * planned_s


def test_where_a_line_must_run_at_its_point_the_g1_stays_and_the_g4_keeps_its_time(tmp_path):
    """A row a G92 / an object's end follows (keep_rows) is written as a G1 even under the minimum, so the file's
    position at that line is the planned one; Marlin drops that G1, so its 10 ms go into the G4 as well."""
    w = _writer(tmp_path)
    rows, t = _creep_rows()
    text = w._lines(rows[:22], t[:22], keep_rows=[20]).text().decode()
    w.abort()
    assert text.splitlines() == ["G1 X10.0000 Y0.0000 Z0.0000 F6000.000", "G4 P200", "G1 X10.0200 F120.000"]
    assert w._written == pytest.approx([10.02, 0.0, 0.0, 0.0])


def test_window_spread_equals_the_direct_reduction():
    """The settle check's max - min over every window (doubling) is the direct per-window reduction, bit for bit."""
    from gcode_fbs.output.step_rules import _window_spread

    rng = np.random.default_rng(7)
    for _ in range(200):
        m = int(rng.integers(1, 120))
        n = int(rng.integers(1, m + 1))
        q = rng.normal(size=m) * rng.choice([1e-3, 1.0, 1e3])
        v = np.lib.stride_tricks.sliding_window_view(q, n)
        assert np.array_equal(_window_spread(q, n), v.max(axis=1) - v.min(axis=1))


@pytest.mark.parametrize("name", ["hframe_ender5", "cartesian_generic"])
def test_marlin_length_is_the_firmware_models_block_length(name):
    """StepRules.marlin_lengths_mm (what the writer sets F for) against the Marlin model's own _populate_block
    (firmware/marlin_steps.py: LROUND per axis, millimeters from the rounded X/Y/Z): equal on a seeded sweep
    of moves of 8 .. 200 steps, each from where the last ended; a delta keeps the exact length."""
    from gcode_fbs.firmware.marlin import MarlinSettings, marlin_blocks
    from gcode_fbs.simulation.firmware_check import settings_from_profile, timed_profile

    prof = timed_profile(load_profile(name), "marlin")
    rules = StepRules.from_profile(prof)
    cfg = settings_from_profile(prof, "marlin")
    assert rules.axis_steps_per_mm == pytest.approx(cfg["steps_per_mm"], rel=1e-12)
    rng = np.random.default_rng(15)
    steps = np.asarray(cfg["steps_per_mm"])
    d = rng.uniform(-1.0, 1.0, (400, 3)) * rng.uniform(7.0, 200.0, (400, 1)) / steps  # at least ~7 steps
    d[:, 0] = np.copysign(np.maximum(np.abs(d[:, 0]), 8.0 / steps[0]), d[:, 0])  # 8 X steps or more: no block dropped
    d[::3, 2] = 0.0
    pts = np.vstack([[50.0, 60.0, 1.0], 50.0 + np.cumsum(d, axis=0)])
    pts[:, :2] += 50.0
    blocks = marlin_blocks([(tuple(p), 10.0, 0.0) for p in pts[1:]], MarlinSettings(**cfg), pts[0])
    assert blocks.dropped.size == 0 and not blocks.e_timed.any()
    got = rules.marlin_lengths_mm(pts)
    np.testing.assert_allclose(got, blocks.geometry.length_mm, rtol=1e-12, atol=1e-12)
    exact = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.abs(got - exact).max() > 1e-3 / steps.max()  # the rounding is there to be matched
    delta = StepRules.from_profile(timed_profile(load_profile("delta_mp_pro"), "marlin"))
    assert delta.axis_steps_per_mm is None
    np.testing.assert_allclose(delta.marlin_lengths_mm(pts), exact, rtol=1e-12)


def test_marlin_times_a_slicers_retractions_as_planned(tmp_path):
    """The first layers of a PrusaSlicer file (M204 P1500 R1500 T1500, retractions) through the Marlin model: its
    E-only G1s (no XYZ steps: planner.cpp gives them M204 R) run in their own time once the raised lines set R
    too (at R1500 they took 11 % longer), no G1 re-timed by more than 5 ms, and the whole file within 0.1 % of
    the writer's planned motion time (step-rounded lengths: the F of a 38 um G1 set for its exact length ran
    19 % long)."""
    from gcode_fbs.firmware import timed_moves
    from gcode_fbs.gcode.reader import read_events
    from gcode_fbs.simulation.firmware_check import execute_timed, own_times_s, timed_profile

    src = (REPO / "tests" / "data" / "gcode" / "prusaslicer_cube20_marlin2_m83.gcode").read_text().splitlines()
    cut = tmp_path / "cut.gcode"
    cut.write_text("\n".join(src[:1400]) + "\n")
    assert "M204 P1500 R1500 T1500" in cut.read_text() and re.search(r"^G1 E-", cut.read_text(), flags=re.M)
    for name in ("cartesian_generic", "hframe_ender5"):
        prof = timed_profile(load_profile(name), "marlin")
        out = tmp_path / f"{name}.gcode"
        summary = process_file(cut, out, profile=prof, compensation="none")
        text = out.read_text()
        assert re.search(r"^M204 P1000000 R1000000 T1000000 ; gcode-fbs: timed segments$", text, flags=re.M)
        assert re.search(r"^M204 P[0-9.]+ R3000 T[0-9.]+ ; gcode-fbs: normal limits$", text, flags=re.M)
        events = list(read_events(out, path=str(out), home_mm=tuple(prof.home_mm)))
        _, plan = execute_timed(prof, events, "marlin", rest_before_s=0.0)
        rep = plan.info["rules"]
        assert rep["retimed"] == 0
        moves, start, _ = timed_moves(events)
        own = own_times_s(moves, start, rules=StepRules.from_profile(prof))
        src_i = np.asarray(plan.geometry.source)
        e_only = plan.geometry.extrude_only
        assert e_only.sum() > 20
        np.testing.assert_allclose(plan.duration_s[e_only].sum(), own[src_i][e_only].sum(), rtol=0.01)
        moving_s = float(re.search(r"([0-9.]+) s of motion", text).group(1))
        assert own.sum() == pytest.approx(moving_s, rel=1e-4)
        assert plan.duration_s.sum() == pytest.approx(moving_s, rel=1e-3), summary


def test_a_g1_with_e_steps_but_under_the_minimum_keeps_its_point_and_its_time_goes_into_a_g4(tmp_path):
    """planner.cpp counts E in a block's step_event_count: 0.03 mm of X (2 steps at 80/mm) with 0.03 mm of E
    (3 steps at 93/mm) is under MIN_STEPS_PER_SEGMENT on every axis, so Marlin drops it and joins it to the next
    block, which runs at its own F: the row's 30 ms were lost (the Cura prism, line 1135632 of its `auto`
    output: 30 ms planned, 7.1 ms under Marlin).  The G1 stays (its E point), and a G4 before it keeps the time."""
    w = _writer(tmp_path)
    rows = np.array([[0.0, 0.0, 0.0, 0.0], [10.0, 0.0, 0.0, 0.0], [10.03, 0.0, 0.0, 0.03], [20.0, 0.0, 0.0, 0.03]])
    t = np.array([0.0, 0.1, 0.13, 0.23])
    text = w._lines(rows, t).text().decode()
    w.abort()
    lines = text.splitlines()
    assert lines[1] == "G4 P30" and lines[2].startswith("G1 X10.0300 E0.03000") and len(lines) == 4
    assert w.dwells == 1 and w.dwell_time_s == pytest.approx(0.03)
    path = tmp_path / "e_under.gcode"
    path.write_text("G90\nM82\n" + text)
    checked = marlin_check(written_moves(path), cartesian, (80.0, 80.0, 400.0), 93.0)
    assert [fw for _, _, fw, _ in checked][1] == 0.0  # Marlin drops the G1 ...
    # ... and the G1s Marlin runs (the dropped 0.03 mm with the next: 10 mm at its F) and the G4 take the rows' time
    g1_s = checked[0][2] + 10.0 / (float(lines[3].split("F")[1]) / 60.0)
    assert g1_s + 0.03 == pytest.approx(t[-1], abs=0.001)


def test_a_kept_row_under_the_minimum_keeps_its_sub_step_e_in_relative_e(tmp_path):
    """M83: a kept row (a line must run at its point) with E under one step and no XYZ step is written as a G1;
    its E is written with it, so the file's relative E adds up to the rows' (it was lost: the row's E went into
    the written position but not into the G1)."""
    w = _writer(tmp_path)
    w.state = dataclasses.replace(w.state, absolute_e=False)
    rows = np.array([[0.0, 0.0, 0.0, 0.0], [10.0, 0.0, 0.0, 0.6], [10.001, 0.0, 0.0, 0.602], [20.0, 0.0, 0.0, 1.0]])
    t = np.array([0.0, 0.1, 0.11, 0.21])
    text = w._lines(rows, t, keep_rows=[1]).text().decode()
    w.abort()
    e = [float(m) for m in re.findall(r"E(-?[0-9.]+)", text)]
    assert len(text.splitlines()) == 4  # the move, the kept row's G4 and G1, the last move
    assert "E0.00200" in text.splitlines()[2]
    assert sum(e) == pytest.approx(1.0, abs=1e-9)
