"""A model of Klipper's toolhead look-ahead executing a stream of G1 moves.

What is modelled (Klipper ``toolhead.py``: ``Move.calc_junction`` and the look-ahead
queue's flush; ``minimum_cruise_ratio`` form, Klipper >= 0.12):

- Each move: cruise speed ≤ the requested feed and ``max_velocity`` (per-axis limits
  scale it along the move, as the kinematics' ``check_move`` does for Z), acceleration
  ``max_accel`` (per-axis limits scale it likewise).
- Junctions: ``square_corner_velocity`` sets a virtual junction deviation
  ``JD = scv^2 (sqrt(2) - 1) / a``; the junction speed is
  ``v^2 = min(R · JD · a_prev, R · JD · a_next, centripetal limits)`` with
  ``R = sin(θ/2) / (1 - sin(θ/2))``, where the centripetal limits require the
  approximating circle to touch each move no further than its middle:
  ``v^2 <= delta_v2 · tan(θ/2) / 4`` with ``delta_v2 = 2 a L``.  Also capped by both
  cruise speeds and by what the previous move can reach.
- ``minimum_cruise_ratio`` (default 0.5; ``max_accel_to_decel = a (1 - ratio)``):
  a second, "smoothed" speed profile computed with the reduced acceleration bounds
  the peak of every accelerate-then-decelerate hill, so short zig-zags do not reach
  the full speed a pure trapezoid would.
- Look-ahead depth: unbounded in effect (the host plans seconds ahead and commits a
  move only once a later peak is known), so the whole move list is planned at once;
  the machine is at rest before the first and after the last move.
- No minimum segment time and no buffer starvation (the host streams from its own
  file); no stalls.

- The extruder's rules (``kinematics/extruder.py`` ``PrinterExtruder.check_move`` and
  ``calc_junction``, ``toolhead.py`` ``Move.__init__`` / ``limit_speed``): a move
  without XYZ motion is extrude-only: its length is ``|E|``, its speed the requested
  feed (not capped by ``max_velocity``), it starts and ends at rest (no junction with
  its neighbours).  An extrude-only move, or a move without X/Y motion, or a
  retraction (E per mm ``axis_r < 0``) is limited to ``max_extrude_only_velocity /
  |axis_r|`` and ``max_extrude_only_accel / |axis_r|``, and refused when longer than
  ``max_extrude_only_distance``; a move with X/Y motion whose ``axis_r`` exceeds
  ``max_extrude_ratio = max_extrude_cross_section / filament_area`` is refused unless
  its E is at most ``nozzle_diameter * max_extrude_ratio``.  A refusal stops the
  print there (:class:`~.base.FirmwareRefusal`, with Klipper's message).  A junction
  whose E-per-mm changes by ``Δr`` is capped at ``instantaneous_corner_velocity / |Δr|``.

Not modelled: input shaping (must be off for compensated G-code), pressure advance,
step compression (``max_stepper_error`` ≈ 25 µs), ``min_extrude_temp``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from ..limits import MotionLimits
from .base import FirmwareRefusal, Plan, block_speed_and_accel, build_geometry, jd_factor, junction_cos, sample_plan

#: The acceleration Klipper gives an extrude-only move before the extruder limits it (``Move.__init__``).
EXTRUDE_ONLY_ACCEL_MM_S2 = 99999999.9
#: Below this much XYZ motion a move is extrude-only (``Move.__init__``: ``move_d < .000000001``).
KLIPPER_MIN_MOVE_MM = 1e-9


@dataclass(frozen=True)
class KlipperSettings:
    """Printer settings of the Klipper model.

    Attributes
    ----------
    minimum_cruise_ratio : float
        ``[printer] minimum_cruise_ratio`` (0.5), in [0, 1).  ``None`` on
        ``square_corner_velocity`` means "take it from the limits".
    square_corner_velocity_mm_s : float or None
        Overrides ``limits.square_corner_velocity_mm_s`` when given.
    nozzle_diameter_mm, filament_diameter_mm : float
        ``[extruder] nozzle_diameter`` / ``filament_diameter`` (0.4, 1.75 here; Klipper
        requires both in printer.cfg).
    max_extrude_cross_section_mm2 : float or None
        ``max_extrude_cross_section``; None: Klipper's default ``4 * nozzle_diameter^2``.
    max_extrude_only_velocity_mm_s, max_extrude_only_accel_mm_s2 : float or None
        None: Klipper's defaults, ``max_velocity`` / ``max_accel`` of ``[printer]`` times
        ``4 nozzle^2 / filament_area`` (the default extrude ratio); ``[printer]`` is taken
        as the limits the model is given unless ``printer_velocity_mm_s`` /
        ``printer_accel_mm_s2`` say otherwise (printer.cfg, not a later SET_VELOCITY_LIMIT).
    max_extrude_only_distance_mm : float
        ``max_extrude_only_distance`` (50).
    instantaneous_corner_velocity_mm_s : float
        ``instantaneous_corner_velocity`` (1).
    """

    minimum_cruise_ratio: float = 0.5
    square_corner_velocity_mm_s: float | None = None
    nozzle_diameter_mm: float = 0.4
    filament_diameter_mm: float = 1.75
    max_extrude_cross_section_mm2: float | None = None
    max_extrude_only_velocity_mm_s: float | None = None
    max_extrude_only_accel_mm_s2: float | None = None
    max_extrude_only_distance_mm: float = 50.0
    instantaneous_corner_velocity_mm_s: float = 1.0
    printer_velocity_mm_s: float | None = None
    printer_accel_mm_s2: float | None = None

    def __post_init__(self) -> None:
        if not (0.0 <= self.minimum_cruise_ratio < 1.0):
            raise ValueError("minimum_cruise_ratio must be in [0, 1)")
        if not (self.nozzle_diameter_mm > 0 and self.filament_diameter_mm >= self.nozzle_diameter_mm):
            raise ValueError("nozzle_diameter_mm must be > 0 and filament_diameter_mm >= it (Klipper's bounds)")
        for name in ("max_extrude_cross_section_mm2", "max_extrude_only_velocity_mm_s",
                     "max_extrude_only_accel_mm_s2", "printer_velocity_mm_s", "printer_accel_mm_s2"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ValueError(f"{name} must be > 0")
        if self.max_extrude_only_distance_mm < 0 or self.instantaneous_corner_velocity_mm_s < 0:
            raise ValueError("max_extrude_only_distance_mm and instantaneous_corner_velocity_mm_s must be >= 0")

    @property
    def filament_area_mm2(self) -> float:
        return math.pi * (self.filament_diameter_mm * 0.5) ** 2

    @property
    def max_extrude_ratio(self) -> float:
        """``max_extrude_cross_section / filament_area`` (extruder.py)."""
        cross = self.max_extrude_cross_section_mm2
        if cross is None:
            cross = 4.0 * self.nozzle_diameter_mm**2
        return cross / self.filament_area_mm2

    def extrude_only_limits(self, limits: MotionLimits) -> tuple[float, float]:
        """``(max_extrude_only_velocity, max_extrude_only_accel)``, Klipper's defaults where unset."""
        def_ratio = 4.0 * self.nozzle_diameter_mm**2 / self.filament_area_mm2
        v_cfg = self.printer_velocity_mm_s if self.printer_velocity_mm_s is not None else limits.velocity_mm_s
        a_cfg = self.printer_accel_mm_s2 if self.printer_accel_mm_s2 is not None else limits.accel_mm_s2
        v = self.max_extrude_only_velocity_mm_s
        a = self.max_extrude_only_accel_mm_s2
        return (float(v if v is not None else v_cfg * def_ratio), float(a if a is not None else a_cfg * def_ratio))


