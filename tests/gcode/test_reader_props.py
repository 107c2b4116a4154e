"""Property tests of the reader (hypothesis): losslessness on adversarial lines, frame invariances."""

from __future__ import annotations

import io

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from test_reader import check_accounting

from gcode_fbs.errors import GcodeError
from gcode_fbs.gcode.model import Move, Passthrough, Warning_
from gcode_fbs.gcode.reader import iter_raw_lines, read_events

#: The only reasons a text file may be refused (a documented GcodeError naming a line).
REFUSALS = ("CR-only", "usable coordinate", "not a number a move can go to", "machine coordinates", "extra circles",
            "gzip-compressed")  # the last: line 1 starting with gzip's magic bytes 1f 8b


def read_or_refuse(data: bytes, raw: list[bytes], **kw):
    """The events, or None when the reader refuses the file for a documented reason at a line of it."""
    try:
        return list(read_events(io.BytesIO(data), **kw))
    except GcodeError as exc:
        assert exc.line is not None and 1 <= exc.line <= len(raw), exc
        assert any(r in exc.message for r in REFUSALS), exc
        return None


SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

num = st.one_of(
    st.integers(-500, 500).map(str),
    st.floats(-500, 500, allow_nan=False).map(lambda v: f"{v:.3f}"),
    st.sampled_from(["1.", ".5", "-.25", "+3", "1e-3", "2E5", "", "-", "1.2.3", "0x10"]),
)
letter = st.sampled_from(list("GMTXYZEFIJKRPSNQHW*;(\"") + ["G29.1", "M117", "SET_VELOCITY_LIMIT"])
fragment = st.one_of(
    st.builds(lambda a, b: a + b, letter, num),
    st.sampled_from(
        [
            " ", "\t", "; comment", "(paren)", "(", ")", '"q;uoted"', "ACCEL=500", "START_PRINT",
            "\xe9", "\u2713", "\ufeff", "\r", "G2", "G3", "G90", "G91", "M82", "M83", "G92", "G28",
            "G20", "G21", "G17", "G18", "G19", "G4", "G10", "G11", "T1", "M400",
        ]
    ),
)
line_text = st.lists(fragment, max_size=8).map("".join)
terminator = st.sampled_from(["\n", "\r\n"])


@st.composite
def gcode_files(draw):
    lines = draw(st.lists(st.tuples(line_text, terminator), max_size=25))
    text = "".join(a + b for a, b in lines)
    if draw(st.booleans()):
        text += draw(line_text)  # unterminated last line
    data = text.encode("utf-8")
    if draw(st.booleans()) and data:
        i = draw(st.integers(0, len(data) - 1))
        data = data[:i] + draw(st.sampled_from([b"\xff", b"\xc3", b"\x80\x80"])) + data[i:]
    return data


@SETTINGS
@given(gcode_files())
def test_adversarial_files_round_trip_and_every_line_is_accounted_for(data):
    raw = list(iter_raw_lines(io.BytesIO(data)))
    assert b"".join(raw) == data
    events = read_or_refuse(data, raw, flavor="marlin")
    if events is None:
        return
    assert check_accounting(events, raw) == data
    for e in events:
        if isinstance(e, Move):
            assert e.feed_mm_s > 0 and all(v == v for v in e.end)
        if isinstance(e, Warning_):
            assert 1 <= e.line <= len(raw) and e.message


@SETTINGS
@given(st.binary(max_size=400).map(lambda b: b.replace(b"\0", b"")))
def test_arbitrary_bytes_never_crash(data):
    raw = list(iter_raw_lines(io.BytesIO(data)))
    assert b"".join(raw) == data
    events = read_or_refuse(data, raw)
    if events is not None:
        assert check_accounting(events, raw) == data


coord = st.integers(-20000, 20000).map(lambda i: i / 100)
points = st.lists(st.tuples(coord, coord, coord, st.integers(-300, 3000).map(lambda i: i / 100)), min_size=1, max_size=30)


def machine_ends(text, **kw):
    return [m.end for m in read_events(io.BytesIO(text.encode()), **kw) if isinstance(m, Move)]


def assert_same_path(lines_a: list[str], lines_b: list[str], abs_mm: float) -> None:
    """The two programs move the machine through the same ends, point for point, within ``abs_mm``."""
    a, b = machine_ends("\n".join(lines_a) + "\n"), machine_ends("\n".join(lines_b) + "\n")
    assert len(a) == len(b)
    for u, v in zip(a, b):
        assert u == pytest.approx(v, abs=abs_mm)


@SETTINGS
@given(points)
def test_absolute_and_relative_programs_give_the_same_path(pts):
    absolute = ["G90", "M82", "G1 F1200"]
    relative = ["G91", "M83", "G1 F1200"]
    prev = (0.0, 0.0, 0.0, 0.0)
    for p in pts:
        absolute.append("G1 X%.2f Y%.2f Z%.2f E%.2f" % p)
        relative.append("G1 X%.2f Y%.2f Z%.2f E%.2f" % tuple(round(a - b, 2) for a, b in zip(p, prev)))
        prev = p
    assert_same_path(absolute, relative, 1e-6)


