#!/usr/bin/env python3
"""Write the test models (binary STL) and slice them into the test G-code of tests/data/gcode/.

Run from anywhere:  python tests/data/make_slices.py [--only NAME ...] [--cura-resources DIR]

Needs Debian's slicers: ``prusa-slicer`` (2.5.0), ``slic3r`` (1.3.0), ``cura-engine``
(CuraEngine 4.13.0) and Cura's machine definitions, which Debian ships in the ``cura``
package (``/usr/share/cura/resources``; to get them without installing the GUI:
``apt-get download cura && dpkg -x cura_*.deb x`` and pass ``--cura-resources x/usr/share/cura/resources``).
The exact command lines are in README.md beside this script (printed by ``--dry-run`` too).

Files over ``GZIP_OVER_BYTES`` are stored gzip-compressed (``.gcode.gz``, mtime 0 so a
re-run gives the same bytes when the slicer does).  PrusaSlicer 2.5 labels objects only
with comments; the Klipper ``EXCLUDE_OBJECT_*`` and Marlin ``M486`` versions of the
labelled plate are converted from them by :func:`to_exclude_object` / :func:`to_m486`.
This is a maintenance script: the tests only read its output.
"""

from __future__ import annotations

import argparse
import gzip
import math
import os
import pathlib
import re
import shutil
import struct
import subprocess
import sys
import tempfile

HERE = pathlib.Path(__file__).resolve().parent
MODELS = HERE / "models"
GCODE = HERE / "gcode"
GZIP_OVER_BYTES = 256 * 1024
CYLINDER_SEGMENTS = 96

# --------------------------------------------------------------------------- models


def box(x0, y0, z0, x1, y1, z1):
    """12 triangles of an axis-aligned box, counter-clockwise seen from outside."""
    def c(i, j, k):
        return ((x0, x1)[i], (y0, y1)[j], (z0, z1)[k])

    quads = [
        [c(0, 0, 0), c(0, 1, 0), c(1, 1, 0), c(1, 0, 0)],  # bottom (normal -z)
        [c(0, 0, 1), c(1, 0, 1), c(1, 1, 1), c(0, 1, 1)],  # top
        [c(0, 0, 0), c(1, 0, 0), c(1, 0, 1), c(0, 0, 1)],  # y = y0
        [c(0, 1, 0), c(0, 1, 1), c(1, 1, 1), c(1, 1, 0)],  # y = y1
        [c(0, 0, 0), c(0, 0, 1), c(0, 1, 1), c(0, 1, 0)],  # x = x0
        [c(1, 0, 0), c(1, 1, 0), c(1, 1, 1), c(1, 0, 1)],  # x = x1
    ]
    return [tri for q in quads for tri in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))]


def cylinder(cx, cy, r, h, n=CYLINDER_SEGMENTS):
    """A closed n-gon prism (vertices on the circle), axis z, from z = 0 to h."""
    ring = [(cx + r * math.cos(2 * math.pi * i / n), cy + r * math.sin(2 * math.pi * i / n)) for i in range(n)]
    tris = []
    for i in range(n):
        (ax, ay), (bx, by) = ring[i], ring[(i + 1) % n]
        tris.append(((cx, cy, 0.0), (bx, by, 0.0), (ax, ay, 0.0)))  # bottom, seen from below
        tris.append(((cx, cy, h), (ax, ay, h), (bx, by, h)))
        tris.append(((ax, ay, 0.0), (bx, by, 0.0), (bx, by, h)))
        tris.append(((ax, ay, 0.0), (bx, by, h), (ax, ay, h)))
    return tris


def write_stl(path: pathlib.Path, tris) -> None:
    """Binary STL (normals from the right-hand rule)."""
    out = bytearray(b"gcode-fbs tests/data/make_slices.py".ljust(80, b" "))
    out += struct.pack("<I", len(tris))
    for a, b, c in tris:
        u = [b[i] - a[i] for i in range(3)]
        v = [c[i] - a[i] for i in range(3)]
        n = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]
        ln = math.sqrt(sum(x * x for x in n)) or 1.0
        out += struct.pack("<12fH", *(x / ln for x in n), *a, *b, *c, 0)
    path.write_bytes(bytes(out))


