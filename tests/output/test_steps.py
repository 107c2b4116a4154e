"""Step tables: encoding rule, round trip within one step, streaming, file layout."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

from gcode_fbs.errors import OutputError
from gcode_fbs.output.steps import (
    StepEncoder,
    header_path,
    joint_trajectory_to_steps,
    read_step_table,
    steps_to_positions,
    write_step_table,
)

REPO = pathlib.Path(__file__).resolve().parents[2]


def _random_trajectory(rng, n=3000, joints=3, dt=0.001):
    t = np.arange(n) * dt + rng.uniform(-1, 1)
    # smooth part + random walk so direction reversals and dwells occur
    base = np.cumsum(rng.normal(0, 0.02, (n, joints)), axis=0)
    base += rng.uniform(-3, 3, joints) * np.sin(2 * np.pi * rng.uniform(0.5, 5, joints) * t[:, None])
    dwell = rng.integers(0, n - 100)
    base[dwell : dwell + 80] = base[dwell]
    return t, base


@pytest.mark.parametrize("seed", range(8))
def test_round_trip_within_half_step_every_sample(seed):
    rng = np.random.default_rng(seed)
    t, q = _random_trajectory(rng)
    spu = rng.uniform(5, 800, q.shape[1])
    times, dirs, init = joint_trajectory_to_steps(t, q, spu)
    n = steps_to_positions(t, times, dirs, init)
    exact = np.floor(q * spu + 0.5)
    # the accumulated count is the nearest step at every sample ...
    np.testing.assert_array_equal(n, exact)
    # ... so the position it stands for is within half a step of the joint
    pos = steps_to_positions(t, times, dirs, init, spu)
    assert np.all(np.abs(pos - q) * spu <= 0.5 + 1e-9)
    for j in range(q.shape[1]):
        assert np.all(np.diff(times[j]) >= 0)
        assert times[j].size == 0 or (times[j][0] >= t[0] and times[j][-1] <= t[-1])
        assert set(np.unique(dirs[j])) <= {-1, 1}
        # total events = total variation of the step count
        assert times[j].size == int(np.abs(np.diff(exact[:, j])).sum())


@pytest.mark.parametrize("seed", range(4))
def test_event_times_are_linear_crossings(seed):
    """Independent check: interpolating the trajectory at each event time lands on a half step."""
    rng = np.random.default_rng(100 + seed)
    t = np.sort(rng.uniform(0, 2, 500))
    t = np.unique(t)
    q = np.cumsum(rng.normal(0, 0.05, t.size))[:, None]
    spu = [37.0]
    times, dirs, _ = joint_trajectory_to_steps(t, q, spu)
    u_at = np.interp(times[0], t, q[:, 0] * spu[0])
    np.testing.assert_allclose(u_at - np.round(u_at - 0.5) - 0.5, 0.0, atol=1e-7)
    # direction is the sign of the slope of the interval holding the event
    k = np.clip(np.searchsorted(t, times[0], side="left") - 1, 0, t.size - 2)
    slope = np.sign(q[k + 1, 0] - q[k, 0])
    np.testing.assert_array_equal(slope, dirs[0])


def test_constant_velocity_exact_times():
    # 1 mm/s at 10 steps/mm starting at 0: boundaries at 0.05, 0.15, ... mm => t = 0.05, 0.15, ... s
    t = np.linspace(0.0, 1.0, 11)
    q = t[:, None] * 1.0
    times, dirs, init = joint_trajectory_to_steps(t, q, [10.0])
    np.testing.assert_allclose(times[0], 0.05 + 0.1 * np.arange(10), atol=1e-12)
    assert np.all(dirs[0] == 1) and init[0] == 0
    # reversal: the same path back produces the same count of -1 steps
    q2 = np.concatenate((q, q[-2::-1]))
    t2 = np.linspace(0.0, 2.0, 21)
    times2, dirs2, _ = joint_trajectory_to_steps(t2, q2, [10.0])
    assert dirs2[0].tolist() == [1] * 10 + [-1] * 10
    assert steps_to_positions([2.0], times2, dirs2, [0])[0, 0] == 0


@pytest.mark.parametrize("seed", range(3))
def test_streaming_chunks_equal_one_shot(seed):
    rng = np.random.default_rng(200 + seed)
    t, q = _random_trajectory(rng, n=2500, joints=4)
    spu = [80.0, 80.0, 400.0, 93.0]
    whole_t, whole_d, whole_init = joint_trajectory_to_steps(t, q, spu)
    enc = StepEncoder(spu)
    cuts = np.sort(rng.choice(np.arange(1, t.size), 7, replace=False))
    parts_t = [[] for _ in spu]
    parts_d = [[] for _ in spu]
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, t.size]):
        times, dirs = enc.push(t[a:b], q[a:b])
        for j in range(len(spu)):
            parts_t[j].append(times[j])
            parts_d[j].append(dirs[j])
    np.testing.assert_array_equal(enc.initial_steps, whole_init)
    assert enc.n_samples == t.size
    for j in range(len(spu)):
        np.testing.assert_array_equal(np.concatenate(parts_t[j]), whole_t[j])
        np.testing.assert_array_equal(np.concatenate(parts_d[j]), whole_d[j])


def test_bad_inputs_rejected():
    with pytest.raises(ValueError):
        StepEncoder([0.0, 1.0])
    with pytest.raises(ValueError):
        joint_trajectory_to_steps([0.0, 0.0], np.zeros((2, 1)), [1.0])
    with pytest.raises(ValueError):
        joint_trajectory_to_steps([0.0, 1.0], np.zeros((2, 2)), [1.0])
    with pytest.raises(ValueError):
        joint_trajectory_to_steps([0.0, 1.0], np.array([[0.0], [np.nan]]), [1.0])


def test_file_round_trip(tmp_path):
    rng = np.random.default_rng(7)
    t, q = _random_trajectory(rng, n=1500, joints=4)
    spu = [500.0, 500.0, 400.0, 93.0]
    motors = ["phi1", "phi2", "z", "e"]
    times, dirs, init = joint_trajectory_to_steps(t, q, spu)
    out = write_step_table(
        tmp_path / "part", motors, times, dirs, init, spu,
        sample_period_s=0.001, t_start_s=t[0], t_end_s=t[-1], n_samples=t.size,
        units={"phi1": "rad", "phi2": "rad"}, profile="hframe_ender5", extra={"compensation": "none"},
    )
    assert out == tmp_path / "part.npz"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["part.json", "part.npz"]  # no temp files left
    table = read_step_table(out)
    assert table.motors == tuple(motors)
    for j, m in enumerate(motors):
        np.testing.assert_array_equal(table.times_s[m], times[j])
        np.testing.assert_array_equal(table.dirs[m], dirs[j])
        assert table.initial_steps[m] == init[j]
        assert table.header["step_counts"][m] == times[j].size
    assert table.header["units"] == {"phi1": "rad", "phi2": "rad", "z": "mm", "e": "mm"}
    assert table.header["profile"] == "hframe_ender5" and table.header["compensation"] == "none"
    assert table.header["n_samples"] == t.size
    side = json.loads(header_path(out).read_text())
    assert side == table.header
    pos = table.positions(t)
    assert np.all(np.abs(pos - q) * np.asarray(spu) <= 0.5 + 1e-9)
    with np.load(out) as z:  # documented array names
        assert set(z.files) == {f"{m}_t_s" for m in motors} | {f"{m}_dir" for m in motors} | {
            "initial_steps", "header_json"}


def test_read_rejects_other_files(tmp_path):
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(OutputError):
        read_step_table(tmp_path / "x.npz")
    (tmp_path / "y.npz").write_bytes(b"not a zip")
    with pytest.raises(OutputError):
        read_step_table(tmp_path / "y.npz")
    with pytest.raises(OutputError):
        read_step_table(tmp_path / "missing.npz")


def test_write_failure_leaves_nothing(tmp_path):
    missing = tmp_path / "no" / "such" / "dir" / "t.npz"
    with pytest.raises(OutputError):
        write_step_table(missing, ["x"], [np.zeros(0)], [np.zeros(0, np.int8)], [0], [1.0],
                         sample_period_s=0.001, t_start_s=0, t_end_s=0, n_samples=1)
    with pytest.raises(ValueError):
        write_step_table(tmp_path / "t.npz", ["x"], [np.zeros(2)], [np.array([1, 2])], [0], [1.0],
                         sample_period_s=0.001, t_start_s=0, t_end_s=0, n_samples=1)
    assert list(tmp_path.iterdir()) == []


def _shipped_profiles():
    try:
        from gcode_fbs.profiles import list_profiles, load_profile
    except ImportError:  # the profiles package has not landed yet
        return None, []
    try:
        names = list(list_profiles())
    except Exception:  # noqa: BLE001 - a half-written loader counts as absent
        return None, []
    return load_profile, sorted(str(getattr(n, "name", n)) for n in names)


_LOAD, _PROFILE_NAMES = _shipped_profiles()


def _trajectory_in_workspace(profile, rng, n=4000):
    """A smooth random nozzle path inside the profile's travel (printable cylinder for a delta)."""
    lo = np.asarray(profile.travel_min_mm, float)
    hi = np.asarray(profile.travel_max_mm, float)
    t = np.arange(n) * profile.sample_period_s
    centre = (lo + hi) / 2
    half = (hi - lo) / 2 * 0.8
    if profile.kind == "delta":
        r = float(profile.kinematics.printable_radius_mm) * 0.6
        half = np.array([r / np.sqrt(2), r / np.sqrt(2), min(half[2], 50.0)])
    freq = rng.uniform(0.3, 3.0, 3)
    phase = rng.uniform(0, 2 * np.pi, 3)
    xyz = centre + half * np.sin(2 * np.pi * freq * t[:, None] + phase)
    return t, xyz