@SETTINGS
@given(points, st.tuples(coord, coord, coord, coord), st.integers(0, 29))
def test_g92_shift_leaves_the_machine_path_unchanged(pts, shift, at):
    plain = ["G90", "M82", "G1 F1200"]
    shifted = ["G90", "M82", "G1 F1200"]
    for i, p in enumerate(pts):
        plain.append("G1 X%.2f Y%.2f Z%.2f E%.2f" % p)
        if i == at:
            # Declare the current position to be p + shift; later words are written shifted.
            shifted.append("G92 X%.2f Y%.2f Z%.2f E%.2f" % tuple(round(a + s, 2) for a, s in zip(pts[i - 1] if i else (0, 0, 0, 0), shift)))
        k = i >= at
        shifted.append("G1 X%.2f Y%.2f Z%.2f E%.2f" % tuple(round(a + (s if k else 0), 2) for a, s in zip(p, shift)))
    assert_same_path(plain, shifted, 1e-6)


@SETTINGS
@given(points)
def test_inches_scale_the_path(pts):
    mm = ["G21", "G1 F1200"] + ["G1 X%.2f Y%.2f Z%.2f E%.2f" % tuple(v * 25.4 for v in p) for p in pts]
    inch = ["G20", "G1 F1200"] + ["G1 X%.2f Y%.2f Z%.2f E%.2f" % p for p in pts]
    # %.2f of v*25.4 rounds; compare with a tolerance of half a hundredth.
    assert_same_path(mm, inch, 0.006)


def test_passthrough_lines_are_exact_bytes():
    data = "G1 X1 F600\r\n;  spaces  \t\r\nM104 S200 ; héat\n".encode()
    ps = [e.raw for e in read_events(io.BytesIO(data)) if isinstance(e, Passthrough)]
    assert ps == [b";  spaces  \t\r\n", "M104 S200 ; héat\n".encode()]


modal = st.sampled_from(["G90", "G91", "M82", "M83", "G20", "G21", "G92 X1 E0", "G92 Z-2.5", "G28 X"])
axis_word = st.tuples(st.sampled_from("XYZEF"), st.integers(-99999, 99999).map(lambda i: f"{i / 1000:g}"))
motion_line = st.tuples(st.sampled_from(["G0", "G1"]), st.lists(axis_word, min_size=1, max_size=5))
program = st.lists(st.one_of(modal, motion_line), max_size=30)


@SETTINGS
@given(program)
def test_hot_path_and_full_path_agree(prog):
    """The str.split hot path and the tokenizer path give the same events for the same motion."""
    fast, slow = [], []
    for item in prog:
        if isinstance(item, str):
            fast.append(item)
            slow.append(item)
            continue
        cmd, words = item
        words = [(a, v if a != "F" else v.lstrip("-") or "1") for a, v in words]
        fast.append(cmd + "".join(f" {a}{v}" for a, v in words))
        # Lower case (and a tab): the line takes the tokenizer path.  Words keep their spaces,
        # since a compact lower-case 'x0e0' is read as an exponent by design.
        slow.append(cmd.lower() + "\t" + " ".join(f"{a.lower()}{v}" for a, v in words))
    a = list(read_events(io.BytesIO(("\n".join(fast) + "\n").encode()), home_mm=(3.0, 4.0, 5.0)))
    b = list(read_events(io.BytesIO(("\n".join(slow) + "\n").encode()), home_mm=(3.0, 4.0, 5.0)))
    strip = lambda evs: [e for e in evs if not isinstance(e, Passthrough)]  # noqa: E731  (raw bytes differ)
    assert strip(a) == strip(b)


param_word = st.tuples(
    st.sampled_from("ABCDEFHIJKLOPQRSTUVWXYZ"),
    st.one_of(
        st.integers(-10**6, 10**6).map(str),
        st.floats(-1e4, 1e4, allow_nan=False).map(lambda v: f"{v:.4f}"),
        st.sampled_from(["1.", ".5", "-.25", "+3", "1e-3", "2e5", ""]),
    ),
)


@SETTINGS
@given(st.lists(param_word, max_size=6, unique_by=lambda w: w[0]))
def test_gcodeparser_reads_the_cleaned_words_as_the_tokenizer_does(words):
    from gcode_fbs.gcode import _lexer
    from gcode_fbs.gcode.reader import _params

    text = " ".join(a + v for a, v in words)
    toks, junk, _ = _lexer.tokenize(text)
    assert not junk
    params = _params("M", "999", toks)
    assert set(params) == {a for a, _ in words}
    for a, v in words:
        if v == "":
            assert params[a] is True
        else:
            assert float(params[a]) == pytest.approx(float(v), rel=1e-12, abs=1e-12)
