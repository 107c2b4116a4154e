"""Safety checks of the emitted command (pure numpy; no I/O, no click).

The pipeline calls these on every chunk before it is written, so that a
compensated command that could harm the machine stops the run with the G-code
line it came from, instead of reaching the printer:

- :func:`check_planned` -- the planned path stays inside the machine's travel
  (and a delta's reach): a move in the file outside the machine is a
  :class:`~gcode_fbs.errors.PlanningError` naming its line.
- :func:`clamp_to_travel` -- a compensated command may step outside the travel
  by a hair where the planned path runs along a travel boundary (e.g. just after
  G28 at the endstop: Y-0.0001 on a 0..295 axis).  Firmware software endstops
  clamp such a command anyway; this makes that clamp explicit and bounded.
- :func:`check_command` -- the compensated command never deviates from the
  planned one by more than ``max_correction_mm``, is finite, stays within the
  travel and (delta) the reachable workspace: a violation is a
  :class:`~gcode_fbs.errors.CompensationError` naming the line.
- :func:`segment_rates` / :func:`check_firmware_limits` -- the timed G1
  sequence as written asks the firmware for no more speed or acceleration than
  the header declares it must allow; :func:`check_written_rates` is the streaming
  form the pipeline runs after every chunk (the writer keeps the peaks of the same
  two quantities as it writes).
- :func:`condition_number` / :func:`check_conditioning` -- a filtered-basis
  matrix of an FBS window (Eq. 2.16 / B.3) is well enough conditioned for its
  least-squares solve not to amplify round-off and plant-zero effects.

Every check names the first violating sample: its G-code line (when
``sample_lines`` is given), the value and the bound.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

from .errors import CompensationError, PlanningError

__all__ = [
    "TRAVEL_EPSILON_MM",
    "COMMAND_EPSILON_MM",
    "MAX_CONDITION",
    "FIRMWARE_LIMIT_REL_TOL",
    "check_planned",
    "clamp_to_travel",
    "check_command",
    "segment_rates",
    "check_firmware_limits",
    "check_written_rates",
    "declared_limits",
    "condition_number",
    "check_conditioning",
    "guard_chunk",
]

#: Slack on the travel box for the planned path, mm: G-code decimals, arc chords and
#: spirals near a travel edge (a firmware's software endstops clamp such a hair).
TRAVEL_EPSILON_MM = 0.01
#: Slack on the travel box for the command after :func:`clamp_to_travel`, mm (round-off).
COMMAND_EPSILON_MM = 1e-6
#: Default largest condition number of an FBS window's filtered basis matrix.
#: The shipped profiles' windows are at 1e5..1.2e6; at 1e8 a micrometre of target
#: round-off can already become 0.1 m of B-spline coefficients.
MAX_CONDITION = 1e8
#: Relative slack on the firmware speed and acceleration limits for the rounding of the
#: written coordinates and F (:func:`check_firmware_limits`, :func:`check_written_rates`).
FIRMWARE_LIMIT_REL_TOL = 0.02

_AXES = "XYZ"


def _as_points(a: Any, name: str) -> np.ndarray:
    p = np.asarray(a, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {p.shape}")
    return p


def _line_of(sample_lines: Any, i: int) -> int | None:
    if sample_lines is None:
        return None
    ln = int(np.asarray(sample_lines)[i])
    return ln if ln > 0 else None


def _column_range(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each column's min and max of ``p`` (n, k) (NaN where a column holds one).

    A reduction along the rows of an (n, 3) array is slow (the inner loop is 3 long); rows are
    taken in blocks of 128, so the first reduction runs over 384 contiguous values a row.
    """
    n, k = p.shape
    m = n - n % 128
    if m == 0 or not p.flags.c_contiguous:
        return (np.array([p[:, j].min() for j in range(k)]), np.array([p[:, j].max() for j in range(k)]))
    w = p[:m].reshape(-1, 128 * k)
    pmin = w.min(axis=0).reshape(128, k).min(axis=0)
    pmax = w.max(axis=0).reshape(128, k).max(axis=0)
    if m < n:
        pmin = np.minimum(pmin, p[m:].min(axis=0))
        pmax = np.maximum(pmax, p[m:].max(axis=0))
    return pmin, pmax


