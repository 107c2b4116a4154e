"""Contour and tracking error of a simulated motion (pure numpy/scipy).

* Contour error: the distance of each simulated nozzle position from the
  intended path (a set of straight segments: the G-code moves, or the polyline
  through the planned samples).  Computed exactly as the distance to the
  nearest segment: the path is cut into pieces no longer than ``max_piece_mm``,
  KD-trees over the pieces' start and end points give candidates, and the exact
  point-to-segment distance is taken over them.  A piece within distance ``d``
  of a point has an end point within ``d + max_piece_mm / 2`` of it; points whose
  nearest candidates do not cover that ball get an exact ball search, so the
  result is the true minimum.
* Tracking error: ``|output - desired|`` per sample.

Distances are in mm; the summary helpers report µm.

* Effort: the peak actuator velocity and acceleration of a sampled trajectory
  (:func:`peak_effort`, streamed by :class:`PeakEffortTracker`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


def polyline_segments(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segments ``(start, end)`` of the polyline through ``vertices`` (k, d), repeated points dropped."""
    v = np.asarray(vertices, dtype=float)
    if v.shape[0] >= 2:
        keep = np.concatenate([[True], np.any(np.diff(v, axis=0) != 0, axis=1)])
        v = v[keep]
    if v.shape[0] == 1:
        return v, v
    return v[:-1], v[1:]


