"""The shipped delta_mp_pro profile: Table 3.1 exactly, the stated geometry, clear load errors."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from gcode_fbs.dynamics.delta import DeltaModel, DeltaParameters
from gcode_fbs.errors import ProfileError
from gcode_fbs.machines.delta import DeltaKinematics
from gcode_fbs.profiles import load_profile
from gcode_fbs.profiles.loader import parse_profile

PROFILE_PATH = pathlib.Path(__file__).resolve().parents[2] / "profiles" / "delta_mp_pro.toml"


@pytest.fixture(scope="module")
def profile():
    return load_profile("delta_mp_pro")


def test_table_3_1_exactly(profile):
    assert profile.kind == "delta"
    assert isinstance(profile.dynamics, DeltaModel)
    p = profile.dynamics.params
    assert p == DeltaParameters(
        m_c_kg=0.179, m_f_kg=0.032, m1_kg=0.542, m2_kg=0.109, c_n_s_m=5.31, b_n_s_m=13.4, k_n_m=1.21e5,
        be_n_s_m=(20.4, 40.5, 19.6), ke_n_m=(3.31e3, 7.04e3, 1.29e5), d0_s2=1.43e5, d1_s=-212.1, d2_s=36.2,
        delta_mm=(10.21, -16.52, 19.31), de_mm=39.91,
    )
    assert profile.dynamics.dt_s == profile.sample_period_s == 0.001


def test_geometry_limits_and_fbs_settings(profile):
    k = profile.kinematics
    assert isinstance(k, DeltaKinematics)
    assert (k.arm_length_mm, k.radius_mm, k.printable_radius_mm) == (280.0, 140.8, 130.0)
    assert k.tower_angles_deg == (0.0, 120.0, 240.0)
    assert profile.dynamics.kinematics == k
    assert profile.limits.velocity_mm_s == 150.0 and profile.limits.accel_mm_s2 == 20000.0
    assert profile.home_mm == (0.0, 0.0, 300.0) and k.reachable(profile.home_mm)
    assert profile.travel_min_mm == (-130.0, -130.0, 0.0) and profile.travel_max_mm == (130.0, 130.0, 300.0)
    f = profile.fbs
    assert (f.degree, f.window_points, f.coefficients, f.update) == (5, 196, 44, 22)
    # n = L_C / L + m: every basis function reaching into the window.
    assert f.knot_spacing == round(f.window_points / (f.coefficients - f.degree)) == 5
    assert f.update * f.knot_spacing <= f.window_points
    assert "ASSUMED" in profile.assumptions and "280" in profile.assumptions


def test_knot_rate_is_above_every_frf_peak(profile):
    # Sec. 4.3.1: the knot spacing must put the basis bandwidth above the resonances,
    # anywhere on the printable disc.
    from scipy.signal import find_peaks

    from gcode_fbs.dynamics.delta import workspace_grid_xy

    f = np.arange(20.0, 400.0, 0.5)
    pts = workspace_grid_xy(profile.kinematics, spacing_mm=20.0)
    g = profile.dynamics.parameterised().joint_frf(pts, f)
    knot_hz = 1.0 / (profile.fbs.knot_spacing * profile.sample_period_s)
    top = 0.0
    for k in range(pts.shape[0]):
        for i in range(3):
            idx, _ = find_peaks(np.abs(g[k, :, i, i]))
            top = max(top, f[idx].max())
    assert 170.0 < top < knot_hz == pytest.approx(200.0)


def _with(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


def test_load_errors_name_file_key_value_and_range(tmp_path):
    text = PROFILE_PATH.read_text()
    cases = [
        (_with(text, "m1_kg = 0.542", "m1_kg = -0.542"),
         r"dynamics\.delta\.m1_kg = -0\.542 is out of range; allowed: >= 0 and <= 100 \(kg\)"),
        (_with(text, "d2_per_s = 36.2", "d2_per_sec = 36.2"), r"dynamics\.delta\.d2_per_sec: unknown key"),
        (_with(text, "printable_radius_mm = 130.0", "printable_radius_mm = 160.0"),
         r"kinematics\.printable_radius_mm = 160 is out of reach"),
    ]
    for bad, pattern in cases:
        path = tmp_path / "bad_delta.toml"
        path.write_text(bad)
        with pytest.raises(ProfileError, match=pattern) as info:
            load_profile(path)
        assert "bad_delta.toml" in str(info.value)
        with pytest.raises(ProfileError, match=pattern):
            parse_profile(bad, path)
