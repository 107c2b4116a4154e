"""Objects are boundaries (issue 15, part 3): labels read, the firmware's own moves at the normal limits.

The cancellation checks here drop an object's moves with their own reading of the file
(the firmware's rule: G0-G3 lines between the object's start and end are skipped; the head
then goes to the first kept move that leaves the skipped object's last XY position, as
Klipper's ``exclude_object.py`` does) and read the limits in force from the tags, not from
gcode_fbs.cancellation.
"""

from __future__ import annotations

import gzip
import io
import re

import pytest

from gcode_fbs.errors import GcodeError
from gcode_fbs.gcode.model import ObjectMark, Passthrough, Stop, Warning_
from gcode_fbs.gcode.reader import read_events
from gcode_fbs.pipeline import process_file

from _limits_state import limit_states
from conftest import SLICER_GCODE

PLATES = {
    "comments": "prusaslicer_plate2_hframe_labels_m600.gcode",
    "exclude_object": "prusaslicer_plate2_hframe_labels_m600_exclude_object.gcode",
    "m486": "prusaslicer_plate2_hframe_labels_m600_m486.gcode",
}
_XY = re.compile(r"([XY])(-?[0-9.]+)")


def ev(text: str, **kw):
    return list(read_events(io.BytesIO(text.encode()), **kw))


def test_comment_and_firmware_labels_together_are_two_channels():
    src = ("; printing object a\nEXCLUDE_OBJECT_START NAME=a\nG1 X1 F600\nEXCLUDE_OBJECT_END NAME=a\n"
           "; stop printing object a\n")
    assert not [e for e in ev(src) if isinstance(e, Warning_)]
    assert [m.kind for m in ev(src) if isinstance(m, ObjectMark)] == ["start", "start", "end", "end"]


def test_the_three_label_kinds_read_alike():
    for src in (
        "; printing object a id:0 copy 0\nG1 X1 F600\n; stop printing object a id:0 copy 0\n",
        "EXCLUDE_OBJECT_DEFINE NAME=a\nEXCLUDE_OBJECT_START NAME=a\nG1 X1 F600\nEXCLUDE_OBJECT_END NAME=a\n",
        "M486 T1\nM486 S0 Aa\nG1 X1 F600\nM486 S-1\n",
    ):
        marks = [e for e in ev(src) if isinstance(e, ObjectMark)]
        kinds = [m.kind for m in marks if m.kind != "define"]
        assert kinds == ["start", "end"], src
        assert not [e for e in ev(src) if isinstance(e, Warning_)], src
        bounds = [e for e in ev(src) if isinstance(e, Passthrough) and e.firmware_moves]
        assert len(bounds) == 2  # start and end run at the normal limits


def test_m486_switch_ends_the_object_before():
    marks = [e for e in ev("M486 S0\nG1 X1 F600\nM486 S1\nG1 X2\nM486 S-1\n") if isinstance(e, ObjectMark)]
    assert [(m.kind, m.name) for m in marks] == [("start", "0"), ("end", "0"), ("start", "1"), ("end", "1")]


@pytest.mark.parametrize("src,needle", [
    ("; stop printing object a\n", "never started"),
    ("; printing object a\nG1 X1 F600\n", "never ends"),
    ("; printing object a\n; printing object b\n; stop printing object b\n", "has not ended"),
    ("EXCLUDE_OBJECT_DEFINE NAME=a\nEXCLUDE_OBJECT_START NAME=b\nEXCLUDE_OBJECT_END NAME=b\n", "never defined"),
    ("EXCLUDE_OBJECT_START NAME=a\nEXCLUDE_OBJECT_END NAME=b\n", "the open object is"),
])
def test_unpaired_or_unknown_labels_warn_with_their_line(src, needle):
    warns = [e for e in ev(src) if isinstance(e, Warning_)]
    assert any(needle in w.message and w.line >= 1 for w in warns), warns