def check_extrusion(e_mm: float, move_d_mm: float, xy_moves: bool, settings: KlipperSettings,
                    max_e_velocity_mm_s: float, max_e_accel_mm_s2: float) -> tuple[str | None, float, float]:
    """Klipper's ``PrinterExtruder.check_move`` for one move (``kinematics/extruder.py``).

    ``e_mm``: the move's E distance (non-zero); ``move_d_mm``: its length (XYZ, or |E|
    if extrude-only); ``xy_moves``: whether X or Y move.  Returns ``(refusal message or
    None, speed cap, acceleration cap)`` (``inf`` where the move is not limited).
    """
    axis_r = e_mm / move_d_mm
    if not xy_moves or axis_r < 0.0:
        # Extrude-only move (or retraction): limit accel and velocity.
        if abs(e_mm) > settings.max_extrude_only_distance_mm:
            return ("Extrude only move too long (%.3fmm vs %.3fmm)\n"
                    "See the 'max_extrude_only_distance' config option for details"
                    % (e_mm, settings.max_extrude_only_distance_mm)), math.inf, math.inf
        inv = 1.0 / abs(axis_r)
        return None, max_e_velocity_mm_s * inv, max_e_accel_mm_s2 * inv
    ratio = settings.max_extrude_ratio
    if axis_r > ratio:
        if e_mm <= settings.nozzle_diameter_mm * ratio:
            return None, math.inf, math.inf  # Klipper permits a tiny amount extruded
        area = axis_r * settings.filament_area_mm2
        return ("Move exceeds maximum extrusion (%.3fmm^2 vs %.3fmm^2)\n"
                "See the 'max_extrude_cross_section' config option for details"
                % (area, ratio * settings.filament_area_mm2)), math.inf, math.inf
    return None, math.inf, math.inf


