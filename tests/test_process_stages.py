"""process_file as named stages: the typed summary, the writer protocol, the planner's limits accessor."""

from __future__ import annotations

import dataclasses
import inspect
import re

import numpy as np
import pytest

from gcode_fbs import safety
from gcode_fbs.errors import CompensationError, PlanningError
from gcode_fbs.limits import MotionLimits
from gcode_fbs.metrics import PeakEffort
from gcode_fbs.output.chunk_writer import ChunkWriter, RunTotals, WriterStats, WrittenRates
from gcode_fbs.output.samples_writer import SamplesWriter
from gcode_fbs.output.steps import StepTableChunkWriter, read_step_table
from gcode_fbs.output.writer import TimedGcodeWriter, peak_accel_mm_s2
from gcode_fbs.pipeline import ProcessSummary, build_stages, process_file, validate_job
from gcode_fbs.profiles import load_profile

#: The summary's keys, in order, as the CLI, batch and the OctoPrint plugin read them.
KEYS = [
    "input", "output", "profile", "compensation", "format", "limits", "junction", "samples", "duration_s", "moves",
    "stops", "segments", "moving_time_s", "passthrough_lines", "inserted_lines", "clamped_samples",
    "max_deviation_mm", "peak_speed_mm_s", "peak_accel_mm_s2", "command_peak_velocity_mm_s",
    "command_peak_accel_mm_s2", "command_effort", "tolerance_mm", "over_extrusion_segments",
    "merged_points", "warnings", "warning_messages", "wall_s", "effort_failures", "effort_messages",
]
WRITER_KEYS = [f.name for f in dataclasses.fields(WriterStats)]

#: A square at two accelerations (the M204 is above the profile's 3000 mm/s^2), a dwell, a comment.
JOB = (
    "G28\nG90\nM83\nG1 Z0.3 F600\n; square\nG1 X40 Y40 F6000\nG1 X80 Y40 E2 F3000\nM204 S4500\n"
    "G1 X80 Y80 E2\nG4 P200\nG1 X40 Y80 E2\nG1 X40 Y40 E2\nM400\n"
)


@pytest.fixture(scope="module")
def job_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("stages") / "job.gcode"
    p.write_text(JOB)
    return p


@pytest.fixture(scope="module")
def profile():
    return load_profile("cartesian_generic")


def test_summary_keys_and_writer_figures(job_file, profile, tmp_path):
    g = process_file(job_file, tmp_path / "o.gcode", profile=profile, compensation="none")
    assert list(g) == KEYS
    text = (tmp_path / "o.gcode").read_text()
    g1 = [ln for ln in text.splitlines() if ln.startswith("G1 ")]
    assert g["segments"] == len(g1) > 0
    assert g["format"] == "gcode" and g["compensation"] == "none" and g["stops"] >= 2  # G4, M400 (and G28)
    s = process_file(job_file, tmp_path / "o.csv", profile=profile, compensation="none", fmt="samples")
    assert list(s) == KEYS
    assert all(s[k] is None for k in WRITER_KEYS)
    # the planner's figures do not depend on the format
    for k in ("samples", "duration_s", "moves", "stops", "warnings", "clamped_samples"):
        assert s[k] == g[k], k
    rows = np.loadtxt(tmp_path / "o.csv", delimiter=",", skiprows=1)
    assert rows.shape == (s["samples"], 5) and rows[-1, 0] == pytest.approx(s["duration_s"], abs=1e-3)


def test_summary_as_dict_names_every_field_once():
    w = WriterStats(*range(1, len(WRITER_KEYS) + 1))
    effort = PeakEffort(("A", "B", "z"), (1.0, 3.0, 2.0), (40.0, 10.0, 20.0))
    notes = tuple(f"window {k}" for k in range(25))
    own = {f.name: f"v_{f.name}" for f in dataclasses.fields(ProcessSummary)
           if f.name not in ("writer", "effort", "effort_messages")}
    d = ProcessSummary(writer=w, effort=effort, effort_messages=notes, **own).as_dict()
    assert list(d) == KEYS
    for k in WRITER_KEYS:
        assert d[k] == getattr(w, k)
    for k, v in own.items():
        assert d[k] == v
    assert d["command_peak_velocity_mm_s"] == 3.0 and d["command_peak_accel_mm_s2"] == 40.0
    assert d["command_effort"]["velocity_mm_s"] == {"A": 1.0, "B": 3.0, "z": 2.0}
    assert d["effort_failures"] == 25 and d["effort_messages"] == list(notes[:20])  # the count, the first 20


def test_the_trailer_states_the_run(job_file, profile, tmp_path):
    out = tmp_path / "o.gcode"
    s = process_file(job_file, out, profile=profile, compensation="none")
    head = out.read_text().splitlines()[:40]
    line = next(ln for ln in head if "gcode-fbs result:" in ln)
    m = re.search(r"gcode-fbs result: (\d+) G1 segments, ([0-9.]+) s of motion, ([0-9.]+) s planned", line)
    assert int(m.group(1)) == s["segments"]
    assert float(m.group(2)) == pytest.approx(s["moving_time_s"], abs=6e-4)
    assert float(m.group(3)) == pytest.approx(s["duration_s"], abs=6e-4)
    for mode, peak in (("profile", 3000), ("gcode", 4500)):  # the profile's limits only; the file's M204 S4500
        out = tmp_path / f"{mode}.gcode"
        process_file(job_file, out, profile=profile, compensation="none", limits_mode=mode)
        line = next(ln for ln in out.read_text().splitlines()[:40] if "gcode-fbs result:" in ln)
        assert f"highest planned acceleration limit: {peak} mm/s^2;" in line, mode


