"""Contour-weighted rows of the H-frame's robust solve (gcode_fbs/fbs/hframe/weighted.py, issue 16)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _compensate import max_contour_um, run

from gcode_fbs import compensation
from gcode_fbs.errors import CompensationError
from gcode_fbs.fbs.core.robust import scale_hframe
from gcode_fbs.fbs.hframe import weighted
from gcode_fbs.fbs.hframe.weighted import (
    HeldBeltBound,
    PastKernels,
    RunningPast,
    WeightedWindowLS,
    contour_rows,
    motion_weights,
)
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


@pytest.mark.parametrize("seed", range(3))
def test_gram_from_the_weight_changes_is_the_weighted_sum_of_the_chunks(seed):
    """The Gram built from the chunks where the weight changes against sum_c w_c A_c^T A_c (each model's
    rows of the chunk), runs of equal weights and single changes mixed, two parts."""
    rng = np.random.default_rng(seed)
    m, r, n, chunk = 3, 48, 9, 4
    a = rng.normal(size=(m * r, n))
    ls = WeightedWindowLS(a, rng.normal(size=(m * r, 2)), [1.0, 0.5, 0.3], parts=2, chunk=chunk)
    n_ch = r // chunk
    cw = np.round(rng.uniform(0.002, 1.0, n_ch), 3)
    cw[2:6] = cw[1]  # a run
    cw[n_ch // 2:n_ch // 2 + 3] = 0.002  # a run at the second part's start
    ref = np.zeros((n, n))
    for c in range(n_ch):
        rows = np.concatenate([k * r + np.arange(c * chunk, (c + 1) * chunk) for k in range(m)])
        ref += cw[c] * a[rows].T @ a[rows]
    got = ls.gram(cw)
    iu = np.triu_indices(n)
    ref[np.diag_indices(n)] += ls._ridge
    np.testing.assert_allclose(got[iu], ref[iu], rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    assert np.all(np.tril(got, -1) == 0.0)  # the factor reads the upper triangle only


@pytest.mark.parametrize("seed", range(3))
def test_projection_by_fft_is_the_current_columns_product(seed):
    """``A^T v`` by correlation with each row part's responses against the product (an LTI operator: column
    i of part k, sequence s at row r is h[k, s, r + (n_C - 1 - i) L]); columns that are not LTI: None."""
    rng = np.random.default_rng(seed)
    kp, seqs, lc, n_c, knot = 6, 2, 24, 7, 2
    h = rng.normal(size=(kp, seqs, lc + (n_c - 1) * knot))
    a = np.empty((kp, lc, seqs, n_c))
    for i in range(n_c):
        a[:, :, :, i] = np.moveaxis(h[:, :, (n_c - 1 - i) * knot:(n_c - 1 - i) * knot + lc], 2, 1)
    a = a.reshape(kp * lc, seqs * n_c)
    proj = weighted._CurrentKernels.of(a, kp, seqs, knot)
    v = rng.normal(size=kp * lc)
    np.testing.assert_allclose(proj.project(v), a.T @ v, rtol=0, atol=1e-12 * np.abs(a.T @ v).max())
    bent = a.copy()
    bent[3, 2] += 1e-9
    assert weighted._CurrentKernels.of(bent, kp, seqs, knot) is None


def _lti_past(rng, m, parts, seqs, lc, n_p, knot):
    """Past columns of an LTI window operator: column (s, q) of row part k at row r is g[k, s, r + q L], the
    responses ending before n_p L (coefficient J - 1 - n_p would not reach the window)."""
    g = rng.normal(size=(m * parts, seqs, lc + (n_p - 1) * knot))
    g[:, :, n_p * knot:] = 0.0
    p = np.empty((m * parts, lc, seqs, n_p))
    for q in range(n_p):
        p[:, :, :, q] = np.moveaxis(g[:, :, q * knot:q * knot + lc], 2, 1)
    return g, p.reshape(m * parts * lc, seqs * n_p)


@pytest.mark.parametrize("seed", range(3))
def test_running_past_is_the_past_columns_product(seed):
    """The running free response against the dense ``P p_P`` of every window (an independent computation),
    with the stored coefficients revised after they were added (a step back), and stale values stored at and
    after the window (which it must not see)."""
    rng = np.random.default_rng(seed)
    m, parts, seqs, lc, n_p, knot, nup = 3, 2, 2, 20, 9, 2, 4
    g, past = _lti_past(rng, m, parts, seqs, lc, n_p, knot)
    kern = PastKernels(past, m, parts, seqs, knot, nup)
    np.testing.assert_array_equal(kern.g, g[:, :, :n_p * knot])
    run_past = RunningPast(kern)
    coef = np.zeros((400, seqs))  # coefficient k at row k (before 0: at rest)
    j, seen_back = 0, 0
    for _ in range(60):
        coef[j:j + 3 * nup] = rng.normal(size=(3 * nup, seqs))  # the window's own and stale ones after it
        if j >= 2 * nup and rng.uniform() < 0.3:  # a step back: the window before again, revised
            j -= nup
            seen_back += 1
            coef[j:j + nup] = rng.normal(size=(nup, seqs))
        got = run_past.rows(j, lambda k0, k1: coef[k0:k1])
        pv = np.zeros((n_p, seqs))
        for q in range(n_p):  # column q: coefficient j - 1 - q
            if j - 1 - q >= 0:
                pv[q] = coef[j - 1 - q]
        ref = past @ pv.T.ravel()
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-11 * max(1.0, np.abs(ref).max()))
        j += nup
    assert seen_back > 5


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


@pytest.mark.parametrize("rows", [CONTOUR, {}], ids=["contour", "default"])
def test_contour_rows_within_the_stated_error_over_the_band(hframe, high_speed, rows):
    """The band's corners (every mode together) and seeded random plants inside the band, each mode off
    on its own; and the actuator bounds hold (belts within 1.5x the path acceleration times sqrt 2).
    The default (adaptive) rows as the contour rows everywhere."""
    traj, verts = high_speed
    cmd = run(hframe, "fbs-racking-robust", traj, rows)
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


def test_contour_stream_past_rows_are_the_dense_product(hframe, high_speed, monkeypatch):
    """Every window of the contour streams (effort bound on: windows stepped back and solved again) reads the
    past's effect off the running free response equal to the models' past columns times the coefficients,
    and projects it onto the current columns as their product does."""
    worst, back, proj = [], [], []
    orig = weighted._WeightedMixin._weighted

    def check(self, j, whiten=False):
        got = self._past.rows(j, self._coef)
        ref = self._wls.p @ self._past_vector(j)
        worst.append(float(np.abs(got - ref).max() / max(1.0, np.abs(ref).max())))
        dense = self._wls.a.T @ ref  # the projection the solve takes of them (by FFT for the x solve's stack)
        proj.append((self._wls._proj is not None, float(np.abs(self._wls.project(ref) - dense).max()
                                                        / max(1.0, np.abs(dense).max()))))
        back.append(j < getattr(self, "_last_j", -1))
        self._last_j = j
        return orig(self, j, whiten)

    monkeypatch.setattr(weighted._WeightedMixin, "_weighted", check)
    traj, _ = high_speed
    run(hframe, "fbs-racking-robust", traj, CONTOUR)
    assert len(worst) > 50 and max(worst) < 1e-12
    assert any(back)
    assert any(by_fft for by_fft, _ in proj) and max(e for _, e in proj) < 1e-12


def test_held_belt_bound_floor_lies_within_its_limits_at_every_sample():
    """The floor lets a command inside it pass without the limits being formed (EffortLimiter.violation), so it
    must lie within the held limits, which read the other axis up to ``width`` samples past the range: a y
    acceleration spike just after the range tightens x's last samples (the floor once read the range alone)."""
    from gcode_fbs.fbs.core.effort import BeltBound, SampleLog

    dt = 1e-3
    for spike_at in (138, 140, 141, 99, 97):
        y = SampleLog()
        c = np.zeros(300)
        c[spike_at:] = 0.5 * 1e4 * dt * dt  # a 10,000 mm/s^2 step of y at one sample
        y.append(np.cumsum(np.cumsum(c)) - np.cumsum(np.cumsum(c))[0])
        held = HeldBeltBound(BeltBound((21000.0, 21000.0), (300.0, 300.0), y, dt), 2)
        fa, fv = held.floor(100, 140)
        a_lo, a_hi, v_lo, v_hi = held(100, 140)
        assert np.all(a_hi >= fa) and np.all(a_lo <= -fa) and np.all(v_hi >= fv) and np.all(v_lo <= -fv), spike_at


