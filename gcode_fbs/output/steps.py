"""Step tables: the step events each motor must make to follow a joint trajectory.

A step table lists, for every motor of a machine (H-frame ``phi1``/``phi2``/``z``,
delta carriages ``A``/``B``/``C``, Cartesian ``x``/``y``/``z``, and the extruder
``e``), the time of each step in seconds and its direction (+1 or -1).

Encoding rule
-------------
With ``u(t) = q(t) * steps_per_unit`` the joint position in steps, the motor's
step count is ``n(u) = floor(u + 1/2)`` (the nearest whole step).  A step event
happens where ``u`` crosses a half-step boundary ``m - 1/2``.  Between two samples
the joint is taken to move linearly in time, so the event time is interpolated
linearly inside the sample interval.  Accumulating the events therefore gives,
at every sample ``i``, a step count within half a step of ``u_i`` (one step at
most, which is what the round-trip tests check).

File layout (``write_step_table`` / ``read_step_table``)
--------------------------------------------------------
One ``.npz`` archive (``numpy.savez_compressed``), written atomically, holding

``header_json``
    0-d unicode array: a JSON object (see below), the authoritative header.
``<motor>_t_s``
    float64 (k,): step times in seconds, non-decreasing.
``<motor>_dir``
    int8 (k,): +1 or -1 per step.
``initial_steps``
    int64 (J,): each motor's step count at the first sample, in ``motors`` order.

A copy of the header is written beside it as ``<stem>.json`` (same folder, same
stem) so the layout is readable without numpy.  The header holds::

    {"format": "gcode-fbs-step-table", "version": 1,
     "tool": "gcode-fbs <version>", "profile": <str or null>,
     "motors": ["phi1", "phi2", "z", "e"],
     "units": {"phi1": "rad", ...},             # joint unit of each motor
     "steps_per_unit": {"phi1": 500.0, ...},     # steps per joint unit
     "initial_steps": {"phi1": 0, ...},
     "step_counts": {"phi1": 1234, ...},         # number of events per motor
     "sample_period_s": 0.001, "t_start_s": 0.0, "t_end_s": 12.3, "n_samples": 12301,
     "time_unit": "s", "direction": "+1 = joint coordinate increasing",
     "rule": "step at each half-step crossing, linear in time within a sample"}

The numerical core (:func:`joint_trajectory_to_steps`, :class:`StepEncoder`,
:func:`steps_to_positions`) takes and returns numpy arrays only.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import __version__
from ..errors import OutputError
from .atomic import write_atomically
from .chunk_writer import RunTotals, WriterStats

FORMAT_NAME = "gcode-fbs-step-table"
FORMAT_VERSION = 1


# --------------------------------------------------------------------------- core


def _step_index(u: np.ndarray) -> np.ndarray:
    """Nearest whole step ``floor(u + 1/2)`` as int64."""
    return np.floor(u + 0.5).astype(np.int64)


def _encode_axis(t_s: np.ndarray, u: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step events of one motor from positions ``u`` (steps) and their step counts ``n``.

    Returns ``(times_s, dirs)``; ``len(times_s) == sum(|diff(n)|)``.
    """
    dn = np.diff(n)
    counts = np.abs(dn)
    total = int(counts.sum())
    if total == 0:
        return np.empty(0, np.float64), np.empty(0, np.int8)
    interval = np.repeat(np.arange(dn.size), counts)
    first = np.cumsum(counts) - counts  # index of each interval's first event
    offset = np.arange(total) - np.repeat(first, counts)
    up = dn[interval] > 0
    n0 = n[interval]
    # Boundaries m - 1/2 crossed in time order: upward m = n0+1, n0+2, ...; downward m = n0, n0-1, ...
    m = np.where(up, n0 + 1 + offset, n0 - offset)
    boundary = m.astype(np.float64) - 0.5
    u0 = u[interval]
    du = u[interval + 1] - u0
    frac = np.clip((boundary - u0) / du, 0.0, 1.0)
    t0 = t_s[interval]
    times = t0 + frac * (t_s[interval + 1] - t0)
    dirs = np.where(up, 1, -1).astype(np.int8)
    return times, dirs


