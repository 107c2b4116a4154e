"""fbs-robust --option robust_rows=contour on a Cartesian machine (gcode_fbs/fbs/contour.py, issue 16)."""

from __future__ import annotations

import numpy as np
import pytest
from test_effort import _plan, _random_gcode, cartesian_excess, run

from gcode_fbs import compensation
from gcode_fbs.errors import CompensationError
from gcode_fbs.paths import thesis_rectangle
from gcode_fbs.profiles import load_profile


@pytest.fixture(scope="module")
def cartesian():
    return load_profile("cartesian_generic")


def test_tangent_weight_one_is_the_per_axis_solve(cartesian):
    """At along-path weight 1 every row weighs 1 and y's target is not moved (Q = I): the window-by-window
    weighted solve is the per-axis robust solve (unrolled recursion) at the same weights and knots, to
    rounding; at the default weight it is not."""
    traj, _ = thesis_rectangle(150.0, 3000.0, 1e6)
    same = {"robust_weight": 0.15, "robust_tilt": 3, "knot_spacing": 2, "effort": "off"}
    uniform, _ = run(cartesian, "fbs-robust", traj, same)
    one, comp = run(cartesian, "fbs-robust", traj, {**same, "robust_rows": "contour", "robust_tangent": 1.0})
    assert type(comp.core.stream).__name__ == "ContourXYStream"
    np.testing.assert_allclose(one, uniform, rtol=0, atol=1e-5)  # mm: 10 nm (a ridge of 1e-12 against rcond 1e-10)
    contour, _ = run(cartesian, "fbs-robust", traj, {**same, "robust_rows": "contour"})
    assert np.abs(contour - uniform).max() > 1e-3  # mm: the contour rows change the command


def test_robust_rows_uniform_is_the_per_axis_default(cartesian):
    traj, _ = thesis_rectangle(100.0, 1500.0, 1e6)
    a, _ = run(cartesian, "fbs-robust", traj)
    b, _ = run(cartesian, "fbs-robust", traj, {"robust_rows": "uniform"})
    assert np.array_equal(a, b)


@pytest.mark.parametrize("seed", range(2))
def test_bound_holds_on_random_paths(tmp_path, cartesian, seed):
    """The default contour rows (knot spacing 2) keep every axis within its bound or the plan's own peak."""
    rng = np.random.default_rng(300 + seed)
    f = tmp_path / "r.gcode"
    f.write_text(_random_gcode(rng, 30, 20.0, 200.0, (20.0, 200.0)))
    planned = _plan(cartesian, f)
    cmd, comp = run(cartesian, "fbs-robust", planned, {"robust_rows": "contour"})
    assert np.isfinite(cmd).all()
    assert comp.effort_failures() == []
    assert cartesian_excess(cartesian, planned, cmd) <= 1.0 + 1e-6


def test_does_not_depend_on_chunking(cartesian):
    traj, _ = thesis_rectangle(150.0, 3000.0, 1e6)
    one, _ = run(cartesian, "fbs-robust", traj, {"robust_rows": "contour"}, chunk=traj.shape[0])
    cut, _ = run(cartesian, "fbs-robust", traj, {"robust_rows": "contour"}, chunk=777)
    np.testing.assert_allclose(cut, one, rtol=0, atol=1e-9)


def test_contour_rows_cut_the_contour_error_a_mismatched_plant_leaves(cartesian):
    """On the rectangle at 3000 mm/s^2, the command run through an independent simulation of the plant
    20 % low in frequency at half the damping (dynamics.simulate, not the solver's model): the contour
    rows leave less contour error than the per-axis robust solve at the same weights and knots."""
    from gcode_fbs.metrics import contour_error_mm  # noqa: PLC0415
    from gcode_fbs.simulation.plant import Plant  # noqa: PLC0415

    traj, path = thesis_rectangle(150.0, 3000.0, 1e6)
    plant = Plant(cartesian, cartesian.name).scaled(0.8, 0.5)
    same = {"robust_weight": 0.15, "robust_tilt": 3, "knot_spacing": 2}
    errs = {}
    for name, opts in (("uniform", same), ("contour", {**same, "robust_rows": "contour"})):
        cmd, _ = run(cartesian, "fbs-robust", traj, opts)
        out, _ = plant.simulate(cmd)
        errs[name] = float(np.max(contour_error_mm(out[:, :2], path[:-1], path[1:])))
    assert errs["contour"] < 0.8 * errs["uniform"], errs


@pytest.mark.parametrize("options,match", [
    ({"robust_rows": "adaptive"}, "must be 'uniform' or 'contour'"),
    ({"robust_rows": "contour", "robust_tangent": 2.0}, "within 0..1"),
    ({"robust_rows": "contour", "contour_above_um": 100}, "contour_above_um"),
    ({"robust_rows": "contour", "robust_path": "on"}, "robust_path"),
])
def test_bad_options_refused(cartesian, options, match):
    with pytest.raises(CompensationError, match=match):
        compensation.build("fbs-robust", cartesian, options)
