#!/usr/bin/env python3
"""Write the thesis's test paths as plain G-code (deterministic, standard library only).

Run ``python sample_gcode/generate.py`` to (re)write the ``*.gcode`` files
beside this script; ``--check`` only verifies that the committed files are
what this script writes (exit status 1 if not).

H-frame (``hframe_ender5``, Ch. II, Table 2.3, Fig. 2.6): the 120 x 20 mm
rectangle at x 80..200, y 140..160, counter-clockwise from the corner
(80, 140), stopping at every corner (``G4 P0``), at the baseline feed
(60 mm/s, 1e3 mm/s^2) and the high-speed feed (150 mm/s, 1e4 mm/s^2), both
with jerk 5e7 mm/s^3, at z = 10 mm without extrusion; and a printable version
(20 layers of the rectangle's outline at 150 mm/s, extruding).

Delta (``delta_mp_pro``, Sec. 4.3.1, Fig. 4.3): the 140 mm square centred at
the origin and a butterfly spanning x [-82, 82], y [-77, 23] mm, both at
150 mm/s and 20 m/s^2 and z = 30 mm (the thesis's model height), without
extrusion; each again with its origin moved 80 mm from the bed centre along
each carriage's line of action, to (-80, 0), (40, -69) and (40, 69) mm.  A
140 mm square or a 164 mm butterfly does not fit inside the 130 mm printable
radius there, so the moved copies are scaled about their new centre (by the
factor in their header) to stay within 125 mm of the bed centre.  Printable
versions of both at the origin lay down 10 layers.

The butterfly is Fay's curve over one period, r(t) = exp(cos t) - 2 cos 4t,
(x, y) = (r sin t, -r cos t) (mirrored so that the large wings point to -y,
as in Fig. 4.3), mapped affinely onto the published ranges and emitted as
:data:`BUTTERFLY_SEGMENTS` short G1 segments.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys

HERE = pathlib.Path(__file__).resolve().parent

# Extrusion for the printable versions: 0.45 mm wide, 0.2 mm layers, 1.75 mm filament.
LINE_WIDTH_MM = 0.45
LAYER_MM = 0.2
FILAMENT_MM = 1.75
E_PER_MM = LINE_WIDTH_MM * LAYER_MM / (math.pi * (FILAMENT_MM / 2) ** 2)

BUTTERFLY_SEGMENTS = 4800  # the thesis curve is smooth: at 1200 chords every vertex is a corner (see bench_delta_table41)
BUTTERFLY_X_MM = (-82.0, 82.0)
BUTTERFLY_Y_MM = (-77.0, 23.0)
DELTA_CENTRES_MM = {"A": (-80.0, 0.0), "B": (40.0, -69.0), "C": (40.0, 69.0)}
DELTA_REACH_MM = 125.0  # printable radius 130 mm (REFERENCE.md 1.2) less a margin
DELTA_Z_MM = 30.0


def fmt(v: float) -> str:
    """Coordinates with 3 decimals, no trailing zeros, no '-0'."""
    s = f"{v:.3f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


# ----------------------------------------------------------------------------- paths


def rectangle_mm() -> list[tuple[float, float]]:
    """CCW from the corner (80, 140), closed (Fig. 2.6)."""
    return [(80.0, 140.0), (200.0, 140.0), (200.0, 160.0), (80.0, 160.0), (80.0, 140.0)]


def square_mm(side_mm: float = 140.0) -> list[tuple[float, float]]:
    """CCW from the corner (-side/2, -side/2), closed."""
    h = side_mm / 2
    return [(-h, -h), (h, -h), (h, h), (-h, h), (-h, -h)]


def butterfly_mm(n: int = BUTTERFLY_SEGMENTS) -> list[tuple[float, float]]:
    """Fay's butterfly (one period), mirrored in y, spanning BUTTERFLY_X_MM x BUTTERFLY_Y_MM; closed."""
    raw = []
    for k in range(n):
        t = 2 * math.pi * k / n
        r = math.exp(math.cos(t)) - 2 * math.cos(4 * t)
        raw.append((r * math.sin(t), -r * math.cos(t)))
    # The extremes of the curve, found on a much finer grid for an exact span.
    fine = []
    for k in range(200 * n):
        t = 2 * math.pi * k / (200 * n)
        r = math.exp(math.cos(t)) - 2 * math.cos(4 * t)
        fine.append((r * math.sin(t), -r * math.cos(t)))
    x0, x1 = min(p[0] for p in fine), max(p[0] for p in fine)
    y0, y1 = min(p[1] for p in fine), max(p[1] for p in fine)
    (a0, a1), (b0, b1) = BUTTERFLY_X_MM, BUTTERFLY_Y_MM
    pts = [(a0 + (x - x0) * (a1 - a0) / (x1 - x0), b0 + (y - y0) * (b1 - b0) / (y1 - y0)) for x, y in raw]
    return pts + [pts[0]]


