"""Contour-weighted rows of the H-frame's robust solve (gcode_fbs/fbs/hframe/weighted.py, issue 16)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _compensate import max_contour_um, run

from gcode_fbs import compensation
from gcode_fbs.errors import CompensationError
from gcode_fbs.fbs.core.robust import scale_hframe
from gcode_fbs.fbs.hframe.weighted import HeldBeltBound, WeightedWindowLS, contour_rows, motion_weights
from gcode_fbs.metrics import actuator_positions

CONTOUR = {"robust_rows": "contour"}


# --- the weighted window least squares ---------------------------------------------------------

@pytest.mark.parametrize("seed", range(4))
def test_weighted_window_ls_is_the_weighted_least_squares(seed):
    """Against numpy's lstsq of the rows scaled by sqrt(weight) (an independent computation)."""
    rng = np.random.default_rng(seed)
    m, r, n, n_p, chunk = 3, 24, 7, 5, 4
    a = rng.normal(size=(m * r, n))
    p = rng.normal(size=(m * r, n_p))
    wm = rng.uniform(0.3, 1.0, m)
    ls = WeightedWindowLS(a, p, wm, parts=2, chunk=chunk)
    # weights constant over each chunk (as the solve holds them), two parts of r / 2 rows
    rw = np.repeat(np.round(rng.uniform(0.01, 1.0, r // chunk), 3), chunk)  # the solve rounds them to 1e-3
    target, past = rng.normal(size=r), rng.normal(size=n_p)
    got, white = ls.solve(rw, target, past, whiten=True)
    b = np.concatenate([wm[k] * target - p[k * r:(k + 1) * r] @ past for k in range(m)])
    s = np.sqrt(np.tile(rw, m))
    ref = np.linalg.lstsq(a * s[:, None], b * s, rcond=None)[0]
    np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-10)
    # the whitening: p + U^-1 z costs exactly |z|^2 more
    z = rng.normal(size=n)

    def cost(q):
        return float(np.sum((s * (a @ q - b)) ** 2))

    assert cost(got + white @ z) - cost(got) == pytest.approx(float(z @ z), rel=1e-8)


def test_row_weights_are_averaged_over_each_chunk():
    rng = np.random.default_rng(7)
    a, p = rng.normal(size=(16, 3)), rng.normal(size=(16, 2))
    ls = WeightedWindowLS(a, p, [1.0], parts=1, chunk=4)
    rw = rng.uniform(0.1, 1.0, 16)
    held = np.repeat(rw.reshape(4, 4).mean(axis=1), 4)
    t, past = rng.normal(size=16), rng.normal(size=2)
    np.testing.assert_allclose(ls.solve(rw, t, past), ls.solve(np.round(held, 3), t, past), rtol=1e-12)


# --- the row weights ----------------------------------------------------------------------------

def test_contour_rows_split_the_contour_form_exactly():
    """e^T (n n^T + w_t' t t^T) e = w_y (e_y - c e_x)^2 + w_x e_x^2 for any motion and error (seeded)."""
    rng = np.random.default_rng(3)
    ang = rng.uniform(0, 2 * np.pi, 500)
    sp = rng.uniform(0.0, 0.2, 500)
    dx, dy = sp * np.cos(ang), sp * np.sin(ang)
    wt, slow = 0.01, 0.02
    wx, wy, c = contour_rows(dx, dy, wt, slow)
    ex, ey = rng.normal(size=500), rng.normal(size=500)
    t = np.column_stack([np.cos(ang), np.sin(ang)])
    nrm = np.column_stack([-t[:, 1], t[:, 0]])
    w = wt + (1 - wt) * np.exp(-(sp / slow) ** 2)
    e = np.column_stack([ex, ey])
    form = np.einsum("ij,ij->i", nrm, e) ** 2 + w * np.einsum("ij,ij->i", t, e) ** 2
    np.testing.assert_allclose(wy * (ey - c * ex) ** 2 + wx * ex ** 2, form, rtol=1e-10, atol=1e-12)


def test_row_weights_at_rest_and_on_axis_aligned_moves():
    wx, wy, c = contour_rows(np.array([0.0, 0.15, 0.0]), np.array([0.0, 0.0, -0.15]), 0.01, 0.02)
    np.testing.assert_allclose(wx, [1.0, 0.01, 1.0], atol=1e-12)
    np.testing.assert_allclose(wy, [1.0, 1.0, 0.01], atol=1e-12)
    np.testing.assert_allclose(c, 0.0, atol=1e-12)
    # the per-axis form: n_axis^2 + w_t t_axis^2 (the same on axis-aligned moves)
    mx, my = motion_weights(np.array([0.0, 0.15, 0.1]), np.array([0.0, 0.0, 0.1]), 0.01, 0.0)
    np.testing.assert_allclose(mx, [1.0, 0.01, 0.505], atol=1e-12)
    np.testing.assert_allclose(my, [1.0, 1.0, 0.505], atol=1e-12)


def test_held_belt_bound_holds_at_every_shift():
    class Shifted:  # limits that vary by sample: +-(10 + i mod 7)
        def __call__(self, i0, i1):
            v = 10.0 + np.arange(i0, i1) % 7
            return -v, v, -2 * v, 2 * v

    base, held = Shifted(), HeldBeltBound(Shifted(), 2)
    lo, hi, vlo, vhi = held(100, 140)
    for k in range(-2, 3):
        blo, bhi, bvlo, bvhi = base(100 + k, 140 + k)
        assert np.all(hi <= bhi) and np.all(lo >= blo) and np.all(vhi <= bvhi) and np.all(vlo >= bvlo)
    assert hi.min() == 10.0


# --- the stream -----------------------------------------------------------------------------------

def test_a_tangent_weight_of_one_is_the_uniform_solve(hframe, high_speed):
    traj, _ = high_speed
    uni = run(hframe, "fbs-racking-robust", traj, {"effort": "off", "robust_rows": "uniform"})
    one = run(hframe, "fbs-racking-robust", traj, {"effort": "off", "robust_rows": "motion", "robust_tangent": 1})
    np.testing.assert_allclose(one, uni, atol=1e-7)


def test_contour_rows_at_zero_uncertainty_are_the_nominal_solve(hframe, high_speed):
    from tests.fbs.test_robust import _zero_band  # noqa: PLC0415

    prof = _zero_band("hframe_ender5")
    traj, _ = high_speed
    for effort in ("on", "off"):
        assert np.array_equal(run(prof, "fbs-racking-robust", traj, {"effort": effort, **CONTOUR}),
                              run(prof, "fbs-racking", traj, {"effort": effort}))


def test_unknown_robust_rows_is_refused(hframe):
    with pytest.raises(CompensationError, match="robust_rows must be"):
        compensation.build("fbs-racking-robust", hframe, {"robust_rows": "diagonal"})
    with pytest.raises(CompensationError, match="robust_tangent must be within 0..1"):
        compensation.build("fbs-racking-robust", hframe, {**CONTOUR, "robust_tangent": 2})


#: the contour rows' stated errors on the thesis rectangle (issue 16's targets: 10 um at the nominal plant,
#: 50 um over the declared band, frequency x0.9..1.1 and damping x0.5..2, every mode together or alone)
NOMINAL_MAX_UM = 10.0
BAND_MAX_UM = 50.0


def test_contour_rows_within_the_stated_error_over_the_band(hframe, high_speed):
    """The band's corners (every mode together) and seeded random plants inside the band, each mode off
    on its own; and the actuator bounds hold (belts within 1.5x the path acceleration times sqrt 2)."""
    traj, verts = high_speed
    cmd = run(hframe, "fbs-racking-robust", traj, CONTOUR)
    assert max_contour_um(hframe, cmd, traj, verts) <= NOMINAL_MAX_UM
    _, q = actuator_positions(hframe, cmd)
    belt = np.abs(np.diff(q[:, :2], 2, axis=0)).max() / hframe.sample_period_s ** 2
    assert belt <= 1.5 * np.sqrt(2) * hframe.limits.accel_mm_s2 * (1 + 1e-6)
    d = hframe.dynamics
    plants = [scale_hframe(d, x=[(f, s)], y=[(f, s)], racking=(f, s)) for f in (0.9, 1.1) for s in (0.5, 2.0)]
    rng = np.random.default_rng(16)
    for _ in range(4):
        f, s = rng.uniform(0.9, 1.1, 3), np.exp(rng.uniform(np.log(0.5), np.log(2.0), 3))
        plants.append(scale_hframe(d, x=[(f[0], s[0])], y=[(f[1], s[1])], racking=(f[2], s[2])))
    worst = max(max_contour_um(dataclasses.replace(hframe, dynamics=p), cmd, traj, verts) for p in plants)
    assert worst <= BAND_MAX_UM


def test_contour_rows_do_not_depend_on_how_the_input_is_cut(hframe, high_speed):
    traj, _ = high_speed
    a = run(hframe, "fbs-racking-robust", traj, CONTOUR, chunk=2500)
    b = run(hframe, "fbs-racking-robust", traj, CONTOUR, chunk=313)
    assert a.shape == traj.shape
    np.testing.assert_allclose(a, b, atol=1e-9)
