"""The step floor: a command stepped as Klipper steps it, and as Marlin's block rules let G1s carry it.

Exact hand cases and seeded properties, no klippy (tests/firmware/test_klippy_real.py checks the
quantiser against klippy's own steps).
"""

from __future__ import annotations

import numpy as np
import pytest

from gcode_fbs.firmware.klippy_steps import (
    MOVE_COLUMNS,
    corexy_motor_steps,
    crossing_positions_at,
    klipper_step_floor,
    quantise_steps,
    trapq_positions_mm,
)
from gcode_fbs.firmware.marlin_steps import marlin_step_floor


def test_quantise_steps_hand_case():
    # u: 0 -> 1.2 -> 0.2 steps, linear between t = 0, 1, 2 s: up through 0.5 at 0.5 / 1.2 s, down through 0.5
    # at 1 + 0.7 s; on a 1 MHz clock
    (s,) = quantise_steps(np.array([0.0, 1.0, 2.0]), np.array([[0.0], [1.2], [0.2]]), 1e6)
    assert s.ticks.tolist() == [416667, 1700000]
    assert s.direction.tolist() == [1, -1]
    # two motors, one of them crossing three half steps inside one sample interval
    t = np.array([0.0, 1.0])
    a, b = quantise_steps(t, np.array([[0.0, 0.0], [3.0, -0.4]]), 1000.0)
    assert a.ticks.tolist() == [167, 500, 833] and a.direction.tolist() == [1, 1, 1]
    assert b.ticks.size == 0
    with pytest.raises(ValueError, match="starts at step counts"):
        quantise_steps(t, np.array([[0.7], [1.0]]), 1000.0)


def test_corexy_motor_steps_from_home():
    xyz = np.array([[10.0, 2.0, 0.5], [0.0, 0.0, 0.0]])
    u = corexy_motor_steps(xyz, 100.0, 800.0, home_mm=(1.0, -1.0, 0.0))
    np.testing.assert_allclose(u, [[(9 + 3) * 100, (9 - 3) * 100, 400], [0, -200, 0]])