@dataclass
class StepEncoder:
    """Streaming step encoder: push joint-trajectory chunks, collect step events.

    Parameters
    ----------
    steps_per_unit : sequence of float, shape (J,)
        Steps per joint unit of each motor (> 0).

    Notes
    -----
    Chunks may be of any length; the last sample of one chunk is remembered so a
    crossing between chunks is found exactly as if the trajectory came in one piece.
    """

    steps_per_unit: Sequence[float]
    _spu: np.ndarray = field(init=False, repr=False)
    _last_t: float | None = field(default=None, init=False, repr=False)
    _last_u: np.ndarray | None = field(default=None, init=False, repr=False)
    initial_steps: np.ndarray | None = field(default=None, init=False)
    n_samples: int = field(default=0, init=False)
    t_start_s: float | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        spu = np.asarray(self.steps_per_unit, dtype=np.float64).reshape(-1)
        if spu.size == 0 or not np.all(np.isfinite(spu)) or np.any(spu <= 0):
            raise ValueError(f"steps_per_unit must be finite and > 0, got {spu.tolist()}")
        self._spu = spu

    def push(self, t_s: np.ndarray, q: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Encode one chunk.

        Parameters
        ----------
        t_s : ndarray (N,)
            Sample times, s, strictly increasing (and after the previous chunk's).
        q : ndarray (N, J)
            Joint positions in joint units.

        Returns
        -------
        times, dirs : list of ndarray
            Per motor: the step times (s) and directions (int8 +1/-1) of this chunk.
        """
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        qq = np.asarray(q, dtype=np.float64)
        if qq.ndim == 1:
            qq = qq[:, None]
        if qq.shape != (t.size, self._spu.size):
            raise ValueError(f"q must have shape ({t.size}, {self._spu.size}), got {qq.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(qq))):
            raise ValueError("t_s and q must be finite")
        u = qq * self._spu
        if self._last_u is not None:
            t = np.concatenate(([self._last_t], t))
            u = np.vstack((self._last_u[None, :], u))
        elif t.size:
            self.initial_steps = _step_index(u[0])
            self.t_start_s = float(t[0])
        if t.size >= 2 and np.any(np.diff(t) <= 0):
            raise ValueError("sample times must be strictly increasing")
        self.n_samples += int(qq.shape[0])
        times: list[np.ndarray] = []
        dirs: list[np.ndarray] = []
        if t.size:
            n = _step_index(u)
            for j in range(self._spu.size):
                tj, dj = _encode_axis(t, u[:, j], n[:, j])
                times.append(tj)
                dirs.append(dj)
            self._last_t = float(t[-1])
            self._last_u = u[-1].copy()
        else:
            times = [np.empty(0, np.float64) for _ in range(self._spu.size)]
            dirs = [np.empty(0, np.int8) for _ in range(self._spu.size)]
        return times, dirs

    @property
    def t_end_s(self) -> float | None:
        """Time of the last sample pushed so far (None before any)."""
        return self._last_t


def joint_trajectory_to_steps(
    t_s: np.ndarray, q: np.ndarray, steps_per_unit: Sequence[float]
) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Step events of every motor for a sampled joint trajectory.

    Parameters
    ----------
    t_s : ndarray (N,)
        Sample times, s, strictly increasing.
    q : ndarray (N, J)
        Joint positions (joint units: mm, or rad for H-frame motors).
    steps_per_unit : sequence of float (J,)
        Steps per joint unit of each motor.

    Returns
    -------
    times_s : list of J ndarray
        Step times of each motor, s, non-decreasing.
    dirs : list of J ndarray of int8
        +1 where the joint coordinate increases, -1 where it decreases.
    initial_steps : ndarray (J,) int64
        Each motor's step count ``floor(q[0] * steps_per_unit + 1/2)`` at the first sample.

    Notes
    -----
    A step happens where ``q * steps_per_unit`` crosses a half-integer, at the time
    interpolated linearly between the two samples around the crossing.
    """
    enc = StepEncoder(steps_per_unit)
    times, dirs = enc.push(t_s, q)
    if enc.initial_steps is None:
        init = np.zeros(len(enc.steps_per_unit), np.int64)
    else:
        init = enc.initial_steps
    return times, dirs, init


def steps_to_positions(
    t_s: np.ndarray,
    step_times_s: Sequence[np.ndarray],
    step_dirs: Sequence[np.ndarray],
    initial_steps: Sequence[int],
    steps_per_unit: Sequence[float] | None = None,
) -> np.ndarray:
    """Accumulate step events into each motor's position at given times.

    Parameters
    ----------
    t_s : ndarray (N,)
        Times at which to evaluate the step count, s.
    step_times_s, step_dirs : sequences of J arrays
        Step events of each motor (from :func:`joint_trajectory_to_steps`).
    initial_steps : sequence of J int
        Step count before the first event.
    steps_per_unit : sequence of J float, optional
        When given, positions are returned in joint units; otherwise in steps.

    Returns
    -------
    ndarray (N, J)
        Step count (or joint position) after every event at or before each time.
    """
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    J = len(step_times_s)
    if len(step_dirs) != J or len(initial_steps) != J:
        raise ValueError("step_times_s, step_dirs and initial_steps must have one entry per motor")
    out = np.empty((t.size, J), dtype=np.float64)
    for j in range(J):
        times = np.asarray(step_times_s[j], dtype=np.float64)
        d = np.asarray(step_dirs[j], dtype=np.int64)
        cum = np.concatenate(([0], np.cumsum(d)))
        k = np.searchsorted(times, t, side="right")
        out[:, j] = int(initial_steps[j]) + cum[k]
    if steps_per_unit is not None:
        out = out / np.asarray(steps_per_unit, dtype=np.float64)[None, :]
    return out


def joint_units(kind: str, joint_names: Sequence[str]) -> dict[str, str]:
    """Joint unit of each motor of a machine kind: ``rad`` for H-frame motors, else ``mm``."""
    units = {}
    for name in joint_names:
        units[name] = "rad" if (kind == "hframe" and name.startswith("phi")) else "mm"
    return units


def profile_motors(profile: Any, xyz_mm: np.ndarray, e_mm: np.ndarray | None = None):
    """Joint trajectory of every motor of a profile, E included.

    Parameters
    ----------
    profile : gcode_fbs.profiles.Profile
        Its ``kinematics`` gives ``joint_names``, ``to_joints`` and ``steps_per_unit``;
        ``kinematics.steps_per_mm_e`` the extruder's steps per mm.
    xyz_mm : ndarray (N, 3)
        Commanded nozzle position, Cartesian machine coordinates.
    e_mm : ndarray (N,), optional
        Filament position; when given, an ``e`` motor is appended.

    Returns
    -------
    names : list of str
    q : ndarray (N, J)
    steps_per_unit : ndarray (J,)
    units : dict of str
    """
    kin = profile.kinematics
    names = list(kin.joint_names)
    q = np.asarray(kin.to_joints(np.asarray(xyz_mm, dtype=np.float64)), dtype=np.float64)
    spu = [float(s) for s in kin.steps_per_unit]
    units = joint_units(profile.kind, names)
    if e_mm is not None:
        names.append("e")
        q = np.column_stack((q, np.asarray(e_mm, dtype=np.float64).reshape(-1)))
        spu.append(float(kin.steps_per_mm_e))
        units["e"] = "mm"
    return names, q, np.asarray(spu), units


# --------------------------------------------------------------------------- I/O


@dataclass(frozen=True)
class StepTable:
    """A step table as read back from disk.

    Attributes
    ----------
    motors : tuple of str
    times_s, dirs : dict of motor name -> ndarray
    initial_steps : dict of motor name -> int
    steps_per_unit : dict of motor name -> float
    header : dict
        The full JSON header.
    """

    motors: tuple[str, ...]
    times_s: dict[str, np.ndarray]
    dirs: dict[str, np.ndarray]
    initial_steps: dict[str, int]
    steps_per_unit: dict[str, float]
    header: dict

    def positions(self, t_s: np.ndarray, *, in_steps: bool = False) -> np.ndarray:
        """Accumulated position of every motor at ``t_s`` (joint units, or steps)."""
        return steps_to_positions(
            t_s,
            [self.times_s[m] for m in self.motors],
            [self.dirs[m] for m in self.motors],
            [self.initial_steps[m] for m in self.motors],
            None if in_steps else [self.steps_per_unit[m] for m in self.motors],
        )


def header_path(path: str | os.PathLike) -> pathlib.Path:
    """Where the human-readable JSON copy of a step table's header goes (``<stem>.json``)."""
    p = pathlib.Path(path)
    return p.with_suffix(".json")


def write_step_table(
    path: str | os.PathLike,
    motors: Sequence[str],
    times_s: Sequence[np.ndarray],
    dirs: Sequence[np.ndarray],
    initial_steps: Sequence[int],
    steps_per_unit: Sequence[float],
    *,
    sample_period_s: float,
    t_start_s: float,
    t_end_s: float,
    n_samples: int,
    units: Mapping[str, str] | None = None,
    profile: str | None = None,
    extra: Mapping[str, Any] | None = None,
) -> pathlib.Path:
    """Write a step table (layout in the module docstring) atomically.

    Parameters
    ----------
    path : path-like
        Destination ``.npz`` (the suffix is added if missing).
    motors : sequence of str
        Motor names, e.g. ``("phi1", "phi2", "z", "e")``.
    times_s, dirs, initial_steps, steps_per_unit : per-motor sequences
        As returned by :func:`joint_trajectory_to_steps`.
    sample_period_s, t_start_s, t_end_s, n_samples : trajectory description.
    units : mapping motor -> unit string, optional (default ``mm``).
    profile : str, optional
        Profile name recorded in the header.
    extra : mapping, optional
        More JSON-serialisable header fields (e.g. compensation mode).

    Returns
    -------
    pathlib.Path
        The ``.npz`` written.
    """
    p = pathlib.Path(path)
    if p.suffix.lower() != ".npz":
        p = p.with_name(p.name + ".npz")
    motors = [str(m) for m in motors]
    J = len(motors)
    if len(set(motors)) != J or not all(m.isidentifier() for m in motors):
        raise ValueError(f"motor names must be distinct identifiers, got {motors}")
    if not (len(times_s) == len(dirs) == len(initial_steps) == len(steps_per_unit) == J):
        raise ValueError("times_s, dirs, initial_steps and steps_per_unit need one entry per motor")
    arrays: dict[str, np.ndarray] = {}
    for m, t, d in zip(motors, times_s, dirs):
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        d = np.asarray(d).reshape(-1)
        if t.shape != d.shape:
            raise ValueError(f"motor {m}: {t.size} times but {d.size} directions")
        if d.size and not np.all(np.abs(d) == 1):
            raise ValueError(f"motor {m}: directions must be +1 or -1")
        arrays[f"{m}_t_s"] = t
        arrays[f"{m}_dir"] = d.astype(np.int8)
    init = np.asarray([int(v) for v in initial_steps], dtype=np.int64)
    arrays["initial_steps"] = init
    unit_map = {m: (units or {}).get(m, "mm") for m in motors}
    header = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "tool": f"gcode-fbs {__version__}",
        "profile": profile,
        "motors": motors,
        "units": unit_map,
        "steps_per_unit": {m: float(s) for m, s in zip(motors, steps_per_unit)},
        "initial_steps": {m: int(v) for m, v in zip(motors, init)},
        "step_counts": {m: int(arrays[f"{m}_t_s"].size) for m in motors},
        "sample_period_s": float(sample_period_s),
        "t_start_s": float(t_start_s),
        "t_end_s": float(t_end_s),
        "n_samples": int(n_samples),
        "time_unit": "s",
        "direction": "+1 = joint coordinate increasing",
        "rule": "step at each half-step crossing of q*steps_per_unit, linear in time within a sample",
    }
    if extra:
        for k, v in extra.items():
            if k in header:
                raise ValueError(f"extra header field {k!r} would replace a standard one")
            header[k] = v
    text = json.dumps(header, indent=2, sort_keys=False, allow_nan=False)
    arrays["header_json"] = np.asarray(text)
    write_atomically(p, lambda fh: np.savez_compressed(fh, **arrays))
    write_atomically(header_path(p), lambda fh: fh.write((text + "\n").encode("utf-8")))
    return p


def read_step_table(path: str | os.PathLike) -> StepTable:
    """Read a step table written by :func:`write_step_table`.

    Raises
    ------
    gcode_fbs.errors.OutputError
        If the file is missing, not an npz, or not a step table of a known version.
    """
    p = pathlib.Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            if "header_json" not in z.files:
                raise OutputError("not a gcode-fbs step table (no header_json)", path=str(p))
            header = json.loads(str(z["header_json"][()]))
            if header.get("format") != FORMAT_NAME or header.get("version") != FORMAT_VERSION:
                raise OutputError(
                    f"unsupported step table format {header.get('format')!r} version {header.get('version')!r}",
                    path=str(p),
                )
            motors = tuple(header["motors"])
            times = {m: np.asarray(z[f"{m}_t_s"], dtype=np.float64) for m in motors}
            dirs = {m: np.asarray(z[f"{m}_dir"], dtype=np.int8) for m in motors}
            init_arr = np.asarray(z["initial_steps"], dtype=np.int64)
    except OutputError:
        raise
    except (OSError, ValueError, KeyError) as exc:
        raise OutputError(f"cannot read step table: {exc}", path=str(p)) from exc
    if init_arr.size != len(motors):
        raise OutputError("step table: initial_steps does not match the motors", path=str(p))
    return StepTable(
        motors=motors,
        times_s=times,
        dirs=dirs,
        initial_steps={m: int(v) for m, v in zip(motors, init_arr)},
        steps_per_unit={m: float(header["steps_per_unit"][m]) for m in motors},
        header=header,
    )


class StepTableWriter:
    """Streaming step-table writer for chunked trajectories (bounded by the step count).

    ``push(t_s, xyz_mm, e_mm)`` converts each chunk with the profile's kinematics and
    encodes it; ``close()`` writes the file.  Step events are kept in memory (they are
    much fewer than samples on the shipped profiles); the samples are not.
    """

    def __init__(self, path: str | os.PathLike, profile: Any, *, include_e: bool = True,
                 extra: Mapping[str, Any] | None = None):
        self.path = pathlib.Path(path)
        self.profile = profile
        self.include_e = include_e
        self.extra = dict(extra or {})
        self._encoder: StepEncoder | None = None
        self._names: list[str] = []
        self._units: dict[str, str] = {}
        self._spu: np.ndarray | None = None
        self._times: list[list[np.ndarray]] = []
        self._dirs: list[list[np.ndarray]] = []

    def push(self, t_s: np.ndarray, xyz_mm: np.ndarray, e_mm: np.ndarray | None = None) -> None:
        """Add one trajectory chunk (times s, Cartesian nozzle mm, filament mm)."""
        names, q, spu, units = profile_motors(self.profile, xyz_mm, e_mm if self.include_e else None)
        if self._encoder is None:
            self._names, self._spu, self._units = names, spu, units
            self._encoder = StepEncoder(spu)
            self._times = [[] for _ in names]
            self._dirs = [[] for _ in names]
        times, dirs = self._encoder.push(t_s, q)
        for j in range(len(names)):
            self._times[j].append(times[j])
            self._dirs[j].append(dirs[j])

    def close(self) -> pathlib.Path:
        """Write the table and return its path."""
        enc = self._encoder
        if enc is None or enc.initial_steps is None:
            raise OutputError("no trajectory samples to write as a step table", path=str(self.path))
        return write_step_table(
            self.path,
            self._names,
            [np.concatenate(t) for t in self._times],
            [np.concatenate(d) for d in self._dirs],
            enc.initial_steps,
            self._spu,
            sample_period_s=float(getattr(self.profile, "sample_period_s", math.nan)),
            t_start_s=float(enc.t_start_s),
            t_end_s=float(enc.t_end_s),
            n_samples=enc.n_samples,
            units=self._units,
            profile=getattr(self.profile, "name", None),
            extra=self.extra,
        )


class StepTableChunkWriter:
    """The pipeline-facing writer for ``--format steps`` (:class:`gcode_fbs.output.chunk_writer.ChunkWriter`).

    ``write_chunk(chunk)`` takes a planner/compensator chunk (``t_s``, ``xyz_mm``, ``e_mm``);
    ``close(trailer)`` writes the table (the trailer lines go into the header as
    ``notes``) and ``finish(totals)`` does so without notes; ``abort()`` drops
    everything and leaves no file.
    """

    def __init__(self, dst: str | os.PathLike, profile: Any, *, extra: Mapping[str, Any] | None = None):
        self._extra = dict(extra or {})
        self._inner = StepTableWriter(dst, profile, include_e=True, extra=self._extra)
        self.path = self._inner.path

    def write_chunk(self, chunk: Any) -> None:
        if len(chunk.t_s):
            self._inner.push(chunk.t_s, chunk.xyz_mm, chunk.e_mm)

    def close(self, trailer: Sequence[str] = ()) -> pathlib.Path:
        if trailer:
            self._inner.extra["notes"] = [str(s) for s in trailer]
        return self._inner.close()

    def abort(self) -> None:
        self._inner = None  # nothing was written yet: the file only appears in close()

    # -- the ChunkWriter protocol (gcode_fbs.output.chunk_writer)
    def finish(self, totals: RunTotals) -> pathlib.Path:
        """Write the table (no notes: its header has the sample count and times) and return its path."""
        return pathlib.Path(self.close())

    def stats(self) -> WriterStats:
        return WriterStats()

    def written_rates(self) -> None:
        return None
