"""`gcode-fbs frf`: the JSON against DiscreteLTI.freqresp and the continuous models."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from gcode_fbs.cli import cli
from gcode_fbs.cli.cmd_frf import parse_freq
from gcode_fbs.profiles import load_profile


def _frf(*args: str) -> dict:
    r = CliRunner().invoke(cli, ["frf", *args, "--json"])
    assert r.exit_code == 0, r.output
    return json.loads(r.output)


def _complex(pairs) -> np.ndarray:
    a = np.asarray(pairs, float)
    return a[:, 0] + 1j * a[:, 1]


def _mode(f_hz, zeta, freq_hz):
    w = 2 * math.pi * f_hz
    s = 2j * math.pi * np.asarray(freq_hz)
    return w * w / (s * s + 2 * zeta * w * s + w * w)


def test_hframe_json_matches_freqresp_and_continuous():
    p = load_profile("hframe_ender5")
    doc = _frf("hframe_ender5", "--at", "200,150,0", "--freq", "0.1:300.1:0.5")
    f = np.asarray(doc["freq_hz"])
    assert f[0] == pytest.approx(0.1) and f[-1] == pytest.approx(300.1) and f.size == 601
    assert set(doc["G"]) == {"xx", "yy", "x_theta", "x_y"}
    assert doc["units"]["x_theta"] == "rad/mm" and doc["at_mm"] == [200.0, 150.0, 0.0]
    g = {k: _complex(v) for k, v in doc["G"].items()}
    d = p.dynamics
    for idx in (0, 100, 105, 227, 600):  # 0.1, 50.1, 52.6, 113.6, 300.1 Hz
        assert g["xx"][idx] == pytest.approx(d.gxx.freqresp(f[idx]), rel=1e-12)
        assert g["yy"][idx] == pytest.approx(d.gyy.freqresp(f[idx]), rel=1e-12)
        assert g["x_theta"][idx] == pytest.approx(d.gxtheta.freqresp(f[idx]), rel=1e-12)
    np.testing.assert_allclose(g["x_y"], (200.0 - 140.0) * g["x_theta"], rtol=1e-12)
    # near DC the ZOH models are the continuous ones (plus half a sample of delay)
    low = f < 1.0  # the ZOH error grows like (2 pi f dt)^2
    half = np.exp(-1j * math.pi * f[low] * 0.001)
    np.testing.assert_allclose(g["xx"][low], _mode(52.8, 0.1, f[low]) * half, rtol=1e-5)
    np.testing.assert_allclose(g["yy"][low], _mode(78.9, 0.1, f[low]) * half, rtol=1e-5)
    # Gxθ ~ s^2 at DC, so the ZOH's aliasing (~ f) dominates below a few Hz: compare over 5..10 Hz
    mid = (f > 5.0) & (f < 10.0)
    s = 2j * math.pi * f[mid]
    theta_c = 4.5e-7 * _mode(113.8, 0.25, f[mid]) * s * s * _mode(52.8, 0.1, f[mid])
    np.testing.assert_allclose(np.abs(g["x_theta"][mid]), np.abs(theta_c), rtol=1e-2)
    # the resonance peak of Gxx sits at the damped-peak frequency f sqrt(1 - 2 zeta^2)
    peak = f[np.argmax(np.abs(g["xx"]))]
    assert peak == pytest.approx(52.8 * math.sqrt(1 - 2 * 0.01), abs=0.5)


def test_cartesian_json_and_default_point():
    doc = _frf("cartesian_generic", "--freq", "0:10:5")
    assert doc["freq_hz"] == [0.0, 5.0, 10.0]
    assert set(doc["G"]) == {"xx", "yy"}
    assert doc["at_mm"] == [110.0, 110.0, 0.0]
    g = _complex(doc["G"]["xx"])
    assert g[0] == pytest.approx(1.0, abs=1e-12)
    assert g[1] == pytest.approx(load_profile("cartesian_generic").dynamics.axes["x"].freqresp(5.0), rel=1e-12)


def test_racking_vanishes_at_pivot_in_frf():
    doc = _frf("hframe_ender5", "--at", "140,100,0", "--freq", "10:200:10")
    np.testing.assert_array_equal(np.asarray(doc["G"]["x_y"]), 0.0)


def test_text_table():
    r = CliRunner().invoke(cli, ["frf", "hframe_ender5", "--freq", "52:53:1"])
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    assert lines[0].startswith("hframe_ender5 (hframe) at [140.0, 147.5, 0.0] mm")
    assert "|xx| mm/mm" in lines[1] and "|x_theta| rad/mm" in lines[1]
    assert len(lines) == 4
    mag = float(lines[2].split()[1])
    assert mag == pytest.approx(abs(load_profile("hframe_ender5").dynamics.gxx.freqresp(52.0)), rel=1e-5)


@pytest.mark.parametrize("args, message", [
    (["--freq", "1:600:1"], "need 0 <= START <= STOP <= 500 Hz"),
    (["--freq", "10:1:1"], "need 0 <= START <= STOP"),
    (["--freq", "1:10:0"], "STEP must be > 0"),
    (["--freq", "abc"], "expected START:STOP:STEP"),
    (["--at", "1,2"], "expected X,Y,Z in mm"),
    (["--at", "300,0,0"], "outside hframe_ender5's workspace"),
])
def test_bad_options(args, message):
    r = CliRunner().invoke(cli, ["frf", "hframe_ender5", *args])
    assert r.exit_code == 2
    assert message in r.output


def test_parse_freq_counts():
    np.testing.assert_allclose(parse_freq("1:2:0.1", 500.0), np.linspace(1, 2, 11))


def test_plot_without_matplotlib_says_so(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import fails as if not installed
    r = CliRunner().invoke(cli, ["frf", "hframe_ender5", "--plot", str(tmp_path / "g.png")])
    assert r.exit_code == 1
    assert "--plot needs matplotlib, which is not installed; install it with: pip install 'gcode-fbs[plot]'" in r.output
    assert not list(tmp_path.iterdir())


def test_plot_writes_png(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "g.png"
    r = CliRunner().invoke(cli, ["frf", "hframe_ender5", "--at", "200,150,0", "--plot", str(out)])
    assert r.exit_code == 0, r.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["g.png"]


def test_delta_json_is_joint_frf():
    if "delta_mp_pro" not in __import__("gcode_fbs.profiles", fromlist=["list_profiles"]).list_profiles():
        pytest.skip("no delta profile shipped yet")
    p = load_profile("delta_mp_pro")
    doc = _frf("delta_mp_pro", "--at", "-80,0,30", "--freq", "20:120:20")
    assert list(doc["G"]) == ["AA", "AB", "AC", "BA", "BB", "BC", "CA", "CB", "CC"]
    assert doc["domain"] == "continuous" and doc["at_mm"] == [-80.0, 0.0, 30.0]
    ref = p.dynamics.joint_frf(np.array([-80.0, 0.0, 30.0]), np.asarray(doc["freq_hz"]))
    for i, a in enumerate("ABC"):
        for j, b in enumerate("ABC"):
            np.testing.assert_allclose(_complex(doc["G"][a + b]), ref[:, i, j], rtol=1e-12)
    r = CliRunner().invoke(cli, ["frf", "delta_mp_pro", "--at", "200,0,30"])
    assert r.exit_code == 2 and "outside delta_mp_pro's workspace" in r.output
