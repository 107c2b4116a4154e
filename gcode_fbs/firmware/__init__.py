"""Models of what a printer's own firmware planner does with the G-code it is sent.

gcode-fbs writes timed G-code: many short G1 segments whose F makes each take its
scheduled time.  Whether the printer keeps that timing depends on its firmware's
planner (look-ahead depth, acceleration and junction rules, minimum segment time,
how fast lines arrive).  These models execute a move list the way the firmware
would and return the trajectory sampled at 1 kHz, so ``simulate --firmware`` can
report how much of the compensation survives.

>>> from gcode_fbs.firmware import execute
>>> t_s, xyz_mm = execute("klipper", [((10, 0, 0), 50.0)], limits)   # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from ..limits import MotionLimits
from .base import FirmwareRefusal, Plan, evaluate_plan, sample_plan
from .klipper import KlipperModel, KlipperSettings
from .marlin import MarlinModel, MarlinSettings

__all__ = [
    "FIRMWARES",
    "FirmwareRefusal",
    "KlipperModel",
    "KlipperSettings",
    "MarlinModel",
    "MarlinSettings",
    "Plan",
    "evaluate_plan",
    "execute",
    "firmware_limits",
    "run_timed_gcode",
    "get_model",
    "moves_from_events",
    "plan_moves",
    "timed_dwells",
    "timed_moves",
    "sample_plan",
]

#: Firmware name -> (model class, settings class).
FIRMWARES = {
    "marlin": (MarlinModel, MarlinSettings),
    "klipper": (KlipperModel, KlipperSettings),
}


def get_model(name: str, **settings: Any):
    """A firmware model by name (``marlin`` | ``klipper``), settings as keyword arguments.

    Raises
    ------
    ValueError
        For an unknown firmware or setting.
    """
    try:
        model_cls, settings_cls = FIRMWARES[name.lower()]
    except KeyError:
        raise ValueError(f"unknown firmware {name!r}; known: {', '.join(sorted(FIRMWARES))}") from None
    try:
        return model_cls(settings_cls(**settings))
    except TypeError as exc:
        raise ValueError(f"{name}: {exc}") from None


def execute(
    firmware: str,
    moves: Iterable[tuple[Sequence[float], float]],
    limits: MotionLimits,
    *,
    start_mm: Sequence[float] = (0.0, 0.0, 0.0),
    dt_s: float = 0.001,
    **settings: Any,
) -> tuple[np.ndarray, np.ndarray]:
    """Execute ``moves`` (``[(end_xyz_mm, feed_mm_s), ...]``) through a firmware model.

    Returns ``(t_s (N,), xyz_mm (N, 3))`` sampled every ``dt_s``.
    """
    return get_model(firmware, **settings).execute(moves, limits, start_mm=start_mm, dt_s=dt_s)


def moves_from_events(events: Iterable[Any]) -> tuple[list[tuple[tuple[float, float, float], float]], tuple]:
    """The XYZ move list of a reader event stream (``gcode_fbs.gcode.model.Move`` records).

    Returns ``(moves, start_mm)``: every move's machine end point and feed (mm/s), and
    the start of the first move.  E-only moves (no XYZ motion) are skipped; the
    firmware models plan XYZ only.
    """
    moves, start, _ = _move_list(events, with_e=False)
    return moves, start


def timed_moves(events: Iterable[Any]) -> tuple[list[tuple[tuple[float, float, float], float, float]], tuple, list[int]]:
    """The move list of a reader event stream with E: what a firmware is sent.

    Returns ``(moves, start_mm, lines)``: every move's machine end point, feed (mm/s)
    and E distance (``end_e - start_e``), E-only moves included (moves with neither
    XYZ nor E motion are left out), the start of the first move, and each move's
    1-based source line.
    """
    return _move_list(events, with_e=True)


def timed_dwells(events: Iterable[Any]) -> list[tuple[int, float]]:
    """The dwells (``G4``: ``Stop`` events with ``reason == "dwell"``) of a timed file's events, as
    ``(m, dwell_s)``: ``m`` the number of :func:`timed_moves` moves before it (what ``MarlinModel.plan`` takes)."""
    dwells: list[tuple[int, float]] = []
    _move_list(events, with_e=True, dwells=dwells)
    return dwells


def _move_list(events: Iterable[Any], *, with_e: bool, dwells: list | None = None,
               corner: list | None = None) -> tuple[list, tuple, list[int]]:
    """``(moves, start_mm, lines)`` of the events with an end, a feed and a start: ``(end, feed, de)``
    per move with ``with_e`` (E-only moves kept), else ``(end, feed)`` (moves without XYZ motion left out).
    With ``dwells`` (a list), each dwell's ``(moves before it, dwell_s)`` is appended to it; with ``corner``
    (a list), the square corner velocity (mm/s) each move is made under: the last ``SET_VELOCITY_LIMIT
    SQUARE_CORNER_VELOCITY`` before it (Klipper's ``toolhead.Move.__init__`` takes the toolhead's junction
    deviation of that moment); NaN before the file sets one."""
    moves: list = []
    lines: list[int] = []
    start = None
    scv = float("nan")
    for ev in events:
        if corner is not None:
            values = getattr(ev, "values", None)
            if isinstance(values, dict) and "square_corner_velocity_mm_s" in values:
                scv = float(values["square_corner_velocity_mm_s"])
        if dwells is not None and getattr(ev, "reason", None) == "dwell":
            dwells.append((len(moves), float(getattr(ev, "dwell_s", 0.0) or 0.0)))
            continue
        end = getattr(ev, "end", None)
        feed = getattr(ev, "feed_mm_s", None)
        st = getattr(ev, "start", None)
        if end is None or feed is None or st is None:
            continue
        if start is None:
            start = (float(st[0]), float(st[1]), float(st[2]))
        de = float(end[3]) - float(st[3]) if with_e and len(end) > 3 and len(st) > 3 else 0.0
        if (end[0], end[1], end[2]) == (st[0], st[1], st[2]) and de == 0.0:
            continue
        xyz = (float(end[0]), float(end[1]), float(end[2]))
        moves.append((xyz, float(feed), de) if with_e else (xyz, float(feed)))
        lines.append(int(getattr(ev, "line", 0) or 0))
        if corner is not None:
            corner.append(scv)
    return moves, (start if start is not None else (0.0, 0.0, 0.0)), lines


def plan_moves(firmware: str, moves: Sequence, limits: MotionLimits, *, start_mm: Sequence[float] = (0.0, 0.0, 0.0),
               dwells: Sequence[tuple[int, float]] = (), corner_velocity_mm_s: np.ndarray | None = None,
               **settings: Any) -> tuple[Plan, FirmwareRefusal | None]:
    """Plan ``moves`` with a firmware model; a refusal stops the run there.

    Returns ``(plan, refusal)``: on a refusal, the plan of what the firmware executed
    before it stopped (empty if it refused the first move) and the refusal; else the
    whole plan and None.  ``dwells`` (``G4``: ``(moves before it, s)``) are executed by the Marlin
    model (Klipper's is not given them: the writer writes no G4 for Klipper).
    """
    model = get_model(firmware, **settings)
    try:
        if dwells and isinstance(model, MarlinModel):
            return model.plan(moves, limits, start_mm=start_mm, dwells=dwells), None
        if corner_velocity_mm_s is not None and isinstance(model, KlipperModel):
            return model.plan(moves, limits, start_mm=start_mm, corner_velocity_mm_s=corner_velocity_mm_s), None
        return model.plan(moves, limits, start_mm=start_mm), None
    except FirmwareRefusal as ref:
        before = ref.plan if ref.plan is not None else model.plan([], limits, start_mm=start_mm)
        return before, ref


def firmware_limits(base: MotionLimits, events: Iterable[Any] = (), *, accel_mm_s2: float | None = None,
                    velocity_mm_s: float | None = None, keep_file_limits: bool = True) -> MotionLimits:
    """The limits a firmware runs a timed G-code file with.

    Parameters
    ----------
    base : MotionLimits
        The machine's configured limits (e.g. the profile's).
    events : iterable of reader events, optional
        The timed file's events; with ``keep_file_limits`` the ``LimitChange`` records
        (M201/M203/M204/M205/SET_VELOCITY_LIMIT) before the first move apply on top,
        as on a printer.  Later ones are not modelled (one limit set per run).
    accel_mm_s2, velocity_mm_s : float, optional
        Path and per-axis X/Y acceleration and feed limits to set first (what the
        writer's inserted M201/M204/M203 or SET_VELOCITY_LIMIT lines demand).
    """
    lim = base
    if accel_mm_s2 is not None:
        lim = lim.with_values(accel_mm_s2=accel_mm_s2, accel_x_mm_s2=accel_mm_s2, accel_y_mm_s2=accel_mm_s2)
    if velocity_mm_s is not None:
        lim = lim.with_values(velocity_mm_s=velocity_mm_s, velocity_x_mm_s=velocity_mm_s, velocity_y_mm_s=velocity_mm_s)
    if keep_file_limits:
        from ..limits import MotionLimits as _ML  # noqa: PLC0415

        names = set(_ML.__dataclass_fields__)
        for ev in events:
            if getattr(ev, "end", None) is not None and getattr(ev, "feed_mm_s", None) is not None:
                break  # the first move
            values = getattr(ev, "values", None)
            if isinstance(values, dict) and hasattr(ev, "command"):
                vals = {k: float(v) for k, v in values.items() if k in names}
                if vals:
                    lim = lim.with_values(**vals)
    return lim


def run_timed_gcode(
    events: Iterable[Any],
    firmware: str,
    limits: MotionLimits,
    *,
    dt_s: float = 0.001,
    rest_before_s: float = 0.0,
    **settings: Any,
) -> tuple[np.ndarray, np.ndarray, Plan]:
    """Execute a timed G-code file's events (E included) through a firmware model.

    Returns ``(t_s, xyz_mm, plan)``: the firmware's trajectory sampled every ``dt_s``,
    preceded by ``rest_before_s`` at the start position (a plant simulated from rest
    then starts settled), and the firmware's plan (``plan.stall_s``,
    ``plan.info['slowed']`` for Marlin, ...).  If the firmware refuses a move, the
    run stops there: ``plan.info['refused']`` is ``{"index", "line", "message"}``
    (the trajectory then holds still at the last executed point).  The file's ``G4`` lines are
    executed by the Marlin model (:meth:`MarlinModel.plan`'s ``dwells``; ``plan.info['dwells']``, as
    :func:`timed_dwells`).
    """
    events = list(events)
    dwells: list[tuple[int, float]] = []
    scv: list = []
    moves, start, lines = _move_list(events, with_e=True, dwells=dwells, corner=scv)  # timed_moves, timed_dwells
    corner = np.asarray(scv, float) if firmware.lower() == "klipper" else None
    plan, refusal = plan_moves(firmware, moves, limits, start_mm=start, dwells=dwells, corner_velocity_mm_s=corner,
                               **settings)
    plan.info["moves"] = len(moves)
    plan.info["lines"] = lines
    plan.info["dwells"] = dwells
    plan.info["timed_moves"] = (moves, start)  # :func:`timed_moves`' list and start, with ``lines`` above
    if refusal is not None:
        plan.info["refused"] = {"index": refusal.index, "line": lines[refusal.index] if lines else None,
                                "message": refusal.message}
    t, xyz = sample_plan(plan, dt_s)
    if len(plan.geometry) == 0:
        xyz = np.repeat(np.asarray([start], float), t.size, axis=0)
    n_pre = int(round(rest_before_s / dt_s))
    if n_pre > 0:
        xyz = np.vstack([np.repeat(xyz[:1], n_pre, axis=0), xyz])
        t = np.arange(xyz.shape[0]) * dt_s
    return t, xyz, plan
