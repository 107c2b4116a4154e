"""The bad-input corpus (issue 8): each file converts correctly or fails naming its line; never a traceback.

Expectations live in ``tests/bad_inputs/EXPECTED.toml``; large inputs (a line
over 1 MiB, hundreds of thousands of zero-length moves) are generated here.
Every command runs through :func:`gcode_fbs.cli.main`, the console entry point.
"""

from __future__ import annotations

import json
import pathlib
import tomllib

import numpy as np
import pytest

from gcode_fbs.gcode.inspect import summarize
from gcode_fbs.gcode.model import Passthrough
from gcode_fbs.gcode.reader import iter_raw_lines, read_events

from _reliability import readback, run_cli

HERE = pathlib.Path(__file__).resolve().parent / "bad_inputs"
EXPECTED = tomllib.loads((HERE / "EXPECTED.toml").read_text())


def _cases():
    out = []
    for name, exp in sorted(EXPECTED.items()):
        marks = [pytest.mark.xfail(strict=True, reason=exp["xfail"])] if "xfail" in exp else []
        out.append(pytest.param(name, exp, id=name, marks=marks))
    return out


def test_every_corpus_file_has_an_expectation():
    files = {p.name for p in HERE.glob("*.gcode")}
    assert files == set(EXPECTED), files ^ set(EXPECTED)


def assert_no_traceback(text: str) -> None:
    assert "Traceback" not in text and 'File "' not in text, text


def process(src: pathlib.Path, dst: pathlib.Path, profile: str = "cartesian_generic", compensation: str = "none"):
    return run_cli(["process", str(src), "-o", str(dst), "--profile", profile, "--compensation", compensation, "-q"])


def assert_fails_at(code: int, err: str, src: pathlib.Path, line: int, fragment: str) -> None:
    assert_no_traceback(err)
    assert code == 1, err
    lines = [s for s in err.splitlines() if s.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"gcode-fbs: error: {src}:{line}: "), err
    assert fragment in lines[0], err


def nonmotion_lines(path) -> list[bytes]:
    return [ev.raw for ev in read_events(str(path)) if isinstance(ev, Passthrough)]


def is_subsequence(needles: list[bytes], hay: list[bytes]) -> bool:
    it = iter(hay)
    return all(any(n == h for h in it) for n in needles)


def end_position(path) -> np.ndarray | None:
    pts, *_ = readback(path)
    return pts[-1] if len(pts) else None


def assert_converts(src: pathlib.Path, dst: pathlib.Path, exp: dict) -> None:
    summary = summarize(read_events(str(src)))
    for key, field in (("moves", "motion_moves"), ("e_positive_mm", "e_positive_mm"), ("e_negative_mm", "e_negative_mm")):
        if key in exp:
            assert summary[field] == pytest.approx(exp[key], abs=1e-9), (key, summary[field])
    got = [(w["line"], w["message"]) for w in summary["warnings"]]
    for line, fragment in exp.get("warnings", []):
        assert any(ln == line and fragment in msg for ln, msg in got), (line, fragment, got)
    # every non-motion line survives, verbatim and in order
    assert is_subsequence(nonmotion_lines(src), list(iter_raw_lines(str(dst))))
    # E is conserved and the output ends where the input does
    out = summarize(read_events(str(dst)))
    assert out["e_positive_mm"] == pytest.approx(summary["e_positive_mm"], abs=1e-4)
    assert out["e_negative_mm"] == pytest.approx(summary["e_negative_mm"], abs=1e-4)
    a, b = end_position(src), end_position(dst)
    assert (a is None) == (b is None) or summary["motion_moves"] == 0
    if a is not None and b is not None:
        np.testing.assert_allclose(b, a, atol=2e-4)
    pts, *_ = readback(dst)
    for xy in exp.get("passes_through", []):
        d = np.hypot(pts[:, 0] - xy[0], pts[:, 1] - xy[1])
        if len(pts) > 1:  # distance to the polyline, not only to its vertices
            p0, p1 = pts[:-1, :2], pts[1:, :2]
            seg = p1 - p0
            L2 = np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-30)
            u = np.clip(np.einsum("ij,ij->i", np.asarray(xy) - p0, seg) / L2, 0, 1)
            d = np.hypot(*(p0 + u[:, None] * seg - np.asarray(xy)).T)
        assert d.min() < 0.02, (xy, d.min())


