"""Issue 19: ``fbs-payload``, the mass-scheduled LTI FBS of a bed-slinger's bed axis."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from _compensate import zero_band_profile

from gcode_fbs import compensation
from gcode_fbs.errors import CompensationError
from gcode_fbs.fbs.payload.builder import ROBUST_WEIGHT
from gcode_fbs.profiles import load_profile


@pytest.fixture(scope="module")
def prof():
    return load_profile("cartesian_generic")


def _path(seed=0, n=24_000):
    """A smooth seeded random walk in x and y, at rest for the first and last 0.6 s."""
    rng = np.random.default_rng(seed)
    xyz = np.zeros((n, 3))
    for k in range(2):
        v = np.convolve(rng.normal(0, 1.0, n), np.ones(40) / 40, "same")
        v[:600] = v[-600:] = 0.0
        xyz[:, k] = 110.0 + 0.02 * np.cumsum(v)
    xyz[:, 2] = 0.3
    return xyz


def _run(comp, xyz, pay=None, chunk=4096):
    out = []
    for i in range(0, xyz.shape[0], chunk):
        out.append(comp.push(xyz[i:i + chunk]) if pay is None else comp.push(xyz[i:i + chunk], pay[i:i + chunk]))
    out.append(comp.finish())
    return np.concatenate(out)


def test_auto_picks_it_on_a_profile_with_payload(prof):
    assert compensation.resolve("auto", "cartesian", prof) == "fbs-payload"
    assert compensation.resolve("auto", "cartesian") == compensation.AUTO["cartesian"]  # fbs-robust (issue 16)
    plain = dataclasses.replace(prof, payload=None)
    assert compensation.resolve("auto", "cartesian", plain) == compensation.AUTO["cartesian"]
    with pytest.raises(CompensationError, match="needs a cartesian profile with a \\[payload\\]"):
        compensation.build("fbs-payload", plain)
    with pytest.raises(CompensationError, match="does not apply to a hframe"):
        compensation.build("fbs-payload", load_profile("hframe_ender5"))


NOMINAL = {"robust": 0, "effort": 0}  # the nominal schedule: each level the fixed-model fbs solve
W = {"robust_weight": ROBUST_WEIGHT}  # the robust schedule's corner weight (fbs-robust's default)


def test_nothing_deposited_is_the_fixed_model_solve(prof):
    """Nothing deposited: the default (auto) is fbs-robust's robust bounded solve (at the schedule's corner
    weight), the nominal schedule fbs's."""
    xyz = _path(1)
    a = _run(compensation.build("fbs", prof), xyz)
    b = _run(compensation.build("fbs-payload", prof, NOMINAL), xyz, np.zeros(xyz.shape[0]), chunk=3001)
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-11)
    assert np.abs(a - xyz).max() > 1e-3  # it does compensate
    r = _run(compensation.build("fbs-robust", prof, W), xyz)
    d = _run(compensation.build("fbs-payload", prof), xyz, np.zeros(xyz.shape[0]), chunk=3001)
    np.testing.assert_allclose(d, r, rtol=0, atol=1e-11)
    assert np.abs(r - a).max() > 1e-4  # a different solve
    r1 = _run(compensation.build("fbs-payload", prof, {"robust_weight": 0.1}), xyz, np.zeros(xyz.shape[0]), chunk=3001)
    assert np.abs(r1 - r).max() > 1e-5  # the option reaches the schedule's solve


@pytest.mark.parametrize(("payload_kg", "mode", "options"), [(0.05, "fbs", NOMINAL), (0.124, "fbs", NOMINAL),
                                                         (0.124, "fbs-robust", {"effort": 0})])