# --- adaptive rows (robust_rows=adaptive, the default) ------------------------------------------------

ADAPTIVE = {"robust_rows": "adaptive"}


def test_adaptive_rows_without_a_mark_are_the_uniform_solve(hframe, high_speed):
    """No sample off by more than the threshold: every window takes the uniform rows' unrolled solve, bit for bit."""
    traj, _ = high_speed
    for effort in ("on", "off"):
        assert np.array_equal(run(hframe, "fbs-racking-robust", traj, {**ADAPTIVE, "contour_above_um": 1e9, "effort": effort}),
                              run(hframe, "fbs-racking-robust", traj, {"robust_rows": "uniform", "effort": effort}))


@pytest.mark.parametrize("effort", ["on", "off"])
def test_adaptive_rows_marking_every_moving_sample_are_the_contour_rows(hframe, high_speed, effort):
    """Threshold 0 marks every sample the plan leaves off (all but the rests, where the contour rows weigh 1
    on both axes, the uniform rows' solve): the contour rows' command to the solves' rounding, the bound's
    rungs and step backs taken alike."""
    traj, _ = high_speed
    a = run(hframe, "fbs-racking-robust", traj, {**ADAPTIVE, "contour_above_um": 0, "effort": effort})
    b = run(hframe, "fbs-racking-robust", traj, {**CONTOUR, "effort": effort})
    np.testing.assert_allclose(a, b, atol=1e-7)