@pytest.mark.parametrize("name,exp", _cases())
def test_corpus_file(name, exp, tmp_path):
    src = HERE / name
    digest = src.read_bytes()
    dst = tmp_path / ("out_" + name)
    code, out, err = process(src, dst, exp.get("profile", "cartesian_generic"), exp.get("compensation", "none"))
    assert_no_traceback(out + err)
    icode, iout, ierr = run_cli(["inspect", "--json", str(src)])
    assert_no_traceback(iout + ierr)
    assert src.read_bytes() == digest  # the input is never touched
    if exp["outcome"] == "fails":
        assert_fails_at(code, err, src, exp["line"], exp["message"])
        assert not dst.exists()
        assert not list(tmp_path.iterdir()), list(tmp_path.iterdir())  # no temporary file left either
        if exp["stage"] == "reader":
            assert_fails_at(icode, ierr, src, exp["line"], exp["message"])
        else:
            assert icode == 0, ierr
        return
    assert exp["outcome"] == "converts"
    assert code == 0, err
    assert icode == 0, ierr
    json.loads(iout)
    assert_converts(src, dst, exp)


# --------------------------------------------------------------------------- generated inputs


def test_line_over_one_mebibyte_fails_naming_the_line(tmp_path):
    src = tmp_path / "long.gcode"
    src.write_bytes(b"G28\nG1 X1 F600\n; " + b"x" * (1 << 21) + b"\nG1 X2\n")
    code, out, err = process(src, tmp_path / "o.gcode")
    assert_fails_at(code, err, src, 3, "line longer than")
    code, out, err = run_cli(["inspect", str(src)])
    assert_fails_at(code, err, src, 3, "line longer than")


def test_long_comment_line_converts_verbatim(tmp_path):
    src = tmp_path / "long.gcode"
    big = b"; thumbnail " + b"A" * 300_000 + b"\n"
    src.write_bytes(b"G28\nG1 X1 F600\n" + big + b"G1 X2\n")
    dst = tmp_path / "o.gcode"
    code, out, err = process(src, dst)
    assert code == 0, err
    assert big in dst.read_bytes()


ZERO_MOVES = 200_000


def test_many_zero_length_moves(tmp_path):
    """A run of repeated-position G1s (each a non-motion line) keeps every one of them, in place."""
    src = tmp_path / "zero.gcode"
    with open(src, "wb") as fh:
        fh.write(b"G28\nG1 X10 Y10 F1200\n")
        fh.write(b"G1 X10 Y10\n" * ZERO_MOVES)
        fh.write(b"G1 X10 Y10 E0\n" * 1000)
        fh.write(b"G1 X20 Y10\n")
    dst = tmp_path / "o.gcode"
    code, out, err = process(src, dst)
    assert code == 0, err
    lines = list(iter_raw_lines(str(dst)))
    assert sum(1 for s in lines if s == b"G1 X10 Y10\n") == ZERO_MOVES
    assert sum(1 for s in lines if s == b"G1 X10 Y10 E0\n") == 1000
    # they sit between the move to (10, 10) and the move to (20, 10)
    first = lines.index(b"G1 X10 Y10\n")
    later_g1 = [s for s in lines[first + ZERO_MOVES + 1000:] if s.startswith(b"G1 X")]
    assert later_g1 and all(b"Y10" in s or b"Y" not in s for s in later_g1)
    np.testing.assert_allclose(end_position(dst), [20.0, 10.0, 0.0], atol=1e-4)
