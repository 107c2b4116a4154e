"""A real PrusaSlicer export with gcode-fbs as its post-processing script.

Runs where ``prusa-slicer`` is on PATH (Debian's ``prusa-slicer`` package works
headless) and says it was skipped otherwise.  The model is a 20 mm cube written
by the test.
"""

from __future__ import annotations

import pathlib
import shlex
import shutil
import subprocess
import sys

import numpy as np
import pytest

PRUSA = shutil.which("prusa-slicer")
pytestmark = pytest.mark.skipif(PRUSA is None, reason="prusa-slicer is not installed (apt-get install prusa-slicer)")


def _gcode_fbs_command() -> str:
    """The gcode-fbs console script of this Python (or the one on PATH)."""
    beside = pathlib.Path(sys.executable).with_name("gcode-fbs")
    exe = str(beside) if beside.exists() else shutil.which("gcode-fbs")
    if exe is None:
        pytest.skip("the gcode-fbs command is not installed (pip install -e .)")
    return shlex.quote(exe)


def write_cube_stl(path: pathlib.Path, size_mm: float = 20.0) -> None:
    """An ASCII STL of a cube with outward normals (12 triangles)."""
    s = size_mm
    quads = [  # each face as 4 corners counter-clockwise seen from outside
        [(0, 0, 0), (0, s, 0), (s, s, 0), (s, 0, 0)],
        [(0, 0, s), (s, 0, s), (s, s, s), (0, s, s)],
        [(0, 0, 0), (s, 0, 0), (s, 0, s), (0, 0, s)],
        [(0, s, 0), (0, s, s), (s, s, s), (s, s, 0)],
        [(0, 0, 0), (0, 0, s), (0, s, s), (0, s, 0)],
        [(s, 0, 0), (s, s, 0), (s, s, s), (s, 0, s)],
    ]
    lines = ["solid cube"]
    for q in quads:
        for tri in ((q[0], q[1], q[2]), (q[0], q[2], q[3])):
            a, b, c = (np.asarray(p, float) for p in tri)
            n = np.cross(b - a, c - a)
            n /= np.linalg.norm(n)
            lines.append(f"facet normal {n[0]:g} {n[1]:g} {n[2]:g}")
            lines.append(" outer loop")
            lines += [f"  vertex {p[0]:g} {p[1]:g} {p[2]:g}" for p in tri]
            lines.append(" endloop")
            lines.append("endfacet")
    lines.append("endsolid cube")
    path.write_text("\n".join(lines) + "\n")


def _slice(tmp_path, post_process: str | None):
    stl = tmp_path / "cube.stl"
    write_cube_stl(stl)
    out = tmp_path / "cube.gcode"
    argv = [PRUSA, "--export-gcode", str(stl), "--output", str(out), "--layer-height", "0.3"]
    if post_process:
        argv += ["--post-process", post_process]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    return proc, out


def test_stl_is_a_closed_cube(tmp_path):
    write_cube_stl(tmp_path / "c.stl")
    verts = [tuple(map(float, ln.split()[1:])) for ln in (tmp_path / "c.stl").read_text().splitlines()
             if ln.strip().startswith("vertex")]
    assert len(verts) == 36 and {v for v in verts} == {(x, y, z) for x in (0, 20) for y in (0, 20) for z in (0, 20)}
    # every edge is shared by exactly two triangles (watertight)
    tris = [tuple(verts[i:i + 3]) for i in range(0, 36, 3)]
    edges = {}
    for t in tris:
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            edges[frozenset((a, b))] = edges.get(frozenset((a, b)), 0) + 1
    assert set(edges.values()) == {2}


def test_prusaslicer_post_process_in_place(tmp_path):
    cmd = _gcode_fbs_command()
    plain, plain_out = _slice(tmp_path, None)
    assert plain.returncode == 0, plain.stderr[-2000:]
    original = plain_out.read_text()
    plain_out.rename(tmp_path / "plain.gcode")
    proc, out = _slice(tmp_path, f"{cmd} process --in-place --profile hframe_ender5")
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-2000:]
    text = out.read_text()
    assert text.startswith("; gcode-fbs ") and "profile: hframe_ender5" in text.split("\n;LAYER_CHANGE", 1)[0]
    head = text.split("\n;LAYER_CHANGE", 1)[0]
    assert "compensation: none" not in head  # compensated, not only re-timed
    # PrusaSlicer's layer markers and its config block survive, in order
    marks = [ln for ln in original.splitlines() if ln.startswith(";LAYER_CHANGE") or ln.startswith(";Z:")]
    assert [ln for ln in text.splitlines() if ln.startswith(";LAYER_CHANGE") or ln.startswith(";Z:")] == marks
    assert "; prusaslicer_config = begin" in text and text.rstrip().endswith("; prusaslicer_config = end")
    assert sum(ln.startswith("G1 ") for ln in text.splitlines()) > 100


def test_prusaslicer_failure_aborts_export_and_leaves_file(tmp_path):
    cmd = _gcode_fbs_command()
    proc, out = _slice(tmp_path, f"{cmd} process --in-place --profile no_such_profile_xyz")
    assert proc.returncode != 0  # PrusaSlicer reports the script's failure
    if out.exists():  # whatever PrusaSlicer left is its own uncompensated G-code, not a half-written file
        text = out.read_text()
        assert not text.startswith("; gcode-fbs ")
        assert text.rstrip().endswith("; prusaslicer_config = end")