def make_models() -> None:
    MODELS.mkdir(exist_ok=True)
    write_stl(MODELS / "cube_20.stl", box(0, 0, 0, 20, 20, 20))
    write_stl(MODELS / "cylinder_d30_h12.stl", cylinder(0, 0, 15, 12))
    # The delta's: off centre at (40, -40) in bed coordinates (origin at the bed centre), --dont-arrange.
    write_stl(MODELS / "cylinder_d30_h12_at_40_m40.stl", cylinder(40, -40, 15, 12))
    write_stl(MODELS / "prism_120x20x10.stl", box(-60, -10, 0, 60, 10, 10))
    write_stl(MODELS / "block_50x50x40.stl", box(0, 0, 0, 50, 50, 40))
    write_stl(MODELS / "block_50x50x4.stl", box(0, 0, 0, 50, 50, 4))
    # The plate: placed in bed coordinates of the Ender 5 (280 x 295), sliced with --dont-arrange.
    write_stl(MODELS / "plate_cube.stl", box(95, 137.5, 0, 115, 157.5, 10))
    write_stl(MODELS / "plate_cylinder.stl", cylinder(170, 147.5, 15, 10))


# --------------------------------------------------------------------------- slicer settings

# PrusaSlicer 2.5.0: everything not given is the slicer's built-in default (its "- default -"
# printer/print/filament); the full configuration is in each file's prusaslicer_config block.
PRUSA_CUBE = [
    "--gcode-flavor", "marlin2", "--use-relative-e-distances", "--layer-height", "0.2",
    "--perimeters", "2", "--fill-density", "15%", "--infill-speed", "150",
    "--perimeter-speed", "120", "--external-perimeter-speed", "100",
    "--default-acceleration", "5000", "--perimeter-acceleration", "5000", "--infill-acceleration", "8000",
    "--machine-limits-usage", "emit_to_gcode", "--layer-gcode", "G92 E0",
]
# The delta: a round bed of radius 130 mm (the delta_mp_pro profile's printable radius) as a 72-gon.
PRUSA_DELTA = [
    "--gcode-flavor", "marlin2", "--layer-height", "0.2",
    "--perimeter-speed", "150", "--external-perimeter-speed", "120", "--default-acceleration", "20000",
    "--bed-shape", ",".join(f"{130 * math.cos(2 * math.pi * i / 72):.3f}x{130 * math.sin(2 * math.pi * i / 72):.3f}"
                            for i in range(72)),
]
HFRAME_BED = ["--bed-shape", "0x0,280x0,280x295,0x295", "--max-print-height", "300"]
PRUSA_BLOCK = [
    "--gcode-flavor", "marlin2", "--use-relative-e-distances", "--layer-height", "0.2",
    "--fill-density", "100%", "--fill-pattern", "rectilinear", "--infill-speed", "100",
    "--machine-limits-usage", "emit_to_gcode", "--layer-gcode", "G92 E0", *HFRAME_BED,
]
# The labelled plate: Marlin 2, relative E, "label objects" on, M600 (PrusaSlicer's colour change
# G-code) at the first layer printed at z >= COLOR_CHANGE_Z_MM, put there by a layer-change macro.
COLOR_CHANGE_Z_MM = 5.0
PRUSA_PLATE = [
    "--gcode-flavor", "marlin2", "--use-relative-e-distances", "--layer-height", "0.2",
    "--fill-density", "15%", "--gcode-label-objects", "--machine-limits-usage", "emit_to_gcode",
    "--layer-gcode", "G92 E0\n{if layer_z >= %g and layer_z < %g};COLOR_CHANGE,T0\nM600\n{endif}"
    % (COLOR_CHANGE_Z_MM, COLOR_CHANGE_Z_MM + 0.2 - 1e-6),
    *HFRAME_BED,
]
SLIC3R_CYLINDER = ["--layer-height", "0.25"]
CURA_PRISM = ["-s", "layer_height=0.1", "-s", "acceleration_enabled=true"]

# name -> (slicer, models (relative to tests/data), options, extra)
SLICES = {
    "prusaslicer_cube20_marlin2_m83": ("prusa", ["models/cube_20.stl"], PRUSA_CUBE + ["--center", "140,150"]),
    "prusaslicer_cylinder30_delta_offcentre": ("prusa", ["models/cylinder_d30_h12_at_40_m40.stl"],
                                               PRUSA_DELTA + ["--dont-arrange"]),
    "prusaslicer_block50x50x40_solid_hframe": ("prusa", ["models/block_50x50x40.stl"],
                                               PRUSA_BLOCK + ["--center", "140,147.5"]),
    "prusaslicer_block50x50x4_solid_hframe": ("prusa", ["models/block_50x50x4.stl"],
                                              PRUSA_BLOCK + ["--center", "140,147.5"]),
    "prusaslicer_plate2_hframe_labels_m600": ("prusa", ["models/plate_cube.stl", "models/plate_cylinder.stl"],
                                              PRUSA_PLATE + ["--merge", "--dont-arrange"]),
    "slic3r_cylinder30_m82": ("slic3r", ["models/cylinder_d30_h12.stl"], SLIC3R_CYLINDER + ["--print-center", "140,150"]),
    "cura_prism120x20_ender5_m82": ("cura", ["models/prism_120x20x10.stl"], CURA_PRISM),
}
CURA_MACHINE = "creality_ender5.def.json"