def test_limits_used_records_each_set_once(job_file, profile):
    job, comp = validate_job(job_file, job_file.with_suffix(".out"), profile=profile, compensation="none",
                             limits_mode="gcode")
    st = build_stages(job, comp)
    for ev in st.events:
        st.planner.feed(ev)
    st.planner.finish()
    st.writer.abort()
    used = st.planner.limits_used
    assert used[0] == profile.limits
    assert [lim.accel_mm_s2 for lim in used[1:]] == [4500.0]
    assert isinstance(used, tuple)  # a copy: the planner's own list stays private


def _chunks(profile, src):
    job, comp = validate_job(src, src.with_suffix(".x"), profile=profile, compensation="none")
    st = build_stages(job, comp)
    out = []
    for ev in st.events:
        out += st.planner.feed(ev)
    out += st.planner.finish()
    st.writer.abort()
    return out


def _three_writers(profile, d):
    return {
        "gcode": TimedGcodeWriter.for_profile(
            d / "o.gcode", profile, compensation="none", limits_mode="min", junction=profile.junction,
            tolerance_mm=profile.writer.tolerance_mm, max_segments_per_s=profile.writer.max_segments_per_s,
            normal=profile.firmware.resolved(profile.limits)),
        "samples": SamplesWriter(d / "o.csv"),
        "steps": StepTableChunkWriter(d / "o.npz", profile),
    }


def test_the_three_writers_implement_the_protocol(job_file, profile, tmp_path):
    wanted = {n: inspect.signature(getattr(ChunkWriter, n)) for n in ("write_chunk", "finish", "abort", "stats",
                                                                       "written_rates")}
    chunks = _chunks(profile, job_file)
    n = sum(len(c) for c in chunks)
    totals = RunTotals(float(chunks[-1].t_s[-1]), 0, (profile.limits,))
    for kind, w in _three_writers(profile, tmp_path).items():
        for name, sig in wanted.items():
            assert list(inspect.signature(getattr(type(w), name)).parameters) == list(sig.parameters), (kind, name)
        for c in chunks:
            w.write_chunk(c)
        path = w.finish(totals)
        assert path.is_file(), kind
        assert isinstance(w.stats(), WriterStats)
        if kind == "gcode":
            assert w.stats().segments == sum(ln.startswith(b"G1 ") for ln in path.read_bytes().splitlines())
            r = w.written_rates()
            assert r.peak_speed_mm_s == w.stats().peak_speed_mm_s and r.velocity_limit_mm_s > 0
        else:
            assert w.stats() == WriterStats() and w.written_rates() is None
        if kind == "samples":
            assert np.loadtxt(path, delimiter=",", skiprows=1).shape == (n, 5)
        if kind == "steps":
            assert read_step_table(path).header["n_samples"] == n


def test_abort_leaves_no_file(job_file, profile, tmp_path):
    chunks = _chunks(profile, job_file)
    for w in _three_writers(profile, tmp_path).values():
        w.write_chunk(chunks[0])
        w.abort()
    assert not any(tmp_path.iterdir())


class _Chunk:
    """The two fields check_written_rates reads."""

    def __init__(self, start_index, lines):
        self.start_index = start_index
        self.line = np.asarray(lines)

    def __len__(self):
        return len(self.line)


@pytest.mark.parametrize("compensated, err", [(False, PlanningError), (True, CompensationError)])
def test_check_written_rates_names_the_line_at_the_peak(compensated, err):
    ch = _Chunk(100, np.arange(100, 200) // 10)  # samples 100..199, lines 10..19
    tol = 1.0 + safety.FIRMWARE_LIMIT_REL_TOL
    over = WrittenRates(100.0, 0.15, 1e4, 0.12, 90.0, 1e4)  # 100 mm/s against 90 (+2 %)
    with pytest.raises(err, match="a speed of 100 mm/s here, above the 90 mm/s") as e:
        safety.check_written_rates(over, ch, sample_period_s=1e-3, compensated=compensated)
    assert e.value.line == 15  # t = 0.15 s: sample 150
    at_slack = dataclasses.replace(over, peak_speed_mm_s=90.0 * tol)
    safety.check_written_rates(at_slack, ch, sample_period_s=1e-3, compensated=compensated)  # the slack is allowed
    acc = dataclasses.replace(over, velocity_limit_mm_s=200.0, accel_limit_mm_s2=5e3)
    with pytest.raises(err, match="an acceleration") as e:
        safety.check_written_rates(acc, ch, sample_period_s=1e-3, compensated=compensated)
    assert e.value.line == 12
    early = dataclasses.replace(acc, peak_accel_t_s=0.01)  # before this chunk: its first sample's line
    with pytest.raises(err) as e:
        safety.check_written_rates(early, ch, sample_period_s=1e-3, compensated=compensated)
    assert e.value.line == 10


def test_peak_accel_of_limits():
    assert peak_accel_mm_s2(MotionLimits(accel_mm_s2=3000.0)) == 3000.0
    assert peak_accel_mm_s2(MotionLimits(accel_mm_s2=3000.0, travel_accel_mm_s2=5000.0)) == 5000.0
    assert peak_accel_mm_s2(MotionLimits(accel_mm_s2=3000.0, travel_accel_mm_s2=2000.0, retract_accel_mm_s2=4000.0)) == 4000.0
