"""Shared test fixtures: where the real slicer files are, tolerances in one place."""

from __future__ import annotations

import os
import pathlib

# One BLAS thread per process, before anything imports numpy: the suite's per-window solves
# are small, and on a shared 2-core machine threaded BLAS ran them ~15x slower.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
SHARED_GCODE = REPO.parent / "shared" / "gcode"
SAMPLE_GCODE = REPO / "sample_gcode"


def shared_gcode_files() -> list[pathlib.Path]:
    """The real slicer files beside the checkout (``../shared/gcode``), sorted by name."""
    return sorted(SHARED_GCODE.glob("*.gcode"))


@pytest.fixture(scope="session")
def shared_gcode() -> list[pathlib.Path]:
    files = shared_gcode_files()
    if not files:
        pytest.fail(f"no G-code in {SHARED_GCODE}: ../shared/ must sit beside the checkout")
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
