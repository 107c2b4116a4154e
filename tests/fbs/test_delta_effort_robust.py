"""The delta's bounded, robust LPV FBS (issue 16): ``lpv-robust`` (auto) and ``lpv effort=on``.

The carriage bound is checked independently of the code that enforces it: second and first
differences of the emitted 1 kHz command's carriage positions (IK of the output), against
``max(limit, factor x the plan's own carriage peak within +-2 samples)`` (a delta's carriage
"planned" value: the nozzle's limits times the kinematics), the factor the profile's
``[actuators]`` limit over its planned one.
"""

from __future__ import annotations

import numpy as np
import pytest

from gcode_fbs import compensation
from gcode_fbs.dynamics.delta_simulate import simulate_delta
from gcode_fbs.dynamics.mismatch import scale_dynamics
from gcode_fbs.fbs.builders import _delta_robust_set
from gcode_fbs.fbs.core.bspline import evaluate_uniform
from gcode_fbs.fbs.delta.effort import EffortRows
from gcode_fbs.metrics import contour_error_mm, polyline_segments
from gcode_fbs.profiles import load_profile
from gcode_fbs.profiles.loader import parse_profile

from conftest import SLICER_GCODE

PROFILE = load_profile("delta_mp_pro")
KIN = PROFILE.kinematics
DT = 1e-3
W = 2  # fbs.core.effort.PLAN_WINDOW


def _with(extra: str):
    return parse_profile(PROFILE.path.read_text() + "\n" + extra, PROFILE.path)


def run(profile, mode, planned, options=None, chunk=2500):
    comp = compensation.build(mode, profile, dict(options or {}))
    parts = [comp.push(planned[i:i + chunk]) for i in range(0, planned.shape[0], chunk)] + [comp.finish()]
    cmd = np.concatenate(parts)
    assert cmd.shape == planned.shape
    return cmd, comp


def peak(v):
    a = np.abs(v)
    pad = np.pad(a, ((W, W), (0, 0)))
    return np.lib.stride_tricks.sliding_window_view(pad, 2 * W + 1, axis=0).max(axis=-1)


def carriage_excess(profile, planned, cmd):
    """Largest |rate| / bound over the three carriages (<= 1 where the bound holds)."""
    q, qp = KIN.to_joints(cmd), KIN.to_joints(planned)
    act = profile.actuators
    a_lim, v_lim = np.array(act.accel_mm_s2), np.array(act.velocity_mm_s)
    fa, fv = a_lim / np.array(act.planned_accel_mm_s2), v_lim / np.array(act.planned_velocity_mm_s)
    acc, acc_p = np.diff(q, 2, axis=0) / DT**2, np.diff(qp, 2, axis=0) / DT**2
    vel, vel_p = np.diff(q, axis=0)[1:] / DT, np.diff(qp, axis=0)[1:] / DT
    ra = np.abs(acc) / np.maximum(a_lim, fa * peak(acc_p))
    rv = np.abs(vel) / np.maximum(v_lim, fv * peak(vel_p))
    return float(max(ra.max(), rv.max()))


def _random_delta_gcode(rng, n_moves, radius_mm):
    lines = ["G21", "G90", "M83", "G28", "G1 Z30 F12000"]
    for _ in range(n_moves):
        r, t = radius_mm * np.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
        f = rng.uniform(40.0, 150.0) * 60
        e = " E0.05" if rng.random() < 0.7 else ""
        lines.append(f"G1 X{r * np.cos(t):.3f} Y{r * np.sin(t):.3f}{e} F{f:.0f}")
    return "\n".join(lines) + "\n"


def _plan(profile, path):
    from gcode_fbs.simulation import plan_file  # noqa: PLC0415

    return plan_file(profile, path, 0.3)[1]


def test_effort_rows_are_the_splines_second_difference():
    """EffortRows.ec against the spline evaluated directly (core.bspline.evaluate_uniform)."""
    m, L, LC, n = 5, 5, 60, 17
    e = EffortRows(m, L, LC, n, row0=1)
    rng = np.random.default_rng(3)
    J = 10
    coef = np.zeros(J + n + m + 4)
    coef[J:J + n] = rng.normal(size=n)  # only the current coefficients J .. J + n - 1
    # coefficient j lives on samples (j L, (j + m + 1) L); evaluate_uniform's first sample is q0 L
    v = evaluate_uniform(np.concatenate([np.zeros(m), coef]), m, L, 0, coef.size)
    t = J * L + 1 - 2 + np.arange(LC + 2)
    seg = v[t]
    d2 = seg[2:] - 2 * seg[1:-1] + seg[:-2]
    assert np.allclose(e.ec @ coef[J:J + n], d2, atol=1e-12)
    assert e.gram.shape == (3 * n, 3 * n) and np.allclose(e.gram, e.gram.T)


