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
           "corexy_xy_mm", "sample_times_s", "corexy_motor_steps", "quantise_steps", "decode_corexy",
           "trapq_positions_mm", "MOVE_COLUMNS"]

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


# --- the step floor: a command stepped as Klipper steps it -------------------------------

def corexy_motor_steps(xyz_mm: np.ndarray, steps_per_mm_xy: float, steps_per_mm_z: float,
                       home_mm=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Klipper's corexy motor positions (N, 3) in steps, counted from the home position: A = X + Y,
    B = X - Y, Z.  klippy's SET_KINEMATIC_POSITION puts each motor's half-step points at the home
    position plus (k + 1/2) steps (itersolve_set_position keeps the exact position), as here."""
    d = np.asarray(xyz_mm, float) - np.asarray(home_mm, float)[None, :]
    return np.column_stack([(d[:, 0] + d[:, 1]) * steps_per_mm_xy, (d[:, 0] - d[:, 1]) * steps_per_mm_xy,
                            d[:, 2] * steps_per_mm_z])


def quantise_steps(t_s: np.ndarray, u_steps: np.ndarray, clock_hz: float) -> list[StepperSteps]:
    """The steps a motion makes when stepped as Klipper's itersolve steps it: one step where a motor's
    position (``u_steps`` (N, J), linear in time between the samples ``t_s``) crosses a half-step point,
    on the MCU clock (ticks rounded to the nearest).  Klipper's step compression (``max_stepper_error``,
    each step up to 25 us early) is not applied: this is the exact stepping of the motion.  The motion
    must start within half a step of count 0 (the decoders count from there)."""
    from ..output.steps import joint_trajectory_to_steps  # noqa: PLC0415

    u = np.asarray(u_steps, float)
    times, dirs, init = joint_trajectory_to_steps(np.asarray(t_s, float), u, np.ones(u.shape[1]))
    if np.any(init != 0):
        raise ValueError(f"the motion starts at step counts {init.tolist()}, not 0")
    return [StepperSteps(-1, f"m{j}", np.round(tj * clock_hz).astype(np.int64), dj)
            for j, (tj, dj) in enumerate(zip(times, dirs))]


def decode_corexy(a: StepperSteps, b: StepperSteps, z: StepperSteps, ticks: np.ndarray, steps_per_mm_xy: float,
                  steps_per_mm_z: float, home_mm=(0.0, 0.0, 0.0),
                  offset_steps=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """XYZ (N, 3) at ``ticks`` from corexy steps: through the half-step crossings
    (:func:`crossing_positions_at`) and as the raw step counts (:func:`step_counts_at`, a staircase);
    ``offset_steps`` (A, B, Z) added to the counts (the motors' count at ``home_mm`` when the steps start
    elsewhere)."""
    out = []
    for fn in (crossing_positions_at, step_counts_at):
        ua, ub, uz = (np.asarray(fn(s, ticks), float) + off for s, off in zip((a, b, z), offset_steps))
        xy = corexy_xy_mm(ua, ub, steps_per_mm_xy, tuple(home_mm[:2]))
        out.append(np.column_stack([xy, home_mm[2] + uz / steps_per_mm_z]))
    return out[0], out[1]


#: Columns of the move table klippy's toolhead timed (tests/klippy_harness.py logs it from
#: ToolHead._process_moves): print time of the move's start, its duration, start / cruise / end speed,
#: 1 for a kinematic move, accel / cruise / decel time, the start position XYZ and the unit direction XYZ.
MOVE_COLUMNS = ("t_s", "duration_s", "start_v", "cruise_v", "end_v", "kinematic", "accel_t", "cruise_t",
                "decel_t", "x0", "y0", "z0", "rx", "ry", "rz")


def trapq_positions_mm(moves: np.ndarray, t_s: np.ndarray, start_mm=(0.0, 0.0, 0.0)) -> np.ndarray:
    """klippy's commanded XYZ (N, 3) at ``t_s`` (print time) from its move table (:data:`MOVE_COLUMNS`):
    each move an accel / cruise / decel phase along its direction, as trapq.c evaluates it
    (``move_get_coord``: distance ``v0 t + a t^2 / 2`` in a phase); at rest between moves and before the
    first (at ``start_mm``)."""
    m = np.asarray(moves, float)
    t = np.asarray(t_s, float)
    kin = m[:, 5] > 0
    m = m[kin]
    if m.shape[0] == 0:
        return np.repeat(np.asarray(start_mm, float)[None, :], t.size, axis=0)
    t0, v0, vc, v1, ta, tc, td = m[:, 0], m[:, 2], m[:, 3], m[:, 4], m[:, 6], m[:, 7], m[:, 8]
    p0, r = m[:, 9:12], m[:, 12:15]
    length = (v0 + vc) / 2 * ta + vc * tc + (vc + v1) / 2 * td
    k = np.searchsorted(t0, t, side="right") - 1
    before = k < 0
    k = np.maximum(k, 0)
    tau = np.clip(t - t0[k], 0.0, (ta + tc + td)[k])
    a_acc = np.divide(vc - v0, ta, out=np.zeros_like(ta), where=ta > 0)[k]
    a_dec = np.divide(vc - v1, td, out=np.zeros_like(td), where=td > 0)[k]
    ta_k, tc_k = ta[k], tc[k]
    s_acc = np.minimum(tau, ta_k)
    s = v0[k] * s_acc + 0.5 * a_acc * s_acc * s_acc
    s_cr = np.clip(tau - ta_k, 0.0, tc_k)
    s += vc[k] * s_cr
    s_de = np.maximum(tau - ta_k - tc_k, 0.0)
    s += vc[k] * s_de - 0.5 * a_dec * s_de * s_de
    s = np.minimum(s, length[k])
    out = p0[k] + r[k] * s[:, None]
    out[before] = np.asarray(start_mm, float)
    return out


def klipper_step_floor(xyz_mm: np.ndarray, sample_period_s: float, steps_per_mm_xy: float, steps_per_mm_z: float,
                       home_mm=(0.0, 0.0, 0.0), clock_hz: float = 50e6) -> tuple[np.ndarray, np.ndarray]:
    """A sampled corexy command (N, 3) stepped as Klipper steps a motion, decoded back as klippy's steps are.

    The command (linear in time between its samples) is stepped at every half-step crossing of
    each motor, counted from ``home_mm`` (:func:`quantise_steps`), and decoded at the same sample
    instants through the crossings and as the counts (:func:`decode_corexy`): the best any command
    Klipper steps can do, before its G-code or klippy's planner is involved.  Returns
    (crossing XYZ, staircase XYZ), both (N, 3).
    """
    xyz = np.asarray(xyz_mm, float)
    t = np.arange(xyz.shape[0]) * float(sample_period_s)
    u = corexy_motor_steps(xyz, steps_per_mm_xy, steps_per_mm_z, home_mm)
    n0 = np.floor(u[0] + 0.5)
    a, b, z = quantise_steps(t, u - n0, clock_hz)
    ticks = np.round(t * clock_hz).astype(np.int64)
    return decode_corexy(a, b, z, ticks, steps_per_mm_xy, steps_per_mm_z, home_mm, offset_steps=n0)


def trapq_steps(moves: np.ndarray, steps_per_mm_xy: float, steps_per_mm_z: float, home_mm=(0.0, 0.0, 0.0), *,
                period_s: float = 1e-5, clock_hz: float = 50e6, chunk: int = 400_000) -> list[StepperSteps]:
    """The corexy steps (A, B, Z) klippy's commanded motion (its move table, :func:`trapq_positions_mm`)
    makes when stepped exactly at its half-step crossings (:func:`quantise_steps`, no step compression),
    the motion evaluated every ``period_s`` from the first move to the last, ``chunk`` samples at a time."""
    from ..output.steps import StepEncoder  # noqa: PLC0415

    mv = np.asarray(moves, float)
    t_end = mv[-1, 0] + mv[-1, 1] + 2 * period_s
    n = int(np.ceil((t_end - mv[0, 0] + period_s) / period_s))
    enc = StepEncoder(np.ones(3))
    times: list[list[np.ndarray]] = [[], [], []]
    dirs: list[list[np.ndarray]] = [[], [], []]
    for i0 in range(0, n, chunk):
        t = mv[0, 0] - period_s + period_s * np.arange(i0, min(i0 + chunk, n))
        u = corexy_motor_steps(trapq_positions_mm(mv, t, home_mm), steps_per_mm_xy, steps_per_mm_z, home_mm)
        if i0 == 0 and np.any(np.floor(u[0] + 0.5) != 0):
            raise ValueError("klippy's motion does not start at the home position")
        ts, ds = enc.push(t, u)
        for j in range(3):
            times[j].append(ts[j])
            dirs[j].append(ds[j])
    return [StepperSteps(-1, f"m{j}", np.round(np.concatenate(times[j]) * clock_hz).astype(np.int64),
                         np.concatenate(dirs[j]).astype(np.int8)) for j in range(3)]
