"""The machinery that makes the robust / effort-bounded builds and checks cheap (issues 16/19 speed).

Each shortcut is compared with the computation it replaces, to the last bit: a cached or
shared build against a fresh one, the sample log against the plain concatenation it
replaced, the bound's floor against the limits it stands for.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gcode_fbs import compensation
from gcode_fbs.fbs.core import cache
from gcode_fbs.fbs.core.effort import AxisBound, BeltBound, EffortLimiter, SampleLog
from gcode_fbs.fbs.core.filtered import truncate_impulse
from gcode_fbs.fbs.core.lti import model_qr, stacked_pinv
from gcode_fbs.fbs.core.settings import WindowSettings
from gcode_fbs.fbs.hframe.xsolve import FixedLeverXSolver
from gcode_fbs.paths import thesis_rectangle
from gcode_fbs.profiles import load_profile

DT = 1e-3


class _PlainLog:
    """The sample log as it was: one concatenated array, gathered by clipped index."""

    def __init__(self, keep):
        self.v, self.i0, self.keep = np.zeros(0), 0, keep

    def append(self, values):
        self.v = np.concatenate([self.v, np.asarray(values, float).ravel()])
        if self.v.size > 2 * self.keep:
            cut = self.v.size - self.keep
            self.v, self.i0 = self.v[cut:], self.i0 + cut

    def values(self, i0, i1):
        idx = np.arange(i0, i1) - self.i0
        if self.v.size == 0:
            return np.zeros(idx.size)
        return np.where(np.arange(i0, i1) < 0, 0.0, self.v[np.clip(idx, 0, self.v.size - 1)])


@pytest.mark.parametrize("seed", range(4))
def test_sample_log_matches_plain_concatenation(seed):
    rng = np.random.default_rng(seed)
    keep = int(rng.integers(50, 400))
    log, ref = SampleLog(keep=keep), _PlainLog(keep)
    n = 0
    for _ in range(60):
        k = int(rng.integers(0, 3 * keep))
        vals = rng.standard_normal(k)
        log.append(vals)
        ref.append(vals)
        n += k
        for _ in range(5):
            i0 = int(rng.integers(-20, n + 20))
            i1 = i0 + int(rng.integers(0, 2 * keep))
            assert np.array_equal(log.values(i0, i1), ref.values(i0, i1))
            if i0 >= ref.i0:  # the part the log keeps: its rates are the plain differences
                c = ref.values(i0 - 1, i1 + 1)
                a, v = log.rates(i0, i1, DT)
                assert np.array_equal(a, (c[2:] - 2.0 * c[1:-1] + c[:-2]) / (DT * DT))
                assert np.array_equal(v, (c[2:] - c[1:-1]) / DT)


@pytest.mark.parametrize("seed", range(6))
def test_belt_floor_lies_inside_the_limits(seed):
    """|a| <= floor and |v| <= floor are within the belt bound at every sample (rounding included)."""
    rng = np.random.default_rng(seed)
    other = SampleLog()
    other.append(np.cumsum(np.cumsum(rng.standard_normal(3000) * rng.uniform(1e-4, 3e-3))))
    bound = BeltBound((rng.uniform(2e3, 2e4), rng.uniform(2e3, 2e4)), (rng.uniform(100, 900), rng.uniform(100, 900)),
                      other, DT, reserve=(rng.uniform(0, 1e3), rng.uniform(0, 50)),
                      axis_cap=(rng.uniform(5e3, 3e4), rng.uniform(200, 1e3)))
    i0, i1 = int(rng.integers(0, 1000)), int(rng.integers(1500, 2999))
    fa, fv = bound.floor(i0, i1)
    a_lo, a_hi, v_lo, v_hi = bound(i0, i1)
    if np.isfinite(fa):
        assert fa >= 0 and np.all(a_hi >= fa) and np.all(a_lo <= -fa)
    else:  # no floor: the other axis alone takes a belt's whole share somewhere
        assert fa == -np.inf
    if np.isfinite(fv):
        assert fv >= 0 and np.all(v_hi >= fv) and np.all(v_lo <= -fv)
    lim = EffortLimiter([None], bound, DT)
    # a command at the floor's acceleration everywhere (alternating sign: a small velocity) passes
    n = i1 - i0
    if np.isfinite(fa) and np.isfinite(fv) and fa > 0:
        a = 0.999 * fa * (-1.0) ** np.arange(n + 1)
        c = np.concatenate([[0.0], np.cumsum(np.cumsum(a * DT) * DT)])
        assert np.abs(np.diff(c)).max() / DT <= fv
        assert lim.violation(c, i0) is None


def test_floor_and_full_check_agree_on_a_sweep():
    """The floor's shortcut changes no verdict: violation() with it equals violation() without it."""
    rng = np.random.default_rng(7)
    other = SampleLog()
    other.append(np.cumsum(np.cumsum(rng.standard_normal(4000) * 2e-3)))
    bound = BeltBound((1.2e4, 1.0e4), (600.0, 500.0), other, DT, reserve=(500.0, 20.0), axis_cap=(1.5e4, 800.0))

    class NoFloor:
        def __call__(self, i0, i1):
            return bound(i0, i1)

    with_floor, without = EffortLimiter([None], bound, DT), EffortLimiter([None], NoFloor(), DT)
    for scale in (1e-4, 1e-3, 3e-3, 1e-2, 3e-2):
        for _ in range(8):
            i0 = int(rng.integers(0, 2000))
            c = np.cumsum(np.cumsum(rng.standard_normal(1500) * scale))
            plan = np.cumsum(np.cumsum(rng.standard_normal(1500 + 4) * scale * 0.5))
            assert with_floor.violation(c, i0, lambda p=plan: p) == without.violation(c, i0, plan)


