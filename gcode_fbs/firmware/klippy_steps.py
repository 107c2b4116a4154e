"""Decode Klipper's MCU step commands into motor positions and XY motion (numpy in/out).

Klipper's host (klippy) sends each stepper its steps as ``queue_step oid interval
count add`` blocks on the MCU clock: step ``k`` (0-based) of a block comes at

    t_k = t_last + interval * (k + 1) + add * k * (k + 1) / 2

(the MCU adds ``interval`` for the first step, then grows the interval by ``add``
after each step), where ``t_last`` is the stepper's previous step, or the clock of
its last ``reset_step_clock``.  ``set_next_step_dir dir`` sets the direction of the
steps that follow (1 = the coordinate increases, for a dir pin without ``!``).  Text
in, arrays out: the lines are those of klippy's ``parsedump.py``; nothing here
opens a file or runs klippy (``tests/klippy_harness.py`` does).

Step counts become positions with Klipper's corexy map (stepper_x = A = X + Y,
stepper_y = B = X - Y, so X = (A + B)/2, Y = (A - B)/2): the H-frame of Eq. 2.3 up
to the motors' sign and the pulley radius.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

__all__ = ["StepperSteps", "parse_step_commands", "queue_step_ticks", "step_counts_at", "crossing_positions_at",
           "corexy_xy_mm", "sample_times_s"]

_CLOCK_WRAP = 1 << 32
_QUEUE = re.compile(r"queue_step oid=(\d+) interval=(\d+) count=(\d+) add=(-?\d+)")
_DIR = re.compile(r"set_next_step_dir oid=(\d+) dir=(\d+)")
_RESET = re.compile(r"reset_step_clock oid=(\d+) clock=(\d+)")
_CONFIG = re.compile(r"config_stepper oid=(\d+) step_pin=(\S+)")


@dataclass
class StepperSteps:
    """One stepper's steps: MCU clock ticks (int64, non-decreasing) and directions (+1/-1, int8)."""

    oid: int
    step_pin: str
    ticks: np.ndarray
    direction: np.ndarray

    @property
    def net_steps(self) -> int:
        return int(self.direction.astype(np.int64).sum())


def queue_step_ticks(last_tick: int, interval: int, count: int, add: int) -> np.ndarray:
    """The clock of each step of one ``queue_step`` block (int64, (count,))."""
    k = np.arange(count, dtype=np.int64)
    return last_tick + interval * (k + 1) + add * k * (k + 1) // 2


def _unwrap(clock32: int, reference: int) -> int:
    """The 64-bit clock nearest ``reference`` whose low 32 bits are ``clock32``."""
    c = (reference & ~(_CLOCK_WRAP - 1)) | clock32
    if c < reference - _CLOCK_WRAP // 2:
        c += _CLOCK_WRAP
    elif c > reference + _CLOCK_WRAP // 2:
        c -= _CLOCK_WRAP
    return c


