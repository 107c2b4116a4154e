"""The reader: lossless lines, modal state, moves, limits, stops and warnings."""

from __future__ import annotations

import io
import math

import gcodeparser
import pytest

from gcode_fbs.errors import GcodeError
from gcode_fbs.gcode.model import (
    LimitChange,
    Move,
    MoveKind,
    Passthrough,
    StateChange,
    Stop,
    Warning_,
)
from gcode_fbs.gcode.reader import DEFAULT_FEED_MM_MIN, detect_flavor, iter_raw_lines, read_events

from conftest import data_gcode_files, slicer_gcode_files


def ev(text: str | bytes, **kw):
    data = text.encode() if isinstance(text, str) else text
    return list(read_events(io.BytesIO(data), **kw))


def moves(events):
    return [e for e in events if isinstance(e, Move)]


def of(events, cls, line=None):
    return [e for e in events if isinstance(e, cls) and (line is None or e.line == line)]


def warnings_at(events, line):
    return [w.message for w in of(events, Warning_, line)]


def check_accounting(events, raw_lines):
    """Every line: exactly one Passthrough or >= 1 Moves, in order, then its other records."""
    by_line: dict[int, list] = {}
    last = 0
    for e in events:
        assert e.line >= last, "events out of line order"
        last = e.line
        by_line.setdefault(e.line, []).append(e)
    assert sorted(by_line) == list(range(1, len(raw_lines) + 1))
    rebuilt = []
    for n, raw in enumerate(raw_lines, 1):
        recs = by_line[n]
        pts = [r for r in recs if isinstance(r, Passthrough)]
        mvs = [r for r in recs if isinstance(r, Move)]
        assert (len(pts) == 1) != (len(mvs) >= 1), f"line {n}: {recs}"
        primary = pts or mvs
        assert recs[: len(primary)] == primary, f"line {n}: primary records must come first"
        rebuilt.append(pts[0].raw if pts else raw)
    return b"".join(rebuilt)


# ----------------------------------------------------------------------------- lossless


@pytest.mark.parametrize("path", data_gcode_files(), ids=lambda p: p.name)
def test_slicer_files_round_trip_byte_identical(path):
    data = path.read_bytes()
    raw = list(iter_raw_lines(path))
    assert b"".join(raw) == data
    with open(path, "rb") as f:
        assert list(iter_raw_lines(f)) == raw
    events = list(read_events(path))
    assert check_accounting(events, raw) == data
    assert not of(events, Warning_), of(events, Warning_)[:5]
    # The event stream does not depend on how the source is given.
    with open(path, "rb") as f:
        assert list(read_events(f)) == events


@pytest.mark.parametrize("path", slicer_gcode_files(), ids=lambda p: p.name)
def test_slicer_files_positions_agree_with_gcodeparser(path):
    """Cross-check: every G0/G1 line gcodeparser reads in G90 ends where its words say."""
    events = list(read_events(path))
    end_of_line = {}
    offset_at = {}
    off = (0.0, 0.0, 0.0, 0.0)
    absolute = True
    for e in events:
        if isinstance(e, StateChange):
            off = e.state.offset_mm
            absolute = e.state.absolute_xyz
        elif isinstance(e, Move) and absolute:
            end_of_line[e.line] = e.end
            offset_at[e.line] = off
    checked = 0
    with open(path, encoding="utf-8", newline="") as f:
        for g in gcodeparser.parse_gcode_lines(f):
            if g.command not in (("G", 0), ("G", 1)):
                continue
            n = g.line_index + 1
            if n not in end_of_line:
                continue
            end, o = end_of_line[n], offset_at[n]
            for i, a in enumerate("XYZ"):
                if a in g.params:
                    assert end[i] - o[i] == pytest.approx(float(g.params[a]), abs=1e-9)
                    checked += 1
    assert checked > 1000


