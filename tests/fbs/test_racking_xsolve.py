"""The decoupled racking FBS's x solve (Eq. C.3 at a fixed lever) against the coupled solve and Eq. B.3.

Every error is measured on the independent plant simulator.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from gcode_fbs import compensation
from gcode_fbs.dynamics.simulate import simulate_plant
from gcode_fbs.errors import CompensationError
from gcode_fbs.fbs.core.bspline import uniform_kernel
from gcode_fbs.fbs.core.filtered import filtered_kernel, truncate_impulse
from gcode_fbs.fbs.core.lti import LtiFbsStream, window_matrices
from gcode_fbs.fbs.hframe.racking import CoupledRackingStream, DecoupledRackingStream, default_design_lever_mm
from gcode_fbs.fbs.hframe.xsolve import FixedLeverXSolver, FixedLeverXStream
from gcode_fbs.metrics import contour_error_mm, polyline_segments, summarize_um
from gcode_fbs.paths import thesis_rectangle


def _run_stream(stream, traj, chunks=3):
    x0 = traj[0]
    parts = [stream.push(c[:, 0] - x0[0], c[:, 1] - x0[1], c[:, 0]) for c in np.array_split(traj, chunks)]
    parts.append(stream.finish())
    cmd = traj.copy()
    cmd[:, 0] = np.concatenate([p[0] for p in parts]) + x0[0]
    cmd[:, 1] = np.concatenate([p[1] for p in parts]) + x0[1]
    return cmd


def _contour(profile, cmd, verts):
    a, b = polyline_segments(verts)
    return summarize_um(contour_error_mm(simulate_plant(profile, cmd)[:, :2], a, b))


@pytest.fixture(scope="module")
def parts(hframe):
    comp = compensation.build("fbs-racking", hframe, {})
    s = comp.core.stream
    return s.x_solver, s.y_solver, s.theta_ba, hframe.dynamics


def test_default_decoupled_solves_x_by_the_fixed_lever_window(hframe, parts):
    x_solver, y_solver, theta_ba, d = parts
    s = DecoupledRackingStream(x_solver, y_solver, theta_ba, d.pivot_x_mm)
    assert s.x_solve.startswith("C.3") and s.design_lever_mm == pytest.approx(140.0 / np.sqrt(3.0))
    assert default_design_lever_mm(d.pivot_x_mm) == pytest.approx(80.829, abs=1e-3)
    assert DecoupledRackingStream(x_solver, y_solver, theta_ba, d.pivot_x_mm, design_lever_mm=0.0).x_solve == "B.3"


def test_design_lever_option_selects_the_x_solve(hframe):
    # --option design_lever_mm=0 is the thesis's decoupled x solve (Eq. B.3); a lever is Eq. C.3 at it
    s0 = compensation.build("fbs-racking", hframe, {"design_lever_mm": 0}).core.stream
    assert s0.x_solve == "B.3" and s0.design_lever_mm == 0.0
    s1 = compensation.build("fbs-racking", hframe, {"design_lever_mm": "50"}).core.stream
    assert s1.x_solve.startswith("C.3") and s1.design_lever_mm == 50.0
    with pytest.raises(CompensationError, match="design_lever_mm"):
        compensation.build("fbs-racking", hframe, {"design_lever_mm": "far"})


def test_rcond_option_reaches_the_fixed_lever_x_solve(hframe):
    # --option rcond=... was dropped on the way to the fixed-lever x solve (it always used 1e-10)
    def x_gain(opts):
        s = compensation.build("fbs-racking", hframe, opts).core.stream
        assert s.x_solve.startswith("C.3")
        return s, s._xs.solver.gain

    s, coarse = x_gain({"rcond": 1e-3})
    theta = truncate_impulse(s.theta_ba, s.x_solver.settings.impulse_tolerance)
    direct = FixedLeverXSolver(s.x_solver.impulse, theta, s.y_solver.impulse, s.x_solver.settings,
                               s.design_lever_mm, rcond=1e-3)
    np.testing.assert_array_equal(coarse, direct.gain)
    default = x_gain({})[1]
    assert np.abs(coarse - default).max() > 1e-6 * np.abs(default).max()  # the cut-off drops singular values


def test_zero_lever_is_eq_b3_exactly(parts, high_speed):
    """d0 = 0 decouples the stacked solve: its x command is the LTI stream's (Eq. B.3)."""
    x_solver, y_solver, theta_ba, _ = parts
    traj, _ = high_speed
    xi = x_solver.impulse
    ti = truncate_impulse(theta_ba, x_solver.settings.impulse_tolerance)
    sol = FixedLeverXSolver(xi, ti, y_solver.impulse, x_solver.settings, 0.0)
    xd, yd = traj[:, 0] - traj[0, 0], traj[:, 1] - traj[0, 1]
    fl = FixedLeverXStream(sol)
    xy = np.column_stack([xd, yd])
    a = np.concatenate([fl.push(xy[:1000]), fl.push(xy[1000:]), fl.finish()])
    lti = LtiFbsStream(x_solver)
    b = np.concatenate([lti.push(xd), lti.finish()])
    assert a.shape == b.shape == xd.shape
    assert np.allclose(a, b, atol=1e-9)


