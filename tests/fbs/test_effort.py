"""Bounded actuator effort (issue 16 items 1-2): the profile's [actuators] and the FBS ladder.

The bound is checked here independently of the code that enforces it: second and first
differences of the emitted 1 kHz command in actuator coordinates (Cartesian axes; the
H-frame's belts a = x + y, b = x - y), against the profile's limits, widened only where
the plan itself goes past them (a junction taken at speed: see fbs.core.effort).
"""

from __future__ import annotations

import numpy as np
import pytest

from gcode_fbs import compensation
from gcode_fbs.errors import ProfileError
from gcode_fbs.paths import thesis_rectangle
from gcode_fbs.profiles import load_profile
from gcode_fbs.profiles.loader import parse_profile

from conftest import SLICER_GCODE

DT = 1e-3
W = 2  # fbs.core.effort.PLAN_WINDOW: the plan's own peak widens the bound over +-2 samples


def run(profile, mode, planned, options=None, chunk=3001):
    comp = compensation.build(mode, profile, dict(options or {}))
    parts = [comp.push(planned[i:i + chunk]) for i in range(0, planned.shape[0], chunk)]
    parts.append(comp.finish())
    cmd = np.concatenate(parts)
    assert cmd.shape == planned.shape
    return cmd, comp


def acc(q):
    return np.diff(q, 2, axis=0) / DT**2


def vel(q):
    return np.diff(q, axis=0)[1:] / DT  # (c[i+1] - c[i]) at the samples acc() is at


def peak(v):
    """|v| maxed over +-W samples (the plan's own peak)."""
    a = np.abs(v)
    pad = np.pad(a, ((W, W),) + ((0, 0),) * (a.ndim - 1))
    return np.lib.stride_tricks.sliding_window_view(pad, 2 * W + 1, axis=0).max(axis=-1)


def cartesian_excess(profile, planned, cmd):
    """Largest ratio of |rate| to its bound over x and y (<= 1 when the bound holds)."""
    act = profile.actuators
    worst = 0.0
    for i, ax in enumerate("xy"):
        a_lim, v_lim = act.of(ax)
        p = planned[:, i]
        worst = max(worst, float((np.abs(acc(cmd[:, i])) / np.maximum(a_lim, peak(acc(p)))).max()),
                    float((np.abs(vel(cmd[:, i])) / np.maximum(v_lim, peak(vel(p)))).max()))
    return worst


def hframe_excess(profile, planned, cmd):
    """Largest ratio over the belts a = x + y, b = x - y and the axis caps (1.5x / 1.25x the path limits).

    Where the plan goes past a limit the construction allows y its own planned peak on top of
    the x command's: the belt may then reach |a_x| + peak|a_y planned|."""
    act = profile.actuators
    lim = profile.limits
    ax, ay = acc(cmd[:, 0]), acc(cmd[:, 1])
    vx, vy = vel(cmd[:, 0]), vel(cmd[:, 1])
    pax, pay = peak(acc(planned[:, 0])), peak(acc(planned[:, 1]))
    pvx, pvy = peak(vel(planned[:, 0])), peak(vel(planned[:, 1]))
    worst = 0.0
    for name, sgn in (("a", 1.0), ("b", -1.0)):
        a_lim, v_lim = act.of(name)
        worst = max(worst, float((np.abs(ax + sgn * ay) / np.maximum(a_lim, np.abs(ax) + pay)).max()),
                    float((np.abs(vx + sgn * vy) / np.maximum(v_lim, np.abs(vx) + pvy)).max()))
    cap_a, cap_v = 1.5 * lim.accel_mm_s2, 1.25 * lim.velocity_mm_s
    for a, pa, v, pv in ((ax, pax, vx, pvx), (ay, pay, vy, pvy)):
        worst = max(worst, float((np.abs(a) / np.maximum(cap_a, pa)).max()),
                    float((np.abs(v) / np.maximum(cap_v, pv)).max()))
    return worst


# --- the profile's [actuators] -------------------------------------------------------------------

