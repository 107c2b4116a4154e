"""The G-code the benchmarks run on by default: the repository's own files.

``tests/data/gcode/`` holds real slicer output (the larger files gzipped) and
``sample_gcode/`` the thesis's test paths.  :func:`gcode_file` returns a plain
file for a name in either folder, unpacking a ``.gz`` into a temporary folder
removed at exit.  Every benchmark also takes a path option for other files.
"""

from __future__ import annotations

import atexit
import gzip
import pathlib
import shutil
import tempfile

REPO = pathlib.Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data" / "gcode"
SAMPLES = REPO / "sample_gcode"
#: The four slicer kinds of tests/data (PrusaSlicer relative E, PrusaSlicer on a delta, Slic3r, Cura).
SLICES = (
    "cura_prism120x20_ender5_m82.gcode",
    "prusaslicer_cube20_marlin2_m83.gcode",
    "prusaslicer_cylinder30_delta_offcentre.gcode",
    "slic3r_cylinder30_m82.gcode",
)
#: The Cartesian slice most benchmarks tile or copy (PrusaSlicer, Marlin 2, relative E).
CUBE = "prusaslicer_cube20_marlin2_m83.gcode"

_unpacked: pathlib.Path | None = None


def gcode_file(name: str) -> pathlib.Path:
    """``tests/data/gcode/<name>`` (unpacked if stored as ``<name>.gz``) or ``sample_gcode/<name>``."""
    global _unpacked
    for folder in (DATA, SAMPLES):
        if (folder / name).is_file():
            return folder / name
    packed = DATA / (name + ".gz")
    if not packed.is_file():
        raise FileNotFoundError(f"{name} is in neither {DATA} nor {SAMPLES}")
    if _unpacked is None:
        _unpacked = pathlib.Path(tempfile.mkdtemp(prefix="gcode-fbs-bench-"))
        atexit.register(shutil.rmtree, _unpacked, True)
    dst = _unpacked / name
    if not dst.is_file():
        with gzip.open(packed, "rb") as f:
            dst.write_bytes(f.read())
    return dst


def slices() -> list[pathlib.Path]:
    """The four slicer kinds as plain files."""
    return [gcode_file(n) for n in SLICES]