def test_a_constant_payload_is_fbs_on_the_levels_model(prof, payload_kg, mode, options):
    """At a constant payload the schedule is one level: fbs (robust: fbs-robust over the same declared
    band) on a profile whose y mode is that level's."""
    comp = compensation.build("fbs-payload", prof, options)
    lv = comp.levels
    k = lv.level_of(payload_kg)
    f_lev = 42.5 * (1 - lv.freq_step) ** k
    f_law, z_law = prof.payload.mode_at(42.5, 0.1, payload_kg)
    assert abs(math.log(f_lev / f_law)) <= 0.5 * lv.freq_step + 1e-12  # nearest level: within half a step
    z_lev = 0.1 * f_lev / 42.5  # fixed-k-c: zeta scales as f
    dyn = dataclasses.replace(prof.dynamics, axes={**prof.dynamics.axes,
                                                   "y": type(prof.dynamics.axes["y"]).from_modes([(f_lev, z_lev, 1.0)], 1e-3)})
    xyz = _path(2)
    ref = _run(compensation.build(mode, dataclasses.replace(prof, dynamics=dyn, payload=None),
                                  {"window_points": comp.settings.window_points, "update": comp.settings.update,
                                   **{k: v for k, v in options.items() if k != "robust"},
                                   **(W if mode == "fbs-robust" else {})}), xyz)
    got = _run(comp, xyz, np.full(xyz.shape[0], payload_kg))
    np.testing.assert_allclose(got[:, 1], ref[:, 1], rtol=0, atol=1e-9)


