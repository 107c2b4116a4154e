"""Numerical core of the FBS: basis, exact recovery, NMP plants, window convergence, streaming."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import BSpline
from scipy.signal import cont2discrete, lfilter

from gcode_fbs.fbs.core.bspline import (
    evaluate_uniform,
    normalized_basis_matrix,
    open_basis_matrix,
    open_knots,
    uniform_basis_matrix,
    uniform_kernel,
)
from gcode_fbs.fbs.core.filtered import truncate_impulse
from gcode_fbs.fbs.core.lti import LtiFbsStream, LtiWindowSolver, WindowSettings, fbs_full


def second_order(f_hz, zeta, dt=1e-3):
    w = 2 * np.pi * f_hz
    b, a, _ = cont2discrete(([w * w], [1, 2 * zeta * w, w * w]), dt, "zoh")
    return b.ravel(), a


def smooth_moves(n, rng, pad=300, amp=20.0):
    """Sum of C^3 rest-to-rest moves, at rest at both ends."""
    x = np.zeros(n)
    t = pad
    while t < n - pad - 600:
        d = int(rng.integers(150, 600))
        s = np.linspace(0, 1, d)
        x[t:t + d] += (step := rng.normal() * amp) * s**4 * (35 - 84 * s + 70 * s**2 - 20 * s**3)
        x[t + d:] += step
        t += d + int(rng.integers(0, 100))
    return x


def run_stream(solver, target, chunks=7):
    st = LtiFbsStream(solver)
    out = [st.push(c) for c in np.array_split(target, chunks)]
    out.append(st.finish())
    return np.concatenate(out)


# --- basis -----------------------------------------------------------------------------------

def test_uniform_basis_is_a_partition_of_unity_and_matches_scipy():
    m, L = 5, 7
    N = uniform_basis_matrix(400, m, L)
    # rows covered by all m+1 overlapping basis functions (bases before 0 are absent here)
    assert np.allclose(N[(m + 1) * L:300].sum(axis=1), 1.0, atol=1e-13)
    j = 3
    ref = BSpline.basis_element(np.arange(m + 2) * L + j * L, extrapolate=False)(np.arange(400.0))
    assert np.allclose(N[:, j], np.nan_to_num(ref), atol=1e-14)
    assert uniform_kernel(m, L).sum() == pytest.approx(L)  # integral of a cardinal B-spline


def test_evaluate_uniform_equals_basis_matrix_product():
    rng = np.random.default_rng(1)
    m, L = 5, 4
    c = rng.normal(size=60)  # c[j + m] belongs to basis j = -m .. 54
    full = uniform_basis_matrix(200 + (m + 1) * L, m, L, 60)  # bases shifted by m spans
    ref = (full @ c)[m * L:m * L + 200]
    assert np.allclose(evaluate_uniform(c, m, L, 0, 50), ref, atol=1e-12)


def test_open_knots_follow_eq_b1_and_basis_sums_to_one():
    g = open_knots(5, 10, 12)
    assert np.all(g[:6] == 0) and np.array_equal(g[6:], (np.arange(6, 18) - 5) * 10.0)
    B = open_basis_matrix(70, 5, 10, 12)
    assert np.allclose(B.sum(axis=1), 1.0) and B[0, 0] == 1.0


def test_normalized_basis_clamped_both_ends():
    N = normalized_basis_matrix(300, 5, 25)
    assert np.allclose(N.sum(axis=1), 1.0) and N[0, 0] == 1.0 and N[-1, -1] == 1.0


@pytest.mark.parametrize("m", range(8))
def test_bases_equal_scipy_bsplines_bit_for_bit(m):
    """The numpy Cox-de Boor of core.bspline against scipy.interpolate.BSpline: same bytes."""
    for L in (1, 2, 3, 7, 10, 25, 33):
        knots = np.arange(m + 2, dtype=float) * L
        t = np.arange((m + 1) * L + 1, dtype=float)
        ref = np.nan_to_num(BSpline.basis_element(knots, extrapolate=False)(t), nan=0.0)
        assert uniform_kernel(m, L).tobytes() == ref.tobytes(), L
    for nb in range(m + 1, m + 20, 3):
        for ns in (2, 3, 50, 301):
            j = np.arange(nb + m + 1)
            g = np.clip((j - m) / (nb - m), 0.0, 1.0)  # Eq. (2.11), n = nb - 1
            ref = BSpline.design_matrix(np.linspace(0.0, 1.0, ns), g, m).toarray()
            assert normalized_basis_matrix(ns, m, nb).tobytes() == ref.tobytes(), (nb, ns)
    for L, nb, ns in ((1, m + 1, 5), (3, m + 4, 70), (10, m + 9, 200)):
        knots = open_knots(m, L, nb)
        t = np.arange(ns, dtype=float)
        inside = t < knots[nb]
        ref = np.zeros((ns, nb))
        ref[inside] = BSpline.design_matrix(t[inside], knots, m).toarray()
        assert open_basis_matrix(ns, m, L, nb).tobytes() == ref.tobytes(), (L, nb, ns)


# --- exact recovery --------------------------------------------------------------------------

@pytest.mark.parametrize("h", [np.array([0.0, 0.0, 0.0, 1.0]),  # pure 3-sample delay
                               np.array([0.0, 1.0, 0.6, 0.25, 0.05])])  # stable minimum-phase FIR
@pytest.mark.parametrize("L", [1, 4])
def test_target_in_the_spline_space_is_recovered_exactly(h, L):
    assert np.all(np.abs(np.roots(np.trim_zeros(h))) < 1)
    rng = np.random.default_rng(7)
    m, n = 5, 1500
    coef = np.zeros(n // L + 1)
    live = slice(10, n // L - 60)
    coef[live] = np.cumsum(rng.normal(size=coef[live].size))
    coef[live.stop:] = coef[live.stop - 1]
    u_true = uniform_basis_matrix(n, m, L, coef.size) @ coef
    target = lfilter(h, [1.0], u_true)
    s = WindowSettings(m, L, 120, 120 // L + m, max(1, 30 // L), 1e-9)
    cmd = run_stream(LtiWindowSolver(truncate_impulse(h, 1e-9), s), target)
    out = lfilter(h, [1.0], cmd)  # independent simulation
    assert np.abs(out - target).max() < 1e-9 * np.abs(target).max()


def test_knot_spacing_one_is_the_exact_inverse_of_a_minimum_phase_plant():
    h = np.array([1.0, -0.5, 0.2])  # zeros inside the unit circle: the inverse is a stable IIR
    rng = np.random.default_rng(3)
    target = smooth_moves(2500, rng, amp=5.0)
    s = WindowSettings(5, 1, 60, 65, 20, 1e-12)
    cmd = run_stream(LtiWindowSolver(truncate_impulse(h, 1e-12), s), target)
    assert np.allclose(cmd, lfilter([1.0], h, target), atol=1e-9)


def test_non_minimum_phase_plant_stays_bounded_and_reduces_error():
    # 40 Hz mode with a right-half-plane zero at 60 Hz (like the delta's electrical part)
    w, wz, z = 2 * np.pi * 40, 2 * np.pi * 60, 0.1
    b, a, _ = cont2discrete(([-w * w / wz, w * w], [1, 2 * z * w, w * w]), 1e-3, "zoh")
    b = b.ravel()
    assert np.any(np.abs(np.roots(np.trim_zeros(b))) > 1)  # non-minimum-phase
    target = smooth_moves(5000, np.random.default_rng(5))
    s = WindowSettings(5, 5, 300, 65, 15, 1e-6)
    cmd = run_stream(LtiWindowSolver(truncate_impulse((b, a), 1e-6), s), target)
    e_fbs = target - lfilter(b, a, cmd)
    e_none = target - lfilter(b, a, target)
    assert np.all(np.isfinite(cmd)) and np.abs(cmd - target).max() < 0.5 * np.abs(target).max()
    assert np.sqrt(np.mean(e_fbs**2)) < 0.2 * np.sqrt(np.mean(e_none**2))


def test_windowed_converges_to_full_preview_as_the_window_grows():
    b, a = second_order(30.0, 0.05)
    target = smooth_moves(2500, np.random.default_rng(11))
    imp = truncate_impulse((b, a), 1e-8)
    full, _ = fbs_full(imp, target, 5, 10)
    diffs = []
    for lc in (60, 120, 240, 480):
        s = WindowSettings(5, 10, lc, lc // 10 + 5, 3, 1e-8)
        cmd = run_stream(LtiWindowSolver(imp, s), target)
        diffs.append(np.abs(lfilter(b, a, cmd) - lfilter(b, a, full)).max())
    assert all(d1 < d0 for d0, d1 in zip(diffs, diffs[1:]))
    assert diffs[-1] < 1e-3 * diffs[0]


def test_stream_output_does_not_depend_on_chunking_and_ends_at_rest():
    b, a = second_order(52.8, 0.1)
    target = smooth_moves(4000, np.random.default_rng(2))
    solver = LtiWindowSolver(truncate_impulse((b, a), 1e-6), WindowSettings(5, 3, 210, 75, 23, 1e-6))
    one = run_stream(solver, target, chunks=1)
    rng = np.random.default_rng(0)
    cuts = np.sort(rng.integers(0, target.size, 40))
    st = LtiFbsStream(solver)
    many = np.concatenate([st.push(c) for c in np.split(target, cuts)] + [st.finish()])
    assert many.shape == target.shape
    assert np.allclose(one, many, atol=1e-12)
    assert one[0] == 0.0  # starts exactly at rest (bases before t = 0 at rest)
    assert abs(one[-1] - target[-1]) < 1e-9  # static gain preserved by the truncation


def test_vectorised_recursion_equals_window_by_window_loop():
    b, a = second_order(52.8, 0.1)
    target = smooth_moves(3000, np.random.default_rng(4))
    solver = LtiWindowSolver(truncate_impulse((b, a), 1e-6), WindowSettings(5, 4, 220, 60, 15, 1e-6))
    assert solver.recursion_fir is not None
    fast = run_stream(solver, target)
    solver.recursion_fir = None  # force the per-window recursion of Eq. (B.3)
    slow = run_stream(solver, target)
    assert np.allclose(fast, slow, atol=1e-11)


def test_thesis_window_literal_is_unstable_and_longer_window_is_stable():
    b, a = second_order(52.8, 0.1)
    imp = truncate_impulse((b, a), 1e-6)
    assert LtiWindowSolver(imp, WindowSettings(5, 20, 220, 22, 11, 1e-6)).recursion_radius() > 1
    assert LtiWindowSolver(imp, WindowSettings(5, 20, 440, 22, 11, 1e-6)).recursion_radius() < 0.1


def test_settings_validation():
    with pytest.raises(ValueError, match="n_up"):
        WindowSettings(5, 4, 200, 10, 11)
    with pytest.raises(ValueError, match="advance"):
        WindowSettings(5, 20, 100, 22, 11)


# --- the window-stream base and the package map ----------------------------------------------

def test_long_stream_trims_its_buffers_and_keeps_the_output():
    # > 4 TRIM samples in small chunks: the base drops the consumed front of both buffers
    # (absolute indexing survives the drops) and the output equals a single push's
    from gcode_fbs.fbs.core.stream import TRIM

    b, a = second_order(52.8, 0.1)
    target = smooth_moves(5 * TRIM, np.random.default_rng(7))
    solver = LtiWindowSolver(truncate_impulse((b, a), 1e-6), WindowSettings(5, 2, 120, 65, 20, 1e-6))
    one = run_stream(solver, target, chunks=1)
    st = LtiFbsStream(solver)
    many = np.concatenate([st.push(c) for c in np.array_split(target, 97)] + [st.finish()])
    # (rounding of the batched recursion only: a misplaced index after a drop would be a mm step)
    np.testing.assert_allclose(many, one, rtol=0, atol=1e-12 * np.abs(one).max())
    assert st._x0 > 0 and st._coff > 0  # both fronts were dropped
    assert st._x.shape[0] < 2 * TRIM and st._c.shape[0] < 2 * TRIM + 1024
    assert abs(many[-1] - target[-1]) < 1e-9


def test_finish_holds_the_last_value_or_the_given_tail():
    b, a = second_order(52.8, 0.1)
    solver = LtiWindowSolver(truncate_impulse((b, a), 1e-6), WindowSettings(5, 3, 210, 75, 23, 1e-6))
    target = smooth_moves(1500, np.random.default_rng(3))
    held = LtiFbsStream(solver)
    out_held = np.concatenate([held.push(target), held.finish()])
    explicit = LtiFbsStream(solver)
    out_tail = np.concatenate([explicit.push(target), explicit.finish(tail=np.full(5, target[-1]))])
    np.testing.assert_array_equal(out_held, out_tail)  # a constant tail is the held value
    other = LtiFbsStream(solver)
    out_other = np.concatenate([other.push(target), other.finish(tail=np.full(5, target[-1] + 1.0))])
    assert out_other.shape == target.shape
    assert np.abs(out_other[-50:] - out_held[-50:]).max() > 1e-3  # the preview sees the tail


def test_package_map_names_every_fbs_mode_and_imports_nothing_numerical():
    import subprocess
    import sys

    import gcode_fbs.fbs as fbs
    from gcode_fbs import compensation

    fbs_modes = [s for s in compensation.TABLE if s.builder.startswith("gcode_fbs.fbs.")]
    assert {s.name for s in fbs_modes} == {"fbs", "fbs-racking", "fbs-racking-coupled", "fbs-baseline", "lpv-exact",
                                           "lpv-param", "lpv-single", "lpv-switch", "lpv", "fbs-robust",
                                           "fbs-racking-robust", "fbs-payload", "lpv-robust"}
    for s in fbs_modes:
        assert f"``{s.name}``" in fbs.__doc__
        assert s.builder.split(":")[1].startswith("build_")
    code = "import sys, gcode_fbs.fbs; print(sorted(m for m in sys.modules if m.startswith('gcode_fbs.fbs.')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