@pytest.mark.parametrize("line", ["EXCLUDE_OBJECT NAME=a", "M486 P1", "M486 C"])
def test_a_cancel_inside_the_file_is_refused_naming_the_line(line):
    with pytest.raises(GcodeError) as exc:
        ev(f"G1 X1 F600\n{line}\n")
    assert exc.value.line == 2 and "cancels an object" in str(exc.value)


def test_the_first_travel_after_an_end_is_firmware_motion():
    text = "; printing object a\nG1 X1 E1 F600\n; stop printing object a\nG1 Z1\nG1 X50 Y50 F9000\nG1 X51 E2\n"
    assert not [e for e in ev(text) if isinstance(e, Stop)]  # read as written (inspect, the firmware models)
    evs = ev(text, firmware_travel=True)  # as the pipeline writes it
    pt = [e for e in evs if isinstance(e, Passthrough) and e.line == 5][0]
    stop = [e for e in evs if isinstance(e, Stop) and e.line == 5][0]
    assert pt.firmware_moves and stop.reason == "travel" and stop.travel_mm == pytest.approx((49 ** 2 + 50 ** 2) ** 0.5)
    assert not [e for e in evs if getattr(e, "line", 0) == 4 and isinstance(e, Stop)]  # the lift stays ours


def test_binary_gcode_says_how_to_switch_it_off(tmp_path):
    src = tmp_path / "part.bgcode"
    src.write_bytes(b"GCDE\x01\x00\x00\x00\x00\x00")
    with pytest.raises(GcodeError) as exc:
        process_file(src, tmp_path / "out.gcode", profile="hframe_ender5", compensation="none")
    assert exc.value.line == 1 and "Binary G-code" in str(exc.value)
    assert not (tmp_path / "out.gcode").exists() and list(tmp_path.iterdir()) == [src]


_GZIP = gzip.compress(b"G28\nG1 X10 Y10 F3000\n" * 50)


# a real gzip file (line 1 holds a NUL), and a gzip header whose first line holds none (read as bad UTF-8)
@pytest.mark.parametrize("raw", [_GZIP, b"\x1f\x8b\x08\x01\x01\x02\x03\x04\x02\xff\x8b\n" + _GZIP[10:]], ids=["gzip", "header-without-nul"])
def test_gzip_input_says_decompress_first(tmp_path, raw):
    src = tmp_path / "part.gcode.gz"
    src.write_bytes(raw)
    with pytest.raises(GcodeError) as exc:
        process_file(src, tmp_path / "out.gcode", profile="hframe_ender5", compensation="none")
    assert exc.value.line == 1 and "gzip" in str(exc.value) and "decompress" in str(exc.value)
    assert list(tmp_path.iterdir()) == [src] and src.read_bytes() == raw


def test_speed_override_refused_and_reset(tmp_path):
    src = tmp_path / "job.gcode"
    src.write_text("G28\nG1 X10 Y10 F3000\nM220 S150\nG1 X20\n")
    with pytest.raises(GcodeError) as exc:
        process_file(src, tmp_path / "out.gcode", profile="hframe_ender5", compensation="none")
    assert exc.value.line == 3 and "M220 S150" in str(exc.value)
    src.write_text("G28\nG1 X10 Y10 F3000\nM220 S100\nG1 X20\n")
    process_file(src, tmp_path / "out.gcode", profile="hframe_ender5", compensation="none")
    lines = (tmp_path / "out.gcode").read_text().splitlines()
    first = next(i for i, ln in enumerate(lines) if not ln.startswith(";"))
    assert lines[first].startswith("M220 S100 ")