def parse_step_commands(lines: Iterable[str], invert_dir: dict[int, bool] | None = None) -> dict[int, StepperSteps]:
    """Every stepper's steps from the MCU command stream, in the order klippy sent it.

    ``invert_dir``: oids whose dir pin is inverted (``!`` in printer.cfg), so that
    ``dir=0`` means the coordinate increases.  A ``reset_step_clock`` clock (32 bits
    on the wire) is unwrapped against the latest step time of any stepper so far.
    """
    invert_dir = invert_dir or {}
    pins: dict[int, str] = {}
    last: dict[int, int] = {}
    cur_dir: dict[int, int] = {}
    times: dict[int, list[np.ndarray]] = {}
    dirs: dict[int, list[np.ndarray]] = {}
    latest = 0
    for ln in lines:
        m = _QUEUE.search(ln)
        if m:
            oid, interval, count, add = map(int, m.groups())
            if count == 0:
                continue
            start = last.get(oid, 0)
            if count == 1 and start + interval < latest - _CLOCK_WRAP // 2:
                # a step far after the stepper's last (stepcompress.c stepcompress_flush_far: one step, interval
                # = abs_step_clock - last_step_clock, 32 bits on the wire, the message held back to its own
                # clock): the MCU's 32-bit timer takes it modulo 2^32, so the step is the one nearest the
                # steps of the other steppers sent around it (a Z step after a layer of over 86 s at 50 MHz
                # came 86 s early per wrap: 5 wraps, 429.5 s, on the Cura prism's second layer)
                start += (latest - start - interval + _CLOCK_WRAP // 2) // _CLOCK_WRAP * _CLOCK_WRAP
            ts = queue_step_ticks(start, interval, count, add)
            times.setdefault(oid, []).append(ts)
            dirs.setdefault(oid, []).append(np.full(count, cur_dir.get(oid, 1), np.int8))
            last[oid] = int(ts[-1])
            latest = max(latest, last[oid])
            continue
        m = _DIR.search(ln)
        if m:
            oid, d = int(m.group(1)), int(m.group(2))
            cur_dir[oid] = 1 if (d == 1) != bool(invert_dir.get(oid, False)) else -1
            continue
        m = _RESET.search(ln)
        if m:
            oid = int(m.group(1))
            last[oid] = _unwrap(int(m.group(2)), latest)
            continue
        m = _CONFIG.search(ln)
        if m:
            pins[int(m.group(1))] = m.group(2)
    out = {}
    for oid in sorted(set(pins) | set(times)):
        t = np.concatenate(times[oid]) if oid in times else np.zeros(0, np.int64)
        d = np.concatenate(dirs[oid]) if oid in dirs else np.zeros(0, np.int8)
        out[oid] = StepperSteps(oid, pins.get(oid, "?"), t, d)
    return out


def step_counts_at(steps: StepperSteps, ticks: np.ndarray) -> np.ndarray:
    """The stepper's step count (relative to its start, int64) just after each of ``ticks``."""
    cum = np.concatenate([[0], np.cumsum(steps.direction, dtype=np.int64)])
    return cum[np.searchsorted(steps.ticks, np.asarray(ticks), side="right")]


def crossing_positions_at(steps: StepperSteps, ticks: np.ndarray) -> np.ndarray:
    """The motion the steps encode, in steps (float): linear in time between half-step crossings.

    A step is made where the commanded position crosses a half-step boundary (as
    Klipper's itersolve and gcode_fbs.output.steps both do), so the step that brings the
    count to ``c`` in direction ``d`` marks the instant the position was ``c - d/2``.
    Between steps the position is interpolated linearly.  Where the steps pause (a gap
    over twice the interval before it, and at both ends) the motion is taken to rest on
    the count ``c`` itself, reached ``h`` after the last step and left ``h`` before the
    next, ``h`` the smaller of that interval and half the gap: a motion that stops
    within half a step of ``c``.
    """
    t = np.asarray(steps.ticks, dtype=np.int64)
    q = np.asarray(ticks, dtype=float)
    if t.size == 0:
        return np.zeros(q.shape)
    d = steps.direction.astype(np.int64)
    count = np.cumsum(d)
    gap = np.diff(t).astype(float)
    before = np.concatenate([gap[:1], gap[:-1]]) if gap.size else np.ones(0)  # interval before each gap
    rest = np.flatnonzero(gap > 2 * np.maximum(before, 1.0))  # step i is the last before a pause
    h = np.minimum(np.maximum(before[rest], 1.0), gap[rest] / 2)
    lead = float(gap[0]) if gap.size else 1.0
    tail = float(gap[-1]) if gap.size else 1.0
    knot_t = np.concatenate([[t[0] - lead], t, t[rest] + h, t[rest + 1] - h, [t[-1] + tail]])
    knot_u = np.concatenate([[0.0], count - 0.5 * d, count[rest], count[rest], [count[-1]]]).astype(float)
    order = np.argsort(knot_t, kind="stable")
    return np.interp(q, knot_t[order], knot_u[order])


def corexy_xy_mm(a_steps: np.ndarray, b_steps: np.ndarray, steps_per_mm: float,
                 origin_mm: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """XY (N, 2) from stepper_x (A = X + Y) and stepper_y (B = X - Y) positions in steps."""
    a = np.asarray(a_steps, float) / steps_per_mm
    b = np.asarray(b_steps, float) / steps_per_mm
    return np.column_stack([origin_mm[0] + 0.5 * (a + b), origin_mm[1] + 0.5 * (a - b)])


def sample_times_s(start_s: float, end_s: float, period_s: float = 1e-3) -> np.ndarray:
    """Sample instants from ``start_s`` through ``end_s`` at ``period_s`` (inclusive ends)."""
    n = int(np.floor((end_s - start_s) / period_s + 1e-9)) + 1
    return start_s + period_s * np.arange(max(n, 1))