def junction_deviation_mm(square_corner_velocity_mm_s: float, accel_mm_s2: float) -> float:
    """Klipper's virtual junction deviation ``scv^2 (sqrt(2) - 1) / a``."""
    return square_corner_velocity_mm_s**2 * (math.sqrt(2.0) - 1.0) / accel_mm_s2


def junction_speed_sq(
    prev_unit: np.ndarray,
    unit: np.ndarray,
    prev_accel_mm_s2: float,
    accel_mm_s2: float,
    prev_length_mm: float,
    length_mm: float,
    square_corner_velocity_mm_s: float,
    max_accel_mm_s2: float,
) -> float:
    """Klipper's geometric junction limit ``v^2`` between two moves (before speed caps).

    ``max_accel_mm_s2`` is the toolhead's configured acceleration, from which the
    virtual junction deviation is derived (it is fixed per toolhead, not per move).
    """
    cos_t = junction_cos(prev_unit, unit)
    if cos_t > 0.999999:
        return 0.0  # a reversal: calc_junction returns, max_start_v2 stays 0
    cos_t = max(cos_t, -0.999999)  # straight on: as calc_junction clips it (a finite limit, ~0 for a tiny corner speed)
    sin_h = math.sqrt(max(0.5 * (1.0 - cos_t), 0.0))
    cos_h = math.sqrt(max(0.5 * (1.0 + cos_t), 0.0))
    jd = junction_deviation_mm(square_corner_velocity_mm_s, max_accel_mm_s2)
    r = jd_factor(cos_t)
    quarter_tan = 0.25 * sin_h / cos_h
    return min(
        r * jd * accel_mm_s2,
        r * jd * prev_accel_mm_s2,
        2.0 * accel_mm_s2 * length_mm * quarter_tan,
        2.0 * prev_accel_mm_s2 * prev_length_mm * quarter_tan,
    )


