"""Test fixtures: the repo's real slicer files (tests/data/), tolerances in one place."""

from __future__ import annotations

import atexit
import gzip
import os
import pathlib
import shutil
import tempfile

# One BLAS thread per process, before anything imports numpy: the suite's per-window solves
# are small, and on a shared 2-core machine threaded BLAS ran them ~15x slower.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"  # the repo's own slicer output, made by tests/data/make_slices.py
SAMPLE_GCODE = REPO / "sample_gcode"
# The four kinds every file-level test runs on: PrusaSlicer relative E (Cartesian), PrusaSlicer on a
# delta (origin at the bed centre), Slic3r absolute E, CuraEngine absolute E (Ender 5).
SLICER_KINDS = (
    "cura_prism120x20_ender5_m82.gcode",
    "prusaslicer_cube20_marlin2_m83.gcode",
    "prusaslicer_cylinder30_delta_offcentre.gcode",
    "slic3r_cylinder30_m82.gcode",
)


def _unpack_data() -> pathlib.Path:
    """tests/data/gcode/ as plain files in a temporary folder (the large ones are stored gzipped)."""
    dst = pathlib.Path(tempfile.mkdtemp(prefix="gcode-fbs-data-"))
    atexit.register(shutil.rmtree, dst, True)
    for src in sorted((DATA / "gcode").iterdir()):
        if src.name.endswith(".gcode.gz"):
            with gzip.open(src, "rb") as f:
                (dst / src.name[:-3]).write_bytes(f.read())
        elif src.name.endswith(".gcode"):
            shutil.copyfile(src, dst / src.name)
    return dst


SLICER_GCODE = _unpack_data()  # every file of tests/data/gcode/, uncompressed: SLICER_GCODE / "NAME.gcode"


def slicer_gcode_files() -> list[pathlib.Path]:
    """The four slicer kinds (``SLICER_KINDS``), sorted by name."""
    return [SLICER_GCODE / name for name in SLICER_KINDS]


#: Tolerances in one place: what is compared -> (rtol, atol).  Tests pass the name, so a
#: comparison says why its numbers may differ, and a tolerance is changed once for all.
TOLERANCES = {
    # the same formula evaluated in another order: float64 rounding only
    "rounding": (1e-12, 1e-13),
    # one model through two algebraic routes (direct vs parameterised, a symmetry of the machine)
    "model": (1e-10, 1e-12),
}


def central_jacobian(fn, p: np.ndarray, h: float) -> np.ndarray:
    """``d fn / d p`` at each row of ``p`` (n, 3) by central differences of step ``h``: (n, 3, 3),
    ``[:, i, k]`` = d fn_i / d p_k (the independent check of a kinematics' analytic Jacobians)."""
    out = np.empty((p.shape[0], 3, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        out[:, :, k] = (fn(p + e) - fn(p - e)) / (2 * h)
    return out


def assert_close(actual, desired, kind: str, err_msg: str = "") -> None:
    """``np.testing.assert_allclose`` with the ``(rtol, atol)`` of ``TOLERANCES[kind]``."""
    rtol, atol = TOLERANCES[kind]
    np.testing.assert_allclose(actual, desired, rtol=rtol, atol=atol, err_msg=err_msg)


# Long prints kept for the tests that need one (issue 19's solid block); the per-file sweeps skip them.
LONG_GCODE = ("prusaslicer_block50x50x40_solid_hframe.gcode",)


def data_gcode_files(long: bool = False) -> list[pathlib.Path]:
    """The G-code files of tests/data (the four kinds, the solid block, the labelled plates), sorted by name;
    ``long=True`` adds ``LONG_GCODE``."""
    return sorted(p for p in SLICER_GCODE.glob("*.gcode") if long or p.name not in LONG_GCODE)


@pytest.fixture(scope="session")
def slicer_gcode() -> list[pathlib.Path]:
    files = slicer_gcode_files()
    missing = [p.name for p in files if not p.exists()]
    if missing:
        pytest.fail(f"tests/data/gcode/ lacks {missing}: run tests/data/make_slices.py")
    return files


@pytest.fixture(scope="module")
def hframe():
    """The H-frame reference profile (``hframe_ender5``, Ch. II)."""
    from gcode_fbs.profiles import load_profile  # noqa: PLC0415

    return load_profile("hframe_ender5")


@pytest.fixture(scope="module")
def high_speed():
    """The thesis's high-speed rectangle (150 mm/s, 1e4 mm/s^2, 5e7 mm/s^3; Table 2.4)."""
    from gcode_fbs.paths import thesis_rectangle  # noqa: PLC0415

    return thesis_rectangle(150.0, 1e4, 5e7)