@pytest.mark.parametrize("seed", range(2))
def test_bound_holds_on_random_delta_paths(tmp_path, seed):
    """Tight limits (the planned ones: factor 1), so the ladder must act; every sample within the
    bound or the window reported."""
    prof = _with("[actuators]\naccel_mm_s2 = 20000.0\nvelocity_mm_s = 150.0\n")
    f = tmp_path / "r.gcode"
    f.write_text(_random_delta_gcode(np.random.default_rng(40 + seed), 8, 110.0))
    planned = _plan(prof, f)
    cmd, comp = run(prof, "lpv-robust", planned)
    excess = carriage_excess(prof, planned, cmd)
    fails = comp.effort_failures()
    lims = comp.core.limiters()
    assert set(lims) == {"a", "b", "c"}
    free, _ = run(prof, "lpv", planned)
    if carriage_excess(prof, planned, free) > 1.0 + 1e-6:  # the unbounded command breaks it: the ladder acted
        assert sum(sum(v for k, v in lim.rungs.items() if k > 0) for lim in lims.values()) > 0
    assert excess <= 1.0 + 1e-6 or fails, excess
    for _axis, fail in fails:  # a failure names its sample and the limit it breaks
        assert 0 <= fail.sample < planned.shape[0] and abs(fail.value) > abs(fail.limit)


def test_bound_holds_on_the_delta_slicer_file():
    """The first layers of the real delta print (PrusaSlicer, off-centre cylinder), auto."""
    src = SLICER_GCODE / "prusaslicer_cylinder30_delta_offcentre.gcode"
    lines = src.read_text().splitlines(keepends=True)
    z_lines = [i for i, ln in enumerate(lines) if ln.startswith(";Z:") or ln.startswith(";LAYER_CHANGE")]
    cut = z_lines[3] if len(z_lines) > 3 else len(lines)
    import pathlib  # noqa: PLC0415
    import tempfile  # noqa: PLC0415

    with tempfile.TemporaryDirectory() as tmp:
        p = pathlib.Path(tmp) / "cut.gcode"
        p.write_text("".join(lines[:cut]))
        planned = _plan(PROFILE, p)
    planned = planned[: min(planned.shape[0], 40000)]
    cmd, comp = run(PROFILE, "auto", planned, chunk=4096)
    assert comp.mode == "lpv-robust"
    assert carriage_excess(PROFILE, planned, cmd) <= 1.0 + 1e-6 or comp.effort_failures()


def test_robust_at_zero_uncertainty_is_the_nominal_solve(tmp_path):
    """No band (freq_tolerance 0, damping_scale [1, 1]): no corner model, and lpv-robust's command
    is lpv's on the same model grid exactly (effort off in both)."""
    text = PROFILE.path.read_text().replace(
        "de_mm = 39.91", "de_mm = 39.91\nfreq_tolerance = 0.0\ndamping_scale = [1.0, 1.0]")
    prof = parse_profile(text, PROFILE.path)
    assert _delta_robust_set(prof, {}) == []
    assert len(_delta_robust_set(PROFILE, {})) > 0
    f = tmp_path / "r.gcode"
    f.write_text(_random_delta_gcode(np.random.default_rng(7), 6, 100.0))
    planned = _plan(prof, f)
    a, _ = run(prof, "lpv-robust", planned, {"effort": "off"})
    b, _ = run(prof, "lpv", planned, {"model_grid_mm": 2.0})
    assert np.array_equal(a, b)
    c, _ = run(PROFILE, "lpv-robust", planned, {"effort": "off"})
    assert not np.allclose(a, c)  # with the band the corners change the solve


def _square_piece():
    """A 50 mm square at (-60, 0) (towards carriage A), 150 mm/s, 20 m/s^2, from rest."""
    import io  # noqa: PLC0415

    from gcode_fbs.gcode.reader import read_events  # noqa: PLC0415
    from gcode_fbs.planning import plan_trajectory  # noqa: PLC0415

    v = np.array([[-85.0, -25.0], [-35.0, -25.0], [-35.0, 25.0], [-85.0, 25.0], [-85.0, -25.0]])
    text = ["G90", "M83", "G28", "G4 P0"] + [f"G1 X{x:.3f} Y{y:.3f} F9000" for x, y in v[1:]]
    start = (v[0, 0], v[0, 1], 30.0, 0.0)
    traj = plan_trajectory(read_events(io.BytesIO(("\n".join(text) + "\n").encode()), home_mm=start[:3]),
                           PROFILE.limits, junction="square-corner", sample_period_s=DT, pad_start_s=0.3,
                           pad_end_s=0.3, initial_position_mm=start, keep_pieces=False)
    xyz = np.asarray(traj.xyz_mm, float)
    return xyz, polyline_segments(np.column_stack([v, np.full(v.shape[0], 30.0)]))