@pytest.mark.skipif(not _PROFILE_NAMES, reason="gcode_fbs.profiles (shipped profiles) not available yet")
@pytest.mark.parametrize("name", _PROFILE_NAMES or ["-"])
def test_round_trip_on_shipped_profile(name, tmp_path):
    from gcode_fbs.output.steps import StepTableWriter, profile_motors

    profile = _LOAD(name)
    rng = np.random.default_rng(abs(hash(name)) % 2**32)
    t, xyz = _trajectory_in_workspace(profile, rng)
    assert np.all(profile.kinematics.reachable(xyz))
    e = np.cumsum(rng.uniform(0, 0.004, t.size))
    names, q, spu, _ = profile_motors(profile, xyz, e)
    assert names[:-1] == list(profile.kinematics.joint_names) and names[-1] == "e"
    writer = StepTableWriter(tmp_path / "steps.npz", profile)
    for a in range(0, t.size, 999):  # chunked like the planner's stream
        writer.push(t[a : a + 999], xyz[a : a + 999], e[a : a + 999])
    table = read_step_table(writer.close())
    assert table.motors == tuple(names)
    pos_steps = table.positions(t, in_steps=True)
    err_steps = np.abs(pos_steps - q * spu)
    assert err_steps.max() <= 0.5 + 1e-6, f"{name}: {err_steps.max(axis=0)} steps"
    assert table.header["profile"] == profile.name
    assert table.header["sample_period_s"] == profile.sample_period_s


