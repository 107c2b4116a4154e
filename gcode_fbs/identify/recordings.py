"""Reading accelerometer recordings (the only module of :mod:`gcode_fbs.identify` that opens files).

Two formats:

* Klipper's ``raw_data_*.csv`` written by ``TEST_RESONANCES ... OUTPUT=raw_data``
  (or ``ACCELEROMETER_MEASURE``): optional ``##`` statistics line, then the header
  ``#time,accel_x,accel_y,accel_z`` and one row per sample; time in s (printer
  clock, not starting at 0), accelerations in mm/s^2 in the sensor's frame after
  Klipper's ``axes_map``, gravity included.
* a plain CSV with a header row naming ``time_s``, ``commanded_accel_mm_s2`` and
  ``measured_accel_mm_s2`` (extra columns are ignored), both on the same clock.

Both are checked for what identification needs: the right columns, numbers on
every row, increasing time stamps, enough samples, no long gaps, no clipping.
Samples are put on a uniform time grid (linear interpolation across jitter and
short gaps).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

import numpy as np

from ..errors import GcodeFbsError

KLIPPER_COLUMNS = ("time", "accel_x", "accel_y", "accel_z")
CSV_COLUMNS = ("time_s", "commanded_accel_mm_s2", "measured_accel_mm_s2")
MIN_SAMPLES = 256
#: gaps longer than this many nominal sample periods are errors, shorter ones interpolated
MAX_GAP_SAMPLES = 20
#: identical samples at the extreme value: a plateau this long, or two of length >= 2,
#: (and at least twice as many in total) means the sensor clipped
CLIP_RUN = 3


class RecordingError(GcodeFbsError, ValueError):
    """A recording cannot be used for identification (message says what is missing)."""


@dataclass(frozen=True, slots=True)
class KlipperRecording:
    """A Klipper raw accelerometer recording on a uniform time grid.

    Attributes
    ----------
    path : str or None
    fs_hz : float
        Sample rate (from the median time step).
    start_s : float
        Time stamp of the first sample (printer clock).
    accel_mm_s2 : ndarray (n, 3)
        Sensor x, y, z accelerations.
    """

    path: str | None
    fs_hz: float
    start_s: float
    accel_mm_s2: np.ndarray

    @property
    def n(self) -> int:
        return int(self.accel_mm_s2.shape[0])

    def column(self, axis: str) -> np.ndarray:
        """One sensor axis, ``'x'``, ``'y'``, ``'z'``, optionally negated (``'-x'``)."""
        sign = -1.0 if axis.startswith("-") else 1.0
        name = axis.lstrip("+-")
        if name not in ("x", "y", "z"):
            raise RecordingError(f"unknown sensor axis {axis!r}; use x, y, z, -x, -y or -z",
                                 path=self.path)
        return sign * self.accel_mm_s2[:, "xyz".index(name)]


@dataclass(frozen=True, slots=True)
class CommandRecording:
    """Commanded and measured acceleration on one clock, uniform grid.

    Attributes
    ----------
    path : str or None
    fs_hz : float
    start_s : float
    commanded_mm_s2, measured_mm_s2 : ndarray (n,)
    """

    path: str | None
    fs_hz: float
    start_s: float
    commanded_mm_s2: np.ndarray
    measured_mm_s2: np.ndarray

    @property
    def n(self) -> int:
        return int(self.measured_mm_s2.shape[0])


# ----------------------------------------------------------------------------- parsing

def _split_header(lines: list[str], path: str | None) -> tuple[int, list[str]]:
    """Index of the header line and its column names (comment markers stripped)."""
    for i, line in enumerate(lines):
        text = line.strip()
        if not text or text.startswith("##"):
            continue
        return i, [c.strip().lstrip("#").strip().lower() for c in text.split(",")]
    raise RecordingError("the file is empty: no header row and no samples", path=path)


def _parse_rows(lines: list[str], first: int, n_cols: int, path: str | None) -> np.ndarray:
    body = [ln for ln in lines[first:] if ln.strip() and not ln.lstrip().startswith("#")]
    try:  # fast path; the slow one below finds the line of any problem
        with np.errstate(all="ignore"):
            data = np.loadtxt(body, delimiter=",", ndmin=2, dtype=float)
        if data.shape[0] == 0:
            return np.empty((0, n_cols))
        if data.shape[1] >= n_cols and np.isfinite(data[:, :n_cols]).all():
            return data[:, :n_cols]
    except ValueError:
        pass
    rows = []
    for i in range(first, len(lines)):
        text = lines[i].strip()
        if not text or text.startswith("#"):
            continue
        parts = text.split(",")
        if len(parts) < n_cols:
            raise RecordingError(f"row has {len(parts)} values, the header names {n_cols}",
                                 path=path, line=i + 1)
        try:
            rows.append([float(p) for p in parts[:n_cols]])
        except ValueError:
            raise RecordingError(f"not a number in row: {text[:60]!r}", path=path, line=i + 1) from None
    if not rows:
        return np.empty((0, n_cols))
    data = np.array(rows)
    bad = ~np.isfinite(data).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise RecordingError("non-finite value (nan/inf) in a sample", path=path,
                             line=_row_line(lines, first, k))
    return data


def _row_line(lines: list[str], first: int, k: int) -> int:
    """1-based file line of data row ``k`` (skipping blanks and comments)."""
    count = -1
    for i in range(first, len(lines)):
        text = lines[i].strip()
        if text and not text.startswith("#"):
            count += 1
            if count == k:
                return i + 1
    return len(lines)


def _uniform(time_s: np.ndarray, values: np.ndarray, path: str | None,
             lines: list[str], first: int) -> tuple[float, float, np.ndarray]:
    """Resample onto a uniform grid; errors for disorder, too few samples and long gaps."""
    if time_s.size < MIN_SAMPLES:
        raise RecordingError(
            f"recording too short: {time_s.size} samples, identification needs at least "
            f"{MIN_SAMPLES} (and the whole sweep)", path=path)
    dt = np.diff(time_s)
    if (dt <= 0).any():
        k = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise RecordingError(f"time does not increase ({time_s[k - 1]:.6f} then {time_s[k]:.6f} s)",
                             path=path, line=_row_line(lines, first, k))
    step = float(np.median(dt))
    if (dt > MAX_GAP_SAMPLES * step).any():
        k = int(np.argmax(dt))
        raise RecordingError(
            f"recording has a gap of {dt[k] * 1e3:.1f} ms (samples missing) after t = "
            f"{time_s[k]:.6f} s; at most {MAX_GAP_SAMPLES} sample periods can be bridged",
            path=path, line=_row_line(lines, first, k + 1))
    # the mean step over the regular samples: the median alone is biased by the
    # rounding of the time stamps (Klipper writes 6 decimals, 1/3200 s needs 7)
    regular = dt[dt < 1.5 * step]
    fs_hz = 1.0 / float(regular.mean())
    n = int(np.floor((time_s[-1] - time_s[0]) * fs_hz + 1e-6)) + 1
    grid = time_s[0] + np.arange(n) / fs_hz
    if values.ndim == 1:
        out = np.interp(grid, time_s, values)
    else:
        out = np.column_stack([np.interp(grid, time_s, values[:, j]) for j in range(values.shape[1])])
    return fs_hz, float(time_s[0]), out


def check_clipping(values: np.ndarray, name: str, path: str | None = None,
                   full_scale_mm_s2: float | None = None) -> None:
    """Raise :class:`RecordingError` if ``values`` looks saturated.

    A sensor that clips holds its extreme reading: a run of ``CLIP_RUN`` or more
    identical samples at the column's maximum or minimum (or any sample at or
    beyond ``full_scale_mm_s2`` when the range is known).
    """
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return
    if full_scale_mm_s2 is not None:
        over = np.abs(x) >= full_scale_mm_s2
        if over.any():
            raise RecordingError(
                f"{name} is clipped: {int(over.sum())} samples at or beyond the sensor's range "
                f"±{full_scale_mm_s2:g} mm/s^2; lower accel_per_hz or raise the sensor range",
                path=path)
    for extreme in (x.max(), x.min()):
        at = x == extreme
        if at.sum() < 2 * CLIP_RUN or extreme == np.median(x):
            continue
        # runs of consecutive samples at the extreme: a clipping sensor makes many
        padded = np.concatenate(([0], at.astype(np.int8), [0]))
        lengths = np.flatnonzero(np.diff(padded) == -1) - np.flatnonzero(np.diff(padded) == 1)
        if (lengths >= 2).sum() >= 2 or lengths.max() >= CLIP_RUN:
            raise RecordingError(
                f"{name} is clipped: {int(at.sum())} samples stuck at {extreme:g} mm/s^2 "
                f"(up to {int(lengths.max())} in a row); lower accel_per_hz or raise the "
                f"sensor range", path=path)


def parse_klipper_raw(text: str, path: str | None = None) -> KlipperRecording:
    """Parse the text of a Klipper ``raw_data_*.csv`` (see the module docstring)."""
    lines = text.splitlines()
    head, names = _split_header(lines, path)
    if tuple(names[:4]) != KLIPPER_COLUMNS:
        raise RecordingError(
            f"wrong columns for a Klipper raw_data file: expected header "
            f"'#{','.join(KLIPPER_COLUMNS)}', found {','.join(names)!r} "
            f"(a commanded/measured CSV needs --kind csv)", path=path, line=head + 1)
    data = _parse_rows(lines, head + 1, 4, path)
    fs_hz, start_s, accel = _uniform(data[:, 0], data[:, 1:4], path, lines, head + 1)
    for j, axis in enumerate("xyz"):
        check_clipping(data[:, 1 + j], f"accel_{axis}", path)
    return KlipperRecording(path, fs_hz, start_s, accel)


def parse_command_csv(text: str, path: str | None = None) -> CommandRecording:
    """Parse a CSV of commanded and measured acceleration (see the module docstring)."""
    lines = text.splitlines()
    head, names = _split_header(lines, path)
    missing = [c for c in CSV_COLUMNS if c not in names]
    if missing:
        raise RecordingError(
            f"wrong columns: missing {', '.join(missing)}; the header must name "
            f"{', '.join(CSV_COLUMNS)} (found {','.join(names)!r}; a Klipper raw_data file "
            f"needs --kind klipper)", path=path, line=head + 1)
    data = _parse_rows(lines, head + 1, len(names), path)
    cols = [names.index(c) for c in CSV_COLUMNS]
    if data.shape[0] < MIN_SAMPLES:
        raise RecordingError(f"recording too short: {data.shape[0]} samples, identification "
                             f"needs at least {MIN_SAMPLES}", path=path)
    fs_hz, start_s, vals = _uniform(data[:, cols[0]], data[:, cols[1:]], path, lines, head + 1)
    check_clipping(data[:, cols[2]], "measured_accel_mm_s2", path)
    return CommandRecording(path, fs_hz, start_s, vals[:, 0], vals[:, 1])


def _read_text(path: str | os.PathLike) -> str:
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return f.read()
    except OSError as exc:
        raise RecordingError(f"cannot read recording: {exc.strerror or exc}", path=str(path)) from None


def read_klipper_raw(path: str | os.PathLike) -> KlipperRecording:
    """Read a Klipper ``raw_data_*.csv`` file."""
    return parse_klipper_raw(_read_text(path), str(path))


def read_command_csv(path: str | os.PathLike) -> CommandRecording:
    """Read a commanded/measured acceleration CSV file."""
    return parse_command_csv(_read_text(path), str(path))


def sniff_kind(path: str | os.PathLike) -> str:
    """``'klipper'`` or ``'csv'`` from the file's header row."""
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            text = line.strip()
            if not text or text.startswith("##"):
                continue
            names = [c.strip().lstrip("#").strip().lower() for c in text.split(",")]
            return "klipper" if tuple(names[:4]) == KLIPPER_COLUMNS else "csv"
    return "csv"