@pytest.mark.parametrize("name,planned_a,planned_v", [
    ("cartesian_generic", 3000.0, 200.0),
    ("hframe_ender5", 10000.0 * np.sqrt(2.0), 150.0 * np.sqrt(2.0)),  # a belt: sqrt(2) x the path limits
    ("delta_mp_pro", 20000.0, 150.0),
])
def test_default_limits_are_1p5_and_1p25_times_planned(name, planned_a, planned_v):
    act = load_profile(name).actuators
    assert not act.given
    assert act.accel_mm_s2[0] == pytest.approx(1.5 * planned_a)
    assert act.velocity_mm_s[0] == pytest.approx(1.25 * planned_v)
    assert act.accel_mm_s2[1] == pytest.approx(1.5 * planned_a)


def _profile_text(extra: str) -> str:
    return (load_profile("cartesian_generic").path.read_text() + "\n[actuators]\n" + extra)


def test_actuator_limits_given_per_axis():
    p = parse_profile(_profile_text("accel_mm_s2 = [5000.0, 6000.0, 200.0]\nvelocity_mm_s = 300.0\n"), "x.toml")
    assert p.actuators.given
    assert p.actuators.of("x") == (5000.0, 300.0)
    assert p.actuators.of("y") == (6000.0, 300.0)
    assert p.actuators.of("z") == (200.0, 300.0)


def test_limit_below_planned_names_file_and_line():
    text = _profile_text("velocity_mm_s = 250.0\naccel_mm_s2 = 2500.0\n")
    with pytest.raises(ProfileError) as exc:
        parse_profile(text, "machine.toml")
    line = text.splitlines().index("accel_mm_s2 = 2500.0") + 1
    msg = str(exc.value)
    assert "machine.toml" in msg and f"{line}" in msg and "below the planned 3000" in msg
    assert exc.value.line == line


@pytest.mark.parametrize("text", ["accel_mm_s2 = -1.0\n", "accel_mm_s2 = [5000.0]\n", "jerk_mm_s3 = 1.0\n"])
def test_bad_actuator_keys_refused(text):
    with pytest.raises(ProfileError):
        parse_profile(_profile_text(text), "bad.toml")


# --- the bound by construction --------------------------------------------------------------------

def _random_gcode(rng, n_moves, xy_lo, xy_hi, feed_range):
    lines = ["G21", "G90", "M83", "G28", "G1 Z0.3 F600"]
    for _ in range(n_moves):
        x, y = rng.uniform(xy_lo, xy_hi, size=2)
        f = rng.uniform(*feed_range) * 60
        e = " E0.05" if rng.random() < 0.7 else ""
        lines.append(f"G1 X{x:.3f} Y{y:.3f}{e} F{f:.0f}")
    return "\n".join(lines) + "\n"


def _plan(profile, path):
    from gcode_fbs.simulation import plan_file  # noqa: PLC0415

    return plan_file(profile, path, 0.5)[1]


@pytest.mark.parametrize("seed", range(3))
def test_bound_holds_on_random_paths_cartesian(tmp_path, seed):
    prof = load_profile("cartesian_generic")
    rng = np.random.default_rng(seed)
    f = tmp_path / "r.gcode"
    f.write_text(_random_gcode(rng, 40, 20.0, 200.0, (20.0, 200.0)))
    planned = _plan(prof, f)
    for mode in ("fbs", "fbs-robust"):
        cmd, comp = run(prof, mode, planned, {"effort": "on"})
        assert comp.effort_failures() == []
        assert cartesian_excess(prof, planned, cmd) <= 1.0 + 1e-6, mode


@pytest.mark.parametrize("seed", range(2))
@pytest.mark.parametrize("rows", [{}, {"contour_above_um": 0}], ids=["auto", "contour-windows-everywhere"])
def test_bound_holds_on_random_paths_hframe(tmp_path, seed, rows):
    """auto's adaptive rows as they fall on random moves, and with every moving window a contour one."""
    prof = load_profile("hframe_ender5")
    rng = np.random.default_rng(100 + seed)
    f = tmp_path / "r.gcode"
    f.write_text(_random_gcode(rng, 12, 40.0, 240.0, (20.0, 150.0)))
    planned = _plan(prof, f)
    cmd, comp = run(prof, "fbs-racking-robust", planned, rows)
    fails = comp.effort_failures()
    excess = hframe_excess(prof, planned, cmd)
    # every sample within the bound, or a window the ladder reported (its best bounded command)
    assert excess <= 1.0 + 1e-6 or fails, excess