def _split(start: np.ndarray, end: np.ndarray, max_piece_mm: float) -> tuple[np.ndarray, np.ndarray]:
    length = np.linalg.norm(end - start, axis=1)
    parts = np.maximum(1, np.ceil(length / max_piece_mm).astype(np.int64))
    if np.all(parts == 1):
        return start, end
    idx = np.repeat(np.arange(start.shape[0]), parts)
    first = np.cumsum(parts) - parts
    k = np.arange(idx.size) - np.repeat(first, parts)
    f0 = (k / parts[idx])[:, None]
    f1 = ((k + 1) / parts[idx])[:, None]
    d = end[idx] - start[idx]
    return start[idx] + f0 * d, start[idx] + f1 * d


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    den = np.einsum("...i,...i->...", ab, ab)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(den > 0, np.einsum("...i,...i->...", p - a, ab) / den, 0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def contour_error_mm(points: np.ndarray, seg_start: np.ndarray, seg_end: np.ndarray,
                     max_piece_mm: float = 0.1, chunk: int = 100_000) -> np.ndarray:
    """Distance of every point from the nearest of the segments.

    Parameters
    ----------
    points : ndarray (n, d)
        Simulated positions.
    seg_start, seg_end : ndarray (m, d)
        The path's segments (``d`` = 2 for XY contour error, 3 for XYZ).
    max_piece_mm : float
        Segments are cut into pieces no longer than this for the neighbour search
        (smaller: fewer candidates per point where paths lie close, e.g. stacked layers).

    Returns
    -------
    ndarray (n,)
        Exact point-to-path distance, mm.
    """
    p_all = np.asarray(points, dtype=float)
    # identical points (the nozzle at rest) are measured once
    p, inverse = np.unique(p_all, axis=0, return_inverse=True)
    a, b = _split(np.asarray(seg_start, float), np.asarray(seg_end, float), max_piece_mm)
    m = a.shape[0]
    if m == 0:
        raise ValueError("the path has no segments")
    # Each piece is indexed by its start point (tree_a) and its end point (tree_b); a piece within
    # distance d of a point has an end point within d + max_piece/2 of it.
    from scipy.spatial import cKDTree  # noqa: PLC0415  (~1 s to import: only where contour error is measured)

    tree_a, tree_b = cKDTree(a), cKDTree(b)
    out = np.empty(p.shape[0])
    half = 0.5 * max_piece_mm
    for lo in range(0, p.shape[0], chunk):
        q = p[lo:lo + chunk]
        k = min(8, m)
        da, ia = tree_a.query(q, k=k)
        db, ib = tree_b.query(q, k=k)
        da, ia, db, ib = (z.reshape(q.shape[0], -1) for z in (da, ia, db, ib))
        cand = np.concatenate([ia, ib], axis=1)
        d = _point_segment(q[:, None, :], a[cand], b[cand]).min(axis=1)
        # complete if every piece end point within d + half is among the k neighbours
        radius = d + half + 1e-12
        enough = ((da[:, -1] > radius) | (k >= m)) & ((db[:, -1] > radius) | (k >= m))
        bad = np.flatnonzero(~enough)
        if bad.size:  # dense neighbourhoods: exact ball search over every nearby piece
            lists = [np.concatenate([np.asarray(x, np.int64), np.asarray(y, np.int64)]) for x, y in
                     zip(tree_a.query_ball_point(q[bad], radius[bad]), tree_b.query_ball_point(q[bad], radius[bad]))]
            sizes = np.array([x.size for x in lists])
            if sizes.sum():
                flat = np.concatenate(lists)
                owner = np.repeat(np.arange(bad.size), sizes)
                dist = _point_segment(q[bad][owner], a[flat], b[flat])
                best = np.full(bad.size, np.inf)
                np.minimum.at(best, owner, dist)
                d[bad] = np.minimum(d[bad], best)
        out[lo:lo + chunk] = d
    return out[inverse.ravel()]


def tracking_error_mm(output: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """``|output - desired|`` per sample (Euclidean over the columns given)."""
    return np.linalg.norm(np.asarray(output, float) - np.asarray(desired, float), axis=1)


@dataclass(frozen=True, slots=True)
class ErrorSummary:
    """RMS and maximum of an error signal, µm (``nan`` when there are no samples)."""

    rms_um: float
    max_um: float
    samples: int

    def as_dict(self) -> dict:
        return asdict(self)


def summarize_um(err_mm: np.ndarray, mask: np.ndarray | None = None) -> ErrorSummary:
    """RMS and max of ``err_mm`` (over ``mask`` if given), in µm."""
    e = np.asarray(err_mm, float)
    if mask is not None:
        e = e[np.asarray(mask, bool)]
    if e.size == 0:
        return ErrorSummary(float("nan"), float("nan"), 0)
    return ErrorSummary(float(np.sqrt(np.mean(e**2)) * 1e3), float(e.max() * 1e3), int(e.size))


# ---- effort: peak actuator velocity and acceleration ------------------------------------

@dataclass(frozen=True, slots=True)
class PeakEffort:
    """Peak |velocity| and |acceleration| of each actuator of a sampled trajectory.

    ``velocity_mm_s[i]`` is the largest ``|q[k+1] - q[k]| / T`` of actuator ``i``,
    ``accel_mm_s2[i]`` the largest ``|q[k+1] - 2 q[k] + q[k-1]| / T^2`` (the finite
    differences a stepper driven at the sample rate follows; exact for a piecewise
    quadratic motion sampled inside a constant-acceleration phase).
    """

    names: tuple[str, ...]
    velocity_mm_s: tuple[float, ...]
    accel_mm_s2: tuple[float, ...]

    @property
    def max_velocity_mm_s(self) -> float:
        return max(self.velocity_mm_s, default=0.0)

    @property
    def max_accel_mm_s2(self) -> float:
        return max(self.accel_mm_s2, default=0.0)

    def as_dict(self) -> dict:
        return {"velocity_mm_s": dict(zip(self.names, self.velocity_mm_s)),
                "accel_mm_s2": dict(zip(self.names, self.accel_mm_s2)),
                "max_velocity_mm_s": self.max_velocity_mm_s, "max_accel_mm_s2": self.max_accel_mm_s2}


class PeakEffortTracker:
    """:func:`peak_effort` over a trajectory fed in chunks (the last two samples carried across).

    Each actuator is reduced on its own column (1-D differences, one max and one min each):
    a reduction along the rows of an (n, k) array is an order of magnitude slower.
    """

    def __init__(self, names, sample_period_s: float):
        self.names = tuple(names)
        self.dt_s = float(sample_period_s)
        self._tail = [np.zeros(0) for _ in self.names]  # per actuator: its last (up to) two samples
        self._vel = np.zeros(len(self.names))
        self._acc = np.zeros(len(self.names))

    def push(self, q_mm: np.ndarray) -> None:
        """Add the next samples (n, k) of the actuator positions (mm)."""
        q = np.asarray(q_mm, float).reshape(-1, len(self.names))
        self.push_columns([q[:, i] for i in range(q.shape[1])])

    def push_columns(self, columns) -> None:
        """:meth:`push` with the actuators' positions given as one 1-D array (n,) each (views are fine)."""
        dt = self.dt_s
        for i, c in enumerate(columns):
            c = np.asarray(c, float).reshape(-1)
            if c.shape[0] == 0:
                return
            tail = self._tail[i]
            # the differences across the join, from the carried samples and the first two new ones
            # (those inside the chunk come again below: a max does not mind)
            self._take(i, np.concatenate([tail, c[:2]]) if tail.shape[0] else c[:2], dt)
            if c.shape[0] >= 3:
                self._take(i, c, dt)
            self._tail[i] = c[-2:].copy() if c.shape[0] >= 2 else np.concatenate([tail, c])[-2:]

    def _take(self, i: int, c: np.ndarray, dt: float) -> None:
        """Fold the first and second differences of the samples ``c`` of actuator ``i`` into its peaks."""
        if c.shape[0] < 2:
            return
        d1 = c[1:] - c[:-1]
        self._vel[i] = np.maximum(self._vel[i], _abs_max(d1) / dt)
        if c.shape[0] >= 3:
            self._acc[i] = np.maximum(self._acc[i], _abs_max(d1[1:] - d1[:-1]) / dt**2)

    def cut(self) -> None:
        """Forget the last samples: the next ones do not follow them (the machine moved by other means)."""
        self._tail = [t[:0] for t in self._tail]

    def result(self) -> PeakEffort:
        return PeakEffort(self.names, tuple(float(v) for v in self._vel), tuple(float(a) for a in self._acc))


def _abs_max(d: np.ndarray) -> float:
    """``max(|d|)`` without the array of absolute values (NaN if any is NaN; +0.0 for zeros)."""
    return abs(max(float(d.max()), -float(d.min())))


def peak_effort(q_mm: np.ndarray, sample_period_s: float, names=None) -> PeakEffort:
    """Peak actuator velocity (mm/s) and acceleration (mm/s^2) of ``q_mm`` (N, k), sampled every ``sample_period_s``.

    ``names``: one per column (default ``q0``, ``q1``, ...).
    """
    q = np.asarray(q_mm, float)
    if q.ndim != 2:
        raise ValueError(f"q_mm must have shape (N, k), got {q.shape}")
    tr = PeakEffortTracker(names if names is not None else [f"q{i}" for i in range(q.shape[1])], sample_period_s)
    tr.push(q)
    return tr.result()


def actuator_positions(profile, xyz_mm: np.ndarray) -> tuple[tuple[str, ...], np.ndarray]:
    """Actuator names and positions (N, k) in mm for nozzle positions (N, 3).

    ``profile``: anything with ``kind`` and ``kinematics``.  Cartesian: the axes; H-frame:
    the two belt motors as belt travel ``A = X + Y``, ``B = X - Y`` (from the kinematics'
    ``phi = -(A or B) / r``, Eq. 2.3) and z; delta: the carriages (inverse kinematics).
    """
    names, cols = _actuator_columns(profile, xyz_mm)
    return names, np.column_stack(cols)


def _actuator_columns(profile, xyz_mm: np.ndarray) -> tuple[tuple[str, ...], list[np.ndarray]]:
    """:func:`actuator_positions` as one 1-D array per actuator (no (N, k) copy)."""
    xyz = np.asarray(xyz_mm, float).reshape(-1, 3)
    kin = profile.kinematics
    if profile.kind == "hframe":
        q = kin.to_joints(xyz)
        r = float(kin.pulley_radius_mm)
        return ("A", "B", "z"), [-r * q[:, 0], -r * q[:, 1], q[:, 2]]
    names = tuple(getattr(kin, "joint_names", ("x", "y", "z")))
    q = np.asarray(kin.to_joints(xyz), float).reshape(-1, 3)
    return names, [q[:, 0], q[:, 1], q[:, 2]]


class EffortMeter:
    """Peak actuator effort of a nozzle trajectory streamed in chunks (``process``'s summary).

    ``push(xyz_mm, cuts)``: the next samples (n, 3) and the chunk-local indices where the
    machine was moved by other means (a G28: no motion between the sample before and the
    sample at the cut, so no difference is taken across it).
    """

    def __init__(self, profile, sample_period_s: float):
        self.profile = profile
        names, _ = actuator_positions(profile, np.zeros((1, 3)))
        self.tracker = PeakEffortTracker(names, sample_period_s)

    def push(self, xyz_mm: np.ndarray, cuts=()) -> None:
        _, cols = _actuator_columns(self.profile, xyz_mm)
        n = cols[0].shape[0]
        lo = 0
        for c in sorted(int(c) for c in cuts):
            if 0 < c < n:
                self.tracker.push_columns([q[lo:c] for q in cols])
                lo = c
            if 0 <= c < n:
                self.tracker.cut()
        self.tracker.push_columns([q[lo:] for q in cols])

    def result(self) -> PeakEffort:
        return self.tracker.result()