# ----------------------------------------------------------------------------- file names

@dataclass(frozen=True, slots=True)
class KlipperName:
    """What a Klipper ``raw_data`` file name says (``ResonanceTester.get_filename``).

    ``raw_data_<axis>[_<chip>][_<x>_<y>_<z>]_<NAME>.csv``: ``<axis>`` is ``x``,
    ``y``, ``z`` or ``axis=<dx>,<dy>,<dz>`` (a direction, ``%.3f``); the point
    (``%.3f`` each) is there when the test ran at several ``probe_points``; the
    chip name when ``CHIPS=`` was given (spaces as ``_``).

    Attributes
    ----------
    axis : str
        As written (``"x"`` or ``"axis=1.000,-1.000,0.000"``).
    direction : (float, float, float)
        Unit vector of the test's motion.
    point_mm : (float, float, float) or None
        Where the test ran, None when the name has no point.
    """

    axis: str
    direction: tuple[float, float, float]
    point_mm: tuple[float, float, float] | None


_NAME_AXIS = re.compile(r"^raw_data_(x|y|z|axis=(-?[\d.]+),(-?[\d.]+),(-?[\d.]+))_(.+)\.csv$", re.IGNORECASE)
_NAME_POINT = re.compile(r"(?:^|_)(-?\d+\.\d{3})_(-?\d+\.\d{3})_(-?\d+\.\d{3})_")


def parse_klipper_name(path: str | os.PathLike) -> KlipperName | None:
    """The test axis and point from a Klipper raw_data file name, None if it is not one."""
    name = os.path.basename(os.fspath(path))
    m = _NAME_AXIS.match(name)
    if m is None:
        return None
    axis = m.group(1).lower()
    if axis in ("x", "y", "z"):
        direction = tuple(float(axis == a) for a in "xyz")
    else:
        v = np.array([float(m.group(i)) for i in (2, 3, 4)])
        norm = float(np.linalg.norm(v))
        if not np.isfinite(norm) or norm == 0.0:
            return None
        direction = tuple(float(c) for c in v / norm)
    p = _NAME_POINT.search(m.group(5))
    point = tuple(float(p.group(i)) for i in (1, 2, 3)) if p else None
    return KlipperName(axis, direction, point)