def moved(points: list[tuple[float, float]], centre: tuple[float, float]) -> tuple[list[tuple[float, float]], float]:
    """Points with their origin moved to ``centre``, scaled about it to stay within DELTA_REACH_MM.

    Returns the points and the scale factor (1.0 when the path already fits),
    rounded down to a hundredth.
    """
    def worst(s: float) -> float:
        return max(math.hypot(centre[0] + s * x, centre[1] + s * y) for x, y in points)

    scale = 1.0
    if worst(1.0) > DELTA_REACH_MM:
        lo, hi = 0.0, 1.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if worst(mid) <= DELTA_REACH_MM else (lo, mid)
        scale = math.floor(lo * 100) / 100
    return [(centre[0] + scale * x, centre[1] + scale * y) for x, y in points], scale


# ----------------------------------------------------------------------------- G-code


def header(title: str, lines: list[str]) -> list[str]:
    out = [f"; {title}", "; generated by gcode-fbs sample_gcode/generate.py (deterministic; do not edit by hand)"]
    out += [f"; {s}" for s in lines]
    return out


def motion_file(
    title: str,
    notes: list[str],
    path: list[tuple[float, float]],
    z_mm: float,
    feed_mm_s: float,
    accel_mm_s2: float,
    stop_at_corners: bool,
) -> str:
    """A path traced once at ``z_mm`` without extrusion."""
    f = fmt(feed_mm_s * 60)
    g = header(title, notes) + [
        "G21 ; millimetres",
        "G90 ; absolute coordinates",
        "M83 ; relative extrusion",
        "G28 ; home",
        f"M204 S{fmt(accel_mm_s2)} ; acceleration, mm/s^2",
        f"G1 Z{fmt(z_mm)} F1200",
        f"G0 X{fmt(path[0][0])} Y{fmt(path[0][1])} F6000 ; to the start",
        "G4 P0 ; start from rest",
    ]
    g.append(f"G1 X{fmt(path[1][0])} Y{fmt(path[1][1])} F{f}")
    if stop_at_corners:
        g.append("G4 P0 ; stop at the corner")
    for x, y in path[2:]:
        g.append(f"G1 X{fmt(x)} Y{fmt(y)}")
        if stop_at_corners:
            g.append("G4 P0 ; stop at the corner")
    g += ["M400", "; end"]
    return "\n".join(g) + "\n"


def print_file(
    title: str,
    notes: list[str],
    path: list[tuple[float, float]],
    layers: int,
    feed_mm_s: float,
    accel_mm_s2: float,
    stop_at_corners: bool,
    park: tuple[float, float],
) -> str:
    """``layers`` layers of the closed ``path`` as a single extruded wall."""
    f = fmt(feed_mm_s * 60)
    g = header(
        title,
        notes
        + [
            f"extrusion: {LINE_WIDTH_MM} mm wide, {LAYER_MM} mm layers, {FILAMENT_MM} mm filament"
            f" ({E_PER_MM:.5f} mm of filament per mm of path); PLA temperatures",
        ],
    ) + [
        "M140 S60 ; bed temperature (optional)",
        "M104 S205 ; nozzle temperature (optional)",
        "G21 ; millimetres",
        "G90 ; absolute coordinates",
        "M83 ; relative extrusion",
        "G28 ; home",
        "M190 S60 ; wait for the bed",
        "M109 S205 ; wait for the nozzle",
        f"M204 S{fmt(accel_mm_s2)} ; acceleration, mm/s^2",
        "G92 E0",
        f"G1 Z{fmt(LAYER_MM)} F1200",
        f"G0 X{fmt(path[0][0])} Y{fmt(path[0][1])} F6000",
        "G1 E2 F1800 ; prime",
    ]
    for layer in range(layers):
        z = LAYER_MM * (layer + 1)
        g.append(f";LAYER:{layer}")
        if layer:
            g.append(f"G1 Z{fmt(z)} F1200")
        first = True
        for (xa, ya), (xb, yb) in zip(path, path[1:]):
            e = math.hypot(xb - xa, yb - ya) * E_PER_MM
            g.append(f"G1 X{fmt(xb)} Y{fmt(yb)} E{e:.5f}" + (f" F{f}" if first else ""))
            first = False
            if stop_at_corners:
                g.append("G4 P0 ; stop at the corner")
    g += [
        "G1 E-1 F1800 ; retract",
        f"G1 Z{fmt(LAYER_MM * layers + 10)} F1200",
        f"G0 X{fmt(park[0])} Y{fmt(park[1])} F6000",
        "M104 S0",
        "M140 S0",
        "M84",
        "; end",
    ]
    return "\n".join(g) + "\n"