def command(name: str, out: pathlib.Path, cura_resources: pathlib.Path) -> list[str]:
    slicer, models, opts = SLICES[name]
    if slicer == "prusa":
        return ["prusa-slicer", "--export-gcode", *opts, "--output", str(out), *models]
    if slicer == "slic3r":
        return ["slic3r", "--no-gui", *opts, "--output", str(out), *models]
    return ["CuraEngine", "slice", "-j", str(cura_resources / "definitions" / CURA_MACHINE), *opts,
            "-l", *models, "-o", str(out)]


# --------------------------------------------------------------------------- label conversion

START_RE = re.compile(rb"^; printing object (.*) id:(\d+) copy (\d+)\s*$")
STOP_RE = re.compile(rb"^; stop printing object (.*) id:(\d+) copy (\d+)\s*$")
WORD_RE = re.compile(rb"([XYE])(-?\d*\.?\d+)")


def object_name(name: bytes, oid: bytes, copy: bytes) -> str:
    """Klipper object name: PrusaSlicer's ``NAME_id_N_copy_M``, characters outside [A-Za-z0-9_] as ``_``."""
    return re.sub(r"[^A-Za-z0-9_]", "_", f"{name.decode()}_id_{oid.decode()}_copy_{copy.decode()}")


def _hull(points):
    """Convex hull, counter-clockwise (Andrew's monotone chain)."""
    pts = sorted(set(points))
    if len(pts) < 3:
        return pts

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


def labelled_objects(lines: list[bytes]):
    """Objects sorted by (id, copy): [(key, name, [xy of extruding moves inside its blocks])]."""
    objs: dict[tuple, tuple[str, list]] = {}
    cur = None
    x = y = 0.0
    for ln in lines:
        m = START_RE.match(ln)
        if m:
            cur = m.groups()
            objs.setdefault(cur, (object_name(*cur), []))
            continue
        if STOP_RE.match(ln):
            cur = None
            continue
        code = ln.split(b";", 1)[0]
        if code.startswith((b"G1 ", b"G0 ")):
            w = dict(WORD_RE.findall(code))
            x = float(w.get(b"X", x))
            y = float(w.get(b"Y", y))
            if cur is not None and b"E" in w and float(w[b"E"]) > 0 and (b"X" in w or b"Y" in w):
                objs[cur][1].append((round(x, 3), round(y, 3)))
    return [(k, *objs[k]) for k in sorted(objs, key=lambda k: (int(k[1]), int(k[2])))]


def _first_command_index(lines: list[bytes]) -> int:
    """Index of the first line that is not a comment or blank (where definitions go)."""
    return next(i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith(b";"))


def to_exclude_object(data: bytes) -> bytes:
    """Klipper labels by rule.

    Before the first command line: one ``EXCLUDE_OBJECT_DEFINE NAME=n CENTER=cx,cy POLYGON=[[x,y],...]``
    per object (the polygon: the convex hull of the object's extruding-move end points, the centre:
    the mean of the hull's vertices, 3 decimals); after each ``; printing object NAME id:N copy M``
    line ``EXCLUDE_OBJECT_START NAME=n``; after each ``; stop printing object ...`` line
    ``EXCLUDE_OBJECT_END NAME=n`` (n as :func:`object_name`).  Every original line is kept.
    """
    lines = data.splitlines(keepends=True)
    defs = []
    for _key, name, pts in labelled_objects(lines):
        hull = _hull(pts)
        cx = sum(p[0] for p in hull) / len(hull)
        cy = sum(p[1] for p in hull) / len(hull)
        poly = ",".join(f"[{px:.3f},{py:.3f}]" for px, py in hull)
        defs.append(f"EXCLUDE_OBJECT_DEFINE NAME={name} CENTER={cx:.3f},{cy:.3f} POLYGON=[{poly}]\n".encode())
    first = _first_command_index(lines)
    out = lines[:first] + defs
    for ln in lines[first:]:
        out.append(ln)
        m = START_RE.match(ln) or STOP_RE.match(ln)
        if m:
            verb = b"START" if START_RE.match(ln) else b"END"
            out.append(b"EXCLUDE_OBJECT_%s NAME=%s\n" % (verb, object_name(*m.groups()).encode()))
    return b"".join(out)