def _cut(path, n_lines, tmp_path):
    """The first ``n_lines`` of a plate (a few layers: quick), closed with the file's own end."""
    lines = path.read_text().splitlines(keepends=True)
    cut = tmp_path / path.name
    body = lines[:n_lines]
    depth = 0
    for ln in body:  # close an open object so the labels stay paired
        s = ln.strip()
        if s.startswith(("; printing object", "EXCLUDE_OBJECT_START")) or (s.startswith("M486 S") and not s.startswith("M486 S-1")):
            depth = 1
        elif s.startswith(("; stop printing object", "EXCLUDE_OBJECT_END", "M486 S-1")):
            depth = 0
    if depth:
        last = [ln for ln in body if ln.strip().startswith(("; printing object", "EXCLUDE_OBJECT_START", "M486 S"))][-1]
        closing = {"; printing object": "; stop printing object" + last.strip()[len("; printing object"):],
                   "EXCLUDE_OBJECT_START": last.strip().replace("START", "END"), "M486 S": "M486 S-1"}
        body.append(next(v for k, v in closing.items() if last.strip().startswith(k)) + "\n")
    body += ["G1 Z30 F600\n", "M84\n"]
    cut.write_text("".join(body))
    return cut


def _regions(lines):
    """Object name -> list of (first, last) line indices, by the labels' own spelling."""
    regions, cur = {}, None
    for i, ln in enumerate(lines):
        s = ln.split(" ; gcode-fbs:")[0].strip()
        m = re.match(r"; printing object (.*)|EXCLUDE_OBJECT_START NAME=(\S+)|M486 S(\d+)", s)
        if m:
            cur = (m.group(1) or m.group(2) or m.group(3), i)
            continue
        if re.match(r"; stop printing object|EXCLUDE_OBJECT_END|M486 S-1", s) and cur:
            regions.setdefault(cur[0], []).append((cur[1], i))
            cur = None
    return regions


def _xy_target(ln, x, y):
    for a, v in _XY.findall(ln.split(";", 1)[0]):
        if a == "X":
            x = float(v)
        else:
            y = float(v)
    return x, y


@pytest.mark.parametrize("kind,mode", [(k, "none") for k in sorted(PLATES)] + [("comments", "fbs-racking"),
                                                                               ("m486", "fbs-racking")])
def test_with_any_object_dropped_the_firmware_moves_at_normal_limits(tmp_path, kind, mode):
    src = _cut(SLICER_GCODE / PLATES[kind], 2300, tmp_path)
    out = tmp_path / "out.gcode"
    summary = process_file(src, out, profile="hframe_ender5", compensation=mode)
    lines = out.read_text().splitlines()
    states = limit_states(lines)
    regions = _regions(lines)
    assert len(regions) == 2 and all(len(v) >= 3 for v in regions.values())
    if kind == "exclude_object":  # the definitions stay before the first move
        first_move = next(i for i, ln in enumerate(lines) if ln.startswith("G1 ") and re.search(r"[XYZ]", ln))
        assert all(i < first_move for i, ln in enumerate(lines) if ln.startswith("EXCLUDE_OBJECT_DEFINE"))
    for name, spans in regions.items():
        skipped = set()
        for a, b in spans:
            skipped.update(range(a, b + 1))
        gx = gy = 0.0
        pending = False
        jumps = 0
        for i, ln in enumerate(lines):
            if not re.match(r"G[0-3] ", ln):
                continue
            nx, ny = _xy_target(ln, gx, gy)
            moves_xy = (nx, ny) != (gx, gy)
            gx, gy = nx, ny
            if i in skipped:
                pending = True
            elif pending and moves_xy:
                assert states[i] == "normal", (name, i, ln)  # the jump: planned by the firmware, normal limits
                pending = False
                jumps += 1
        assert jumps >= len(spans) - 1
    # the objects' start and end lines and the M600 run at the normal limits; so does the end of the file
    for i, ln in enumerate(lines):
        if ln.startswith(("M600", "; printing object", "; stop printing object", "EXCLUDE_OBJECT_START",
                          "EXCLUDE_OBJECT_END", "M486 S", "G28")):
            assert states[i] == "normal", (i, ln)
    assert limit_states(lines + [""])[-1] == "normal"
    assert summary["segments"] > 1000