def _first_outside(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[int, int] | None:
    """(sample, axis) of the first point outside [lo, hi] (NaN counts as outside), or None."""
    if p.shape[0]:
        pmin, pmax = _column_range(p)
        if all(pmin[k] >= lo[k] and pmax[k] <= hi[k] for k in range(p.shape[1])):
            return None  # the common case (a NaN fails both comparisons)
    with np.errstate(invalid="ignore"):
        bad = ~((p >= lo) & (p <= hi))
    if not bad.any():
        return None
    i = int(np.argmax(bad.any(axis=1)))
    return i, int(np.argmax(bad[i]))


def _first_unreachable(p: np.ndarray, kinematics) -> int | None:
    """The first point the kinematics cannot reach, or None (also without kinematics)."""
    if kinematics is None or not p.shape[0]:
        return None
    ok = np.asarray(kinematics.reachable(p), dtype=bool).reshape(-1)
    return None if ok.all() else int(np.argmin(ok))


def check_planned(
    planned_xyz: Any,
    *,
    travel_min_mm: Any,
    travel_max_mm: Any,
    kinematics: Any = None,
    sample_lines: Any = None,
    epsilon_mm: float = TRAVEL_EPSILON_MM,
) -> None:
    """Raise PlanningError when the planned path leaves the machine's travel or reach.

    Parameters
    ----------
    planned_xyz : array (n, 3)
        Planned nozzle positions, machine coordinates, mm.
    travel_min_mm, travel_max_mm : (3,)
        The profile's travel box.
    kinematics : object with ``reachable(xyz) -> bool (n,)``, optional
        Also require every point reachable (a delta's printable cylinder).
    sample_lines : array (n,) of int, optional
        G-code line of each sample (``Chunk.line``), for the message.
    epsilon_mm : float
        Slack on the box.

    Raises
    ------
    PlanningError
        Naming the line, the axis, the value and the travel.
    """
    p = _as_points(planned_xyz, "planned_xyz")
    lo = np.asarray(travel_min_mm, dtype=float) - epsilon_mm
    hi = np.asarray(travel_max_mm, dtype=float) + epsilon_mm
    hit = _first_outside(p, lo, hi)
    if hit is not None:
        i, a = hit
        raise PlanningError(
            f"the move goes to {_AXES[a]}{p[i, a]:.4f}, outside the machine's travel "
            f"{_AXES[a]} {lo[a] + epsilon_mm:g}..{hi[a] - epsilon_mm:g} mm (profile [travel])",
            line=_line_of(sample_lines, i),
        )
    i = _first_unreachable(p, kinematics)
    if i is not None:
        raise PlanningError(
            f"the move goes to X{p[i, 0]:.4f} Y{p[i, 1]:.4f} Z{p[i, 2]:.4f}, which the machine cannot reach",
            line=_line_of(sample_lines, i),
        )


def clamp_to_travel(
    command_xyz: Any, travel_min_mm: Any, travel_max_mm: Any, *, epsilon_mm: float
) -> tuple[np.ndarray, int]:
    """Clamp command samples that lie outside the travel by at most ``epsilon_mm``.

    Samples further outside are left as they are (:func:`check_command` then
    rejects them).  A command on the travel boundary that the compensation
    pushes a few micrometres past it is what a firmware software endstop would
    clamp; doing it here keeps the written G-code inside the travel.

    Returns
    -------
    clamped : ndarray (n, 3)
        A copy when samples were clamped (the input is never modified), else the input.
    n_clamped : int
        Number of samples changed.
    """
    c = _as_points(command_xyz, "command_xyz")
    lo = np.asarray(travel_min_mm, dtype=float)
    hi = np.asarray(travel_max_mm, dtype=float)
    if not (epsilon_mm >= 0.0 and math.isfinite(epsilon_mm)):
        raise ValueError(f"epsilon_mm must be finite and >= 0, got {epsilon_mm!r}")
    if _first_outside(c, lo, hi) is None:
        return c, 0
    with np.errstate(invalid="ignore"):
        below = (c < lo) & (c >= lo - epsilon_mm)
        above = (c > hi) & (c <= hi + epsilon_mm)
    changed = below | above
    out = c.copy()
    if changed.any():
        out = np.where(below, lo, np.where(above, hi, out))
    return out, int(np.count_nonzero(changed.any(axis=1)))


def check_command(
    planned_xyz: Any,
    command_xyz: Any,
    *,
    max_correction_mm: float,
    travel_min_mm: Any,
    travel_max_mm: Any,
    kinematics: Any = None,
    sample_lines: Any = None,
    travel_epsilon_mm: float = COMMAND_EPSILON_MM,
) -> None:
    """Raise CompensationError when the command is unsafe to send.

    Checks, in this order, each naming the first violating sample: the command
    is finite; ``|command - planned|`` (Euclidean, per sample) is at most
    ``max_correction_mm``; the command lies in the travel box (+-
    ``travel_epsilon_mm``); with ``kinematics``, every command point is reachable.

    Parameters
    ----------
    planned_xyz, command_xyz : array (n, 3)
        Planned and compensated nozzle positions, machine coordinates, mm.
    max_correction_mm : float
        The profile's ``safety.max_correction_mm``.
    travel_min_mm, travel_max_mm : (3,)
    kinematics : object with ``reachable``, optional
    sample_lines : array (n,) of int, optional
        G-code line of each sample (``Chunk.line``).
    travel_epsilon_mm : float

    Raises
    ------
    CompensationError
    """
    p = _as_points(planned_xyz, "planned_xyz")
    c = _as_points(command_xyz, "command_xyz")
    if p.shape != c.shape:
        raise ValueError(f"planned {p.shape} and command {c.shape} differ in shape")
    if not (max_correction_mm > 0.0):
        raise ValueError(f"max_correction_mm must be > 0, got {max_correction_mm!r}")
    finite = np.isfinite(c).all(axis=1) if not np.isfinite(c.sum()) else None  # a sum is finite only if all are
    if finite is not None and not finite.all():
        i = int(np.argmin(finite))
        raise CompensationError(
            f"the compensated command is not a finite number at t = sample {i} ({c[i].tolist()})",
            line=_line_of(sample_lines, i),
        )
    d = c - p
    d *= d
    dev2 = d[:, 0] + d[:, 1]  # column views: faster than a row reduction
    dev2 += d[:, 2]
    if dev2.shape[0] and not dev2.max() <= max_correction_mm * max_correction_mm:
        dev = np.sqrt(dev2)
        over = dev > max_correction_mm
        i = int(np.argmax(over))
        raise CompensationError(
            f"the compensation moves the nozzle {dev[i]:.4f} mm from the planned path "
            f"(at X{p[i, 0]:.3f} Y{p[i, 1]:.3f} Z{p[i, 2]:.3f}); the profile allows "
            f"{max_correction_mm:g} mm (safety.max_correction_mm): lower the speed or acceleration, or check the model",
            line=_line_of(sample_lines, i),
        )
    lo = np.asarray(travel_min_mm, dtype=float) - travel_epsilon_mm
    hi = np.asarray(travel_max_mm, dtype=float) + travel_epsilon_mm
    hit = _first_outside(c, lo, hi)
    if hit is not None:
        i, a = hit
        raise CompensationError(
            f"the compensated command reaches {_AXES[a]}{c[i, a]:.4f}, outside the travel "
            f"{_AXES[a]} {lo[a] + travel_epsilon_mm:g}..{hi[a] - travel_epsilon_mm:g} mm "
            f"(planned {_AXES[a]}{p[i, a]:.4f})",
            line=_line_of(sample_lines, i),
        )
    i = _first_unreachable(c, kinematics)
    if i is not None:
        raise CompensationError(
            f"the compensated command X{c[i, 0]:.4f} Y{c[i, 1]:.4f} Z{c[i, 2]:.4f} is outside the machine's reach",
            line=_line_of(sample_lines, i),
        )


def segment_rates(points_mm: Any, t_s: Any) -> tuple[np.ndarray, np.ndarray]:
    """Velocities of straight timed segments and the accelerations between them.

    Parameters
    ----------
    points_mm : array (n, 3)
        The segment end points in order (point 0 is where the first segment starts).
    t_s : array (n,)
        Their instants (strictly increasing).

    Returns
    -------
    vel_mm_s : ndarray (n-1, 3)
        Constant velocity of each segment.
    acc_mm_s2 : ndarray (n-2, 3)
        Velocity change at each junction divided by the time between the
        segments' midpoints (what a firmware executing the segments back to back
        must accelerate, per axis).
    """
    p = _as_points(points_mm, "points_mm")
    t = np.asarray(t_s, dtype=float).reshape(-1)
    if t.shape[0] != p.shape[0]:
        raise ValueError("points_mm and t_s differ in length")
    dt = np.diff(t)
    if (dt <= 0).any():
        raise ValueError("t_s must be strictly increasing")
    vel = np.diff(p, axis=0) / dt[:, None]
    if vel.shape[0] < 2:
        return vel, np.empty((0, 3))
    mid = 0.5 * (dt[1:] + dt[:-1])
    return vel, np.diff(vel, axis=0) / mid[:, None]


def check_firmware_limits(
    points_mm: Any,
    t_s: Any,
    *,
    velocity_mm_s: float,
    accel_mm_s2: float,
    segment_lines: Any = None,
    rel_tol: float = FIRMWARE_LIMIT_REL_TOL,
) -> None:
    """Raise PlanningError when the timed segments need more than the declared firmware limits.

    The speed of each segment (Euclidean) is compared with ``velocity_mm_s`` and
    the per-axis acceleration between consecutive segments (:func:`segment_rates`)
    with ``accel_mm_s2`` (the header's M201 X/Y value), each with a relative
    tolerance ``rel_tol`` for the rounding of the written coordinates and F.

    Parameters
    ----------
    segment_lines : array (n-1,) of int, optional
        Line (in the file the segments are in) of each segment, for the message.
    """
    vel, acc = segment_rates(points_mm, t_s)
    speed = np.sqrt(np.einsum("ij,ij->i", vel, vel))
    vmax = _with_tol(velocity_mm_s, rel_tol)
    if speed.size and (speed > vmax).any():
        i = int(np.argmax(speed > vmax))
        raise PlanningError(
            f"this segment runs at {speed[i]:.1f} mm/s, above the {velocity_mm_s:g} mm/s the header declares",
            line=_line_of(segment_lines, i),
        )
    amax = _with_tol(accel_mm_s2, rel_tol)
    if acc.size:
        peak = np.abs(acc).max(axis=1)
        if (peak > amax).any():
            i = int(np.argmax(peak > amax))
            a = int(np.argmax(np.abs(acc[i])))
            raise PlanningError(
                f"the junction after this segment needs {peak[i]:.0f} mm/s^2 on {_AXES[a]}, "
                f"above the {accel_mm_s2:g} mm/s^2 the header declares",
                line=_line_of(segment_lines, i),
            )


def _with_tol(bound: float, rel_tol: float) -> float:
    return bound * (1.0 + rel_tol)


def check_written_rates(
    rates: Any, chunk: Any, *, sample_period_s: float, compensated: bool, rel_tol: float = FIRMWARE_LIMIT_REL_TOL,
) -> None:
    """Raise when the G1s written so far need more speed or acceleration than the inserted firmware lines allow.

    The streaming form of :func:`check_firmware_limits`: ``rates``
    (:class:`gcode_fbs.output.chunk_writer.WrittenRates`) holds the peak segment speed
    and per-axis junction acceleration of everything written (as :func:`segment_rates`
    defines them) and the limits.  The line named is the source line executed at the
    planned instant of the peak (``chunk.line``, the chunk just written); the error is a
    :class:`~gcode_fbs.errors.CompensationError` when the command is ``compensated``, else a
    :class:`~gcode_fbs.errors.PlanningError`.
    """
    for value, bound, t, what, unit in (
        (rates.peak_speed_mm_s, rates.velocity_limit_mm_s, rates.peak_speed_t_s, "a speed", "mm/s"),
        (rates.peak_accel_mm_s2, rates.accel_limit_mm_s2, rates.peak_accel_t_s, "an acceleration (per axis)", "mm/s^2"),
    ):
        if value > _with_tol(bound, rel_tol):
            k = int(round(t / sample_period_s)) - chunk.start_index
            line = int(chunk.line[min(max(k, 0), len(chunk) - 1)]) or None
            err = CompensationError if compensated else PlanningError
            raise err(
                f"the timed G-code needs a {what} of {value:.0f} {unit} here, above the {bound:g} {unit} the inserted "
                "firmware lines allow: lower the speed or acceleration, or check the model",
                line=line,
            )


_V_RE = re.compile(r"planned limits \(profile\): ([0-9.eE+-]+) mm/s, ([0-9.eE+-]+) mm/s\^2")
_A_RE = re.compile(r"(?:M201 X|ACCEL>=)([0-9.eE+-]+)")
_VF_RE = re.compile(r"(?:M203 X|VELOCITY>=|M203 >= )([0-9.eE+-]+)")


def declared_limits(header_lines: list[str]) -> tuple[float, float]:
    """(velocity_mm_s, accel_mm_s2) the firmware must allow, as a gcode-fbs timed file's header declares.

    From the ``must hold:`` lines (``M201 X<a>`` / Klipper ``ACCEL>=<a>``,
    ``M203 X<v>`` / ``VELOCITY>=<v>``), else the ``planned limits`` line.

    Raises
    ------
    ValueError
        When the header does not state them.
    """
    v = a = None
    v_fw = a_fw = None
    for s in header_lines:
        m = _V_RE.search(s)
        if m:
            v, a = float(m.group(1)), float(m.group(2))
        if "must hold" in s:
            m = _A_RE.search(s)
            if m:
                a_fw = float(m.group(1))
            m = _VF_RE.search(s)
            if m:
                v_fw = float(m.group(1))
    v = v_fw if v_fw is not None else v
    a = a_fw if a_fw is not None else a
    if v is None or a is None:
        raise ValueError("the header does not declare the limits the firmware must allow")
    return v, a


def condition_number(matrix: Any, *, zero_column_rtol: float = 1e-12) -> float:
    """2-norm condition number ``s_max / s_min`` of the matrix's non-zero columns (inf if rank-deficient).

    Columns whose norm is below ``zero_column_rtol`` times the largest are left
    out: in an FBS window (Eq. B.2) they are basis functions that start after
    the window's last row and so are not solved for.
    """
    a = np.asarray(matrix, dtype=float)
    if a.ndim != 2 or a.size == 0 or not np.isfinite(a).all():
        return math.inf
    norms = np.linalg.norm(a, axis=0)
    a = a[:, norms > zero_column_rtol * norms.max()] if norms.max() > 0 else a[:, :0]
    if a.shape[1] == 0:
        return math.inf
    s = np.linalg.svd(a, compute_uv=False)
    if s[-1] <= 0.0 or a.shape[1] > a.shape[0]:
        return math.inf
    return float(s[0] / s[-1])


def check_conditioning(matrix: Any, *, max_condition: float = MAX_CONDITION, what: str = "FBS window", line: int | None = None) -> float:
    """Return the condition number of ``matrix``; raise CompensationError above ``max_condition``.

    Used on the filtered basis matrix ``N`` of an FBS window (Eq. 2.16 / B.3):
    a plant zero near a knot frequency makes a combination of B-splines nearly
    invisible at the output, and the least-squares solve would amplify it.
    """
    k = condition_number(matrix)
    if not k <= max_condition:
        raise CompensationError(
            f"{what} is ill-conditioned (condition number {k:.3g} > {max_condition:.3g}): a plant zero may sit near "
            "a knot frequency; change fbs.knot_spacing or the model",
            line=line,
        )
    return k


#: Largest worst-case amplification (infinity norm of the committed window gain,
#: mm of command per mm of target) an FBS window may have.  The shipped plants
#: give 43-262; a plant with zeros at the knot frequencies gives ~1e8.
MAX_WINDOW_GAIN = 1e4


def check_window_gain(gain: Any, *, max_gain: float = MAX_WINDOW_GAIN, what: str = "FBS window") -> float:
    """Return the window gain's infinity norm; raise CompensationError above ``max_gain``.

    The gain ``K`` maps a window's target to the coefficients it commits
    (Eq. B.3: ``p_C = K (x_dC - N_PC p_P)``).  Its row sums bound how much a
    target error of 1 mm can move the command, which is what matters for the
    committed coefficients (the condition number of the whole filtered basis also
    counts trailing columns that are never committed).
    """
    g = np.asarray(gain, dtype=float)
    amp = float(np.abs(g).sum(axis=1).max()) if g.size else 0.0
    if not amp <= max_gain:
        raise CompensationError(
            f"{what} would amplify the target {amp:.3g}x (limit {max_gain:.3g}x): a plant zero may sit near a "
            "knot frequency, so the least-squares solve is ill-conditioned; change fbs.knot_spacing or the model"
        )
    return amp


def guard_chunk(chunk: Any, profile: Any) -> int:
    """Apply every command check to one pipeline chunk before it is written.

    ``chunk`` is a :class:`gcode_fbs.planning.Chunk` (read: ``xyz_mm``,
    ``planned_xyz_mm``, ``line``); ``profile`` a loaded Profile (read:
    ``travel_min_mm``, ``travel_max_mm``, ``kind``, ``kinematics``,
    ``safety.max_correction_mm``).  In order:

    1. the planned path is inside the travel (delta: reachable), else PlanningError;
    2. when a compensator replaced the command (``planned_xyz_mm`` set), command
       samples outside the travel by at most ``max_correction_mm`` are clamped onto
       it (``chunk.xyz_mm`` is replaced; the planned path is inside, so the clamp
       only shortens the correction);
    3. :func:`check_command` on the result, else CompensationError.

    Returns
    -------
    int
        Number of command samples clamped onto the travel boundary.
    """
    planned = chunk.planned_xyz_mm if chunk.planned_xyz_mm is not None else chunk.xyz_mm
    kin = profile.kinematics if profile.kind == "delta" else None
    tmin, tmax = profile.travel_min_mm, profile.travel_max_mm
    check_planned(planned, travel_min_mm=tmin, travel_max_mm=tmax, kinematics=kin, sample_lines=chunk.line)
    if chunk.planned_xyz_mm is None:
        return 0
    bound = float(profile.safety.max_correction_mm)
    cmd, n = clamp_to_travel(chunk.xyz_mm, tmin, tmax, epsilon_mm=bound)
    if n:
        chunk.xyz_mm = cmd
    check_command(planned, cmd, max_correction_mm=bound, travel_min_mm=tmin, travel_max_mm=tmax,
                  kinematics=kin, sample_lines=chunk.line)
    return n