def test_line_terminators_bom_blank_lines():
    data = b"\xef\xbb\xbfG1 X1 F600\r\n\r\n\nG1 X2\r\nG1 X3"
    raw = list(iter_raw_lines(io.BytesIO(data)))
    assert raw == [b"\xef\xbb\xbfG1 X1 F600\r\n", b"\r\n", b"\n", b"G1 X2\r\n", b"G1 X3"]
    events = ev(data)
    assert check_accounting(events, raw) == data
    assert [m.end[0] for m in moves(events)] == [1.0, 2.0, 3.0]
    assert "truncated" in " ".join(warnings_at(events, 5))
    assert not warnings_at(events, 1)


def test_empty_file_and_text_stream_rejected():
    assert ev(b"") == []
    with pytest.raises(GcodeError):
        list(read_events(io.StringIO("G1 X1\n")))


# ----------------------------------------------------------------------------- gcodeparser's losses


def test_klipper_macros_and_unknown_lines_kept_as_barriers():
    events = ev("G1 X1 F600\nSTART_PRINT BED=60 EXTRUDER=200\nEXCLUDE_OBJECT_START NAME=a\nG1 X2\nEXCLUDE_OBJECT_END NAME=a\n")
    p = of(events, Passthrough, 2)[0]
    assert p.barrier and p.raw == b"START_PRINT BED=60 EXTRUDER=200\n"
    assert of(events, Stop, 2)[0].reason == "barrier"
    assert "START_PRINT" in warnings_at(events, 2)[0]
    assert not of(events, Passthrough, 3)[0].barrier and not warnings_at(events, 3)


def test_line_numbers_and_checksums():
    body = "N7 G1 X5 F600"
    cs = 0
    for b in body.encode():
        cs ^= b
    events = ev(f"{body}*{cs}\nN8 G1 X6*{(cs + 1) % 256}\n")
    assert [m.end[0] for m in moves(events)] == [5.0, 6.0]
    assert not warnings_at(events, 1)
    assert "checksum" in warnings_at(events, 2)[0]


def test_sub_codes_are_not_their_parent_code():
    # gcodeparser reads G92.1 as G92 (which would set nothing); it clears the offsets.
    events = ev("G1 X10 F600\nG92 X0\nG92.1\nG1 X20\n")
    assert of(events, StateChange, 2)[0].state.offset_mm[0] == 10.0
    assert of(events, StateChange, 3)[0].state.offset_mm == (0.0, 0.0, 0.0, 0.0)
    assert moves(events)[-1].end[0] == 20.0
    # G29.1 is probing-family and kept opaque, not read as G29 words.
    e2 = ev("G29.1 X5\n")
    assert of(e2, Passthrough)[0].barrier


def test_numbers_exponent_trailing_point_and_compact_words():
    events = ev("G1 F600\nG1 X1e-3\nG1 Y1.\nG1X2Y3Z.5E.25\nG1 X1E-1\n")
    m = moves(events)
    assert m[0].end[0] == pytest.approx(0.001, abs=0)
    assert "exponent" in warnings_at(events, 2)[0]
    assert m[1].end[1] == 1.0
    assert m[2].end == (2.0, 3.0, 0.5, 0.25)
    # Uppercase E after a number is the E word: X1 E-1 (absolute E from 0.25 to -1).
    assert m[3].end[0] == 1.0 and m[3].end[3] == -1.0 and m[3].kind == MoveKind.RETRACT


def test_text_and_quoted_strings_are_not_words():
    events = ev('G1 X1 F600\nM117 G1 X99 ; hello\nM118 E1 X50\nM98 P"a;b.g" ; c\nG1 X2\n')
    assert [m.end[0] for m in moves(events)] == [1.0, 2.0]
    assert all(not p.barrier for p in of(events, Passthrough, 2) + of(events, Passthrough, 3))
    # M98 runs a macro: opaque, but the ';' inside quotes did not cut the line short.
    assert of(events, Passthrough, 4)[0].barrier
    assert not warnings_at(events, 4)


