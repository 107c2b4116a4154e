"""``simulate --plant`` / ``--mismatch``: scaled plants against independent computations."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner
from scipy import signal

from gcode_fbs import compensation
from gcode_fbs.cli import cli
from gcode_fbs.dynamics.delta import gqd_continuous
from gcode_fbs.dynamics.hframe import racking_lti
from gcode_fbs.dynamics.mismatch import plant_modes, scale_continuous, scale_dynamics
from gcode_fbs.dynamics.simulate import simulate_plant
from gcode_fbs.errors import ProfileError
from gcode_fbs.profiles import load_profile
from gcode_fbs.shapers.apply import shaper_kernel
from gcode_fbs.simulation import evaluate, plan_file, run_mode
from gcode_fbs.simulation.mismatch import DEFAULT_FREQ_SCALES, error_band, sweep
from gcode_fbs.simulation.plant import Plant, plant_of

from conftest import SAMPLE_GCODE

RECT = SAMPLE_GCODE / "hframe_rectangle_highspeed.gcode"


def invoke(*args):
    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


def _strip(rep: dict) -> dict:
    return {k: v for k, v in rep.items() if k not in ("compute_s", "realtime_factor")}


def test_plant_of_the_same_profile_equals_plain_simulate():
    args = ["simulate", str(RECT), "--profile", "hframe_ender5", "--compensation", "none,fbs-racking", "--json",
            "--no-written"]
    plain = json.loads(invoke(*args).output)
    other = json.loads(invoke(*args, "--plant", "hframe_ender5").output)
    assert [_strip(m) for m in plain["modes"]] == [_strip(m) for m in other["modes"]]
    assert plain["plant"] == other["plant"] == "hframe_ender5"


def test_plant_of_another_kind_is_refused():
    with pytest.raises(ProfileError, match="cartesian machine"):
        plant_of(load_profile("cartesian_generic"), load_profile("hframe_ender5"))


def test_plant_modes_per_kind():
    assert plant_modes(load_profile("hframe_ender5").dynamics) == ["x", "y", "racking"]
    assert plant_modes(load_profile("cartesian_generic").dynamics) == ["x", "y"]
    assert plant_modes(load_profile("delta_mp_pro").dynamics) == ["mechanical"]


def _lsim_zoh(num, den, u, dt):
    """Independent: scipy's lsim of the continuous model with a held (ZOH) input, from rest at u[0]."""
    t = np.arange(u.size) * dt
    _, y, _ = signal.lsim((num, den), u - u[0], t, interp=False)
    return y + u[0] * num[-1] / den[-1]


@pytest.mark.parametrize("sf,sd", [(1.1, 1.0), (0.85, 0.5), (1.2, 2.0)])
def test_y_alone_scales_only_gyy_and_matches_lsim(sf, sd):
    prof = load_profile("hframe_ender5")
    d = prof.dynamics
    d2 = scale_dynamics(d, sf, sd, "y")
    assert d2.gxx is d.gxx and d2.gxtheta is d.gxtheta
    rng = np.random.default_rng(7)
    n = 2000
    u = np.column_stack([np.full(n, 120.0), 150.0 + np.cumsum(rng.normal(0, 0.05, n)), np.full(n, 1.0)])
    out = simulate_plant(d2, u)
    w = 2 * math.pi * 78.9 * sf
    zeta = 0.10 * sd
    ref = _lsim_zoh([w * w], [1.0, 2 * zeta * w, w * w], u[:, 1], 0.001)
    np.testing.assert_allclose(out[:, 1], ref, atol=1e-9)  # x at rest: no racking term
    np.testing.assert_array_equal(out[:, 0], simulate_plant(d, u)[:, 0])


