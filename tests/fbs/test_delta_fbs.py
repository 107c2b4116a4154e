"""Delta LPV FBS (Ch. IV): window numerics, solvers, modes, streaming and safety."""

from __future__ import annotations

import io

import numpy as np
import pytest
import scipy.linalg
from scipy import signal

from gcode_fbs import compensation as comp_table
from gcode_fbs.dynamics.delta_simulate import simulate_delta
from gcode_fbs.errors import CompensationError
from gcode_fbs.fbs.builders import build_delta
from gcode_fbs.fbs.core.bspline import uniform_kernel
from gcode_fbs.fbs.delta.settings import derive_delta_settings, window_length_procedure
from gcode_fbs.fbs.delta.solve import pinv_solve, qr_factor, qr_solve, switching_kkt, switching_operator
from gcode_fbs.fbs.delta.window import (
    DeltaWindowSettings,
    current_matrix,
    modal_filtered_kernels,
    mode_kernels,
    past_matrix,
)
from gcode_fbs.gcode.reader import read_events
from gcode_fbs.metrics import contour_error_mm
from gcode_fbs.metrics_delta import carriage_acceleration_stats
from gcode_fbs.planning import plan_trajectory
from gcode_fbs.profiles import load_profile
from gcode_fbs.safety import check_command

PROFILE = load_profile("delta_mp_pro")
MODEL = PROFILE.dynamics
KIN = PROFILE.kinematics
OPTS: dict = {}


def run(mode: str, xyz: np.ndarray, options: dict | None = None, chunk: int | None = None) -> np.ndarray:
    comp = comp_table.build(mode, PROFILE, {**OPTS, **(options or {})})
    if chunk is None:
        parts = [comp.push(xyz)]
    else:
        parts = [comp.push(xyz[i:i + chunk]) for i in range(0, xyz.shape[0], chunk)]
    parts.append(comp.finish())
    return np.concatenate(parts)


def corner_piece(centre, side_mm=60.0, rest_s=0.3, junction="square-corner") -> tuple[np.ndarray, np.ndarray]:
    """A short L-shaped piece of a square (one 90 degree corner) at ``centre``, planned, starting and
    ending at rest; returns the samples and the path vertices."""
    cx, cy = centre
    h = side_mm / 2
    verts = np.array([[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h]])
    text = ["G90", "M83", "G28", "G4 P0"]
    text += [f"G1 X{x:.4f} Y{y:.4f} F9000" for x, y in verts[1:]]
    start = (verts[0, 0], verts[0, 1], 30.0, 0.0)
    traj = plan_trajectory(read_events(io.BytesIO(("\n".join(text) + "\n").encode()), home_mm=start[:3]), PROFILE.limits, junction=junction,
                           sample_period_s=PROFILE.sample_period_s, pad_start_s=rest_s, pad_end_s=rest_s,
                           initial_position_mm=start, keep_pieces=False)
    return np.asarray(traj.xyz_mm, float), np.column_stack([verts, np.full(3, 30.0)])


def rms_contour_um(cmd: np.ndarray, verts: np.ndarray) -> float:
    out = simulate_delta(MODEL, KIN, cmd).xyz_mm  # the independent frozen-model simulator
    ce = contour_error_mm(out, verts[:-1], verts[1:])
    return float(np.sqrt(np.mean(ce ** 2)) * 1e3)


# ---- window numerics -------------------------------------------------------------------------

def test_mode_kernels_equal_first_order_filtering():
    kernel = uniform_kernel(5, 5)
    lam = np.array([0.95 * np.exp(0.3j), 0.8 + 0.0j, 0.99 * np.exp(-1.1j)])
    g = mode_kernels(lam, kernel, 120)
    u = np.zeros(120)
    u[:kernel.size] = kernel
    for r, lr in enumerate(lam):
        expect = signal.lfilter([0.0, 1.0], [1.0, -lr], u.astype(complex))  # g[t] = lam g[t-1] + B(t-1)
        np.testing.assert_allclose(g[r], expect, rtol=0, atol=1e-13)


@pytest.mark.parametrize("xyz", [(0.0, 0.0, 30.0), (40.0, -69.0, 30.0), (-95.0, 20.0, 100.0)])
def test_modal_filtered_kernels_equal_direct_impulse_convolution(xyz):
    kernel = uniform_kernel(5, 5)
    T = 260
    mf = MODEL.parameterised().modal(np.array([xyz]))
    F = modal_filtered_kernels(mf.c, mf.b, mf.weight, mode_kernels(mf.lam, kernel, T))[0]
    h = MODEL.impulse(np.array(xyz), T)  # direct model, state-space recursion (independent of the modal form)
    for o in range(3):
        for i in range(3):
            expect = np.convolve(h[:, o, i], kernel)[:T]
            np.testing.assert_allclose(F[o, i], expect, rtol=0, atol=1e-10 * np.abs(expect).max())