@pytest.mark.parametrize("seed", range(4))
def test_floor_sub_range_finds_the_first_excess(seed):
    """A command inside the floor but for a few spikes: the check forms the limits over the spikes' span only
    (``floor_per_sample``) and finds the same first excess as the full check (or none), for the belt bound and
    for the held belt bound, whose floor does not hold sample by sample (always checked in full)."""
    from gcode_fbs.fbs.hframe.weighted import HeldBeltBound  # noqa: PLC0415

    rng = np.random.default_rng(100 + seed)
    other = SampleLog()
    other.append(np.cumsum(np.cumsum(rng.standard_normal(5000) * 1e-3)))
    belt = BeltBound((1.2e4, 1.0e4), (600.0, 500.0), other, DT, reserve=(500.0, 20.0), axis_cap=(1.5e4, 800.0))
    for bound in (belt, HeldBeltBound(belt, 2), AxisBound(5e3, 300.0)):

        class NoFloor:
            def __call__(self, i0, i1, b=bound):
                return b(i0, i1)

        fast, full = EffortLimiter([None], bound, DT), EffortLimiter([None], NoFloor(), DT)
        found = 0
        for _ in range(12):
            i0, n = int(rng.integers(0, 2000)), int(rng.integers(50, 2500))
            a = rng.uniform(-1, 1, n + 1) * 1e3  # well inside every floor above (mm/s^2)
            for k in rng.integers(0, n + 1, int(rng.integers(1, 4))):
                a[k] = rng.choice([-1, 1]) * rng.uniform(0.5, 3.0) * 1.5e4  # spikes around the bounds
            c = np.concatenate([[0.0], np.cumsum(np.cumsum(a * DT) * DT)])
            plan = np.cumsum(np.cumsum(rng.uniform(-1, 1, n + 6) * 2e-3))  # samples i0 - 3 .. i0 + n + 2
            got = fast.violation(c, i0, lambda p=plan: p)
            assert got == full.violation(c, i0, plan)
            found += got is not None
        assert found > 0  # the sweep reaches the sub-range's answer, not only "no excess"


def test_axis_floor_is_the_limit():
    assert AxisBound(5e3, 300.0).floor(0, 10) == (5e3, 300.0)


def test_cache_keys_dataclasses_by_content():
    d1 = load_profile("hframe_ender5").dynamics
    d2 = dataclasses.replace(d1, gxx=dataclasses.replace(d1.gxx, b=d1.gxx.b.copy()))  # equal, not the same
    d3 = dataclasses.replace(d1, pivot_x_mm=d1.pivot_x_mm + 1.0)
    assert d2 is not d1 and d2.gxx is not d1.gxx
    calls = []

    def f(d):
        calls.append(d)
        return object()

    assert cache.memo(f, d1) is cache.memo(f, d2)
    assert cache.memo(f, d3) is not cache.memo(f, d1)
    assert len(calls) == 2


def test_stacked_pinv_with_a_given_qr_is_the_same():
    rng = np.random.default_rng(3)
    m, e = rng.standard_normal((400, 30)), rng.standard_normal((20, 30))
    a = stacked_pinv(m, e, 1e-10)
    b = stacked_pinv(m, e, 1e-10, model_qr(m))
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert model_qr(m[:50]) is None  # not tall: the plain SVD


def test_shared_window_stack_rungs_equal_fresh_builds(monkeypatch):
    """A ladder rung built on the shared stack equals the rung built with nothing cached."""
    d = load_profile("hframe_ender5").dynamics
    s = WindowSettings(5, 2, 120, 62, 16, 1e-5)
    imps = [truncate_impulse(p, s.impulse_tolerance) for p in (d.gxx, d.gxtheta, d.gyy)]
    models = [[i, i, i] for i in imps]  # three "models" (repeated: the stack is what is tested)
    args = (models[0], models[1], models[2], s, 40.0, 1e-10)
    kw = {"weights": [1.0, 0.5, 0.5]}
    first = FixedLeverXSolver(*args, **kw, effort_weight=1e-3)
    shared = FixedLeverXSolver(*args, **kw, effort_weight=1e-2)  # reuses the stack and QR of `first`
    monkeypatch.setattr(cache, "shared", lambda fn, *a, **k: fn(*a, **k))
    monkeypatch.setattr("gcode_fbs.fbs.hframe.xsolve.shared", lambda fn, *a, **k: fn(*a, **k))
    fresh = FixedLeverXSolver(*args, **kw, effort_weight=1e-2)
    for name in ("gain", "past_gain_x", "past_gain_y", "recursion_stack"):
        assert np.array_equal(getattr(shared, name), getattr(fresh, name)), name
    assert not np.array_equal(first.gain, fresh.gain)


def test_rebuild_reuses_the_solvers_and_gives_the_same_command():
    prof = load_profile("hframe_ender5")
    traj, _ = thesis_rectangle(150.0, 1e4, 5e7)
    outs, comps = [], []
    for _ in range(2):
        c = compensation.build("fbs-racking-robust", prof, {})
        outs.append(np.concatenate([c.push(traj[:4000]), c.push(traj[4000:]), c.finish()]))
        comps.append(c)
    assert comps[0].core.stream._xs.solver is comps[1].core.stream._xs.solver
    assert comps[0].core.stream._ys.solver is comps[1].core.stream._ys.solver
    assert np.array_equal(outs[0], outs[1])