def test_x_alone_rebuilds_the_racking_path_from_the_scaled_gxx():
    d = load_profile("hframe_ender5").dynamics
    d2 = scale_dynamics(d, 0.9, 1.0, "x")
    assert d2.gyy is d.gyy and d2.racking_mode == d.racking_mode
    w = 2 * math.pi * 52.8 * 0.9
    np.testing.assert_allclose(d2.gxx.continuous[1], [1.0, 2 * 0.1 * w, w * w], rtol=1e-12)
    ref = racking_lti(113.8, 0.25, 4.5e-7, d2.gxx)
    np.testing.assert_allclose(d2.gxtheta.b, ref.b, rtol=0, atol=1e-15)
    np.testing.assert_allclose(d2.gxtheta.a, ref.a, rtol=0, atol=1e-15)


def test_racking_alone_moves_only_the_racking_mode():
    d = load_profile("hframe_ender5").dynamics
    d2 = scale_dynamics(d, 1.15, 0.5, "racking")
    assert d2.gxx is d.gxx and d2.gyy is d.gyy
    assert d2.racking_mode == pytest.approx((113.8 * 1.15, 0.125, 4.5e-7))


def test_cartesian_x_alone_leaves_y_exactly():
    p = load_profile("cartesian_generic")
    d2 = scale_dynamics(p.dynamics, 1.2, 1.0, "x")
    assert d2.axes["y"] is p.dynamics.axes["y"]
    assert d2.axes["x"].modal_summary()[0][0] == pytest.approx(46.0 * 1.2, rel=1e-9)


def test_frequency_scale_is_g_of_s_over_sf():
    # a two-mode numerator / denominator: G(s / sf) evaluated directly
    num, den = np.array([3.0, 2.0e3, 5.0e6]), np.polymul([1, 30, 9e4], [1, 80, 4e5])
    n2, d2 = scale_continuous(num, den, 1.3, 1.0)
    s = 1j * np.array([10.0, 300.0, 700.0, 2000.0])
    np.testing.assert_allclose(np.polyval(n2, s) / np.polyval(d2, s),
                               np.polyval(num, s / 1.3) / np.polyval(den, s / 1.3), rtol=1e-9)


def test_delta_mechanical_scale_moves_the_belt_poles_not_the_electrical_ones():
    p = load_profile("delta_mp_pro")
    m2 = scale_dynamics(p.dynamics, 1.1, 1.0)
    poles0 = np.sort_complex(np.roots(gqd_continuous(p.dynamics.params)[1]))
    poles1 = np.sort_complex(np.roots(gqd_continuous(m2.params)[1]))
    elec = np.sort_complex(np.roots([1.0, p.dynamics.params.d2_s, p.dynamics.params.d0_s2]))
    mech0 = [q for q in poles0 if np.min(np.abs(q - elec)) > 1e-6 * abs(q)]
    mech1 = [q for q in poles1 if np.min(np.abs(q - elec)) > 1e-6 * abs(q)]
    assert len(mech0) == len(mech1) == 2
    np.testing.assert_allclose(np.sort_complex(np.array(mech0) * 1.1), np.sort_complex(mech1), rtol=1e-9)
    assert m2.params.d0_s2 == p.dynamics.params.d0_s2


@pytest.fixture(scope="module")
def rect_run():
    prof = load_profile("hframe_ender5")
    traj, planned, segs = plan_file(prof, RECT, 0.25)
    kind = np.asarray(traj.kind)
    cmds = {m: run_mode(prof, m, planned, {})[0] for m in ("none", "fbs-racking")}
    return prof, planned, kind, segs, cmds


def test_mismatch_at_scale_one_equals_the_nominal_figure(rect_run):
    prof, planned, kind, segs, cmds = rect_run
    res = sweep(Plant(prof, prof.name), cmds, kind, segs, freq_scales=(0.9, 1.0, 1.1), damping_scales=(1.0,))
    assert res["measured"] == "all" and res["groups"] == ["all", "x", "y", "racking"]
    for row in res["rows"]:
        if row["freq_scale"] == 1.0:
            for m, cmd in cmds.items():
                nominal, _, _ = evaluate(prof, planned, kind, segs, cmd)
                assert row["modes"][m]["max_um"] == nominal["contour_all_um"]["max_um"]
                assert row["modes"][m]["rms_um"] == nominal["contour_all_um"]["rms_um"]
    # off nominal the racking FBS loses its edge, and it is worse either side (a minimum at 1)
    by = {(r["group"], r["freq_scale"]): r["modes"]["fbs-racking"]["max_um"] for r in res["rows"]}
    for g in ("all", "x", "y", "racking"):
        assert by[(g, 0.9)] > 10 * by[(g, 1.0)] and by[(g, 1.1)] > 10 * by[(g, 1.0)]