def test_comments_semicolon_and_parentheses():
    events = ev("G1 X1 F600 (comment with X9) Y2 ; tail X7\n(just a comment)\nG1 X3 (unclosed\n")
    m = moves(events)
    assert m[0].end[:2] == (1.0, 2.0)
    assert of(events, Passthrough, 2) and not warnings_at(events, 2)
    assert m[1].end[0] == 3.0 and "unclosed" in warnings_at(events, 3)[0]


# ----------------------------------------------------------------------------- modal state


def test_relative_and_absolute_xyz_e():
    events = ev("G1 X10 Y10 E1 F600\nG91\nG1 X1 Y-2 E0.5\nG90\nM83\nG1 X0 E0.5\nM82\nG1 E5\n")
    ends = [m.end for m in moves(events)]
    assert ends == [(10.0, 10.0, 0.0, 1.0), (11.0, 8.0, 0.0, 1.5), (0.0, 8.0, 0.0, 2.0), (0.0, 8.0, 0.0, 5.0)]


@pytest.mark.parametrize("flavor, e_end", [("marlin", 3.0), ("klipper", 3.0), ("rrf", 2.0)])
def test_g91_makes_e_relative_by_flavor(flavor, e_end):
    events = ev("M82\nG1 E1 F600\nG91\nG1 E2\n", flavor=flavor)
    assert moves(events)[-1].end[3] == e_end
    assert of(events, StateChange)[-1].state.absolute_e == (flavor == "rrf")


def test_flavor_detection(tmp_path):
    p = tmp_path / "a.gcode"
    p.write_bytes(b";FLAVOR:RepRap\nG1 X1\n")
    assert detect_flavor(p) == "rrf"
    p.write_bytes(b"G1 X1\n" + b"; pad\n" * 20000 + b"; gcode_flavor = klipper\n")
    assert detect_flavor(p) == "klipper"
    with open(p, "rb") as f:
        f.readline()
        where = f.tell()
        assert detect_flavor(f) == "klipper" and f.tell() == where
    p.write_bytes(b"G1 X1\n")
    assert detect_flavor(p) == "marlin"


def test_g92_offsets_machine_coordinates_and_cumulative_e():
    events = ev("G1 X10 E5 F600\nG92 X0 E0\nG1 X5 E1\nG92 E0\nG1 E-1\n")
    m = moves(events)
    # Machine coordinates continue; E is cumulative, never reset.
    assert m[1].end == (15.0, 0.0, 0.0, 6.0)
    assert m[2].end[3] == 5.0 and m[2].kind == MoveKind.RETRACT
    st = of(events, StateChange)
    assert st[0].state.offset_mm == (10.0, 0.0, 0.0, 5.0)
    assert st[1].state.offset_mm == (10.0, 0.0, 0.0, 6.0)


def test_g92_without_axes_by_flavor():
    e_marlin = ev("G1 X4 F600\nG92\nG1 X1\n", flavor="marlin")
    assert moves(e_marlin)[-1].end[0] == 1.0 and warnings_at(e_marlin, 2)
    e_klipper = ev("G1 X4 F600\nG92\nG1 X1\n", flavor="klipper")
    assert moves(e_klipper)[-1].end[0] == 5.0


def test_inches():
    events = ev("G20\nG1 X1 F10\nG21\nG1 X1\n")
    m = moves(events)
    assert m[0].end[0] == pytest.approx(25.4) and m[0].feed_mm_s == pytest.approx(25.4 * 10 / 60)
    assert m[1].end[0] == 1.0
    assert of(events, StateChange, 1)[0].state.inches


def test_sticky_feed_and_default_feed():
    events = ev("G0 X1\nG1 X2 F3000\nG0 X3\nG1 X4 F-5\n")
    m = moves(events)
    assert m[0].feed_mm_s == DEFAULT_FEED_MM_MIN / 60 and "before any F" in warnings_at(events, 1)[0]
    assert [x.feed_mm_s for x in m[1:]] == [50.0, 50.0, 50.0]
    assert "feed" in warnings_at(events, 4)[0]