def test_fixed_lever_window_is_the_stacked_least_squares_solve(parts):
    """The gain's x rows solve Eq. (C.3) with D = d0 I: compare with lstsq on a random window."""
    x_solver, y_solver, theta_ba, _ = parts
    st = x_solver.settings
    ti = truncate_impulse(theta_ba, st.impulse_tolerance)
    sol = FixedLeverXSolver(x_solver.impulse, ti, y_solver.impulse, st, 50.0)
    kern = uniform_kernel(st.degree, st.knot_spacing)
    mx, mt, my = (window_matrices(filtered_kernel(kern, i), st, sol.row0, sol.n_past)
                  for i in (x_solver.impulse, ti, y_solver.impulse))
    rng = np.random.default_rng(5)
    rx, ry = rng.normal(size=st.window_points), rng.normal(size=st.window_points)
    px_p, py_p = rng.normal(size=sol.n_past), rng.normal(size=sol.n_past)  # oldest first
    a = np.block([[mx.current, np.zeros_like(my.current)], [50.0 * mt.current, my.current]])
    rhs = np.concatenate([rx - mx.past[:, ::-1] @ px_p,
                          ry - 50.0 * mt.past[:, ::-1] @ px_p - my.past[:, ::-1] @ py_p])
    ref = scipy.linalg.lstsq(a, rhs)[0]
    got = sol.gain @ np.concatenate([rx, ry]) - sol.past_gain_x @ px_p - sol.past_gain_y @ py_p
    nup, nc = st.update, st.coefficients
    scale = np.abs(ref).max()
    assert np.allclose(got[:nup], ref[:nup], atol=1e-7 * scale)
    assert np.allclose(got[nup:], ref[nc:nc + nup], atol=1e-7 * scale)


@pytest.mark.parametrize("lever", [0.0, 50.0, 400.0])
def test_recursion_below_agrees_with_the_eigenvalues(parts, lever):
    """The Gelfand bound's verdict (``recursion_below``) is the eigenvalues' (``recursion_radius() < limit``) on
    both sides of the radius; the matrix powers it takes are the recursion's: ``T^k`` by ``k`` windows."""
    x_solver, y_solver, theta_ba, _ = parts
    st = x_solver.settings
    ti = truncate_impulse(theta_ba, st.impulse_tolerance)
    radius = FixedLeverXSolver(x_solver.impulse, ti, y_solver.impulse, st, lever).recursion_radius()
    assert 0.0 < radius
    for limit in (0.5 * radius, 0.999 * radius, 1.01 * radius, 1.5 * radius, 0.9, 2.0):
        fresh = FixedLeverXSolver(x_solver.impulse, ti, y_solver.impulse, st, lever)  # no radius cached
        assert fresh.recursion_below(limit) == (radius < limit), limit
    sol = FixedLeverXSolver(x_solver.impulse, ti, y_solver.impulse, st, lever)
    t, new, size = sol._transition()
    x = np.eye(2 * size)
    keep = np.setdiff1d(np.arange(2 * size), new)
    assert np.array_equal(t[keep].sum(axis=1), np.ones(keep.size))  # every other row: a shift
    for _ in range(3):
        x = t @ x
    # the bound's third power: the same matrix, the rows of T that are not shifts applied to the state
    y = np.eye(2 * size)
    for _ in range(3):
        nxt = np.empty_like(y)
        nxt[keep] = y[keep + st.update]
        nxt[new] = t[new] @ y
        y = nxt
    assert np.allclose(x, y, rtol=0, atol=1e-12 * np.abs(x).max())


def test_fixed_lever_stream_does_not_depend_on_chunking(parts, high_speed):
    x_solver, y_solver, theta_ba, d = parts
    traj, _ = high_speed
    one = _run_stream(DecoupledRackingStream(x_solver, y_solver, theta_ba, d.pivot_x_mm), traj, chunks=1)
    many = _run_stream(DecoupledRackingStream(x_solver, y_solver, theta_ba, d.pivot_x_mm), traj, chunks=41)
    assert np.allclose(one, many, atol=1e-12)


@pytest.mark.parametrize("corner", [(80.0, 140.0), (20.0, 140.0)])
def test_decoupled_within_20_percent_of_coupled_and_better_than_eq_b3(hframe, parts, corner):
    """High-speed rectangle, profile defaults (m=5, L=2): the measured relation, with margins.

    Measured (x 80..200): Eq. B.3 x 0.107 / 0.865 um; fixed-lever x 0.039 / 0.597; coupled
    (Gxθ truncated at 1e-7) 0.042 / 0.586.  (x 20..140): 0.158 / 1.581; 0.043 / 0.627; coupled
    0.088 / 0.566 at the default 1e-6 truncation.  The coupled reference here truncates Gxθ at
    1e-7: at 1e-6 its truncated racking prediction alone costs it ~0.015 um RMS.
    """
    x_solver, y_solver, theta_ba, d = parts
    traj, verts = thesis_rectangle(150.0, 1e4, 5e7, corner_mm=corner)
    st = x_solver.settings
    ti = truncate_impulse(theta_ba, st.impulse_tolerance * 0.1)
    cou = _contour(hframe, _run_stream(CoupledRackingStream(x_solver.impulse, ti, y_solver.impulse, st,
                                                            d.pivot_x_mm), traj), verts)
    dec = _contour(hframe, _run_stream(DecoupledRackingStream(x_solver, y_solver, theta_ba, d.pivot_x_mm), traj),
                   verts)
    b3 = _contour(hframe, _run_stream(DecoupledRackingStream(x_solver, y_solver, theta_ba, d.pivot_x_mm,
                                                             design_lever_mm=0.0), traj), verts)
    assert 1 / 1.2 <= dec.rms_um / cou.rms_um <= 1.2
    assert 1 / 1.2 <= dec.max_um / cou.max_um <= 1.2
    # the thesis's decoupled x solve (Eq. B.3) is the one that misses by ~2x
    assert b3.rms_um > 2.0 * dec.rms_um and b3.max_um > 1.3 * dec.max_um