def test_klipper_floor_of_a_ramp_is_the_ramp_between_crossings():
    # X from 0 to 1 mm at 1 mm/s, then at rest: A and B cross their half steps at the same instants, so the
    # crossings decode the ramp exactly from the first crossing to the last; at rest the nearest whole step
    spm = 97.0874
    period = 1e-3
    t = np.arange(1501) * period
    x = np.clip(t - 0.1, 0.0, 1.0)
    xyz = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    cross, stair = klipper_step_floor(xyz, period, spm, 800.0, clock_hz=1e9)
    first, last = 0.1 + 0.5 / spm, 0.1 + (np.floor(spm) - 0.5) / spm
    inside = (t > first + period) & (t < last - period)
    np.testing.assert_allclose(cross[inside], xyz[inside], atol=1e-7)
    np.testing.assert_allclose(cross[-1], [np.floor(spm) / spm, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(stair[:, 0], np.floor(x * spm + 0.5) / spm, atol=1e-12)
    assert np.max(np.abs(cross[:, 1])) < 1e-12  # Y never moves: A and B step together


def test_klipper_floor_within_half_a_step_seeded():
    rng = np.random.default_rng(615)
    spm = 500.0 / 5.15
    period = 1e-3
    for _ in range(5):
        n = 3000
        f = rng.uniform(0.5, 5.0, 3)
        t = np.arange(n) * period
        xyz = np.column_stack([3.0 * np.sin(2 * np.pi * f[0] * t) * t, 2.0 * np.sin(2 * np.pi * f[1] * t) ** 2,
                               0.1 * t])
        cross, stair = klipper_step_floor(xyz, period, spm, 800.0, clock_hz=1e12)  # no crossing on a sample's tick
        u = corexy_motor_steps(xyz, spm, 800.0)
        uc = corexy_motor_steps(cross, spm, 800.0)
        us = corexy_motor_steps(stair, spm, 800.0)
        assert np.max(np.abs(us - np.floor(u + 0.5))) < 1e-6  # the counts: the nearest whole step
        assert np.max(np.abs(uc - u)) <= 1.0 + 1e-9         # the crossings: within a step of the command


def test_trapq_positions_hand_case():
    # one move from (1, 2, 0) along +X: 0 -> 10 mm/s in 0.01 s (1000 mm/s^2), 0.99 s at 10, 10 -> 2 in 0.008 s
    row = dict(zip(MOVE_COLUMNS, [0.5, 0.01 + 0.99 + 0.008, 0.0, 10.0, 2.0, 1, 0.01, 0.99, 0.008,
                                  1.0, 2.0, 0.0, 1.0, 0.0, 0.0]))
    extrude = dict(row, t_s=2.0, kinematic=0, x0=50.0)  # an extrude-only move: XYZ stays
    mv = np.array([[r[c] for c in MOVE_COLUMNS] for r in (row, extrude)])
    t = np.array([0.0, 0.5, 0.505, 0.51, 1.0, 1.5, 1.504, 1.508, 3.0])
    got = trapq_positions_mm(mv, t, start_mm=(1.0, 2.0, 0.0))[:, 0] - 1.0
    s_acc = 0.05  # 10 / 2 * 0.01
    s_cr = s_acc + 10 * 0.99
    want = [0.0, 0.0, 0.5 * 1000 * 0.005 ** 2, s_acc, s_acc + 10 * 0.49, s_cr,
            s_cr + 10 * 0.004 - 0.5 * 1000 * 0.004 ** 2, s_cr + 6 * 0.008, s_cr + 6 * 0.008]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_marlin_floor_hand_case():
    # X: 0 -> 1 mm in 10 samples, a rest, back to 0.6 mm; 10 steps/mm, at least 3 steps per block
    x = np.r_[np.linspace(0, 1, 11), np.ones(4), np.linspace(1, 0.6, 5)]
    xyz = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    got = marlin_step_floor(xyz, (10, 10, 10), 3, "cartesian", ends="samples")[:, 0]
    # kept ends: samples 0, 3, 6 (3 steps each), the rest at 10 (9 is given up: 1 step short of it), the end 19;
    # the block to 19 leaves the rest at its last sample, 15
    want = np.r_[np.linspace(0, 1, 11), np.ones(5), 0.9, 0.8, 0.7, 0.6]
    np.testing.assert_allclose(got, want, atol=1e-12)
    # a rest at 0.74 mm (7 steps): the kept end at sample 6 (6 steps) is 1 step short of it and given up, so
    # the block from sample 3 runs to the rest, at 7 steps: 0.7 mm
    x = np.r_[np.arange(0, 7) * 0.1, np.full(3, 0.74)]
    got = marlin_step_floor(np.column_stack([x, 0 * x, 0 * x]), (10, 10, 10), 3, "cartesian", ends="samples")[:, 0]
    np.testing.assert_allclose(got, np.r_[np.arange(0, 7) * 0.1, np.full(3, 0.7)], atol=1e-12)


def test_marlin_floor_ends_at_whole_step_crossings_hand_case():
    # X 0 -> 0.95 mm within one sample, then at rest; 10 steps/mm, at least 3 steps per block: candidate ends
    # where X crosses 1..9 steps (at k / 9.5 of the sample) and the samples; kept: 0, 3 and 6 steps, then the
    # rest (0.95 mm rounds to 10 steps), which gives up the end at 9 steps
    xyz = np.column_stack([[0.0, 0.95, 0.95], np.zeros(3), np.zeros(3)])
    out, t_end, end_mm = marlin_step_floor(xyz, (10, 10, 10), 3, "cartesian", return_ends=True)
    np.testing.assert_allclose(t_end, [0.0, 3 / 9.5, 6 / 9.5, 1.0, 2.0], atol=1e-12)  # 2: the last sample (a G4)
    np.testing.assert_allclose(end_mm[:, 0], [0.0, 0.3, 0.6, 1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(out[:, 0], [0.0, 1.0, 1.0], atol=1e-12)
    with pytest.raises(ValueError, match="not modelled"):
        marlin_step_floor(xyz, (10, 10, 10), 3, "delta")


@pytest.mark.parametrize("ends", ["crossings", "samples"])
def test_marlin_floor_blocks_obey_the_rule_seeded(ends):
    rng = np.random.default_rng(6)
    spm = np.array([97.087, 97.087, 800.0])
    for _ in range(5):
        n = 4000
        t = np.arange(n) * 1e-3
        w = rng.uniform(0.5, 3.0, 2)
        xyz = np.column_stack([20 * np.sin(w[0] * t) ** 2, 5 * np.sin(w[1] * t), np.zeros(n)])
        xyz[2000:2300] = xyz[2000]  # a rest
        out, t_end, end_mm = marlin_step_floor(xyz, spm, 6, "corexy", ends=ends, return_ends=True)
        steps = end_mm * spm
        np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)  # the kept ends: on the step grid
        at = np.column_stack([np.interp(t_end, np.arange(n), xyz[:, j]) for j in range(3)])
        assert np.max(np.abs(steps - at * spm)) <= 0.5 + 1e-9  # the command there, rounded
        mot = np.round(steps)
        mot = np.column_stack([mot[:, 0] + mot[:, 1], mot[:, 0] - mot[:, 1], mot[:, 2]])
        d = np.max(np.abs(np.diff(mot, axis=0)), axis=1)
        assert np.all((d >= 6) | (d == 0))  # every block makes at least 6 steps on some motor (0: a rest, a G4)
        rest = np.round(xyz[2000] * spm) / spm
        np.testing.assert_allclose(out[2000:2300], np.repeat(rest[None, :], 300, axis=0), atol=1e-12)  # reached
        np.testing.assert_allclose(out[-1], np.round(xyz[-1] * spm) / spm, atol=1e-12)
        # between ends the floor stays within a block of the command on each motor: under 6 steps, half a step of
        # rounding, and one sample's motion (the next end is the first sample 6 steps on)
        def motors(p):
            return np.column_stack([(p[:, 0] + p[:, 1]) * spm[0], (p[:, 0] - p[:, 1]) * spm[0]])
        per_sample = np.max(np.abs(np.diff(motors(xyz), axis=0)))
        assert np.max(np.abs(motors(out) - motors(xyz))) < 6.5 + per_sample


def test_crossing_positions_of_an_exact_stepping_reproduce_a_linear_motion():
    # a motion linear in steps, stepped by quantise_steps and decoded: exact between the first and last steps
    t = np.linspace(0.0, 1.0, 101)
    u = (10.3 * t)[:, None]
    (s,) = quantise_steps(t, u, 1e9)
    q = np.round(np.linspace(0.1, 0.9, 81) * 1e9)
    np.testing.assert_allclose(crossing_positions_at(s, q), 10.3 * q / 1e9, atol=1e-6)
