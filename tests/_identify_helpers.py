"""Helpers shared by the identify tests (tests/test_identify*.py): the CLI runner, synthetic
Klipper recordings written as the accelerometer would, the shipped profiles' text."""

from __future__ import annotations

import pathlib
import re

import numpy as np

from gcode_fbs.cli import main
from gcode_fbs.identify.synthetic import GRAVITY_MM_S2, klipper_csv_text, quantise

REPO = pathlib.Path(__file__).resolve().parents[1]
#: the accelerometer's noise at rest and its resolution (an ADXL345 at +-16 g: 3.9 mg per LSB)
NOISE_MM_S2 = 200.0
LSB_MM_S2 = 0.0039 * GRAVITY_MM_S2
#: x and y offsets of the sensor at rest (mm/s^2)
BIAS_XY_MM_S2 = (35.0, -20.0)


def run_cli(args, capsys):
    """``gcode-fbs ARGS``: (exit code, stdout, stderr)."""
    try:
        main(args)
        code = 0
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def cli_error(args, capsys):
    """stderr of a run that must fail as the CLI fails: exit 1, one error line, no traceback."""
    code, out, err = run_cli(args, capsys)
    assert code == 1 and "Traceback" not in err and err.startswith("gcode-fbs: error: "), err
    return err


def resting_sensor(rng, n, *, interleaved=False):
    """(n, 3) readings of a sensor at rest: bias, noise, gravity on z.  ``interleaved`` draws the
    x/y noise as one (n, 2) array (the draw order some tests' seeds were chosen with)."""
    if interleaved:
        xy = rng.normal(0, NOISE_MM_S2, (n, 2)) + BIAS_XY_MM_S2
        return np.column_stack((xy, GRAVITY_MM_S2 + rng.normal(0, NOISE_MM_S2, n)))
    return np.column_stack((rng.normal(0, NOISE_MM_S2, n) + BIAS_XY_MM_S2[0],
                            rng.normal(0, NOISE_MM_S2, n) + BIAS_XY_MM_S2[1],
                            GRAVITY_MM_S2 + rng.normal(0, NOISE_MM_S2, n)))


def write_recording(path, acc_mm_s2, fs_hz, *, truncate_to=None, clip_mm_s2=None):
    """Write (n, 3) accelerations as Klipper's ``raw_data_*.csv``: quantised to the sensor's LSB,
    optionally saturated (a saturating sensor holds its extreme reading) and cut short."""
    acc = quantise(np.asarray(acc_mm_s2, float), LSB_MM_S2)
    if clip_mm_s2 is not None:
        acc = np.clip(acc, -clip_mm_s2, clip_mm_s2)
    if truncate_to is not None:
        acc = acc[:truncate_to]
    path.write_text(klipper_csv_text(acc, fs_hz, start_s=4711.123456))
    return path


def profile_text(name, *, without=()):
    """The shipped profile ``name``'s TOML text, with the top-level tables in ``without`` removed."""
    text = (REPO / "profiles" / f"{name}.toml").read_text()
    for table in without:
        text = re.sub(rf"(?ms)^\[{re.escape(table)}\]\n.*?(?=^\[|\Z)", "", text)
    return text


def load_text(text, tmp_path, name="p.toml"):
    """Load profile TOML ``text`` written to ``tmp_path / name``: (profile, path)."""
    from gcode_fbs.profiles import load_profile

    path = tmp_path / name
    path.write_text(text)
    return load_profile(path), path
