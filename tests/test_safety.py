"""Safety of the emitted command (issue 8): gcode_fbs.safety, and the real pipeline against it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gcode_fbs import safety
from gcode_fbs.errors import CompensationError, PlanningError
from gcode_fbs.profiles import load_profile

from _reliability import readback as _readback, run_cli
from conftest import REPO

# --------------------------------------------------------------------------- helpers


class _Result:
    def __init__(self, code, out, err):
        self.exit_code, self.output = code, out + err


def run_process(args):
    return _Result(*run_cli(["process", *args, "-q"]))


def readback(path):
    p, t, _e, lines, header = _readback(path)
    return p, t, lines, header


# A short H-frame job that starts at the homed corner (0, 0): lift, a fast travel, a fast side.
HF_JOB = "G21\nG90\nM83\nG28\nG1 Z10 F1200\nG0 X80 Y140 F6000\nG4 P0\nG1 X200 Y140 F9000\nG4 P0\nG1 X200 Y160\n"


@pytest.fixture(scope="module")
def hf_outputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("hf")
    src = d / "job.gcode"
    src.write_text(HF_JOB)
    out = {}
    for mode in ("none", "fbs"):
        dst = d / f"{mode}.gcode"
        r = run_process([str(src), "-o", str(dst), "--profile", "hframe_ender5", "--compensation", mode])
        assert r.exit_code == 0, r.output
        out[mode] = dst
    return out


# --------------------------------------------------------------------------- check_planned / check_command


TMIN, TMAX = (0.0, 0.0, 0.0), (220.0, 220.0, 250.0)


def test_check_planned_names_line_axis_and_travel():
    p = np.array([[0, 0, 0], [100, 50, 1], [221.5, 50, 1], [300, 50, 1]], float)
    with pytest.raises(PlanningError) as ei:
        safety.check_planned(p, travel_min_mm=TMIN, travel_max_mm=TMAX, sample_lines=[3, 4, 7, 8])
    assert ei.value.line == 7
    assert "X221.5000" in str(ei.value) and "0..220" in str(ei.value)
    safety.check_planned(p[:2], travel_min_mm=TMIN, travel_max_mm=TMAX)  # inside: no error
    # the boundary itself (and a hair within epsilon) is inside; beyond it is not
    safety.check_planned(np.array([[220 + 0.009, -0.009, 250.0]]), travel_min_mm=TMIN, travel_max_mm=TMAX)
    with pytest.raises(PlanningError):
        safety.check_planned(np.array([[0.0, -0.011, 250.0]]), travel_min_mm=TMIN, travel_max_mm=TMAX)


@pytest.mark.parametrize("n", [128, 300, 1031])
def test_check_planned_finds_the_first_point_outside_in_long_paths(n):
    """Paths of 128 rows and more take the blocked min/max: a single point outside (or NaN), anywhere,
    in the blocks or in the rows after them, is found and named by its line."""
    rng = np.random.default_rng(n)
    p = rng.uniform(1.0, 200.0, size=(n, 3))
    lines = np.arange(n) + 10
    safety.check_planned(p, travel_min_mm=TMIN, travel_max_mm=TMAX, sample_lines=lines)
    for i in sorted({0, 127, n - 1, *rng.integers(0, n, 4).tolist()}):
        for axis in range(3):
            for bad in (-0.5, TMAX[axis] + 0.5, np.nan):
                q = p.copy()
                q[i, axis] = bad
                with pytest.raises(PlanningError) as ei:
                    safety.check_planned(q, travel_min_mm=TMIN, travel_max_mm=TMAX, sample_lines=lines)
                assert ei.value.line == i + 10
    lo, hi = safety._column_range(p)
    assert lo.tolist() == p.min(axis=0).tolist() and hi.tolist() == p.max(axis=0).tolist()


def test_check_planned_nan_is_a_violation():
    with pytest.raises(PlanningError) as ei:
        safety.check_planned(np.array([[1, 1, 1], [np.nan, 1, 1]]), travel_min_mm=TMIN, travel_max_mm=TMAX,
                             sample_lines=[5, 6])
    assert ei.value.line == 6


def test_check_planned_delta_reach():
    prof = load_profile("delta_mp_pro")
    r = prof.kinematics.printable_radius_mm
    inside = np.array([[0.0, 0.0, 10.0], [r * 0.7, r * 0.7, 10.0]])
    safety.check_planned(inside, travel_min_mm=prof.travel_min_mm, travel_max_mm=prof.travel_max_mm,
                         kinematics=prof.kinematics)
    # inside the bounding box, outside the cylinder: only the kinematics see it
    corner = np.array([[0.0, 0.0, 10.0], [r * 0.9, r * 0.9, 10.0]])
    with pytest.raises(PlanningError) as ei:
        safety.check_planned(corner, travel_min_mm=prof.travel_min_mm, travel_max_mm=prof.travel_max_mm,
                             kinematics=prof.kinematics, sample_lines=[1, 2])
    assert ei.value.line == 2 and "cannot reach" in str(ei.value)


def test_check_command_correction_bound_seeded_sweep():
    rng = np.random.default_rng(8)
    for _ in range(50):
        n = int(rng.integers(5, 200))
        planned = rng.uniform(10, 200, (n, 3))
        corr = rng.normal(size=(n, 3))
        corr *= (rng.uniform(0, 0.29) / np.linalg.norm(corr, axis=1))[:, None]
        safety.check_command(planned, planned + corr, max_correction_mm=0.3, travel_min_mm=TMIN, travel_max_mm=TMAX)
        k = int(rng.integers(n))
        bad = corr.copy()
        bad[k:] = bad[k:] / np.linalg.norm(bad[k:], axis=1)[:, None] * 0.31
        lines = np.arange(n) + 100
        with pytest.raises(CompensationError) as ei:
            safety.check_command(planned, planned + bad, max_correction_mm=0.3, travel_min_mm=TMIN,
                                 travel_max_mm=TMAX, sample_lines=lines)
        assert ei.value.line == 100 + k
        assert "0.3100 mm" in str(ei.value)


def test_check_command_travel_and_finite():
    planned = np.array([[0.0, 5, 5], [1, 5, 5]])
    with pytest.raises(CompensationError, match="outside the travel"):
        safety.check_command(planned, planned - [0.01, 0, 0], max_correction_mm=0.3, travel_min_mm=TMIN,
                             travel_max_mm=TMAX)
    with pytest.raises(CompensationError, match="not a finite number") as ei:
        safety.check_command(planned, np.array([[0.0, 5, 5], [np.inf, 5, 5]]), max_correction_mm=0.3,
                             travel_min_mm=TMIN, travel_max_mm=TMAX, sample_lines=[9, 10])
    assert ei.value.line == 10


def test_clamp_to_travel_only_within_epsilon():
    c = np.array([[-0.0001, 5, 5], [-0.2, 220.1, 5], [-0.5, 5, 5], [10, 10, 10]])
    out, n = safety.clamp_to_travel(c, TMIN, TMAX, epsilon_mm=0.3)
    assert n == 2
    np.testing.assert_array_equal(out[0], [0, 5, 5])
    np.testing.assert_array_equal(out[1], [0, 220, 5])
    np.testing.assert_array_equal(out[2], c[2])  # beyond epsilon: left for check_command to reject
    np.testing.assert_array_equal(out[3], c[3])
    assert c[0, 0] == -0.0001  # input untouched


def test_clamp_never_increases_the_correction():
    rng = np.random.default_rng(3)
    planned = rng.uniform(0, 3, (500, 3))  # near the lower boundary
    cmd = planned + rng.uniform(-0.3, 0.3, (500, 3))
    out, _ = safety.clamp_to_travel(cmd, TMIN, TMAX, epsilon_mm=0.3)
    assert (np.abs(out - planned) <= np.abs(cmd - planned) + 1e-15).all()
    assert (out >= 0).all()


def test_guard_chunk_clamps_then_checks():
    prof = load_profile("cartesian_generic")

    @dataclasses.dataclass
    class Ch:
        xyz_mm: np.ndarray
        planned_xyz_mm: np.ndarray | None
        line: np.ndarray

    planned = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    ch = Ch(planned + [[-0.02, -0.01, 0], [0, 0, 0], [0, 0, 0]], planned, np.array([4, 5, 5]))
    assert safety.guard_chunk(ch, prof) == 1
    np.testing.assert_array_equal(ch.xyz_mm[0], [0, 0, 0])
    too_far = Ch(planned + [[0, 0, 0], [0, 0.5, 0], [0, 0, 0]], planned, np.array([4, 5, 6]))
    with pytest.raises(CompensationError) as ei:
        safety.guard_chunk(too_far, prof)
    assert ei.value.line == 5
    outside = Ch(planned + [300, 0, 0], None, np.array([7, 7, 8]))
    with pytest.raises(PlanningError) as ei:
        safety.guard_chunk(outside, prof)
    assert ei.value.line == 7


# --------------------------------------------------------------------------- firmware limits


def test_segment_rates_exact():
    # constant acceleration a = 2 along x, sampled at t = 0, 1, 2, 3: x = t^2
    t = np.array([0.0, 1, 2, 3])
    p = np.stack([t**2, 0 * t, 0 * t], axis=1)
    vel, acc = safety.segment_rates(p, t)
    np.testing.assert_allclose(vel[:, 0], [1, 3, 5])
    np.testing.assert_allclose(acc[:, 0], [2, 2])


def test_check_firmware_limits_speed_and_accel():
    t = np.linspace(0, 1, 101)
    p = np.stack([50 * t**2, 0 * t, 0 * t], axis=1)  # a = 100 mm/s^2, v up to 100 mm/s
    safety.check_firmware_limits(p, t, velocity_mm_s=100.0, accel_mm_s2=100.0)
    with pytest.raises(PlanningError, match="mm/s, above") as ei:
        safety.check_firmware_limits(p, t, velocity_mm_s=80.0, accel_mm_s2=100.0, segment_lines=np.arange(100) + 1)
    # segment i averages i + 0.5 mm/s; the first above 80 * 1.02 = 81.6 is i = 82, line 83
    assert ei.value.line == 83
    with pytest.raises(PlanningError, match="mm/s\\^2 on X"):
        safety.check_firmware_limits(p, t, velocity_mm_s=100.0, accel_mm_s2=90.0)


def test_declared_limits_parsing():
    marlin = ["; planned limits (profile): 150 mm/s, 10000 mm/s^2, jerk 5e+07 mm/s^3\n",
              "; must hold: acceleration limits at or above the planned ones: M201 X20000 Y20000 and M204 P20000; "
              "M203 X300 Y300 or higher\n"]
    assert safety.declared_limits(marlin) == (300.0, 20000.0)
    klipper = ["; planned limits (profile): 150 mm/s, 10000 mm/s^2, jerk 5e+07 mm/s^3\n",
               "; must hold: acceleration limits at or above the planned ones: SET_VELOCITY_LIMIT ACCEL>=12000 "
               "(max_accel in printer.cfg), VELOCITY>=250\n"]
    assert safety.declared_limits(klipper) == (250.0, 12000.0)
    assert safety.declared_limits(marlin[:1]) == (150.0, 10000.0)
    with pytest.raises(ValueError):
        safety.declared_limits(["; nothing\n"])


def test_declared_limits_of_real_headers(hf_outputs):
    *_, header = readback(hf_outputs["none"])
    v, a = safety.declared_limits(header)
    prof = load_profile("hframe_ender5")
    assert v >= prof.limits.velocity_mm_s
    assert a >= prof.limits.accel_mm_s2


def test_uncompensated_output_respects_declared_limits_and_travel(hf_outputs):
    prof = load_profile("hframe_ender5")
    p, t, lines, header = readback(hf_outputs["none"])
    v, a = safety.declared_limits(header)
    safety.check_firmware_limits(p, t, velocity_mm_s=v, accel_mm_s2=a, segment_lines=lines[1:])
    safety.check_planned(p, travel_min_mm=prof.travel_min_mm, travel_max_mm=prof.travel_max_mm)


def test_compensated_output_against_declared_limits(hf_outputs):
    """The FBS command needs more than the planned limits; the header must declare what it needs.

    Measured (hframe_ender5, this job): the FBS command reaches ~320-340 mm/s and
    ~3e5 mm/s^2 in short pre-actuation segments.  While the header declares only
    the planned limits (150 mm/s, M201 X10000) the check must catch it; once the
    header declares limits for the command, the command must keep within them.
    """
    prof = load_profile("hframe_ender5")
    p, t, lines, header = readback(hf_outputs["fbs"])
    v, a = safety.declared_limits(header)
    if v <= prof.limits.velocity_mm_s and a <= prof.limits.accel_mm_s2:
        with pytest.raises(PlanningError, match="the header declares"):
            safety.check_firmware_limits(p, t, velocity_mm_s=v, accel_mm_s2=a, segment_lines=lines[1:])
    else:
        safety.check_firmware_limits(p, t, velocity_mm_s=v, accel_mm_s2=a, segment_lines=lines[1:])


def test_compensated_output_within_travel(hf_outputs):
    # Known issue: after G28 at (0, 0) the FBS command dips to Y < 0 (y travel 0..295).
    prof = load_profile("hframe_ender5")
    p, *_ = readback(hf_outputs["fbs"])
    safety.check_planned(p, travel_min_mm=prof.travel_min_mm, travel_max_mm=prof.travel_max_mm)


# --------------------------------------------------------------------------- pipeline stops the run


def test_pipeline_rejects_move_outside_travel(tmp_path):
    src = tmp_path / "far.gcode"
    src.write_text("G28\nG1 Z5 F600\nG1 X300 Y10 F3000\nG1 X10 Y10\n")
    dst = tmp_path / "out.gcode"
    r = run_process([str(src), "-o", str(dst), "--profile", "cartesian_generic", "--compensation", "none"])
    assert r.exit_code == 1
    assert f"{src}:3:" in r.output and "travel" in r.output
    assert not dst.exists()


def test_pipeline_rejects_delta_out_of_reach(tmp_path):
    src = tmp_path / "far.gcode"
    src.write_text("G28\nG1 Z290 F600\nG1 X100 Y100 F3000\nG1 X10 Y10\n")  # radius 141 > 130
    dst = tmp_path / "out.gcode"
    r = run_process([str(src), "-o", str(dst), "--profile", "delta_mp_pro", "--compensation", "none"])
    assert r.exit_code == 1
    assert f"{src}:3:" in r.output and "reach" in r.output
    assert not dst.exists()


def test_pipeline_stops_on_correction_above_profile_bound(tmp_path):
    text = (REPO / "profiles" / "cartesian_generic.toml").read_text()
    assert "[safety]" in text
    head, _, tail = text.partition("[safety]")
    rest = "\n".join(s for s in tail.splitlines() if not s.strip().startswith("max_correction_mm"))
    prof = tmp_path / "tight.toml"
    prof.write_text(head + "[safety]\nmax_correction_mm = 0.02\n" + rest + "\n")
    src = tmp_path / "job.gcode"
    src.write_text("G28\nG1 Z1 F600\nG1 X50 Y50 F9000\nG1 X100 Y50\nG1 X100 Y100\n")
    dst = tmp_path / "out.gcode"
    r = run_process([str(src), "-o", str(dst), "--profile", str(prof), "--compensation", "fbs"])
    assert r.exit_code == 1
    assert "safety.max_correction_mm" in r.output and f"{src}:" in r.output
    assert not dst.exists()


# --------------------------------------------------------------------------- conditioning


def test_condition_number_matches_numpy_and_ignores_zero_columns():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(30, 8))
    assert safety.condition_number(a) == pytest.approx(np.linalg.cond(a), rel=1e-10)
    padded = np.hstack([a, np.zeros((30, 3))])
    assert safety.condition_number(padded) == pytest.approx(np.linalg.cond(a), rel=1e-10)
    assert safety.condition_number(np.diag([1.0, 1e-3, 1e-6])) == pytest.approx(1e6)
    assert safety.condition_number(np.array([[1.0, 1.0], [1.0, 1.0]])) > 1e15


def _smoothing_plant(k: int) -> np.ndarray:
    """FIR impulse response: a 25-sample moving average applied k times (zeros at multiples of 40 Hz)."""
    h = np.array([1.0])
    for _ in range(k):
        h = np.convolve(h, np.ones(25) / 25)
    return h


def test_shipped_fbs_windows_are_well_conditioned():
    from gcode_fbs.fbs.core.bspline import uniform_kernel
    from gcode_fbs.fbs.core.filtered import filtered_kernel, truncate_impulse
    from gcode_fbs.fbs.core.lti import window_matrices
    from gcode_fbs.fbs.core.settings import derive_settings

    for name in ("cartesian_generic", "hframe_ender5"):
        prof = load_profile(name)
        d = prof.dynamics
        plants = list(d.axes.values()) if prof.kind == "cartesian" else [d.gxx, d.gyy, d.gxtheta]
        for plant in plants:
            st = derive_settings([plant], prof.sample_period_s, prof.fbs)
            imp = truncate_impulse(plant, st.impulse_tolerance)
            fk = filtered_kernel(uniform_kernel(st.degree, st.knot_spacing), imp)
            k = safety.check_conditioning(window_matrices(fk, st, 1 + imp.delay).current)
            assert 1.0 < k < safety.MAX_CONDITION / 10


def test_check_conditioning_flags_a_smoothing_plant():
    from gcode_fbs.fbs.core.bspline import uniform_kernel
    from gcode_fbs.fbs.core.filtered import TruncatedImpulse, filtered_kernel
    from gcode_fbs.fbs.core.lti import WindowSettings, pinv_rows, window_matrices

    st = WindowSettings(5, 5, 240, 53, 16)
    fk = filtered_kernel(uniform_kernel(st.degree, st.knot_spacing), TruncatedImpulse(h=_smoothing_plant(6), delay=0, tolerance=1e-6))
    current = window_matrices(fk, st, 1).current
    with pytest.raises(CompensationError, match="ill-conditioned"):
        safety.check_conditioning(current)
    # ... and the solve it leads to does amplify: a unit target gives coefficients of ~1e8
    gain = pinv_rows(current, st.update, 1e-10)
    assert np.abs(gain).sum(axis=1).max() > 1e6
    with pytest.raises(CompensationError, match="amplify"):
        safety.check_window_gain(gain)


def test_fbs_solver_refuses_ill_conditioned_window():
    from gcode_fbs.fbs.core.filtered import TruncatedImpulse
    from gcode_fbs.fbs.core.lti import LtiWindowSolver, WindowSettings

    st = WindowSettings(5, 5, 240, 53, 16)
    try:
        solver = LtiWindowSolver(TruncatedImpulse(h=_smoothing_plant(6), delay=0, tolerance=1e-6), st)
    except CompensationError:
        return
    # not refused: then it must at least not amplify (bounded gain)
    assert np.abs(solver.gain).sum(axis=1).max() < 1e4


# --------------------------------------------------------------------------- a G28 between moves


# Moves, a G28 (the machine is moved to home by the firmware: the planned path "jumps"),
# then more moves: e.g. an end script "G28 X0" followed by "G1 Y200" to present the bed,
# or two jobs in one file.
REHOME_JOB = ("G28\nG1 Z1 F600\nG1 X100 Y100 F6000\nG1 X120 Y100\nG1 X120 Y120\n"
              "G28 X0\nG1 X20 Y120 F6000\nG1 X20 Y140\n")


def test_fbs_across_a_rehoming_keeps_the_command_near_the_path(tmp_path):
    src = tmp_path / "rehome.gcode"
    src.write_text(REHOME_JOB)
    dst = tmp_path / "out.gcode"
    r = run_process([str(src), "-o", str(dst), "--profile", "cartesian_generic", "--compensation", "fbs"])
    assert r.exit_code == 0, r.output
    prof = load_profile("cartesian_generic")
    p, *_ = readback(dst)
    # every written point near one of the job's straight segments (the path as the firmware runs it)
    verts = [(0, 0, 0), (0, 0, 1), (100, 100, 1), (120, 100, 1), (120, 120, 1)]
    after = [(0, 120, 1), (20, 120, 1), (20, 140, 1)]
    segs = list(zip(verts[:-1], verts[1:])) + list(zip(after[:-1], after[1:]))
    a = np.array([s[0] for s in segs], float)
    b = np.array([s[1] for s in segs], float)
    ab = b - a
    l2 = np.maximum((ab * ab).sum(1), 1e-30)
    worst = 0.0
    for q in p:
        u = np.clip(((q - a) * ab).sum(1) / l2, 0, 1)
        worst = max(worst, float(np.sqrt(((a + u[:, None] * ab - q) ** 2).sum(1)).min()))
    assert worst <= prof.safety.max_correction_mm + prof.writer.tolerance_mm