def test_window_matrices_layout():
    geom = DeltaWindowSettings(5, 5, 196, 44, 22, switch_coefficients=6)
    assert geom.n_cur == 39  # basis J + 39 starts after the window's last row
    rng = np.random.default_rng(1)
    F = rng.normal(size=(3, 3, geom.n_lags))
    N = current_matrix(F, geom)
    P = past_matrix(F, geom, 6)
    assert N.shape == (3 * 196, 3 * 39) and P.shape == (3 * 196, 18)
    for _ in range(300):
        o, i, rho, c, q = rng.integers(3), rng.integers(3), rng.integers(196), rng.integers(39), rng.integers(6)
        lag = geom.row0 + rho - c * geom.knot_spacing
        assert N[o * 196 + rho, i * 39 + c] == (F[o, i, lag] if lag >= 0 else 0.0)
        assert P[o * 196 + rho, i * 6 + q] == F[o, i, geom.row0 + rho + (q + 1) * geom.knot_spacing]


# ---- solvers ---------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(4))
def test_window_solvers_equal_lstsq(seed):
    rng = np.random.default_rng(seed)
    N = rng.normal(size=(120, 30)) * np.logspace(-3, 1, 30)  # badly scaled columns
    y = rng.normal(size=120)
    ref = np.linalg.lstsq(N, y, rcond=None)[0]
    for x in (pinv_solve(N, y), qr_solve(N, y), qr_solve(N, y, qr_factor(N, "householder"))):
        np.testing.assert_allclose(x, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("seed", range(4))
def test_switching_kkt_equals_null_space_solution(seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(80, 18))
    C = rng.normal(size=(6, 18))
    b = rng.normal(size=80)
    d = rng.normal(size=6)
    x = switching_kkt(A, C, b, d)
    np.testing.assert_allclose(C @ x, d, atol=1e-10)
    # independent: x = x_p + Z w, Z a null-space basis of C, w the unconstrained least squares
    xp = np.linalg.lstsq(C, d, rcond=None)[0]
    Z = scipy.linalg.null_space(C)
    w = np.linalg.lstsq(A @ Z, b - A @ xp, rcond=None)[0]
    np.testing.assert_allclose(x, xp + Z @ w, rtol=1e-8, atol=1e-10)
    # the factorised form used per window: A (p_hat - p_bar) = M r for d = C p_bar + r
    pbar, r = rng.normal(size=18), rng.normal(size=6)
    phat = switching_kkt(A, C, A @ pbar, C @ pbar + r)
    np.testing.assert_allclose(A @ (phat - pbar), switching_operator(A, C) @ r, rtol=1e-8, atol=1e-10)


# ---- modes ------------------------------------------------------------------------------------

def test_parameterised_and_direct_controllers_agree():
    xyz, _ = corner_piece((40.0, -69.0), side_mm=40.0, rest_s=0.15)
    xyz = xyz[:700]
    a = run("lpv-exact", xyz)
    b = run("lpv-param", xyz)
    corr = np.abs(a - xyz).max()
    assert corr > 0.05  # a real correction
    assert np.abs(a - b).max() <= 1e-9 * corr


def test_constant_configuration_modes_coincide():
    # z-only motion: the model does not depend on z, so every per-window model is the same one;
    # the single-point controller (modal state prediction) must equal the LTI baseline frozen
    # there and the per-row controller (impulse responses, displacement form).
    n = 900
    t = np.arange(n) * 1e-3
    z = 30.0 + 8.0 * np.clip((t - 0.2) / 0.4, 0, 1) ** 3 * (10 - 15 * np.clip((t - 0.2) / 0.4, 0, 1)
                                                          + 6 * np.clip((t - 0.2) / 0.4, 0, 1) ** 2)
    xyz = np.column_stack([np.full(n, -60.0), np.full(n, 35.0), z])
    single = run("lpv-single", xyz)
    base = run("fbs-baseline", xyz, {"baseline_at": "-60,35,0"})
    param = run("lpv-param", xyz)
    corr = np.abs(single - xyz).max()
    assert corr > 1e-3
    assert np.abs(single - base).max() <= 1e-9 * corr
    assert np.abs(single - param).max() <= 1e-8 * corr


def test_lpv_accuracy_against_exact_and_baseline_off_centre():
    xyz, verts = corner_piece((40.0, -69.0), side_mm=50.0)
    e = {m: rms_contour_um(run(m, xyz), verts) for m in ("none", "fbs-baseline", "lpv", "lpv-exact")}
    assert e["lpv"] <= 1.5 * e["lpv-exact"]
    assert e["fbs-baseline"] >= 5.0 * e["lpv"]
    assert e["none"] > 10 * e["lpv"]


def test_switching_compensation_makes_the_prediction_continuous():
    # Eq. 4.10: after the correction, model 2's prediction at the window boundary has model 1's
    # position and velocity.
    import gcode_fbs.fbs.delta.lpv as dl

    seen = []
    orig = dl.DeltaLpvStream._switch

    def spy(self, prep, yP2, tail):
        corr = orig(self, prep, yP2, tail)
        y1 = self._modal_past(self._prev, tail, 2)
        y2 = yP2[:, :2] + corr[:, :2]
        seen.append((np.abs(y1 - yP2[:, :2]).max(), np.abs(y2[:, 0] - y1[:, 0]).max(),
                     np.abs((y2[:, 1] - y2[:, 0]) - (y1[:, 1] - y1[:, 0])).max(), np.abs(y1[:, 0] - yP2[:, 0]).max(),
                     self._J * self._L + self.geom.row0))
        return corr

    xyz, _ = corner_piece((-80.0, 0.0), side_mm=50.0)
    comp = build_delta(PROFILE, "lpv-switch", OPTS)
    comp.core._switch = spy.__get__(comp.core)
    comp.push(xyz)
    comp.finish()
    jumps = np.array(seen)
    assert jumps[:, 0].max() > 1e-5  # models did switch (a jump of more than 10 nm somewhere)
    assert jumps[:, 1].max() <= 1e-9 and jumps[:, 2].max() <= 1e-9
    # the stream's record of the boundary mismatch (what the benchmark prints): one per switched window
    st = comp.core
    assert len(st.switch_mismatch_mm) == len(seen) == st.windows - 1  # the first window has no past model
    np.testing.assert_allclose(np.frombuffer(st.switch_mismatch_mm), jumps[:, 3], rtol=0, atol=1e-9)
    adv = comp.settings.update * comp.settings.knot_spacing  # entry i is window i + 1
    np.testing.assert_array_equal(np.arange(1, len(seen) + 1) * adv + comp.settings.row0, jumps[:, 4])


# ---- streaming, safety, table -------------------------------------------------------------------

def test_streaming_in_chunks_equals_one_push_and_rest_stays_at_rest():
    xyz, _ = corner_piece((0.0, 40.0), side_mm=30.0, rest_s=0.2)
    whole = run("lpv", xyz)
    assert whole.shape == xyz.shape
    hh = run("lpv", xyz, {"qr_method": "householder"})  # Householder QR: the same least squares
    assert np.abs(hh - whole).max() <= 1e-9 * np.abs(whole - xyz).max()
    np.testing.assert_allclose(run("lpv", xyz, chunk=333), whole, rtol=0, atol=1e-12)
    np.testing.assert_allclose(whole[0], xyz[0], atol=1e-12)
    np.testing.assert_allclose(whole[-1], xyz[-1], atol=1e-12)
    rest = np.repeat([[20.0, -10.0, 50.0]], 700, axis=0)
    np.testing.assert_allclose(run("lpv-switch", rest), rest, rtol=0, atol=1e-12)


def test_correction_bound_is_the_safety_check_and_reach_stops_the_run_with_the_time():
    # the correction bound has one place for every kind: safety.check_command (the pipeline's guard)
    xyz, _ = corner_piece((40.0, -69.0), side_mm=50.0)
    comp = comp_table.build("lpv", PROFILE, {})
    cmd = np.concatenate([comp.push(xyz), comp.finish()])
    corr = np.linalg.norm(cmd - xyz, axis=1).max()
    assert 0.01 < corr < PROFILE.safety.max_correction_mm
    with pytest.raises(CompensationError, match="max_correction_mm"):
        check_command(xyz, cmd, max_correction_mm=0.01, travel_min_mm=PROFILE.travel_min_mm,
                      travel_max_mm=PROFILE.travel_max_mm, kinematics=KIN)
    check_command(xyz, cmd, max_correction_mm=PROFILE.safety.max_correction_mm, travel_min_mm=PROFILE.travel_min_mm,
                  travel_max_mm=PROFILE.travel_max_mm, kinematics=KIN)
    with pytest.raises(CompensationError, match="unknown delta FBS option"):
        comp_table.build("lpv", PROFILE, {"max_correction_mm": 1.0})  # not an FBS setting any more
    comp = comp_table.build("lpv", PROFILE, {})
    far = np.repeat([[0.0, 0.0, 30.0]], 50, axis=0)
    far[40:] = [400.0, 0.0, 30.0]
    with pytest.raises(CompensationError, match=r"t = 0\.040 s .*reach"):
        comp.push(far)


def test_reach_check_allows_half_a_step_at_the_boundary():
    comp = build_delta(PROFILE, "lpv", OPTS)
    half = 0.5 / 80.0
    top = float(KIN.z_range_mm[1])
    pts = np.array([[0.0, 0.0, top + 0.9 * half], [0.0, 0.0, top + 1.1 * half], [130.0 + 0.9 * half, 0.0, 30.0],
                    [0.0, -130.0 - 1.1 * half, 30.0], [10.0, 10.0, 100.0]])
    ok, proj = comp.map.reachable(pts)
    assert ok.tolist() == [True, False, True, False, True]
    assert proj[0, 2] == top and np.hypot(*proj[2, :2]) == pytest.approx(130.0, abs=1e-12)
    assert np.all(KIN.reachable(proj[ok]))
    np.testing.assert_array_equal(proj[4], pts[4])


def test_table_rows_and_auto():
    assert comp_table.resolve("auto", "delta") == "lpv-robust"
    for name in ("fbs-baseline", "lpv-exact", "lpv-param", "lpv-single", "lpv-switch", "lpv", "lpv-robust"):
        assert comp_table.spec(name).kinds == frozenset({"delta"})
        with pytest.raises(CompensationError):
            comp_table.resolve(name, "hframe")
    with pytest.raises(CompensationError, match="unknown delta FBS option"):
        comp_table.build("lpv", PROFILE, {"windowpoints": 100})
    with pytest.raises(CompensationError, match="baseline_at"):
        comp_table.build("fbs-baseline", PROFILE, {"baseline_at": "1,2"})


def test_settings_from_profile_and_derived():
    s = derive_delta_settings(PROFILE)
    assert s == {"degree": 5, "knot_spacing": 5, "window_points": 196, "coefficients": 44, "update": 22,
                 "impulse_tolerance": 1e-3}
    s = derive_delta_settings(PROFILE, {"coefficients": "auto", "update": "auto", "knot_spacing": "auto"})
    assert s["knot_spacing"] == 5  # knots at 200 Hz, above the highest mode (183 Hz)
    assert s["coefficients"] == 196 // 5 + 5 and s["update"] == s["coefficients"] // 2


def test_window_length_procedure_is_the_worst_settling():
    tol = 1e-3
    n, where = window_length_procedure(MODEL, tol=tol, spacing_mm=40.0, n_max=2000)
    h = MODEL.impulse(where, 2000)  # direct model
    mag = np.abs(h).max(axis=(1, 2))
    assert np.all(mag[n:] <= tol * mag.max()) and mag[n - 1] > tol * mag.max()
    h0 = MODEL.impulse(np.array([0.0, 0.0, 0.0]), 2000)
    m0 = np.abs(h0).max(axis=(1, 2))
    assert np.flatnonzero(m0 > tol * m0.max())[-1] + 1 <= n


def test_carriage_acceleration_stats_sine():
    dt = 1e-3
    t = np.arange(2000) * dt
    w = 2 * np.pi * 10.0
    des = np.column_stack([np.sin(w * t), np.zeros_like(t), t])
    sim = des.copy()
    sim[:, 1] = 0.5 * np.sin(w * t)
    st = carriage_acceleration_stats(sim, des, dt)
    assert st["A"]["rms_mm_s2"] == pytest.approx(w ** 2 / np.sqrt(2), rel=2e-3)
    assert st["A"]["error_max_mm_s2"] == pytest.approx(0.0, abs=1e-6)
    assert st["B"]["max_mm_s2"] == pytest.approx(0.5 * w ** 2, rel=2e-3)
    assert st["B"]["desired_rms_mm_s2"] == 0.0
    assert st["C"]["rms_mm_s2"] == pytest.approx(0.0, abs=1e-6)