def lookahead(
    max_start_v2: np.ndarray,
    max_smoothed_v2: np.ndarray,
    max_cruise_v2: np.ndarray,
    delta_v2: np.ndarray,
    smooth_delta_v2: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start, cruise and end speeds² of every move, stopping after the last one.

    One backward sweep.  ``start`` is limited by the junction and by what the move can
    decelerate from; the smoothed profile (``smooth_delta_v2`` from the reduced
    acceleration) finds each hill's peak, which caps the cruise of every move on the
    hill: moves before the peak (accelerating) and after it (decelerating, resolved
    once the peak is found).
    """
    n = max_start_v2.size
    start = np.zeros(n)
    cruise = np.zeros(n)
    end = np.zeros(n)
    next_end = 0.0
    next_smooth = 0.0
    peak = 0.0
    downhill: list[tuple[int, float, float]] = []  # (move, start_v2, end_v2) awaiting their peak
    for i in range(n - 1, -1, -1):
        reach = next_end + delta_v2[i]
        s = min(max_start_v2[i], reach)
        sm_reach = next_smooth + smooth_delta_v2[i]
        sm = min(max_smoothed_v2[i], sm_reach)
        if sm < sm_reach:
            # The smoothed profile accelerates on this move.
            if sm + smooth_delta_v2[i] > next_smooth or downhill:
                # ... and its hill tops here: the apex of the reduced-acceleration triangle.
                peak = min(max_cruise_v2[i], 0.5 * (sm + sm_reach))
                cap = peak
                for k, ks, ke in reversed(downhill):  # from the peak onwards in time
                    cap = min(cap, ks)
                    start[k] = min(ks, cap)
                    cruise[k] = cap
                    end[k] = min(ke, cap)
                downhill.clear()
            c = min(0.5 * (s + reach), max_cruise_v2[i], peak)
            start[i] = min(s, c)
            cruise[i] = c
            end[i] = min(next_end, c)
        else:
            downhill.append((i, s, next_end))
        next_end = s
        next_smooth = sm
    if downhill:  # only if the first move could not accelerate at all (zero-length input)
        for k, ks, ke in downhill:
            start[k], cruise[k], end[k] = ks, ks, min(ke, ks)
    return start, cruise, end


def extrusion_refusals(moves: Sequence, limits: MotionLimits, settings: KlipperSettings | None = None, *,
                       start_mm: Sequence[float] = (0.0, 0.0, 0.0)) -> list[tuple[int, str]]:
    """Every move Klipper's extruder check would refuse, as ``(move index, message)``.

    The firmware stops at the first (:meth:`KlipperModel.plan` raises it); this lists
    them all, each judged on its own, for a report.
    """
    cfg = settings or KlipperSettings()
    geom = build_geometry(moves, start_mm, min_move_mm=KLIPPER_MIN_MOVE_MM)
    max_e_v, max_e_a = cfg.extrude_only_limits(limits)
    out = []
    for k in np.nonzero(geom.e_mm != 0.0)[0]:
        xy = bool(geom.unit[k, 0] != 0.0 or geom.unit[k, 1] != 0.0)
        msg, _, _ = check_extrusion(float(geom.e_mm[k]), float(geom.length_mm[k]), xy, cfg, max_e_v, max_e_a)
        if msg is not None:
            out.append((int(geom.source[k]), msg))
    return out


class KlipperModel:
    """Klipper's toolhead planner as a function of the moves it is fed."""

    name = "klipper"

    def __init__(self, settings: KlipperSettings | None = None):
        self.settings = settings or KlipperSettings()

    def plan(
        self,
        moves: Iterable[tuple[Sequence[float], float]],
        limits: MotionLimits,
        *,
        start_mm: Sequence[float] = (0.0, 0.0, 0.0),
        corner_velocity_mm_s: np.ndarray | None = None,
    ) -> Plan:
        """Plan the moves with Klipper's rules; return the executed trapezoids.

        ``limits``: ``velocity_mm_s`` / ``accel_mm_s2`` are ``max_velocity`` /
        ``max_accel`` (or ``SET_VELOCITY_LIMIT``), per-axis fields the kinematics'
        limits, ``square_corner_velocity_mm_s`` the corner speed.  ``corner_velocity_mm_s``
        (one per move, NaN: the corner speed above): the square corner velocity each move was
        made under (``Move.__init__`` keeps the toolhead's junction deviation of that moment,
        and ``calc_junction`` takes both moves' terms; here the smaller corner velocity of the
        two stands for both, exact when they are equal or one is 0).
        """
        cfg = self.settings
        moves = list(moves)
        scv = (
            cfg.square_corner_velocity_mm_s
            if cfg.square_corner_velocity_mm_s is not None
            else limits.square_corner_velocity_mm_s
        )
        geom = build_geometry(moves, start_mm, min_move_mm=KLIPPER_MIN_MOVE_MM)
        K = len(geom)
        scv_k = np.full(K, float(scv))
        if corner_velocity_mm_s is not None and K:
            per = np.asarray(corner_velocity_mm_s, float)[np.asarray(geom.source, np.int64)]
            scv_k = np.where(np.isnan(per), scv_k, per)
        v_cruise, acc = block_speed_and_accel(geom, limits)
        L = geom.length_mm
        eo = geom.extrude_only
        # Extrude-only moves: the requested speed, Klipper's huge acceleration (Move.__init__).
        v_cruise = np.where(eo, geom.feed_mm_s, v_cruise)
        acc = np.where(eo, EXTRUDE_ONLY_ACCEL_MM_S2, acc)
        e_r = geom.e_mm / np.where(L > 0, L, 1.0)  # axes_r of E
        max_e_v, max_e_a = cfg.extrude_only_limits(limits)
        limited = np.zeros(K, bool)
        for k in np.nonzero(geom.e_mm != 0.0)[0]:
            xy = bool(geom.unit[k, 0] != 0.0 or geom.unit[k, 1] != 0.0)
            msg, v_cap, a_cap = check_extrusion(float(geom.e_mm[k]), float(L[k]), xy, cfg, max_e_v, max_e_a)
            if msg is not None:
                src = int(geom.source[k])
                before = self.plan(moves[:src], limits, start_mm=start_mm) if src else None
                raise FirmwareRefusal(src, msg, before)
            if v_cap < math.inf:
                limited[k] = True
                v_cruise[k] = min(v_cruise[k], v_cap)  # Move.limit_speed
                acc[k] = min(acc[k], a_cap)
        max_accel = float(limits.accel_mm_s2)
        accel_to_decel = max_accel * (1.0 - cfg.minimum_cruise_ratio)
        max_cruise_v2 = v_cruise**2
        delta_v2 = 2.0 * acc * L
        smooth_delta_v2 = np.minimum(2.0 * accel_to_decel * L, delta_v2)
        max_start_v2 = np.zeros(K)
        max_smoothed_v2 = np.zeros(K)
        icv = cfg.instantaneous_corner_velocity_mm_s
        for i in range(1, K):
            if eo[i] or eo[i - 1]:
                continue  # calc_junction: no junction with an extrude-only move (it starts / ends at rest)
            v2 = min(max_cruise_v2[i], max_cruise_v2[i - 1], max_start_v2[i - 1] + delta_v2[i - 1])
            diff_r = e_r[i] - e_r[i - 1]
            if diff_r:  # PrinterExtruder.calc_junction
                v2 = min(v2, (icv / abs(diff_r)) ** 2)
            v2 = min(
                v2,
                junction_speed_sq(
                    geom.unit[i - 1], geom.unit[i], acc[i - 1], acc[i], L[i - 1], L[i], min(scv_k[i - 1], scv_k[i]),
                    max_accel
                ),
            )
            max_start_v2[i] = v2
            max_smoothed_v2[i] = min(v2, max_smoothed_v2[i - 1] + smooth_delta_v2[i - 1])
        s2, c2, e2 = lookahead(max_start_v2, max_smoothed_v2, max_cruise_v2, delta_v2, smooth_delta_v2)
        v0 = np.sqrt(s2)
        vc = np.sqrt(c2)
        v1 = np.sqrt(e2)
        # Durations, then the start time line (no stalls).
        ta = np.maximum(vc - v0, 0.0) / acc
        td = np.maximum(vc - v1, 0.0) / acc
        d_cr = np.maximum(L - (vc + v0) * 0.5 * ta - (vc + v1) * 0.5 * td, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            tc = np.where(vc > 0, d_cr / np.where(vc > 0, vc, 1.0), 0.0)
        dur = ta + tc + td
        t_start = np.concatenate(([0.0], np.cumsum(dur)[:-1])) if K else np.zeros(0)
        info = {
            "max_start_mm_s": np.sqrt(max_start_v2),
            "max_smoothed_mm_s": np.sqrt(max_smoothed_v2),
            "accel_to_decel_mm_s2": accel_to_decel,
            "junction_deviation_mm": junction_deviation_mm(scv, max_accel),
            "extrude_limited": limited,
        }
        return Plan(geom, t_start, v0, vc, v1, acc, np.sqrt(max_cruise_v2), info)

    def execute(
        self,
        moves: Iterable[tuple[Sequence[float], float]],
        limits: MotionLimits,
        *,
        start_mm: Sequence[float] = (0.0, 0.0, 0.0),
        dt_s: float = 0.001,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The trajectory Klipper makes of ``moves``, sampled every ``dt_s`` (default 1 kHz)."""
        return sample_plan(self.plan(moves, limits, start_mm=start_mm), dt_s)