def to_m486(data: bytes) -> bytes:
    """Marlin labels by rule.

    Before the first command line ``M486 T<number of objects>``; after each
    ``; printing object ... id:N copy M`` line ``M486 S<k>`` (k: the object's 0-based index in
    (id, copy) order, so k = N with one copy each); after each ``; stop printing object ...`` line ``M486 S-1``.
    Every original line is kept.
    """
    lines = data.splitlines(keepends=True)
    index = {key: k for k, (key, _n, _p) in enumerate(labelled_objects(lines))}
    first = _first_command_index(lines)
    out = lines[:first] + [b"M486 T%d\n" % len(index)]
    for ln in lines[first:]:
        out.append(ln)
        m = START_RE.match(ln)
        if m:
            out.append(b"M486 S%d\n" % index[m.groups()])
        elif STOP_RE.match(ln):
            out.append(b"M486 S-1\n")
    return b"".join(out)


# --------------------------------------------------------------------------- driver


def store(name: str, data: bytes) -> pathlib.Path:
    """Write tests/data/gcode/NAME.gcode, gzip-compressed (mtime 0) when large; remove the other form."""
    GCODE.mkdir(exist_ok=True)
    plain, packed = GCODE / f"{name}.gcode", GCODE / f"{name}.gcode.gz"
    if len(data) > GZIP_OVER_BYTES:
        with open(packed, "wb") as f, gzip.GzipFile(fileobj=f, mode="wb", mtime=0, filename="", compresslevel=9) as z:
            z.write(data)
        plain.unlink(missing_ok=True)
        return packed
    plain.write_bytes(data)
    packed.unlink(missing_ok=True)
    return plain


def versions() -> dict[str, str]:
    found = {}
    for exe, args in (("prusa-slicer", ["--help"]), ("slic3r", ["--version"]), ("CuraEngine", ["help"])):
        if shutil.which(exe) is None:
            found[exe] = "not installed"
            continue
        p = subprocess.run([exe, *args], capture_output=True, text=True, timeout=120)
        text = p.stdout + p.stderr
        m = re.search(r"PrusaSlicer-[\w.+-]+|Cura_SteamEngine version [\d.]+|^\d+\.\d+\.\d+", text, re.M)
        found[exe] = m.group(0) if m else "unknown"
    return found


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="*", default=None, help="slice only these names (default: all)")
    ap.add_argument("--cura-resources", type=pathlib.Path, default=pathlib.Path("/usr/share/cura/resources"))
    ap.add_argument("--dry-run", action="store_true", help="print the command lines only")
    args = ap.parse_args(argv)
    os.chdir(HERE)  # the models are named relative to tests/data (Cura writes the name into ;MESH:)
    names = list(SLICES) if args.only is None else args.only
    if args.dry_run:
        for name in names:
            print(name + ":", subprocess.list2cmdline(command(name, pathlib.Path(f"{name}.gcode"), args.cura_resources)))
        return 0
    print(versions())
    make_models()
    env = dict(os.environ)
    env["CURA_ENGINE_SEARCH_PATH"] = os.pathsep.join(
        str(args.cura_resources / d) for d in ("definitions", "extruders"))
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            out = pathlib.Path(tmp) / f"{name}.gcode"
            cmd = command(name, out, args.cura_resources)
            proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1200)
            if proc.returncode != 0 or not out.exists():
                print(f"{name}: failed ({proc.returncode})\n{(proc.stdout + proc.stderr)[-3000:]}", file=sys.stderr)
                return 1
            data = out.read_bytes()
            print(f"{name}: {len(data)} bytes -> {store(name, data).relative_to(HERE)}")
            if name == "prusaslicer_plate2_hframe_labels_m600":
                for suffix, conv in (("exclude_object", to_exclude_object), ("m486", to_m486)):
                    conv_name = f"{name}_{suffix}"
                    conv_data = conv(data)
                    print(f"{conv_name}: {len(conv_data)} bytes -> {store(conv_name, conv_data).relative_to(HERE)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