@pytest.mark.skipif(not _PROFILE_NAMES, reason="gcode_fbs.profiles (shipped profiles) not available yet")
def test_chunk_writer_interface(tmp_path):
    from types import SimpleNamespace

    from gcode_fbs.output.steps import StepTableChunkWriter

    profile = _LOAD(_PROFILE_NAMES[0])
    rng = np.random.default_rng(3)
    t, xyz = _trajectory_in_workspace(profile, rng, n=1200)
    e = np.linspace(0.0, 3.0, t.size)
    w = StepTableChunkWriter(tmp_path / "o.npz", profile, extra={"compensation": "none"})
    for a in range(0, t.size, 500):
        w.write_chunk(SimpleNamespace(t_s=t[a:a + 500], xyz_mm=xyz[a:a + 500], e_mm=e[a:a + 500]))
    w.write_chunk(SimpleNamespace(t_s=t[:0], xyz_mm=xyz[:0], e_mm=e[:0]))
    out = w.close(["gcode-fbs: done"])
    table = read_step_table(out)
    assert table.header["notes"] == ["gcode-fbs: done"] and table.header["n_samples"] == t.size
    # E: 3 mm at steps_per_mm_e, every step forward
    assert table.dirs["e"].size == round(3.0 * profile.kinematics.steps_per_mm_e) and np.all(table.dirs["e"] == 1)
    w2 = StepTableChunkWriter(tmp_path / "p.npz", profile)
    w2.write_chunk(SimpleNamespace(t_s=t[:10], xyz_mm=xyz[:10], e_mm=e[:10]))
    w2.abort()
    assert not (tmp_path / "p.npz").exists()