def test_nominal_names_are_unbounded_unless_told(hframe, high_speed):
    traj, _ = high_speed
    a, _ = run(hframe, "fbs-racking", traj)
    b, comp = run(hframe, "fbs-racking", traj, {"effort": "off"})
    assert np.array_equal(a, b) and comp.core.limiters() == {}
    c, comp = run(hframe, "fbs-racking", traj, {"effort": "on"})
    assert set(comp.core.limiters()) == {"x", "y"} and hframe_excess(hframe, traj, c) <= 1.0 + 1e-6 or comp.effort_failures()


def test_unbounded_command_breaks_the_limit_the_bounded_one_keeps(hframe, high_speed):
    """The high-speed rectangle: the nominal racking FBS asks y for ~10x its planned acceleration
    (the issue's 195,000 mm/s^2); with the ladder every belt and axis stays within its bound."""
    traj, _ = high_speed
    free, _ = run(hframe, "fbs-racking", traj, {"effort": "off"})
    assert np.abs(acc(free[:, 1])).max() > 1e5
    cmd, comp = run(hframe, "fbs-racking-robust", traj)
    assert hframe_excess(hframe, traj, cmd) <= 1.0 + 1e-6
    assert comp.effort_failures() == []
    assert np.abs(acc(cmd[:, :2])).max() <= 15000.0 + 1e-6


def test_loose_bound_changes_nothing():
    """With limits far above what the solve asks, no window is re-solved: the command is the unbounded one."""
    base = load_profile("cartesian_generic")
    prof = parse_profile(_profile_text("accel_mm_s2 = 1.0e9\nvelocity_mm_s = 1.0e6\n"), base.path)
    traj, _ = thesis_rectangle(150.0, 3000.0, 1e6)
    free, _ = run(prof, "fbs", traj)  # the nominal names are unbounded unless told (builders.NOMINAL_EFFORT)
    cmd, comp = run(prof, "fbs", traj, {"effort": "on"})
    # the bounded stream keeps its last window open until finish, so the end fade (which acts on the
    # samples finish returns, at most window_points of the final rest) may reach further back
    n_fade = comp.settings.window_points
    assert np.array_equal(cmd[:-n_fade], free[:-n_fade])
    np.testing.assert_allclose(cmd[-n_fade:], free[-n_fade:], rtol=0, atol=1e-5)
    assert all(not e.rungs for e in comp.core.limiters().values())


def test_tight_bound_is_met_where_the_free_solve_breaks_it():
    """Limits at the planned values themselves: the free solve exceeds them, the ladder keeps them."""
    base = load_profile("cartesian_generic")
    prof = parse_profile(_profile_text("accel_mm_s2 = 3000.0\nvelocity_mm_s = 200.0\n"), base.path)
    traj, _ = thesis_rectangle(150.0, 3000.0, 1e6)
    free, _ = run(prof, "fbs", traj, {"effort": "off"})
    assert cartesian_excess(prof, traj, free) > 1.05
    cmd, comp = run(prof, "fbs", traj, {"effort": "on"})
    fails = comp.effort_failures()
    assert cartesian_excess(prof, traj, cmd) <= 1.0 + 1e-6 or fails
    # the best bounded command still compensates: its error is well below the uncompensated one
    from gcode_fbs.dynamics.simulate import simulate_plant  # noqa: PLC0415

    err = np.abs(simulate_plant(prof, cmd)[:, :2] - traj[:, :2]).max()
    err0 = np.abs(simulate_plant(prof, traj)[:, :2] - traj[:, :2]).max()
    assert err < 0.5 * err0
    # an input shaper's command meets this bound too (a convex combination of the plan): the bounded
    # solve's optimum is far better than it (4 um vs MZV's 188; the lambda ladder alone kept 42 um)
    shaped, _ = run(prof, "mzv", traj)
    err_mzv = np.abs(simulate_plant(prof, shaped)[:, :2] - traj[:, :2]).max()
    assert cartesian_excess(prof, traj, shaped) <= 1.0 + 1e-6
    assert err < 0.1 * err_mzv and not fails