def test_zero_length_motion_is_passthrough():
    events = ev("G1 X1 F600\nG1 F1200\nG1 X1\nG1 X2\n")
    assert [type(e).__name__ for e in events if e.line in (2, 3)] == ["Passthrough", "Passthrough"]
    assert moves(events)[-1].feed_mm_s == 20.0


def test_move_kinds():
    events = ev(
        "M83\nG1 X1 F600\nG1 X2 E1\nG1 E-1\nG1 E1\nG1 Z1\nG1 X3 E-0.5\nG1 X4 Z2\nG1 Z3 E0.2\n"
    )
    assert [m.kind for m in moves(events)] == [
        MoveKind.TRAVEL,
        MoveKind.EXTRUDE,
        MoveKind.RETRACT,
        MoveKind.UNRETRACT,
        MoveKind.ZHOP,
        MoveKind.RETRACT,  # a wipe retracts while moving
        MoveKind.TRAVEL,
        MoveKind.UNRETRACT,
    ]


# ----------------------------------------------------------------------------- stops, homing, tools


def test_home_sets_machine_position_and_clears_offsets():
    events = ev("G1 X10 Y10 Z5 F600\nG92 X0 Y0\nG28 X\nG1 Y1\nG28\nG1 X1\n", home_mm=(-5.0, 7.0, 300.0))
    assert of(events, Stop, 3)[0].reason == "home"
    assert of(events, StateChange, 3)[0].state.offset_mm == (0.0, 10.0, 0.0, 0.0)
    m = moves(events)
    assert m[1].start == (-5.0, 10.0, 5.0, 0.0) and m[1].end == (-5.0, 11.0, 5.0, 0.0)
    assert m[2].start == (-5.0, 7.0, 300.0, 0.0) and m[2].end == (1.0, 7.0, 300.0, 0.0)


def test_dwell_tool_sync_and_firmware_retraction():
    events = ev("G4 P250\nG4 S2\nT1\nM400\nG10\nG11\nG10 P0 S200\nM109 S200\nM84\n")
    stops = of(events, Stop)
    assert [(s.line, s.reason) for s in stops] == [
        (1, "dwell"), (2, "dwell"), (3, "tool"), (4, "sync"), (5, "sync"), (6, "sync"), (8, "sync"), (9, "sync")
    ]
    assert stops[0].dwell_s == pytest.approx(0.25) and stops[1].dwell_s == 2.0
    assert of(events, StateChange, 3)[0].state.tool == 1
    assert not any(p.barrier for p in of(events, Passthrough))


def test_firmware_motion_commands_are_barriers_without_warning():
    events = ev("G29\nM600\nG80\n")
    assert all(p.barrier for p in of(events, Passthrough))
    assert not of(events, Warning_)


# ----------------------------------------------------------------------------- limits


def test_limit_lines():
    events = ev(
        "M201 X500 Y600 Z100 E5000\nM203 X300 Y200 Z10 E50\nM204 P1500 R1000 T3000\nM204 S800\n"
        "M205 J0.02 X8 Y10\nM205 S0 T0\n"
        "SET_VELOCITY_LIMIT VELOCITY=250 ACCEL=4000 ACCEL_TO_DECEL=2000 SQUARE_CORNER_VELOCITY=6\n"
    )
    lc = {c.line: c.values for c in of(events, LimitChange)}
    assert lc[1] == {"accel_x_mm_s2": 500, "accel_y_mm_s2": 600, "accel_z_mm_s2": 100, "accel_e_mm_s2": 5000}
    assert lc[2] == {"velocity_x_mm_s": 300, "velocity_y_mm_s": 200, "velocity_z_mm_s": 10, "velocity_e_mm_s": 50}
    assert lc[3] == {"accel_mm_s2": 1500, "retract_accel_mm_s2": 1000, "travel_accel_mm_s2": 3000}
    assert lc[4] == {"accel_mm_s2": 800, "travel_accel_mm_s2": 800}
    assert lc[5] == {"junction_deviation_mm": 0.02, "square_corner_velocity_mm_s": 8}
    assert 6 not in lc
    assert lc[7] == {"velocity_mm_s": 250, "accel_mm_s2": 4000, "square_corner_velocity_mm_s": 6}
    from gcode_fbs.limits import MotionLimits

    for values in lc.values():
        MotionLimits().with_values(**values)  # names and units are MotionLimits fields


