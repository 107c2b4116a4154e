"""The repo's own test data (tests/data/): the models, the slices' geometry, the labelled plates.

Everything here is checked against independent figures: the models' volumes from their
formulas, the slices' outlines from the model sizes and the slicers' extrusion widths, the
deposited volume of the solid blocks from the block size, the label rules of
tests/data/make_slices.py line by line.  No gcode_fbs code computes any expected value.
"""

from __future__ import annotations

import importlib.util
import math
import re

import numpy as np
import pytest

from conftest import DATA, SLICER_GCODE, data_gcode_files, slicer_gcode_files

PLATE = SLICER_GCODE / "prusaslicer_plate2_hframe_labels_m600.gcode"
PLATE_KLIPPER = SLICER_GCODE / "prusaslicer_plate2_hframe_labels_m600_exclude_object.gcode"
PLATE_MARLIN = SLICER_GCODE / "prusaslicer_plate2_hframe_labels_m600_m486.gcode"
FILAMENT_AREA_MM2 = math.pi * 1.75**2 / 4  # every slice uses 1.75 mm filament


def _make_slices():
    spec = importlib.util.spec_from_file_location("make_slices", DATA / "make_slices.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def walk(path):
    """A minimal G-code walker: [(line, x, y, z, de)] for every G0/G1, G90/G91, M82/M83 and G92 honoured."""
    out = []
    pos = {"X": 0.0, "Y": 0.0, "Z": 0.0, "E": 0.0}
    rel_xyz = rel_e = False
    for n, raw in enumerate(path.read_text().splitlines(), 1):
        code = raw.split(";", 1)[0].split()
        if not code:
            continue
        cmd, words = code[0], {w[0]: float(w[1:]) for w in code[1:] if len(w) > 1}
        if cmd in ("G90", "G91"):
            rel_xyz = rel_e = cmd == "G91"
        elif cmd in ("M82", "M83"):
            rel_e = cmd == "M83"
        elif cmd == "G92":
            pos.update({a: v for a, v in words.items() if a in pos})
        elif cmd in ("G0", "G1"):
            de = 0.0
            for a in "XYZE":
                if a in words:
                    new = pos[a] + words[a] if (rel_e if a == "E" else rel_xyz) else words[a]
                    if a == "E":
                        de = new - pos[a]
                    pos[a] = new
            out.append((n, pos["X"], pos["Y"], pos["Z"], de))
    return out


def extruding_xy(path, z_min_mm=-math.inf):
    """End points of the moves that extrude (de > 0) at z >= z_min_mm, as an (n, 2) array."""
    return np.array([(x, y) for _n, x, y, z, de in walk(path) if de > 0 and z >= z_min_mm])


def deposited_mm3(path):
    return sum(de for *_, de in walk(path) if de > 0) * FILAMENT_AREA_MM2


def config(path):
    """The slicer's settings at the end of the file (``; key = value``)."""
    return dict(re.findall(r"^; ([a-z_0-9]+) = (.*)$", path.read_text(), re.M))


# --------------------------------------------------------------------------- models


def _read_stl(path):
    data = path.read_bytes()
    (n,) = np.frombuffer(data[80:84], "<u4")
    rec = np.frombuffer(data[84:], dtype=np.dtype([("n", "<3f4"), ("v", "<3f4", (3,)), ("a", "<u2")]))
    assert len(rec) == n
    return rec["v"].astype(float), rec["n"].astype(float)


def _volume_mm3(tris):
    """Divergence theorem: sum of the signed tetrahedra (origin, a, b, c)."""
    return float(np.einsum("ij,ij->i", tris[:, 0], np.cross(tris[:, 1], tris[:, 2])).sum() / 6)


def _ngon_prism_mm3(r, h, n):
    return 0.5 * n * r * r * math.sin(2 * math.pi / n) * h


def test_committed_models_are_what_the_generator_writes(tmp_path, monkeypatch):
    ms = _make_slices()
    monkeypatch.setattr(ms, "MODELS", tmp_path)
    ms.make_models()
    made = sorted(p.name for p in tmp_path.iterdir())
    assert made == sorted(p.name for p in (DATA / "models").glob("*.stl"))
    for name in made:
        assert (tmp_path / name).read_bytes() == (DATA / "models" / name).read_bytes(), name


@pytest.mark.parametrize(
    "name, volume_mm3, bbox",
    [
        ("cube_20.stl", 20**3, (0, 0, 0, 20, 20, 20)),
        ("prism_120x20x10.stl", 120 * 20 * 10, (-60, -10, 0, 60, 10, 10)),
        ("block_50x50x40.stl", 50 * 50 * 40, (0, 0, 0, 50, 50, 40)),
        ("block_50x50x4.stl", 50 * 50 * 4, (0, 0, 0, 50, 50, 4)),
        ("plate_cube.stl", 20 * 20 * 10, (95, 137.5, 0, 115, 157.5, 10)),
        ("cylinder_d30_h12.stl", _ngon_prism_mm3(15, 12, 96), (-15, -15, 0, 15, 15, 12)),
        ("cylinder_d30_h12_at_40_m40.stl", _ngon_prism_mm3(15, 12, 96), (25, -55, 0, 55, -25, 12)),
        ("plate_cylinder.stl", _ngon_prism_mm3(15, 10, 96), (155, 132.5, 0, 185, 162.5, 10)),
    ],
)
def test_models_are_closed_outward_solids_of_the_stated_size(name, volume_mm3, bbox):
    tris, normals = _read_stl(DATA / "models" / name)
    # closed and consistently oriented: every directed edge once, its reverse once
    edges = {}
    for t in np.round(tris, 4):
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            key = (tuple(a), tuple(b))
            edges[key] = edges.get(key, 0) + 1
    assert set(edges.values()) == {1} and all((b, a) in edges for a, b in edges)
    assert _volume_mm3(tris) == pytest.approx(volume_mm3, rel=1e-5)  # > 0: normals point outwards
    cross = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    np.testing.assert_allclose(normals, cross / np.linalg.norm(cross, axis=1)[:, None], atol=1e-4)  # float32 vertices
    pts = tris.reshape(-1, 3)
    np.testing.assert_allclose([*pts.min(0), *pts.max(0)], bbox, atol=1e-4)


# --------------------------------------------------------------------------- the slices


def test_every_file_names_its_slicer_and_version():
    expect = {"prusaslicer": "; generated by PrusaSlicer 2.5.0 ", "slic3r": "; generated by Slic3r 1.3.0 ",
              "cura": ";Generated with Cura_SteamEngine 4.13.0"}
    files = data_gcode_files(long=True)
    assert len(files) == 9 and set(slicer_gcode_files()) <= set(data_gcode_files()) and len(data_gcode_files()) == 8
    for p in files:
        head = p.read_text()[:2000]
        assert expect[p.name.split("_", 1)[0]] in head, p.name


def _outer_box(path, z_min_mm):
    xy = extruding_xy(path, z_min_mm)
    return (*xy.min(0), *xy.max(0))


def test_cube_and_block_outlines_follow_the_model_and_the_extrusion_width():
    # Above the first layer (and its skirt) the outermost extrusion is the external perimeter, its
    # centre line half an extrusion width (0.45 mm: the header) inside the model's faces.
    cube = SLICER_GCODE / "prusaslicer_cube20_marlin2_m83.gcode"
    assert "; external perimeters extrusion width = 0.45mm" in cube.read_text()
    np.testing.assert_allclose(_outer_box(cube, 1.0), (130.225, 140.225, 149.775, 159.775), atol=1e-3)
    block = SLICER_GCODE / "prusaslicer_block50x50x4_solid_hframe.gcode"
    np.testing.assert_allclose(_outer_box(block, 1.0), (115.225, 122.725, 164.775, 172.275), atol=1e-3)


def test_prism_outline_on_the_ender5_bed():
    # Cura: the 120 x 20 prism centred on the 220 x 220 bed, outer wall line 0.4 mm wide
    prism = SLICER_GCODE / "cura_prism120x20_ender5_m82.gcode"
    np.testing.assert_allclose(_outer_box(prism, 1.0), (50.2, 100.2, 169.8, 119.8), atol=1e-3)


@pytest.mark.parametrize(
    "name, centre, inset_mm",
    [
        ("prusaslicer_cylinder30_delta_offcentre.gcode", (40.0, -40.0), 0.225),
        ("slic3r_cylinder30_m82.gcode", (140.0, 150.0), 0.275),
    ],
)
def test_cylinders_are_centred_where_placed(name, centre, inset_mm):
    path = SLICER_GCODE / name
    xy = extruding_xy(path, 1.0)
    r = np.hypot(xy[:, 0] - centre[0], xy[:, 1] - centre[1])
    # the outer wall's centre line: the model's 96-gon inset by half the external perimeter width
    r_outer = 15.0 * math.cos(math.pi / 96) - inset_mm
    assert r.max() <= 15.0 - inset_mm + 1e-3
    assert r.max() >= r_outer - 1e-3
    outer = xy[r > r_outer - 0.01]
    np.testing.assert_allclose((outer.min(0) + outer.max(0)) / 2, centre, atol=0.02)


def test_delta_slice_is_inside_the_round_bed_at_its_centre():
    path = SLICER_GCODE / "prusaslicer_cylinder30_delta_offcentre.gcode"
    cfg = config(path)
    corners = np.array([[float(v) for v in c.split("x")] for c in cfg["bed_shape"].split(",")])
    assert len(corners) == 72
    np.testing.assert_allclose(np.hypot(corners[:, 0], corners[:, 1]), 130.0, atol=2e-3)
    assert cfg["use_relative_e_distances"] == "0"
    xy = extruding_xy(path)
    assert np.hypot(xy[:, 0], xy[:, 1]).max() < 130.0
    assert xy[:, 0].min() > 0 and xy[:, 1].max() < 0  # the whole print in the +x, -y quadrant


@pytest.mark.parametrize(
    "name, volume_mm3", [("prusaslicer_block50x50x4_solid_hframe.gcode", 50 * 50 * 4),
                         ("prusaslicer_block50x50x40_solid_hframe.gcode", 50 * 50 * 40)])
def test_solid_blocks_deposit_the_block_volume(name, volume_mm3):
    path = SLICER_GCODE / name
    cfg = config(path)
    assert cfg["fill_density"] == "100%" and cfg["use_relative_e_distances"] == "1"
    assert cfg["bed_shape"] == "0x0,280x0,280x295,0x295"
    # Solid: the filament pushed out fills the block (plus one skirt loop), within a few per cent.
    assert deposited_mm3(path) == pytest.approx(volume_mm3, rel=0.03)
    top = max(z for *_, z, de in walk(path) if de > 0)
    assert top == pytest.approx(volume_mm3 / 2500 - 0.05, abs=1e-9)  # last layer printed at its top (0.2 mm layers from 0.35)


# --------------------------------------------------------------------------- labelled plate


START = re.compile(r"^; printing object (\S+) id:(\d+) copy (\d+)$")
STOP = re.compile(r"^; stop printing object (\S+) id:(\d+) copy (\d+)$")


def _lines(path):
    return path.read_text().splitlines()


def _blocks(lines):
    """Labelled blocks: [(object id, first line index, stop line index)], checking they alternate."""
    out, cur = [], None
    for i, ln in enumerate(lines):
        m = START.match(ln)
        if m:
            assert cur is None, f"line {i + 1}: a start inside an object"
            cur = (int(m.group(2)), i, m.group(1))
        elif (m := STOP.match(ln)) is not None:
            assert cur is not None and int(m.group(2)) == cur[0] and m.group(1) == cur[2], f"line {i + 1}"
            out.append((cur[0], cur[1], i))
            cur = None
    assert cur is None
    return out


def test_plate_has_two_labelled_objects_and_one_colour_change():
    lines = _lines(PLATE)
    blocks = _blocks(lines)
    names = {m.group(1) for ln in lines if (m := START.match(ln))}
    assert names == {"plate_cube.stl", "plate_cylinder.stl"}
    layers = [i for i, ln in enumerate(lines) if ln == ";LAYER_CHANGE"]
    assert len(layers) == 49  # 10 mm: 0.35 then 48 x 0.2
    per_object = {oid: sum(1 for b in blocks if b[0] == oid) for oid in (0, 1)}
    assert per_object == {0: 49, 1: 49}  # each object once per layer
    m600 = [i for i, ln in enumerate(lines) if ln.split(";")[0].strip() == "M600"]
    assert len(m600) == 1
    z_before = [float(ln[3:]) for ln in lines[: m600[0]] if ln.startswith(";Z:")]
    assert z_before[-1] == pytest.approx(5.15)  # the first layer at z >= 5 mm
    assert not any(s < m600[0] < e for _o, s, e in blocks)  # between objects, at the layer change
    assert lines[m600[0] - 1] == ";COLOR_CHANGE,T0"
    cfg = config(PLATE)
    assert cfg["gcode_label_objects"] == "1" and cfg["bed_shape"] == "0x0,280x0,280x295,0x295"


def _without(lines, pattern):
    return [ln for ln in lines if not re.match(pattern, ln)]


def test_klipper_plate_is_the_plate_plus_exclude_object_lines():
    src, lines = _lines(PLATE), _lines(PLATE_KLIPPER)
    assert _without(lines, r"EXCLUDE_OBJECT_") == src
    names = {0: "plate_cube_stl_id_0_copy_0", 1: "plate_cylinder_stl_id_1_copy_0"}
    defs = [ln for ln in lines if ln.startswith("EXCLUDE_OBJECT_DEFINE")]
    assert [d.split()[1] for d in defs] == [f"NAME={names[0]}", f"NAME={names[1]}"]
    first_cmd = next(i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith(";"))
    assert lines[first_cmd].startswith("EXCLUDE_OBJECT_DEFINE")
    for i, ln in enumerate(lines):
        for rx, verb in ((START, "START"), (STOP, "END")):
            m = rx.match(ln)
            if m:
                assert lines[i + 1] == f"EXCLUDE_OBJECT_{verb} NAME={names[int(m.group(2))]}"
    # each polygon holds every extrusion of its object and lies within the object's footprint
    footprint = {0: (95, 137.5, 115, 157.5), 1: (155, 132.5, 185, 162.5)}
    src_blocks = _blocks(src)
    walked = {n: (x, y, de) for n, x, y, _z, de in walk(PLATE)}
    for oid, d in enumerate(defs):
        poly = np.array(re.findall(r"\[(-?[\d.]+),(-?[\d.]+)\]", d.split("POLYGON=", 1)[1]), float)
        centre = np.array(re.search(r"CENTER=(-?[\d.]+),(-?[\d.]+)", d).groups(), float)
        x0, y0, x1, y1 = footprint[oid]
        assert np.all((poly >= (x0, y0)) & (poly <= (x1, y1)))
        assert x0 < centre[0] < x1 and y0 < centre[1] < y1
        pts = np.array([walked[n + 1][:2] for _o, s, e in src_blocks if _o == oid for n in range(s, e)
                        if n + 1 in walked and walked[n + 1][2] > 0])
        assert len(pts) > 1000
        edge = np.roll(poly, -1, axis=0) - poly
        rel = pts[:, None, :] - poly[None, :, :]
        side = edge[None, :, 0] * rel[:, :, 1] - edge[None, :, 1] * rel[:, :, 0]
        assert side.min() >= -1e-3 * np.linalg.norm(edge, axis=1).max()  # counter-clockwise, all points inside


def test_marlin_plate_is_the_plate_plus_m486_lines():
    src, lines = _lines(PLATE), _lines(PLATE_MARLIN)
    assert _without(lines, r"M486 ") == src
    first_cmd = next(i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith(";"))
    assert lines[first_cmd] == "M486 T2"
    assert sum(ln.startswith("M486 ") for ln in lines) == 1 + 2 * 98
    for i, ln in enumerate(lines):
        if (m := START.match(ln)) is not None:
            assert lines[i + 1] == f"M486 S{int(m.group(2))}"
        elif STOP.match(ln):
            assert lines[i + 1] == "M486 S-1"


def test_label_conversion_rules_on_a_small_case():
    ms = _make_slices()
    src = (b"; header\n\nG28\n; printing object a b.stl id:3 copy 1\nG1 X1 Y1 E1\nG1 X2 Y1 E1\nG1 X2 Y3 E1\n"
           b"; stop printing object a b.stl id:3 copy 1\nG1 X9 Y9\n")
    assert ms.to_m486(src) == (b"; header\n\nM486 T1\nG28\n; printing object a b.stl id:3 copy 1\nM486 S0\n"
                               b"G1 X1 Y1 E1\nG1 X2 Y1 E1\nG1 X2 Y3 E1\n; stop printing object a b.stl id:3 copy 1\n"
                               b"M486 S-1\nG1 X9 Y9\n")
    k = ms.to_exclude_object(src).decode().splitlines()
    assert k[2] == ("EXCLUDE_OBJECT_DEFINE NAME=a_b_stl_id_3_copy_1 CENTER=1.667,1.667 "
                    "POLYGON=[[1.000,1.000],[2.000,1.000],[2.000,3.000]]")
    assert k[5] == "EXCLUDE_OBJECT_START NAME=a_b_stl_id_3_copy_1" and k[10] == "EXCLUDE_OBJECT_END NAME=a_b_stl_id_3_copy_1"


def test_committed_conversions_are_the_scripts_output():
    ms = _make_slices()
    plate = PLATE.read_bytes()
    assert PLATE_KLIPPER.read_bytes() == ms.to_exclude_object(plate)
    assert PLATE_MARLIN.read_bytes() == ms.to_m486(plate)
