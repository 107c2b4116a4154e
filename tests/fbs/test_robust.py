"""Robust FBS over the profile's model uncertainty (issue 16 items 3-4)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _compensate import max_contour_um, run

from gcode_fbs import compensation
from gcode_fbs.dynamics.hframe import racking_lti
from gcode_fbs.dynamics.lti import CartesianDynamics, DiscreteLTI
from gcode_fbs.errors import CompensationError
from gcode_fbs.fbs.core.filtered import truncate_impulse
from gcode_fbs.fbs.core.lti import LtiWindowSolver
from gcode_fbs.fbs.core.robust import (
    Band,
    band_corners,
    corner_weights,
    joint_corners,
    robust_models,
    robust_set,
    scale_hframe,
    scale_modes,
)
from gcode_fbs.fbs.core.settings import WindowSettings
from gcode_fbs.paths import thesis_rectangle
from gcode_fbs.profiles import load_profile
from gcode_fbs.profiles.loader import parse_profile

DT = 1e-3


# --- the model set -----------------------------------------------------------------------------

@pytest.mark.parametrize("f,s", [(0.9, 1.0), (1.1, 0.5), (0.8, 2.0)])
def test_scaled_mode_is_the_model_with_that_mode_moved(f, s):
    g = DiscreteLTI.from_modes([(52.8, 0.10, 1.0)], DT)
    ref = DiscreteLTI.from_modes([(52.8 * f, 0.10 * s, 1.0)], DT)
    out = scale_modes(g, [(f, s)])
    assert np.allclose(out.b, ref.b, atol=1e-13) and np.allclose(out.a, ref.a, atol=1e-13)
    two = DiscreteLTI.from_modes([(30.0, 0.1, 0.7), (80.0, 0.05, 0.3)], DT)
    ref2 = DiscreteLTI.from_modes([(30.0, 0.1, 0.7), (80.0 * f, 0.05 * s, 0.3)], DT)
    out2 = scale_modes(two, [(1.0, 1.0), (f, s)])
    assert np.allclose(out2.b, ref2.b, atol=1e-12) and np.allclose(out2.a, ref2.a, atol=1e-12)
    assert out2.dc_gain() == pytest.approx(1.0)


def test_scaled_racking_is_rebuilt_from_its_mode(hframe):
    d = hframe.dynamics
    f_hz, zeta, c = d.racking_mode
    out = scale_hframe(d, x=[(0.9, 1.0)], racking=(1.1, 2.0))
    ref = racking_lti(f_hz * 1.1, zeta * 2.0, c, scale_modes(d.gxx, [(0.9, 1.0)]))
    assert np.allclose(out.gxtheta.b, ref.b, rtol=1e-9, atol=1e-15) and np.allclose(out.gxtheta.a, ref.a)
    assert out.gyy is d.gyy


def test_band_points():
    assert band_corners([Band(0.0, (1.0, 1.0))]) == []
    pts = band_corners([Band(0.1, (0.5, 2.0)), Band(0.2, (1.0, 1.0))])
    assert [(0.9, 1.0), (1.0, 1.0)] in pts and [(1.0, 1.0), (1.2, 1.0)] in pts and [(1.0, 2.0), (1.0, 1.0)] in pts
    assert len(pts) == 6 + 4  # the second mode's damping is exact: no damping points
    assert len(robust_models(DiscreteLTI.from_modes([(40.0, 0.1, 1.0)], DT), [Band()])) == 7


def test_stacked_copies_of_one_model_are_the_nominal_solve():
    """Multi-model least squares over identical models is the single-model solve (independent check of
    the stacking: the same rows weighted any way have the same minimiser)."""
    imp = truncate_impulse(DiscreteLTI.from_modes([(46.0, 0.1, 1.0)], DT), 1e-6)
    s = WindowSettings(5, 5, 200, 45, 13, 1e-6)
    one = LtiWindowSolver(imp, s)
    many = LtiWindowSolver([imp, imp, imp], s, weights=[1.0, 0.3, 2.0])
    assert np.allclose(many.gain, one.gain, atol=1e-9 * np.abs(one.gain).max())
    assert np.allclose(many.past_gain, one.past_gain, atol=1e-9 * np.abs(one.past_gain).max())


def _zero_band(name: str):
    """The shipped profile with every band set to zero width."""
    text = load_profile(name).path.read_text()
    out = []
    for line in text.splitlines():
        if line.strip().startswith(("freq_tolerance", "damping_scale")):
            continue
        out.append(line)
        if line.startswith("[dynamics."):
            out += ["freq_tolerance = 0.0", "damping_scale = [1.0, 1.0]"]
    return parse_profile("\n".join(out) + "\n", load_profile(name).path)


def test_joint_corners_put_every_mode_at_the_same_end_of_its_own_band():
    pts = joint_corners([Band(0.1, (0.5, 2.0)), Band(0.2, (1.0, 1.0))])
    assert pts == [[(0.9, 0.5), (0.8, 1.0)], [(0.9, 2.0), (0.8, 1.0)], [(1.1, 0.5), (1.2, 1.0)], [(1.1, 2.0), (1.2, 1.0)]]
    assert joint_corners([Band(0.0, (1.0, 1.0))] * 3) == []
    # no frequency band: the two damping corners once each
    assert joint_corners([Band(0.0, (0.5, 2.0))]) == [[(1.0, 0.5)], [(1.0, 2.0)]]


@pytest.mark.parametrize("name,robust,nominal", [("cartesian_generic", "fbs-robust", "fbs"),
                                                 ("hframe_ender5", "fbs-racking-robust", "fbs-racking")])
def test_robust_solve_at_zero_uncertainty_equals_the_nominal_one(name, robust, nominal):
    prof = _zero_band(name)
    assert all(b.freq_tolerance == 0.0 for bands in prof.uncertainty.values() for b in bands)
    traj, _ = thesis_rectangle(150.0, 1e4, 5e7) if prof.kind == "hframe" else thesis_rectangle(
        150.0, 3000.0, 1e6, corner_mm=(50.0, 50.0))
    for effort in ("on", "off"):
        assert np.array_equal(run(prof, robust, traj, {"effort": effort}), run(prof, nominal, traj, {"effort": effort}))
    if prof.kind == "hframe":  # the joint model set is empty too
        assert np.array_equal(run(prof, robust, traj, {"effort": "off", "robust_corners": "joint"}),
                              run(prof, nominal, traj, {"effort": "off"}))


# --- a plant off by the declared band -------------------------------------------------------------

def _hframe_off(d, fx=1.0, fy=1.0, fr=1.0, s=1.0):
    return scale_hframe(d, x=[(fx, s)], y=[(fy, s)], racking=(fr, s))


#: the robust H-frame solve's stated worst case over the declared band (issue 16's target 50; `simulate --mismatch`
#: on the high-speed rectangle sample measures 49.2 um with the default tilt, 51.8 without)
HFRAME_BAND_MAX_UM = 60.0


def test_hframe_robust_within_the_stated_error_over_the_band(hframe, high_speed):
    traj, verts = high_speed
    robust = run(hframe, "fbs-racking-robust", traj)
    nominal = run(hframe, "fbs-racking", traj, {"effort": "off"})
    worst_r = worst_n = 0.0
    for kw in (dict(fx=0.9, fy=0.9, fr=0.9), dict(fx=0.9), dict(s=0.5), dict(s=2.0), dict(fx=1.1, fy=1.1, fr=1.1)):
        plant = dataclasses.replace(hframe, dynamics=_hframe_off(hframe.dynamics, **kw))
        worst_r = max(worst_r, max_contour_um(plant, robust, traj, verts))
        worst_n = max(worst_n, max_contour_um(plant, nominal, traj, verts))
    assert worst_r <= HFRAME_BAND_MAX_UM
    assert worst_r < 0.5 * worst_n  # the nominal solve, unbounded, loses to it over the band


#: the joint set's stated worst case at the four all-modes corners on the thesis rectangle (measured 36.9 um at
#: f x0.9 damping x2; the per-mode set 55.2 there, 16.8 / 25.7 um at the nominal plant)
HFRAME_JOINT_CORNER_MAX_UM = 40.0


def test_hframe_joint_corners_lower_the_error_where_every_mode_is_off(hframe, high_speed):
    traj, verts = high_speed
    cmds = {c: run(hframe, "fbs-racking-robust", traj, {"robust_corners": c, "effort": "off"}) for c in ("modes", "joint")}
    worst = dict.fromkeys(cmds, 0.0)
    for f, s in ((0.9, 2.0), (0.9, 0.5), (1.1, 0.5)):
        plant = dataclasses.replace(hframe, dynamics=_hframe_off(hframe.dynamics, fx=f, fy=f, fr=f, s=s))
        for c, cmd in cmds.items():
            worst[c] = max(worst[c], max_contour_um(plant, cmd, traj, verts))
    assert worst["joint"] <= HFRAME_JOINT_CORNER_MAX_UM
    assert worst["joint"] < 0.8 * worst["modes"]
    # ... and the price: the nominal plant's error rises (the default keeps the per-mode set)
    nominal = {c: max_contour_um(hframe, cmd, traj, verts) for c, cmd in cmds.items()}
    assert nominal["modes"] < nominal["joint"] < 2 * nominal["modes"]


def test_unknown_robust_corners_is_refused(hframe):
    with pytest.raises(CompensationError, match="robust_corners must be 'modes' or 'joint'"):
        compensation.build("fbs-racking-robust", hframe, {"robust_corners": "all"})


def test_cartesian_robust_beats_nominal_at_the_band_edge():
    """Also the tilt (``robust_tilt``, 0 on a Cartesian machine): the lower band edge is the harder side
    (the plan has more content at the lower resonance); weighting it more lowers the error there and
    the band's worst case."""
    prof = load_profile("cartesian_generic")  # declares +-20 %
    traj, verts = thesis_rectangle(150.0, 3000.0, 1e6, corner_mm=(50.0, 50.0))
    robust = run(prof, "fbs-robust", traj)
    tilted = run(prof, "fbs-robust", traj, {"robust_tilt": 4})
    nominal = run(prof, "fbs", traj)
    err = {}
    for f in (0.8, 1.2):
        d = CartesianDynamics(axes={k: scale_modes(v, [(f, 1.0)]) for k, v in prof.dynamics.axes.items()})
        plant = dataclasses.replace(prof, dynamics=d)
        err[f] = [max_contour_um(plant, c, traj, verts) for c in (robust, tilted, nominal)]
        assert err[f][0] < err[f][2]
    assert max_contour_um(prof, robust, traj, verts) < 0.2 * max_contour_um(prof, traj, traj, verts)
    assert err[0.8][1] < err[0.8][0]
    assert max(err[0.8][1], err[1.2][1]) < max(err[0.8][0], err[1.2][0])


# --- the tilt toward the lower band edge -----------------------------------------------------------

def test_corner_weights_are_the_frequency_factors_to_the_minus_tilt():
    corners = band_corners([Band(0.2, (0.5, 2.0)), Band(0.1, (1.0, 1.0))])
    assert corner_weights(corners, 0.0) == [1.0] * len(corners)
    w = dict(zip(map(tuple, corners), corner_weights(corners, 3.0)))
    assert w[((0.8, 1.0), (1.0, 1.0))] == pytest.approx(0.8 ** -3)
    assert w[((1.0, 1.0), (1.1, 1.0))] == pytest.approx(1.1 ** -3)
    assert w[((1.0, 2.0), (1.0, 1.0))] == 1.0  # a damping corner keeps its weight
    models, rel = robust_set(DiscreteLTI.from_modes([(40.0, 0.1, 1.0)], DT), [Band(0.2)], tilt=2.0)
    assert rel[0] == 1.0 and len(models) == len(rel) == 7 and max(rel) == pytest.approx(0.8 ** -2)