def files() -> dict[str, str]:
    """File name -> contents of every sample."""
    out: dict[str, str] = {}
    jerk = "jerk 5e7 mm/s^3 (Table 2.3)"
    for name, v, a in (("baseline", 60.0, 1000.0), ("highspeed", 150.0, 10000.0)):
        out[f"hframe_rectangle_{name}.gcode"] = motion_file(
            f"H-frame 120 x 20 mm rectangle, {name} ({fmt(v)} mm/s)",
            [
                "machine: hframe_ender5 (H-frame, Ch. II); x 80..200, y 140..160, CCW from (80, 140) (Fig. 2.6)",
                f"trajectory: {fmt(v)} mm/s, {fmt(a)} mm/s^2, {jerk}; stops at every corner",
                "no extrusion (a motion test at z = 10 mm)",
            ],
            rectangle_mm(),
            10.0,
            v,
            a,
            stop_at_corners=True,
        )
    out["hframe_rectangle_print.gcode"] = print_file(
        "H-frame 120 x 20 mm rectangle, printable (150 mm/s)",
        [
            "machine: hframe_ender5 (H-frame, Ch. II); x 80..200, y 140..160, CCW from (80, 140)",
            f"trajectory: 150 mm/s, 10000 mm/s^2, {jerk}; stops at every corner; 20 layers",
        ],
        rectangle_mm(),
        20,
        150.0,
        10000.0,
        stop_at_corners=True,
        park=(10.0, 250.0),
    )
    shapes = {
        "square": (square_mm(), "140 mm square centred at the origin, CCW from (-70, -70) (Fig. 4.3a)"),
        "butterfly": (
            butterfly_mm(),
            f"butterfly x [-82, 82], y [-77, 23] mm (Fig. 4.3b), Fay's curve in {BUTTERFLY_SEGMENTS} G1 segments",
        ),
    }
    delta_traj = "trajectory: 150 mm/s, 20000 mm/s^2 (Sec. 4.3.1)"
    for shape, (pts, what) in shapes.items():
        out[f"delta_{shape}.gcode"] = motion_file(
            f"delta {shape} at the origin",
            [
                "machine: delta_mp_pro (Ch. III/IV); origin at the bed centre",
                what,
                delta_traj,
                f"no extrusion (a motion test at z = {fmt(DELTA_Z_MM)} mm, the thesis's model height)",
            ],
            pts,
            DELTA_Z_MM,
            150.0,
            20000.0,
            stop_at_corners=False,
        )
        for carriage, centre in DELTA_CENTRES_MM.items():
            mpts, scale = moved(pts, centre)
            out[f"delta_{shape}_{carriage}.gcode"] = motion_file(
                f"delta {shape} moved to ({fmt(centre[0])}, {fmt(centre[1])}) mm (carriage {carriage})",
                [
                    "machine: delta_mp_pro (Ch. III/IV); origin at the bed centre",
                    what,
                    f"origin moved 80 mm along carriage {carriage}'s line of action to ({fmt(centre[0])},"
                    f" {fmt(centre[1])}) mm (Sec. 3.5, 4.3.2)",
                    f"scaled by {scale:.2f} about that centre to stay within {fmt(DELTA_REACH_MM)} mm of the bed"
                    " centre (printable radius 130 mm)",
                    delta_traj,
                    f"no extrusion (a motion test at z = {fmt(DELTA_Z_MM)} mm)",
                ],
                mpts,
                DELTA_Z_MM,
                150.0,
                20000.0,
                stop_at_corners=False,
            )
        out[f"delta_{shape}_print.gcode"] = print_file(
            f"delta {shape} at the origin, printable",
            ["machine: delta_mp_pro (Ch. III/IV); origin at the bed centre", what, delta_traj + "; 10 layers"],
            pts,
            10,
            150.0,
            20000.0,
            stop_at_corners=False,
            park=(0.0, 0.0),
        )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="verify the committed files instead of writing them")
    ap.add_argument("--out", type=pathlib.Path, default=HERE, help="folder to write to (default: beside this script)")
    args = ap.parse_args(argv)
    stale = []
    for name, text in files().items():
        target = args.out / name
        data = text.encode("ascii")
        if args.check:
            if not target.exists() or target.read_bytes() != data:
                stale.append(name)
            continue
        tmp = target.with_suffix(".gcode.tmp")
        tmp.write_bytes(data)
        tmp.replace(target)
    if stale:
        print("out of date: " + ", ".join(stale), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