def test_m203_units_by_flavor_and_bad_values():
    assert of(ev("M203 X600\n", flavor="rrf"), LimitChange)[0].values == {"velocity_x_mm_s": 10.0}
    events = ev("M204 S-5\n")
    assert not of(events, LimitChange) and warnings_at(events, 1)
    assert of(ev("M204 P1000 T3000\n", flavor="klipper"), LimitChange)[0].values == {"accel_mm_s2": 1000.0}


# ----------------------------------------------------------------------------- arcs


def test_quarter_arc_ij_in_reader():
    events = ev("G1 X10 Y0 F600\nG3 X0 Y10 I-10 J0 E2\n", arc_tolerance_mm=0.001)
    arc = [m for m in moves(events) if m.line == 2]
    assert all(m.arc for m in arc) and arc[-1].end == (0.0, 10.0, 0.0, 2.0)
    assert sum(m.arc_length_mm for m in arc) == pytest.approx(5 * math.pi, rel=1e-12)
    for m in arc:
        assert math.hypot(m.end[0], m.end[1]) == pytest.approx(10.0, abs=1e-9)
        assert m.kind == MoveKind.EXTRUDE
    # Chords chain and E grows linearly with the angle.
    for a, b in zip(arc, arc[1:]):
        assert a.end == b.start
    es = [m.end[3] for m in arc]
    assert es == sorted(es)


@pytest.mark.parametrize("form", ["G2 X10 Y0 I5 J0", "G2 X10 Y0 R5", "G2 X10 Y0 R-5"])
def test_semicircle_all_forms(form):
    events = ev(f"G1 X10 Y0 F600\nG1 X0\n{form}\n")
    arc = [m for m in moves(events) if m.line == 3]
    # From (0,0) to (10,0) clockwise about (5,0): over the top (y >= 0).
    assert max(m.end[1] for m in arc) == pytest.approx(5.0, abs=0.011)
    assert min(m.end[1] for m in arc) >= -1e-9
    assert sum(m.arc_length_mm for m in arc) == pytest.approx(5 * math.pi, rel=1e-12)


def test_full_circle_and_turns_and_r_full_circle_rejected():
    events = ev("G1 X10 Y0 F600\nG2 X10 Y0 I-10 J0\nG3 X10 Y0 I-10 P1\nG2 X10 Y0 R10\n")
    c1 = [m for m in moves(events) if m.line == 2]
    c2 = [m for m in moves(events) if m.line == 3]
    assert sum(m.arc_length_mm for m in c1) == pytest.approx(20 * math.pi, rel=1e-12)
    assert sum(m.arc_length_mm for m in c2) == pytest.approx(40 * math.pi, rel=1e-12)
    assert of(events, Passthrough, 4)[0].barrier and "full circle" in warnings_at(events, 4)[0]