def test_zv_residual_follows_its_sensitivity_curve():
    """A ZV shaper on a single-mode axis: the residual vibration after a move, relative to the unshaped one,
    is |sum_j w_j exp(lam o_j T)| with lam the (scaled) plant's pole and (o_j, w_j) the shaper's sampled
    kernel; it is ~0 at the design frequency and grows linearly either side."""
    prof = load_profile("cartesian_generic")
    dt = prof.sample_period_s
    n = 1200
    t = np.arange(n) * dt
    x = np.clip((t - 0.05) / 0.15, 0.0, 1.0)
    x = 10.0 * x * x * (3 - 2 * x)  # a smooth 10 mm move, at rest from 0.2 s
    planned = np.column_stack([x + 50.0, np.full(n, 50.0), np.full(n, 1.0)])
    comp = compensation.build("zv", prof, {"shaper": "zv", "shaper_damping": 0.1})
    cmd = np.concatenate([comp.push(planned), comp.finish()])
    offsets, weights = shaper_kernel(*comp.shapers[0], dt)
    start = int(0.2 / dt) + int(offsets.max()) + 5
    ratios, predicted = [], []
    for sf in DEFAULT_FREQ_SCALES:
        plant = Plant(prof, prof.name).scaled(sf, 1.0, "x")
        w, zeta = 2 * math.pi * 46.0 * sf, 0.1
        wd = w * math.sqrt(1 - zeta * zeta)
        lam = complex(-zeta * w, wd)
        basis = np.exp(-zeta * w * t[start:])[:, None] * np.column_stack([np.cos(wd * t[start:]), np.sin(wd * t[start:])])

        def amplitude(c, plant=plant, basis=basis):
            r = plant.simulate(c)[0][start:, 0] - 60.0
            return np.linalg.norm(np.linalg.lstsq(basis, r, rcond=None)[0])

        ratios.append(amplitude(cmd) / amplitude(planned))
        predicted.append(abs(np.sum(weights * np.exp(lam * offsets * dt))))
    ratios, predicted = np.array(ratios), np.array(predicted)
    np.testing.assert_allclose(ratios, predicted, rtol=0.02, atol=2e-3)
    i1 = DEFAULT_FREQ_SCALES.index(1.0)
    assert ratios[i1] < 0.03
    lo, hi = ratios[i1 - 4], ratios[i1 + 4]  # x0.8, x1.2
    assert 0.25 < lo < 0.45 and 0.25 < hi < 0.45  # ~ (pi / 2) * 0.2 = 0.31: linear growth
    assert ratios[i1 + 2] == pytest.approx(hi / 2, rel=0.25) and ratios[i1 - 2] == pytest.approx(lo / 2, rel=0.25)


def test_error_band_interpolates_the_crossings():
    f = [0.8, 0.9, 1.0, 1.1, 1.2]
    e = [50.0, 20.0, 0.0, 10.0, 30.0]
    assert error_band(f, e, 15.0) == pytest.approx((1.0 - 0.1 * 15 / 20, 1.1 + 0.1 * 5 / 20))
    assert error_band(f, e, 100.0) == (0.8, 1.2)
    assert error_band(f, [1.0, 2.0, 30.0, 2.0, 1.0], 10.0) is None