def test_plant_off_by_the_band_stays_within_the_stated_error():
    """The mechanical frequency x0.9 and x1.1 (the profile's band): lpv-robust's max contour error on
    the off-centre square piece stays under 32 um (measured 30.3; the nominal lpv 33.3), and under
    the nominal lpv's at x0.9, the band's worst side."""
    xyz, (a, b) = _square_piece()
    cmd, _ = run(PROFILE, "lpv-robust", xyz)
    nom, _ = run(PROFILE, "lpv", xyz)
    worst = {}
    for sf in (0.9, 1.1):
        dyn = scale_dynamics(PROFILE.dynamics, sf, 1.0)
        for name, c in (("robust", cmd), ("nominal", nom)):
            worst[name, sf] = float(np.max(contour_error_mm(simulate_delta(dyn, KIN, c).xyz_mm, a, b))) * 1e3
    assert max(worst["robust", 0.9], worst["robust", 1.1]) <= 32.0, worst
    assert worst["robust", 0.9] < worst["nominal", 0.9], worst


def test_stacked_past_prediction_equals_each_models_own():
    """RobustWindows._modal_past_multi (all models in one call) against DeltaLpvStream._modal_past per model,
    with a random committed history and tail."""
    comp = compensation.build("lpv-robust", PROFILE, {})
    st = comp.core
    rng = np.random.default_rng(11)
    hist = st._n_taps + 5
    st._cmd[:hist] = rng.normal(scale=0.1, size=(hist, 3))
    st._K = st._c0 + hist
    st._zeta = rng.normal(size=3) + 1j * rng.normal(size=3)
    models = st._window_models(np.array([[-70.0, 20.0, 30.0], [30.0, -50.0, 30.0]]))
    tail = rng.normal(scale=0.1, size=(st._m * st._L, 3))
    for w in range(2):
        mdl = st._take(models, w)
        Y, z_mech = st._modal_past_multi(mdl["S"], tail, st._LC)
        corners = [st._take(d, w) for d, _ in models["Fr"]]  # the corners' own tables (a window keeps only the stack)
        own = [st._modal_past(dict(mdl), tail, st._LC)] + [st._modal_past(mk, tail, st._LC) for mk in corners]
        assert Y.shape[0] == 1 + len(corners) == 3
        np.testing.assert_allclose(Y, np.stack(own), rtol=1e-10, atol=1e-12)
        ref = dict(mdl)
        st._modal_past(ref, tail, st._LC)
        np.testing.assert_allclose(z_mech, ref["z_mech"], rtol=1e-10, atol=1e-14)


def test_band_corners_with_another_mode_count_run_per_model(tmp_path):
    """robust_corners=band includes damping x2, which can turn a damped pair real (another number of modes):
    those models are predicted one by one; the command is finite, as long as the input, and differs from edges'."""
    f = tmp_path / "r.gcode"
    f.write_text(_random_delta_gcode(np.random.default_rng(5), 4, 90.0))
    planned = _plan(PROFILE, f)
    band, _ = run(PROFILE, "lpv-robust", planned, {"robust_corners": "band", "effort": "off"})
    edges, _ = run(PROFILE, "lpv-robust", planned, {"effort": "off"})
    assert np.all(np.isfinite(band)) and not np.allclose(band, edges)
    assert np.abs(band - planned).max() < 1.0  # within the profile's correction bound


def test_floor_shortcut_equals_its_definition():
    """BoundedWindows._within_floors: every |second difference| <= thr_a and |first difference| <= thr_v,
    per carriage, NaN failing; one floor for all carriages and one per carriage, on a seeded sweep."""
    from types import SimpleNamespace

    from gcode_fbs.fbs.delta.effort import BoundedWindows, one_floor

    rng = np.random.default_rng(16)
    for k in range(3000):
        s = 10 ** rng.uniform(-4, 0)
        c = np.cumsum(rng.normal(size=(112, 3)) * s * 0.01, axis=0)
        if k % 7 == 0:
            c[rng.integers(112), rng.integers(3)] = np.nan
        ta = np.full(3, 10 ** rng.uniform(-6, -2))
        tv = np.full(3, 10 ** rng.uniform(-4, 0))
        if k % 2:
            ta, tv = ta * rng.uniform(0.5, 2.0, 3), tv * rng.uniform(0.5, 2.0, 3)
        d2 = c[2:] - 2.0 * c[1:-1] + c[:-2]
        ref = bool(np.all(np.abs(d2) <= ta) and np.all(np.abs(c[2:] - c[1:-1]) <= tv))
        assert BoundedWindows._within_floors(SimpleNamespace(_thr_a=ta, _thr_v=tv, _thr_one=one_floor(ta, tv)), c) == ref, k