def _reference_windows(comp, xyz, pay):
    """Eq. B.3 window by window with each window's level (no runs, no unrolled recursion): y column."""
    from gcode_fbs.fbs.core.bspline import evaluate_uniform, phase_matrix

    lv, s = comp.levels, comp.settings
    L, m, LC, nup = s.knot_spacing, s.degree, s.window_points, s.update
    dev = xyz[:, 1] - xyz[0, 1]
    n = dev.size
    pad_rows = (-(-n // L) + 2) * L + lv.row0 + LC + nup * L
    x = np.concatenate([dev, np.full(pad_rows, dev[-1])])
    payx = np.concatenate([pay, np.full(pad_rows, pay[-1])])
    P = lv.n_past_max + m + 1
    coef = np.zeros(P + n // L + 4 * nup + 64)
    J = 0
    while J * L < n + L:
        r = J * L + lv.row0
        sv = lv.solver(int(lv.level_of(payx[r])))
        past = coef[P + J - sv.n_past:P + J]
        coef[P + J:P + J + nup] = sv.gain @ x[r:r + LC] - sv.past_gain @ past
        J += nup
    q = n // L + 1
    spline = evaluate_uniform(coef[P - m:P + q], m, L, 0, q, phase_matrix(m, L))[:n]
    return xyz[0, 1] + spline


@pytest.mark.parametrize(("options", "top_kg"), [(NOMINAL, 0.03), ({"effort": 0, "freq_step": 0.0025}, 0.03)])
def test_switches_match_a_window_by_window_solve(prof, options, top_kg):
    """Runs of one level unrolled, the FIR's history rewritten at each switch: the same coefficients as
    Eq. B.3 solved window by window with each window's level (nominal and robust levels)."""
    xyz = _path(3, 30_000)
    pay = np.linspace(0.0, top_kg, xyz.shape[0])  # ~12 levels, a switch every ~2 s
    comp = compensation.build("fbs-payload", prof, options)
    got = _run(comp, xyz, pay, chunk=2777)
    assert comp.core._streams[1].switches >= 10
    ref = _reference_windows(compensation.build("fbs-payload", prof, options), xyz, pay)
    body = slice(0, xyz.shape[0] - comp.settings.window_points)  # before the end fade
    np.testing.assert_allclose(got[body, 1], ref[body], rtol=0, atol=1e-9)
    again = _run(compensation.build("fbs-payload", prof, options), xyz, pay, chunk=30_000)
    np.testing.assert_allclose(again, got, rtol=0, atol=1e-11)


def _late_error(prof, mode, xyz, pay, options=None):
    from gcode_fbs.dynamics.payload import simulate_payload_plant

    comp = compensation.build(mode, prof, options or {})
    cmd = _run(comp, xyz, pay if getattr(comp, "takes_payload", False) else None)
    out = simulate_payload_plant(prof, cmd, pay)
    return np.linalg.norm(out[:, :2] - xyz[:, :2], axis=1)


def test_the_schedule_follows_the_mass_and_a_plain_switch_costs_nothing(prof):
    """On the mass-varying plant: fixed-model fbs degrades as mass is added, fbs-payload does not;
    much finer levels (many times the switches) change the error by a negligible amount, for the
    nominal schedule (0.25 % levels against 0.025 %) and the default robust one (1 % against 0.25 %)."""
    xyz = _path(4, 40_000)
    pay = np.clip((np.arange(xyz.shape[0]) - 8000) / 16000, 0, 1) * 0.124  # the block's mass, fast
    late = slice(26_000, 39_000)
    fbs = _late_error(prof, "fbs", xyz, pay)[late].max()
    for opts, fine_step, share in ((NOMINAL, 0.00025, 0.25), ({}, 0.0025, 0.5)):
        sched = _late_error(prof, "fbs-payload", xyz, pay, opts)[late].max()
        fine = _late_error(prof, "fbs-payload", xyz, pay, {**opts, "freq_step": fine_step})[late].max()
        early = _late_error(prof, "fbs-payload", xyz, np.zeros(xyz.shape[0]), opts)[late].max()  # the same path, empty bed
        assert sched < share * fbs
        assert sched < 1.5 * early
        assert abs(fine - sched) < 0.05 * sched


def test_options_are_checked(prof):
    for opts, msg in (({"freq_step": 0.5}, "freq_step must be in"), ({"max_payload_kg": -1}, "max_payload_kg"),
                      ({"freq_step": "x"}, "must be numbers"), ({"nope": 1}, "unknown fbs-payload option")):
        with pytest.raises(CompensationError, match=msg):
            compensation.build("fbs-payload", prof, opts)
    comp = compensation.build("fbs-payload", prof, {"max_payload_kg": 0.01})
    xyz = _path(5, 6000)
    with pytest.raises(CompensationError, match="raise the option max_payload_kg"):
        _run(comp, xyz, np.full(xyz.shape[0], 0.05))


def _heavy_print(tmp_path):
    """A short print that deposits 12.9 g in 50 s (far more E per mm than a slicer would write) and homes midway."""
    lines = ["G21", "G90", "M83", "G1 Z0.3 F600", "G1 X60 Y60 F6000"]
    for k in range(12):
        for x, y in ((140, 60), (140, 140), (60, 140), (60, 60)):
            lines.append(f"G1 X{x} Y{y} E90 F6000")
        lines.append("G1 E-2 F2400")
        lines.append("G1 E2 F2400")
        if k == 6:
            lines += ["G28 X Y", "G1 X60 Y60 F6000"]
    p = tmp_path / "heavy.gcode"
    p.write_text("\n".join(lines) + "\n")
    return p


def test_the_pipeline_passes_the_deposited_mass(prof, tmp_path):
    """process --format samples with auto (fbs-payload) against the compensator run here on the same plan
    with the mass from its E; before the G28 the two must agree, and y must differ from fbs-robust's fixed model."""
    from gcode_fbs.pipeline import process_file
    from gcode_fbs.planning.deposition import deposited_mass_kg
    from gcode_fbs.simulation.run import plan_file

    src = _heavy_print(tmp_path)
    res = process_file(src, tmp_path / "auto.npz", profile=prof, compensation="auto", fmt="samples")
    assert res["compensation"] == "fbs-payload"
    process_file(src, tmp_path / "fbs.npz", profile=prof, compensation="fbs-robust", fmt="samples", options=W)
    with np.load(tmp_path / "auto.npz") as z:
        auto = np.column_stack([z["x_mm"], z["y_mm"], z["e_mm"]])
    with np.load(tmp_path / "fbs.npz") as z:
        fbs = np.column_stack([z["x_mm"], z["y_mm"]])
    comp = compensation.build("fbs-payload", prof)
    traj, planned, _ = plan_file(prof, src, comp.pad_s)
    pay = deposited_mass_kg(np.asarray(traj.e_mm))
    assert pay[-1] == pytest.approx(12 * 4 * 90 * 2.98254952550181e-6, rel=1e-9)  # the retractions deposit nothing
    # the same plan up to where the pipeline settles before the G28 X Y (a line where the firmware moves)
    g28 = src.read_text().splitlines().index("G28 X Y") + 1
    home = int(np.flatnonzero(np.asarray(traj.line) >= g28)[0])
    np.testing.assert_array_equal(np.asarray(traj.e_mm)[:home], auto[:home, 2])
    ref = _run(comp, planned[:home], pay[:home])
    n = home - 2 * comp.settings.window_points  # before the settle and the end fade of the first compensator
    # (the pre-actuation before the first move from y = 0 is clamped onto the travel by the pipeline)
    np.testing.assert_allclose(auto[:n, 1], np.maximum(ref[:n, 1], 0.0), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(auto[:, 0], fbs[:, 0])  # x: the same (robust, bounded) solve
    assert np.abs(auto[:, 1] - fbs[:, 1]).max() > 5e-4  # y: 13 g on the bed is another model (0.96 um)


def test_a_mass_past_the_schedule_names_file_and_line(prof, tmp_path, capsys):
    from _identify_helpers import cli_error

    src = _heavy_print(tmp_path)
    err = cli_error(["process", str(src), "-o", str(tmp_path / "o.gcode"), "--profile", "cartesian_generic",
                     "--option", "max_payload_kg=0.005", "-q"], capsys)
    assert f"{src}:" in err and "raise the option max_payload_kg" in err
    line = int(err.split(f"{src}:")[1].split(":")[0])
    # the line being printed when the deposited mass first took the level past 5 g
    from gcode_fbs.fbs.payload.levels import MassLevels
    lv = compensation.build("fbs-payload", prof, {"max_payload_kg": 0.005}).levels
    at_mm = lv.level_start_kg(lv.max_level + 1) / 2.98254952550181e-6
    text = src.read_text().splitlines()
    e = high = 0.0
    expect = None
    for i, s in enumerate(text, 1):  # relative E: the running maximum of its sum is what was deposited
        if " E" in s:
            e += float(s.split(" E")[1].split()[0])
            high = max(high, e)
            if high >= at_mm and expect is None:
                expect = i
    assert isinstance(lv, MassLevels) and line == expect and not (tmp_path / "o.gcode").exists()




def test_the_bound_holds_on_every_level(prof):
    """Actuator limits near the planned ones on the thesis rectangle: at a constant payload the default
    (bounded) schedule is fbs-robust's bounded solve on that level's model, re-solves and all; the payload
    rising through several levels, the free schedule breaks the limits and the bounded one keeps them at
    every sample or names the window, one record for all levels' ladders."""
    from gcode_fbs.paths import thesis_rectangle
    from gcode_fbs.profiles.loader import parse_profile

    tight = parse_profile(prof.path.read_text() + "\n[actuators]\naccel_mm_s2 = 3500.0\nvelocity_mm_s = 200.0\n",
                          prof.path)
    traj, _ = thesis_rectangle(150.0, 3000.0, 1e6, corner_mm=(40.0, 100.0), size_mm=(20.0, 60.0))
    traj = np.concatenate([traj, traj[::-1]])
    comp = compensation.build("fbs-payload", tight)
    lv = comp.levels
    k = lv.level_of(0.1)
    f_lev = 42.5 * (1 - lv.freq_step) ** k
    dyn = dataclasses.replace(tight.dynamics, axes={**tight.dynamics.axes, "y": type(tight.dynamics.axes["y"]).from_modes(
        [(f_lev, 0.1 * f_lev / 42.5, 1.0)], 1e-3)})
    ref_comp = compensation.build("fbs-robust", dataclasses.replace(tight, dynamics=dyn, payload=None),
                                  {"window_points": comp.settings.window_points, "update": comp.settings.update, **W})
    ref = _run(ref_comp, traj)
    got = _run(comp, traj, np.full(traj.shape[0], 0.1))
    assert sum(ref_comp.core.limiters()["y"].rungs.values()) > 0  # windows re-solved up the ladder
    np.testing.assert_allclose(got[:, 1], ref[:, 1], rtol=0, atol=1e-9)

    pay = np.linspace(0.0, 0.1, traj.shape[0])
    free = _run(compensation.build("fbs-payload", tight, {"effort": 0}), traj, pay)
    comp = compensation.build("fbs-payload", tight)
    cmd = _run(comp, traj, pay)
    dt = tight.sample_period_s

    def excess(c):  # largest |rate| / bound of y, the bound widened where the plan itself is past it (+-2 samples)
        out = 0.0
        for d, lim in ((2, 3500.0), (1, 200.0)):
            r = np.abs(np.diff(c[:, 1], d)[2 - d:]) / dt ** d
            p = np.abs(np.diff(traj[:, 1], d)[2 - d:]) / dt ** d
            p = np.lib.stride_tricks.sliding_window_view(np.pad(p, 2), 5).max(axis=1)
            out = max(out, float((r / np.maximum(lim, p)).max()))
        return out

    assert excess(free) > 1.1
    assert excess(cmd) <= 1.0 + 1e-6 or [f for ax, f in comp.effort_failures() if ax == "y"]
    lv = comp.levels
    assert lv.built >= 8 and len(lv._limiters) >= 8 and sum(lv.rungs.values()) > 0
    assert comp.core.limiters()["y"].failures is lv.failures


#: the default schedule's stated worst case (max printing contour error, um) on the PrusaSlicer cube's first
#: layer with nothing deposited, the plant at the declared band's corners (f x0.8, x1.2; damping x0.5, x2);
#: measured 55.4 at f x0.8 damping x0.5 (the nominal schedule 71.3, robust_weight 0.1 69.5, MZV 42.6)
PAYLOAD_BAND_MAX_UM = 60.0


def test_a_plant_off_by_the_band_stays_within_the_stated_error(prof, tmp_path):
    import pathlib

    from gcode_fbs.dynamics.lti import CartesianDynamics
    from gcode_fbs.dynamics.simulate import simulate_plant
    from gcode_fbs.fbs.core.robust import scale_modes
    from gcode_fbs.metrics import contour_error_mm
    from gcode_fbs.simulation import plan_file
    from gcode_fbs.simulation.run import EXTRUDE

    cube = pathlib.Path(__file__).resolve().parents[1] / "data" / "gcode" / "prusaslicer_cube20_marlin2_m83.gcode"
    src = tmp_path / "layer.gcode"
    src.write_text("".join(cube.read_text().splitlines(keepends=True)[:200]))
    traj, planned, segs = plan_file(prof, src, 0.4)
    on, pr = np.asarray(traj.kind) == EXTRUDE, segs["printing"]

    def worst(options):
        cmd = _run(compensation.build("fbs-payload", prof, options), planned, np.zeros(planned.shape[0]), chunk=65536)
        out = {}
        for f, s in ((1.0, 1.0), (0.8, 0.5), (0.8, 2.0), (1.2, 0.5), (1.2, 2.0)):
            d = CartesianDynamics(axes={k: (scale_modes(v, [(f, s)]) if v is not None else None)
                                        for k, v in prof.dynamics.axes.items()})
            nozzle = simulate_plant(dataclasses.replace(prof, dynamics=d), cmd)
            out[(f, s)] = 1e3 * float(contour_error_mm(nozzle[on], segs["start"][pr], segs["end"][pr]).max())
        return out

    auto, nominal = worst({}), worst(NOMINAL)
    band = [k for k in auto if k != (1.0, 1.0)]
    assert max(auto[k] for k in band) <= PAYLOAD_BAND_MAX_UM, auto
    assert max(auto[k] for k in band) < max(nominal[k] for k in band)  # the corners still pay off the model
    assert auto[(1.0, 1.0)] <= 1.7 * nominal[(1.0, 1.0)]  # at a cost at it (9.21 vs 5.68 um)


def test_the_robust_schedule_at_zero_uncertainty_is_the_nominal_one(prof):
    """Every band of zero width: the robust schedule (its corners at ROBUST_WEIGHT) is the nominal one, level by
    level, on a payload ramp through several levels (the same level step)."""
    zero = zero_band_profile(prof)
    xyz = _path(4, 12_000)
    pay = np.linspace(0.0, 0.06, xyz.shape[0])
    comp = compensation.build("fbs-payload", zero, {"effort": 0, "freq_step": 0.0025})
    got = _run(comp, xyz, pay)
    ref = _run(compensation.build("fbs-payload", zero, NOMINAL), xyz, pay)
    assert comp.levels.built > 3  # the ramp crosses levels
    np.testing.assert_array_equal(got, ref)
    robust = _run(compensation.build("fbs-payload", prof, {"effort": 0, "freq_step": 0.0025}), xyz, pay)
    assert np.abs(robust - ref).max() > 1e-5  # with the declared band the corners change the command
