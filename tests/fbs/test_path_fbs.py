"""The joint x/y robust solve with path-coordinate error rows (``fbs-robust robust_path=on``, issue 16)."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import pytest
from _compensate import zero_band_profile

from gcode_fbs import compensation
from gcode_fbs.dynamics.lti import CartesianDynamics, DiscreteLTI
from gcode_fbs.dynamics.simulate import simulate_plant
from gcode_fbs.fbs.core.bspline import uniform_kernel
from gcode_fbs.fbs.core.filtered import filtered_kernel, truncate_impulse
from gcode_fbs.fbs.core.lti import LtiFbsStream, LtiWindowSolver, past_count, window_matrices
from gcode_fbs.fbs.core.path import PathFbsStream, PathWindowSolver, path_weights
from gcode_fbs.fbs.core.robust import scale_modes
from gcode_fbs.fbs.core.settings import derive_settings
from gcode_fbs.metrics import contour_error_mm
from gcode_fbs.profiles import load_profile
from gcode_fbs.simulation import plan_file
from gcode_fbs.simulation.run import EXTRUDE

DT = 1e-3
CUBE = pathlib.Path(__file__).resolve().parents[1] / "data" / "gcode" / "prusaslicer_cube20_marlin2_m83.gcode"


def test_path_weights_are_the_normal_and_a_tangent_share():
    rng = np.random.default_rng(3)
    ang = rng.uniform(0, 2 * np.pi, 40)
    xy = np.cumsum(np.column_stack([np.cos(ang), np.sin(ang)]) * 0.1, axis=0)
    xy[20:24] = xy[19]  # a rest
    w = 0.05
    cxx, cxy, cyy = path_weights(xy, w, 1e-9, corner=0)
    for i in range(cxx.size):
        c = np.array([[cxx[i], cxy[i]], [cxy[i], cyy[i]]])
        d = xy[i + 2] - xy[i]
        if np.hypot(*d) < 1e-9:
            assert np.array_equal(c, np.eye(2))  # at rest: met in both coordinates
            continue
        t = d / np.hypot(*d)
        n = np.array([-t[1], t[0]])
        assert np.allclose(c @ n, n, atol=1e-15) and np.allclose(c @ t, w * t, atol=1e-15)


def _axes(f_scales=(1.0,), w=None):
    """Window matrices of x (46 Hz) and y (42.5 Hz) models, frequency scaled, on one window geometry."""
    gx, gy = (DiscreteLTI.from_modes([(f, 0.1, 1.0)], DT) for f in (46.0, 42.5))
    settings = derive_settings([gx, gy], DT, None, {"degree": 5})
    kern = uniform_kernel(5, settings.knot_spacing)
    imps = [[truncate_impulse(scale_modes(g, [(f, 1.0)]), 1e-6) for f in f_scales] for g in (gx, gy)]
    row0 = 1 + min(i.delay for ii in imps for i in ii)
    mats = []
    for ii in imps:
        fk = [filtered_kernel(kern, i) for i in ii]
        n_p = max(past_count(f.size, row0, settings.knot_spacing) for f in fk)
        mats.append([window_matrices(f, settings, row0, n_p) for f in fk])
    return settings, imps, mats, row0


def _target(n=4000, seed=5):
    """A planar path: smooth rest-to-rest moves of x and y together (corners where they change)."""
    rng = np.random.default_rng(seed)
    out = np.zeros((n, 2))
    t = 300
    while t < n - 900:
        d = int(rng.integers(150, 400))
        s = np.linspace(0, 1, d)[:, None]
        step = rng.normal(size=2) * 10.0
        out[t:t + d] += step * s**4 * (35 - 84 * s + 70 * s**2 - 20 * s**3)
        out[t + d:] += step
        t += d + int(rng.integers(0, 60))
    return out


def _run(stream, x, chunk=700):
    parts = [stream.push(x[i:i + chunk]) for i in range(0, x.shape[0], chunk)]
    parts.append(stream.finish())
    return np.concatenate(parts)


@pytest.mark.parametrize("f_scales", [(1.0,), (1.0, 0.8, 1.2)])
def test_unit_tangent_weight_is_the_per_axis_solve(f_scales):
    """``w_t = 1``: every sample's x and y errors alike, so x and y decouple and each is the per-axis
    (multi-model) solve of Eq. B.3 with row weights ``sqrt(w)``."""
    settings, imps, mats, row0 = _axes(f_scales)
    w = [1.0] + [0.5] * (len(f_scales) - 1)
    x = _target()
    sol = PathWindowSolver(mats[0], mats[1], w, settings, row0, tangent_weight=1.0)
    joint = _run(PathFbsStream(sol), x)
    for k in range(2):
        per = LtiWindowSolver(imps[k], settings, row0=row0, weights=np.sqrt(w))
        ref = _run(LtiFbsStream(per), x[:, k])
        assert np.abs(joint[:, k] - ref).max() < 1e-6  # mm: a nanometre (the SVD cut vs the Cholesky)


def test_the_command_does_not_depend_on_the_chunking():
    settings, _, mats, row0 = _axes((1.0, 0.8, 1.2))
    sol = PathWindowSolver(mats[0], mats[1], [1.0, 0.5, 0.5], settings, row0, tangent_weight=0.02, effort_weight=1.0)
    x = _target(3000, seed=9)
    a = _run(PathFbsStream(sol), x, chunk=3000)
    b = _run(PathFbsStream(sol), x, chunk=137)
    assert a.shape == x.shape and np.array_equal(a, b)


def _zero_band_profile():
    return zero_band_profile(load_profile("cartesian_generic"))


def _compensate(prof, mode, planned, options):
    comp = compensation.build(mode, prof, dict(options))
    parts = [comp.push(planned[i:i + 5000]) for i in range(0, planned.shape[0], 5000)]
    parts.append(comp.finish())
    return np.concatenate(parts), comp


def test_path_solve_at_zero_uncertainty_is_the_nominal_one():
    prof = _zero_band_profile()
    x = np.zeros((3000, 3))
    x[:, :2] = 100.0 + _target(3000, seed=2)
    for effort in ("on", "off"):
        a, _ = _compensate(prof, "fbs-robust", x, {"robust_path": "on", "effort": effort})
        b, _ = _compensate(prof, "fbs", x, {"effort": effort})
        assert np.array_equal(a, b)


def test_path_and_row_options_are_refused_outside_their_mode():
    from gcode_fbs.errors import CompensationError  # noqa: PLC0415

    prof = load_profile("cartesian_generic")
    with pytest.raises(CompensationError, match="fbs-robust only"):
        compensation.build("fbs", prof, {"tangent_weight": 0.1})
    with pytest.raises(CompensationError, match="fbs-robust only"):  # a Cartesian machine's contour rows
        compensation.build("fbs", prof, {"robust_rows": "contour"})
    with pytest.raises(CompensationError, match="fbs-racking-robust only"):
        compensation.build("fbs", load_profile("hframe_ender5"), {"robust_rows": "contour"})
    hframe = load_profile("hframe_ender5")
    for mode in ("fbs-racking", "fbs-racking-robust"):
        with pytest.raises(CompensationError, match="fbs-robust only"):
            compensation.build(mode, hframe, {"robust_path": "on"})
    with pytest.raises(CompensationError, match="fbs-racking-robust only"):
        compensation.build("fbs-racking", hframe, {"robust_tangent": 0.01})


@pytest.fixture(scope="module")
def cube_layer(tmp_path_factory):
    """The first ~45 s of the PrusaSlicer cube (skirt, perimeters, first solid infill) planned on cartesian_generic."""
    path = tmp_path_factory.mktemp("path") / "layer.gcode"
    path.write_text("".join(CUBE.read_text().splitlines(keepends=True)[:200]))
    prof = load_profile("cartesian_generic")
    traj, planned, segs = plan_file(prof, path, 0.4)
    return prof, planned, np.asarray(traj.kind) == EXTRUDE, segs


def _max_contour_um(prof, cmd, on, segs, f=1.0, s=1.0):
    d = CartesianDynamics(axes={k: (scale_modes(v, [(f, s)]) if v is not None else None) for k, v in prof.dynamics.axes.items()})
    out = simulate_plant(dataclasses.replace(prof, dynamics=d), cmd)
    pr = segs["printing"]
    return 1e3 * float(contour_error_mm(out[on], segs["start"][pr], segs["end"][pr]).max())


#: the path solve's stated worst case on the cube's first layer over the declared band's corners
#: (f x0.8, x1.2; damping x0.5, x2), um; measured 26.4 at f x0.8 damping x0.5 (corner weight 0.2; at 0.5 22.5;
#: the per-axis robust solve 55.4, MZV 42.6)
PATH_BAND_MAX_UM = 28.0


def test_path_solve_within_the_stated_error_off_by_the_band_and_within_the_bound(cube_layer):
    prof, planned, on, segs = cube_layer
    path, comp = _compensate(prof, "fbs-robust", planned, {"robust_path": "on"})
    per_axis, _ = _compensate(prof, "fbs-robust", planned, {"robust_path": "off"})
    worst = {}
    for f, s in ((0.8, 0.5), (0.8, 2.0), (1.2, 0.5), (1.2, 2.0)):
        worst[(f, s)] = (_max_contour_um(prof, path, on, segs, f, s), _max_contour_um(prof, per_axis, on, segs, f, s))
    assert max(v[0] for v in worst.values()) <= PATH_BAND_MAX_UM, worst
    assert worst[(0.8, 0.5)][0] < 0.6 * worst[(0.8, 0.5)][1]  # the lower band edge, the per-axis solve's worst
    # the effort bound: no window left over it, and the command's acceleration within it (or the plan's own peak)
    assert comp.effort_failures() == []
    acc = np.abs(np.diff(path[:, :2], 2, axis=0)) / DT**2
    plan_acc = np.abs(np.diff(planned[:, :2], 2, axis=0)) / DT**2
    wide = np.maximum.reduce([np.roll(plan_acc, k, axis=0) for k in range(-2, 3)])
    bound = 1.5 * prof.limits.accel_mm_s2
    assert np.all(acc <= np.maximum(bound, wide) * (1 + 1e-9) + 1e-6)


def test_slow_ramp_raises_the_tangent_weight_to_one_as_the_plan_slows():
    # seeded speeds from rest to 20x the ramp's speed along random directions: C t = w' t with
    # w' = w + (1 - w) exp(-(v / slow)^2) (v: the central difference's speed per sample), C n = n
    rng = np.random.default_rng(11)
    slow, w = 0.03, 0.002
    v = np.concatenate([[0.0], rng.uniform(0.0, 20 * slow, 60)])
    ang = rng.uniform(0, 2 * np.pi)
    xy = np.cumsum(np.column_stack([np.cos(ang) * v, np.sin(ang) * v]), axis=0)
    cxx, cxy, cyy = path_weights(xy, w, 1e-9, corner=0, slow_mm=slow)
    base = path_weights(xy, w, 1e-9, corner=0)
    t = np.array([np.cos(ang), np.sin(ang)])
    nrm = np.array([-t[1], t[0]])
    for i in range(cxx.size):
        c = np.array([[cxx[i], cxy[i]], [cxy[i], cyy[i]]])
        sp = 0.5 * (v[i + 1] + v[i + 2])
        if sp <= 5e-10:
            assert np.array_equal(c, np.eye(2))
            continue
        want = w + (1 - w) * np.exp(-(sp / slow) ** 2)
        assert np.allclose(c @ t, want * t, atol=1e-12) and np.allclose(c @ nrm, nrm, atol=1e-12)
        if sp > 10 * slow:  # fast: the ramp is gone (exp(-100))
            b = np.array([[base[0][i], base[1][i]], [base[1][i], base[2][i]]])
            assert np.allclose(c, b, atol=1e-12)