def test_adaptive_rows_do_not_depend_on_how_the_input_is_cut(hframe, high_speed):
    traj, _ = high_speed
    a = run(hframe, "fbs-racking-robust", traj, ADAPTIVE, chunk=2500)
    b = run(hframe, "fbs-racking-robust", traj, ADAPTIVE, chunk=313)
    np.testing.assert_allclose(a, b, atol=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_adaptive_marks_are_the_flags_widened_by_a_window(seed):
    """The rows' marks over random flags pushed and fed in random pieces, against a direct loop over the
    samples: y's within a window's length of a flag either side; x's the same where its rows were still
    buffered when the flag came (a fake x buffer keeping its last ``keep`` rows)."""
    from types import SimpleNamespace  # noqa: PLC0415

    from gcode_fbs.fbs.hframe.racking import DecoupledRackingStream  # noqa: PLC0415

    rng = np.random.default_rng(seed)
    span, n, keep = 20, 400, 12
    flags = rng.uniform(size=n) < 0.01
    flags[150:160] = True
    s = DecoupledRackingStream.__new__(DecoupledRackingStream)  # the mark state alone
    s._mask_span, s._since, s._since_fed, s._flag_pending = span, span + 1, span + 1, np.zeros(0, bool)
    xs = s._xs = SimpleNamespace(_x=np.zeros((0, 5)), _x0=0, _n_in=0, columns=5)
    rows = np.zeros(n)  # every x row's mark as the buffer leaves it
    fed, i, k = [], 0, 0
    while i < n:
        m = int(min(rng.integers(1, 60), n - i))
        s._flag_pending = np.concatenate([s._flag_pending, flags[i:i + m]])
        mark = s._mark_x(flags[i:i + m])
        rows[xs._x0:xs._n_in] = xs._x[:, -1]  # the buffered rows as marked back
        new = np.zeros((m, 5))
        new[:, -1] = mark
        rows[i:i + m] = mark
        xs._x = np.concatenate([xs._x, new])[-keep:]
        xs._n_in += m
        xs._x0 = xs._n_in - xs._x.shape[0]
        i += m
        while k < i - span or (i == n and k < n):  # y is fed behind x (its latency), the rest at the end
            q = int(min(rng.integers(1, 40), (i - k) if i == n else i - span - k))
            fed.append(s._fed_marks(q))
            k += q
    idx = np.flatnonzero(flags)
    want_y = np.array([np.any(np.abs(idx - t) <= span) for t in range(n)])
    np.testing.assert_array_equal(np.concatenate(fed) != 0.0, want_y)
    # x: after a flag always; before it only within the rows buffered when it came (or pushed with it)
    assert np.all(rows[want_y] <= 1.0) and np.all(rows[~want_y] == 0.0)
    after = np.array([np.any((idx <= t) & (idx >= t - span)) for t in range(n)])
    assert np.all(rows[after] == 1.0)
    for f in idx:  # the rows within `keep` before a flag, and those of its own push, are marked
        assert np.all(rows[max(f - min(span, keep), 0):f] == 1.0)


def test_adaptive_rows_with_the_eq_b3_x_solve_mark_y_alone(hframe, high_speed):
    """design_lever_mm=0 solves x by Eq. B.3 (a plain stream, no weighted rows): y alone is adaptive, and with
    every moving sample marked it is the contour rows' y."""
    traj, _ = high_speed
    opts = {"design_lever_mm": 0}
    a = run(hframe, "fbs-racking-robust", traj, {**opts, **ADAPTIVE, "contour_above_um": 0})
    b = run(hframe, "fbs-racking-robust", traj, {**opts, **CONTOUR})
    np.testing.assert_allclose(a, b, atol=1e-7)