@pytest.mark.parametrize(
    "plane, line, centre_axes",
    [("G18", "G3 Z0 X10 K-10 I0", (2, 0)), ("G19", "G3 Y0 Z10 J-10 K0", (1, 2))],
)
def test_other_planes(plane, line, centre_axes):
    # G18 points are (z, x), G19 (y, z): a quarter turn CCW from the first axis to the second.
    start = {"G18": "G1 Z10 X0 F600", "G19": "G1 Y10 Z0 F600"}[plane]
    events = ev(f"{start}\n{plane}\n{line}\n")
    arc = [m for m in moves(events) if m.line == 3]
    ip, iq = centre_axes
    for m in arc:
        assert math.hypot(m.end[ip], m.end[iq]) == pytest.approx(10.0, abs=1e-9)
        assert m.end[ip] >= -1e-9 and m.end[iq] >= -1e-9
    assert of(events, StateChange, 2)[0].state.plane == int(plane[1:])


def test_helix_linear_axis_and_missing_centre():
    events = ev("G1 X10 Y0 Z0 F600\nG3 X10 Y0 Z2 I-10 J0\nG2 X5 Y5\n")
    arc = [m for m in moves(events) if m.line == 2]
    zs = [m.end[2] for m in arc]
    assert zs[-1] == 2.0 and all(b > a for a, b in zip(zs, zs[1:]))
    assert sum(m.arc_length_mm for m in arc) == pytest.approx(math.hypot(20 * math.pi, 2.0), rel=1e-9)
    assert of(events, Passthrough, 3)[0].barrier


def test_arc_off_circle_warns():
    events = ev("G1 X10 Y0 F600\nG3 X0 Y10.5 I-10 J0\n")
    assert "spiral" in warnings_at(events, 2)[0]
    assert moves(events)[-1].end[:2] == (0.0, 10.5)


# ----------------------------------------------------------------------------- bad input


def test_nul_byte_is_an_error_naming_the_line():
    with pytest.raises(GcodeError) as info:
        ev(b"G1 X1\nG1 X\x002\n", path="bad.gcode")
    assert info.value.line == 2 and info.value.path == "bad.gcode"
    assert "bad.gcode:2:" in str(info.value)


def test_non_utf8_and_malformed_lines_warn_with_line_numbers():
    data = b"G1 X1 F600\n; caf\xe9\nG1 X2 Y#3\nG1 X3 Q5\nM9999\nG1 X4 G1 X5\n"
    events = ev(data)
    assert "UTF-8" in warnings_at(events, 2)[0]
    assert of(events, Passthrough, 2)[0].raw == b"; caf\xe9\n"
    assert of(events, Passthrough, 3)[0].barrier and warnings_at(events, 3)
    assert moves(events)[1].end[0] == 3.0 and "Q5" in warnings_at(events, 4)[0]
    assert of(events, Passthrough, 5)[0].barrier and "M9999" in warnings_at(events, 5)[0]
    assert moves(events)[-1].end[0] == 4.0 and "more than one command" in warnings_at(events, 6)[0]


def test_utf8_comment_does_not_warn():
    events = ev("; Ünïcode ✓\nG1 X1 F600\n")
    assert not of(events, Warning_)


def test_binary_gcode_rejected():
    with pytest.raises(GcodeError, match="bgcode"):
        ev(b"GCDE\x01\x00\x00\x00")


def test_bad_arguments():
    with pytest.raises(ValueError):
        ev("G1 X1\n", arc_tolerance_mm=0.0)
    with pytest.raises(ValueError):
        ev("G1 X1\n", flavor="sprinter")


def test_overlong_line_is_an_error_with_its_number(monkeypatch):
    import gcode_fbs.gcode._source as source

    monkeypatch.setattr(source, "MAX_LINE_BYTES", 64)
    data = b"G1 X1\n" + b"A" * 100 + b"\n"
    with pytest.raises(GcodeError) as info:
        list(iter_raw_lines(io.BytesIO(data)))
    assert info.value.line == 2
    # 63 bytes + terminator is fine.
    assert b"".join(iter_raw_lines(io.BytesIO(b"B" * 63 + b"\n"))) == b"B" * 63 + b"\n"