def test_mismatch_cli_json_and_text():
    res = invoke("simulate", str(RECT), "--profile", "cartesian_generic", "--compensation", "none,zv", "--mismatch",
                 "--freq-scales", "0.9:1.1:0.1", "--damping-scales", "1", "--plant-modes", "all,y", "--json",
                 "--no-written")
    doc = json.loads(res.output)
    mm = doc["mismatch"]
    assert mm["freq_scales"] == [0.9, 1.0, 1.1] and mm["groups"] == ["all", "y"] and len(mm["rows"]) == 6
    nominal = {m["mode"]: m["contour_all_um"]["max_um"] for m in doc["modes"]}
    for row in mm["rows"]:
        if row["freq_scale"] == 1.0:
            # the same plant by another route (on a [payload] profile the mass-varying integration): equal to rounding
            assert {m: v["max_um"] for m, v in row["modes"].items()} == pytest.approx(nominal, rel=1e-9)
    text = invoke("simulate", str(RECT), "--profile", "cartesian_generic", "--compensation", "zv", "--mismatch",
                  "--freq-scales", "1,1.1", "--damping-scales", "1", "--no-written").output
    assert "plant mismatch" in text and "y alone, damping x1" in text
    bad = CliRunner().invoke(cli, ["simulate", str(RECT), "--profile", "cartesian_generic", "--mismatch",
                                   "--plant-modes", "racking", "--no-written"])
    assert bad.exit_code != 0 and "unknown plant mode" in str(bad.output) + str(bad.exception)


def test_mismatch_plot_written_or_clear_message(tmp_path):
    from gcode_fbs.errors import GcodeFbsError
    from gcode_fbs.simulation.plot import plot_mismatch

    rows = [{"group": g, "freq_scale": f, "damping_scale": 1.0, "modes": {"none": {"max_um": 10 + f, "rms_um": 1.0}}}
            for g in ("all", "x") for f in (0.9, 1.0, 1.1)]
    doc = {"groups": ["all", "x"], "damping_scales": [1.0], "freq_scales": [0.9, 1.0, 1.1], "rows": rows}
    png = tmp_path / "mm.png"
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        with pytest.raises(GcodeFbsError, match="matplotlib"):
            plot_mismatch(str(png), doc)
    else:
        plot_mismatch(str(png), doc)
        assert png.stat().st_size > 1000


def test_mismatch_on_a_payload_profile_sweeps_the_plant_carrying_the_print(tmp_path):
    # a bed-slinger ([payload] on y) printing heavy lines: the sweep's nominal point must be the
    # mass-varying plant the modes' own figures ran on, not the empty bed (they differ by ~1e-3 here)
    lines = ["G21", "G90", "M83", "G1 X20 Y20 F9000"]
    for i in range(6):
        lines += [f"G1 X60 Y20 E{120 + i} F6000", "G1 X60 Y60 E120", "G1 X20 Y60 E120", "G1 X20 Y20 E120"]
    src = tmp_path / "heavy.gcode"
    src.write_text("\n".join(lines) + "\n")
    doc = json.loads(invoke("simulate", str(src), "--profile", "cartesian_generic", "--compensation", "none,fbs",
                            "--mismatch", "--freq-scales", "1", "--damping-scales", "1", "--plant-modes", "all",
                            "--json", "--no-written").output)
    assert doc["payload"]["deposited_kg"] > 0.005
    key = "contour_printing_um" if doc["mismatch"]["measured"] == "printing" else "contour_all_um"
    nominal = {m["mode"]: m[key]["max_um"] for m in doc["modes"]}
    (row,) = doc["mismatch"]["rows"]
    assert {m: v["max_um"] for m, v in row["modes"].items()} == pytest.approx(nominal, rel=1e-9)
    empty = load_profile("cartesian_generic")
    traj, planned, segs = plan_file(empty, src, 0.25)
    fbs_cmd = run_mode(empty, "fbs", planned, {})[0]
    on_empty = sweep(Plant(empty, empty.name), {"fbs": fbs_cmd}, np.asarray(traj.kind), segs, freq_scales=(1.0,),
                     damping_scales=(1.0,), groups=["all"])["rows"][0]["modes"]["fbs"]["max_um"]
    assert on_empty != pytest.approx(nominal["fbs"], rel=1e-6)
