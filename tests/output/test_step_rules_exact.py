"""The step rules' faster forms give the same numbers as the direct ones they replaced (seeded sweeps).

The references here are the previous implementations, kept as plain loops: the settle check over every
window of the whole chunk, and the first reach one offset at a time over every start still looking;
the point before a plain stretch's end, found by binary lifting, against walking the stretch.
"""

from __future__ import annotations

import numpy as np

from gcode_fbs.machines.cartesian import CartesianKinematics
from gcode_fbs.output.step_rules import (
    SETTLE_STEPS,
    StepRules,
    _before_end,
    _double,
    _first_reach,
    _meets,
    _window_spread,
    lengthen_short_segments,
    settle_edges,
)


def _rules(min_steps=6):
    kin = CartesianKinematics((-1e3, -1e3, -1e3), (1e3, 1e3, 1e3), steps_per_unit=(80.0, 80.0, 400.0))
    return StepRules(kin, np.array([80.0, 80.0, 400.0]), 93.0, min_steps)


def _path(rng, n):
    """A seeded walk mixing rests, creeps (sub-step wobble), slow and fast motion, E still or moving."""
    xyz = np.zeros((n, 3))
    e = np.zeros(n)
    k = 0
    while k < n:
        L = int(rng.integers(5, 120))
        kind = rng.integers(0, 5)
        if kind == 0:  # rest
            step = np.zeros((L, 3))
        elif kind == 1:  # creep: a few hundredths of a step
            step = rng.uniform(-0.004, 0.004, (L, 3)) / 80.0
        elif kind == 2:  # slow
            step = rng.exponential(0.005, (L, 1)) * rng.normal(size=(1, 3))
        else:  # fast
            step = rng.exponential(0.05, (L, 1)) * rng.normal(size=(1, 3))
        step[:, 2] *= 0.1
        de = np.zeros(L) if rng.random() < 0.5 else rng.exponential(0.02, L) * rng.choice([0.01, 1.0])
        xyz[k : k + L] = step[: n - k]
        e[k : k + L] = de[: n - k]
        k += L
    return np.cumsum(xyz, axis=0), np.cumsum(e)


def _settle_reference(xyz, e, rules, window):
    m = xyz.shape[0]
    out = np.zeros(m, dtype=bool)
    if window < 1 or m <= window:
        return out
    Q = rules.motor_columns(xyz)
    quiet = np.ones(m - window, dtype=bool)
    for q, tol in ((Q[0], SETTLE_STEPS), (Q[1], SETTLE_STEPS), (Q[2], SETTLE_STEPS), (e, 0.0)):
        quiet &= _window_spread(np.asarray(q, dtype=float), window + 1) <= tol
    inside = np.zeros(m, dtype=bool)
    for k in np.flatnonzero(quiet):
        inside[k : k + window + 1] = True
    edge = np.diff(inside.astype(np.int8))
    out[np.flatnonzero(edge == 1) + 1] = True
    out[np.flatnonzero(edge == -1)] = True
    out[0] = out[-1] = False
    return out


def test_settle_edges_equal_the_check_over_every_window():
    rng = np.random.default_rng(11)
    rules = _rules()
    found = 0
    for trial in range(60):
        m = int(rng.integers(30, 1500))
        xyz, e = _path(rng, m)
        window = int(rng.integers(1, 40))
        ref = _settle_reference(xyz, e, rules, window)
        found += int(ref.sum())
        assert np.array_equal(settle_edges(xyz, e, rules, window), ref), trial
        assert np.array_equal(settle_edges(xyz, e, rules, window, Q=rules.motor_columns(xyz)), ref), trial
    assert found > 50  # the sweep has settles in it
    # every sample quiet (one candidate stretch, the whole chunk), and none
    still = np.zeros((200, 3))
    assert np.array_equal(settle_edges(still, np.zeros(200), rules, 20), _settle_reference(still, np.zeros(200), rules, 20))
    line = np.outer(np.arange(200.0), [1.0, 0.0, 0.0])
    assert not settle_edges(line, np.zeros(200), rules, 20).any()


def _first_reach_reference(Q, qe, s, thr, thr_e, window):
    m = qe.size
    first = np.full(s.size, window + 1, dtype=np.int64)
    for i, a in enumerate(s.tolist()):
        for j in range(1, window + 1):
            if a + j >= m:
                break
            if _meets(Q, qe, np.array([a]), np.array([a + j]), thr, thr_e)[0]:
                first[i] = j
                break
    return first


def test_first_reach_equals_the_offset_by_offset_search():
    rng = np.random.default_rng(5)
    rules = _rules()
    thr, thr_e = rules.xyz_threshold, rules.e_threshold
    hits = set()
    for trial in range(40):
        m = int(rng.integers(10, 800))
        xyz, e = _path(rng, m)
        Q = rules.motor_columns(xyz)
        qe = e * rules.steps_per_mm_e
        s = np.unique(rng.integers(0, m, int(rng.integers(1, m))))  # sorted starts, some near the end
        window = int(rng.integers(1, 30))
        ref = _first_reach_reference(Q, qe, s, thr, thr_e, window)
        hits.update(ref.tolist())
        assert np.array_equal(_first_reach(Q, qe, s, thr, thr_e, window), ref), trial
    assert len(hits) > 15  # first reaches at many offsets, and none (window + 1)


def test_lengthen_takes_the_callers_motor_columns():
    rng = np.random.default_rng(2)
    rules = _rules()
    for _ in range(10):
        m = 600
        xyz, e = _path(rng, m)
        keep = np.unique(np.concatenate(([0, m - 1], rng.integers(0, m, 80))))
        hard = np.zeros(m, dtype=bool)
        hard[rng.integers(0, m, 5)] = True
        a = lengthen_short_segments(xyz, e, keep, hard, rules, max_samples=25)
        b = lengthen_short_segments(xyz, e, keep, hard, rules, max_samples=25, Q=rules.motor_columns(xyz))
        assert np.array_equal(a, b)
        assert a[0] == 0 and a[-1] == m - 1 and (np.diff(a) > 0).all()


def test_point_before_a_stretchs_end_is_the_one_walking_the_stretch_reaches():
    """:func:`_before_end` (binary lifting over :func:`_double`'s levels) against following the plain
    successors one at a time, on seeded random successor forests (short and long stretches)."""
    rng = np.random.default_rng(11)
    lengths = set()
    for trial in range(30):
        m = int(rng.integers(2, 3000))
        V = np.arange(m)
        hop = rng.choice([1, 2, 5, 40], size=m)
        N = np.minimum(V + rng.integers(1, hop + 1), m - 1)  # the next segment end, after the start
        absorb = rng.random(m) < rng.choice([0.0, 0.01, 0.2])
        comp, A, levels = _double(V, N, absorb, m, m - 1)
        assert np.array_equal(comp, V)
        for c in rng.choice(m, size=min(m, 200), replace=False).tolist():
            prev, x, steps = -1, c, 0
            while x < m - 1 and not absorb[x]:  # the plain stretch, one successor at a time
                prev, x, steps = x, int(N[x]), steps + 1
            assert int(A[c]) == x, trial
            if steps:
                lengths.add(min(steps, 64))
                assert _before_end(levels, c, x) == prev, (trial, c)
    assert len(lengths) > 20  # stretches of many lengths, 1 step up to long ones