def test_g92_round_off_is_not_motion():
    # 0.03 + (0.01 - 0.03) != 0.01 in floating point; it must still be "no motion".
    events = ev("G1 X0.01 F600\nG92 X0.03\nG1 X0.03\nG1 X0.04\n")
    assert of(events, Passthrough, 3) and not of(events, Move, 3)
    assert moves(events)[-1].end[0] == pytest.approx(0.02, abs=1e-12)


def test_tool_variants_spline_and_cr_only_lines():
    events = ev("T?\nTx\nT-1\nG1 X1 F600\nG5 I1 J1 P1 Q-1 X5 Y6\nG1 X7\n")
    assert [s.reason for s in of(events, Stop) if s.line <= 3] == ["tool"] * 3
    assert not any(p.barrier for p in of(events, Passthrough) if p.line <= 3)
    assert of(events, Passthrough, 5)[0].barrier and "G5" in warnings_at(events, 5)[0]
    assert moves(events)[-1].start[:2] == (5.0, 6.0)
    cr = ev(b"G1 X1 F600\r; only a comment after the CR\r\n")
    assert "carriage return" in " ".join(warnings_at(cr, 1))
    # CR-only line ends: the firmware would run each command; we must not plan them as one line
    with pytest.raises(GcodeError, match="CR-only") as ei:
        ev(b"G1 X1 F600\rG1 X2\r")
    assert ei.value.line == 1


def test_rrf_meta_commands_and_expressions_are_opaque():
    events = ev("if move.axes[0].homed\nG1 X{move.axes[0].max} F600\necho \"hi\"\n")
    for n in (1, 2, 3):
        assert of(events, Passthrough, n)[0].barrier and warnings_at(events, n)
    assert "meta" in warnings_at(events, 1)[0]
    assert not moves(events)


def test_arc_with_rounded_centre_does_not_warn():
    # Slicer arc fitting rounds the end point to 3 decimals: (15, 8.66) is 1.7e-4 mm off r = 10.
    events = ev("M83\nG1 X1 Y0 F600\nG1 X0 Y0\nG2 X15 Y8.66 I10 J0 E0.5\n")
    assert not of(events, Warning_, 4)
    arc = [m for m in moves(events) if m.line == 4]
    assert arc[-1].end[:2] == (15.0, 8.66) and all(m.arc for m in arc)
    # Clockwise from (0, 0) about (10, 0) to 60 degrees above the x axis: 120 degrees of arc.
    assert sum(m.arc_length_mm for m in arc) == pytest.approx(10 * 2 * math.pi / 3, rel=1e-4)


def test_slicer_config_block(tmp_path):
    from gcode_fbs.gcode.reader import slicer_config

    p = tmp_path / "a.gcode"
    p.write_bytes(
        b"; gcode_flavor = wrong (a comment in the body)\nG1 X1\n; prusaslicer_config = begin\n"
        b"; machine_max_acceleration_x = 9000,1000\n; end_gcode = \n; gcode_flavor = klipper\n"
        b"; prusaslicer_config = end\n"
    )
    assert slicer_config(p) == {"machine_max_acceleration_x": "9000,1000", "end_gcode": "", "gcode_flavor": "klipper"}
    # Slic3r 1.x: settings without markers, the trailing run only.
    p.write_bytes(b"; layer_height = 9\nG1 X1\n\n; layer_height = 0.2\n; nozzle_diameter = 0.4\n")
    assert slicer_config(p) == {"layer_height": "0.2", "nozzle_diameter": "0.4"}
    p.write_bytes(b"G1 X1\n")
    assert slicer_config(p) == {}
    for path in slicer_gcode_files():
        if path.name.startswith("prusaslicer"):
            assert slicer_config(path)["gcode_flavor"] == "marlin2"


def test_arc_word_without_number_is_opaque():
    events = ev("G1 X10 Y0 F600\nG2 X0 Y0 I J0\nG1 X11\n")
    assert of(events, Passthrough, 2)[0].barrier and "I" in warnings_at(events, 2)[0]
    assert moves(events)[-1].start[0] == 10.0