@pytest.mark.parametrize("freq_hz,accel_mm_s2", [(20.0, 3600.0), (30.0, 3300.0)])
def test_bounded_error_on_a_low_frequency_plant_is_a_fraction_of_the_shapers(freq_hz, accel_mm_s2):
    """A slow plant needs a large correction: bounded at 1.1-1.2x the planned acceleration, the command
    keeps nearly all of FBS's advantage over MZV (which meets the bound by construction).  Measured
    max error um, free / bounded / MZV: 6.4 / 6.7 / 375 at 20 Hz, 2.7 / 3.4 / 259 at 30 Hz (the lambda
    ladder alone: 22.8 and 148)."""
    base = load_profile("cartesian_generic")
    text = base.path.read_text().replace("46.0", str(freq_hz)).replace("42.5", str(freq_hz))
    prof = parse_profile(text + f"\n[actuators]\naccel_mm_s2 = {accel_mm_s2}\nvelocity_mm_s = 200.0\n", base.path)
    traj, _ = thesis_rectangle(150.0, 3000.0, 1e6)
    from gcode_fbs.dynamics.simulate import simulate_plant  # noqa: PLC0415

    def err(cmd):
        return np.abs(simulate_plant(prof, cmd)[:, :2] - traj[:, :2]).max()

    free, _ = run(prof, "fbs", traj, {"effort": "off"})
    cmd, comp = run(prof, "fbs", traj, {"effort": "on"})
    shaped, _ = run(prof, "mzv", traj)
    assert cartesian_excess(prof, traj, free) > 1.02  # the bound is active
    assert cartesian_excess(prof, traj, cmd) <= 1.0 + 1e-6 and comp.effort_failures() == []
    assert err(cmd) < 0.05 * err(shaped)
    assert err(cmd) < 1.5 * err(free) + 1e-3


@pytest.mark.parametrize("profile_name,mode,options", [
    ("cartesian_generic", "fbs", {"effort": "on"}),
    ("hframe_ender5", "fbs-racking-robust", {}),
])
def test_bounded_stream_does_not_depend_on_chunking(profile_name, mode, options):
    """The bounded windows (their preview checked, one step back kept open) commit the same command
    however the input is cut into pushes."""
    base = load_profile(profile_name)
    if profile_name == "cartesian_generic":
        prof = parse_profile(_profile_text("accel_mm_s2 = 3000.0\nvelocity_mm_s = 200.0\n"), base.path)
        traj, _ = thesis_rectangle(150.0, 3000.0, 1e6)
    else:
        prof = base
        traj, _ = thesis_rectangle(150.0, 1e4, 5e7)
    one, comp = run(prof, mode, traj, options, chunk=traj.shape[0])
    assert sum(sum(e.rungs.values()) for e in comp.core.limiters().values()) > 0  # windows were re-solved
    for chunk in (37, 1000):
        cut, _ = run(prof, mode, traj, options, chunk=chunk)
        np.testing.assert_allclose(cut, one, rtol=0, atol=1e-9)


@pytest.mark.parametrize("profile_name,file_name,mode", [
    ("cartesian_generic", "prusaslicer_cube20_marlin2_m83.gcode", "fbs-robust"),
    ("hframe_ender5", "prusaslicer_block50x50x4_solid_hframe.gcode", "fbs-racking-robust"),
])
def test_bound_holds_on_slicer_files(profile_name, file_name, mode):
    prof = load_profile(profile_name)
    planned = _plan(prof, SLICER_GCODE / file_name)
    cmd, comp = run(prof, mode, planned, chunk=65536)
    excess = (hframe_excess if prof.kind == "hframe" else cartesian_excess)(prof, planned, cmd)
    assert excess <= 1.0 + 1e-6 or comp.effort_failures(), excess


def test_shapers_are_bounded_by_the_plan(tmp_path):
    """An input shaper's command is a convex combination of the plan (positive impulses summing to 1):
    its acceleration never exceeds the plan's own peak over the shaper's span, so within the actuator
    limits wherever the plan is (the profile refuses limits below the planned ones)."""
    from gcode_fbs.shapers.compensators import build_shaper_mzv  # noqa: PLC0415

    prof = load_profile("cartesian_generic")
    f = tmp_path / "r.gcode"
    f.write_text(_random_gcode(np.random.default_rng(7), 40, 20.0, 200.0, (20.0, 200.0)))
    planned = _plan(prof, f)
    comp = build_shaper_mzv(prof, {})
    cmd = np.concatenate([comp.push(planned[i:i + 5000]) for i in range(0, planned.shape[0], 5000)] + [comp.finish()])
    span = int(np.ceil(0.75 / 40.0 / DT)) + 2  # MZV lasts 3/4 of the lowest period (42.5 Hz) at most
    for i, ax in enumerate("xy"):
        a_lim, _ = prof.actuators.of(ax)
        pa = np.abs(acc(planned[:, i]))
        pad = np.pad(pa, span)
        peak_span = np.lib.stride_tricks.sliding_window_view(pad, 2 * span + 1).max(axis=1)
        assert (np.abs(acc(cmd[:, i])) <= np.maximum(a_lim, peak_span) * (1 + 1e-9)).all()
        assert np.abs(acc(cmd[:, i])).max() > 0.5 * prof.limits.accel_mm_s2  # the check is not vacuous


@pytest.mark.parametrize("seed", range(4))
def test_window_max_equals_the_windowed_maximum(seed):
    """The plan's peak over 2 W + 1 samples (the junction allowance) by shifts: the windowed max exactly."""
    from gcode_fbs.fbs.core.effort import PLAN_WINDOW, _window_max  # noqa: PLC0415

    rng = np.random.default_rng(seed)
    w = 2 * PLAN_WINDOW + 1
    for n in (1, 2, 37, 2000):
        v = rng.normal(size=n + w - 1) * 10.0 ** rng.integers(-3, 4)
        want = np.array([v[j:j + w].max() for j in range(n)])
        np.testing.assert_array_equal(_window_max(v, n), want)


@pytest.mark.parametrize("seed", range(6))
def test_bounded_solve_is_the_least_distance_optimum(seed):
    """``min |z|`` s.t. ``lo <= f0 + C z <= hi`` against scipy's SLSQP on the same program: feasible,
    and no longer than the independent optimum (to its tolerance)."""
    import scipy.optimize  # noqa: PLC0415

    from gcode_fbs.fbs.core.effort import bounded_solve  # noqa: PLC0415

    rng = np.random.default_rng(seed)
    n_rows, r = 60, 12
    c = rng.normal(size=(n_rows, r)) * 10.0 ** rng.uniform(-1, 1, size=(n_rows, 1))
    hi = rng.uniform(0.5, 2.0, n_rows)
    lo = -rng.uniform(0.5, 2.0, n_rows)
    # feasible by construction: f0 + C z* inside the bounds for some z*; many rows of f0 break them
    inside = rng.uniform(0.1, 0.9, n_rows) * np.where(rng.random(n_rows) < 0.5, hi, lo)
    f0 = inside - c @ (rng.normal(size=r) * 0.3)
    assert ((f0 > hi) | (f0 < lo)).sum() >= 5
    z, ok = bounded_solve(c, f0, lo, hi)
    f = f0 + c @ z
    assert ok and (f <= hi * (1 + 1e-9)).all() and (f >= lo * (1 + 1e-9)).all()
    cons = [{"type": "ineq", "fun": lambda v: hi - f0 - c @ v, "jac": lambda v: -c},
            {"type": "ineq", "fun": lambda v: f0 + c @ v - lo, "jac": lambda v: c}]
    ref = scipy.optimize.minimize(lambda v: v @ v, np.zeros(r), jac=lambda v: 2 * v, constraints=cons,
                                  method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
    assert ref.success
    assert np.linalg.norm(z) <= np.linalg.norm(ref.x) * (1 + 1e-6) + 1e-9
    np.testing.assert_allclose(z, ref.x, rtol=0, atol=1e-5 * max(1.0, np.linalg.norm(ref.x)))
    # within the bounds already: nothing to change
    z0, ok0 = bounded_solve(c, np.clip(f0, lo, hi) * 0.5, lo, hi)
    assert ok0 and np.array_equal(z0, np.zeros(r))
