"""The steps of ``gcode-fbs identify`` (not a command itself: no ``cmd_`` prefix).

Each step takes the command's options as one namespace ``o`` (the click option
names); the identification itself is in :mod:`gcode_fbs.identify`.
"""

from __future__ import annotations

import dataclasses
import json
import os

import click

from ..errors import GcodeFbsError
from ..output.atomic import write_atomically

#: Klipper's [resonance_tester] defaults (klippy/extras/resonance_tester.py): x/y, and z
KLIPPER_DEFAULTS = {"xy": dict(max_freq_hz=135.0, accel_per_hz=60.0, sweeping_accel_mm_s2=400.0),
                    "z": dict(max_freq_hz=100.0, accel_per_hz=15.0, sweeping_accel_mm_s2=50.0)}


# ----------------------------------------------------------------------------- set-up

def check_usage(o) -> None:
    """Option combinations that cannot work, as click usage errors (exit 2)."""
    if o.plot_path is not None:
        if o.payload_kg:
            raise click.UsageError("--plot draws one axis's fit: not available with --payload-kg")
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise click.UsageError("--plot needs matplotlib, which is not installed: "
                                   "pip install 'gcode-fbs[plot]'") from None
    if o.racking and o.axis not in (None, "x"):
        raise click.UsageError("--racking needs --axis x (racking is excited by x motion)")
    if o.racking and (o.p1_x_mm is None or o.p2_x_mm is None):
        raise click.UsageError("--racking needs --p1-x-mm and --p2-x-mm (the sensors' x positions)")
    if o.resolution_hz <= 0:
        raise click.UsageError("--resolution-hz must be > 0")
    if o.payload_kg:
        if len(o.payload_kg) != len(o.recordings):
            raise click.UsageError(f"--payload-kg is given {len(o.payload_kg)} time(s) for "
                                   f"{len(o.recordings)} recording(s): give one mass per recording, in order")
        if o.racking:
            raise click.UsageError("--payload-kg and --racking do not go together (identify them separately)")


def base_profile(o):
    """The ``--profile`` base, loaded (None without one)."""
    if o.base_profile is None:
        return None
    from ..profiles import load_profile

    return load_profile(o.base_profile)


def _axis(o) -> str:
    """--axis, or the one axis Klipper's file names carry."""
    if o.axis is not None:
        return o.axis
    from ..identify.recordings import parse_klipper_name

    names = {getattr(parse_klipper_name(p), "axis", None) for p in o.recordings}
    if len(names) == 1 and names <= {"x", "y", "z"}:
        return names.pop()
    raise click.UsageError("--axis is needed (x, y or z): the file names do not say one axis "
                           "(Klipper names them raw_data_<axis>_...)")


def _kind(o, paths) -> str:
    from ..identify import recordings

    kinds = {recordings.sniff_kind(p) if o.kind == "auto" else o.kind for p in paths}
    if len(kinds) > 1:
        raise click.UsageError("mix of Klipper raw_data and commanded/measured CSV recordings; "
                               "identify them separately")
    return kinds.pop()


def _sweep(o, axis: str, columns: list, fs_hz: list[float]):
    """The Klipper sweep: the options, Klipper's defaults for the axis, the end read from the recordings.

    Returns (KlipperSweep, how the end was found: "given", "inferred" or "default").
    """
    from ..identify.excitation import KlipperSweep
    from ..identify.sweep_end import infer_sweep_end

    if o.fit_delay:
        raise click.UsageError("--fit-delay needs csv recordings: a Klipper recording's clock is "
                               "not the command's, so a delay is absorbed by the alignment")
    d = KLIPPER_DEFAULTS["z" if axis == "z" else "xy"]
    accel = o.accel_per_hz if o.accel_per_hz is not None else d["accel_per_hz"]
    sweeping = o.sweeping_accel if o.sweeping_accel is not None else d["sweeping_accel_mm_s2"]
    end_hz = o.sweep_max_hz if o.sweep_max_hz is not None else d["max_freq_hz"]
    try:
        sweep = KlipperSweep(o.sweep_min_hz, end_hz, accel, o.hz_per_sec, sweeping, o.sweeping_period)
    except GcodeFbsError as exc:
        raise click.UsageError(str(exc)) from None
    if o.sweep_max_hz is not None:
        return sweep, "given"
    ends = {}
    for (path, col), fs in zip(columns, fs_hz):
        found = infer_sweep_end(col, fs, sweep)
        if found.freq_hz is not None:
            ends[path] = found.freq_hz
    if len(set(ends.values())) > 1:
        raise click.UsageError("the recordings end at different sweep frequencies ("
                               + ", ".join(f"{os.path.basename(p)}: {f:g} Hz" for p, f in ends.items())
                               + "): give --sweep-max-hz, or identify them separately")
    try:
        return dataclasses.replace(sweep, max_freq_hz=next(iter(ends.values()))), "inferred"
    except (StopIteration, GcodeFbsError):  # nothing inferred, or an end below the start
        return sweep, "default"


def _band(o, sweep) -> tuple[float, float]:
    if sweep is not None:
        lo = o.fit_min_hz if o.fit_min_hz is not None else max(1.5 * sweep.min_freq_hz, sweep.min_freq_hz + 2.0)
        hi = o.fit_max_hz if o.fit_max_hz is not None else max(sweep.max_freq_hz - 5.0, lo + 1.0)
    else:
        lo = o.fit_min_hz if o.fit_min_hz is not None else 5.0
        hi = o.fit_max_hz if o.fit_max_hz is not None else 200.0
    if not 0 < lo < hi:
        raise click.UsageError(f"the fit band {lo:g}-{hi:g} Hz is empty")
    return float(lo), float(hi)


def _check_nyquist(band, fs_hz: float) -> None:
    if band[1] >= 0.5 * fs_hz:
        raise click.UsageError(f"--fit-max-hz {band[1]:g} Hz is not below the Nyquist frequency "
                               f"{0.5 * fs_hz:g} Hz of the recordings")


# ----------------------------------------------------------------------------- axis, racking

def _read(paths, kind):
    from ..identify import recordings

    return [recordings.read_klipper_raw(p) if kind == "klipper" else recordings.read_command_csv(p)
            for p in paths]


def _pairs(recs, kind, column, sweep, band, command_samples):
    """Aligned (command, measured) pairs of recordings of one kind."""
    from ..identify import core

    pairs = []
    for rec in recs:
        if kind == "klipper":
            pairs.append(core.align_klipper(rec.column(column), rec.fs_hz, sweep, band, path=rec.path))
        else:
            y = rec.measured_mm_s2 - rec.measured_mm_s2.mean()
            u = rec.commanded_mm_s2 - rec.commanded_mm_s2.mean()
            pairs.append(core.AlignedPair(u, y, rec.fs_hz, path=rec.path, input_samples=command_samples))
    return pairs


def _setup(o, axis, paths):
    """Kind, recordings, sweep (and how its end was found), band for recordings of one axis."""
    kind = _kind(o, list(paths) + list(o.racking or ()))
    recs = _read(paths, kind)
    column = o.sensor_axis or axis
    sweep, end = (None, None)
    if kind == "klipper":
        sweep, end = _sweep(o, axis, [(r.path, r.column(column)) for r in recs], [r.fs_hz for r in recs])
    band = _band(o, sweep)
    _check_nyquist(band, recs[0].fs_hz)
    return kind, recs, column, sweep, end, band


def _fit_axis(o, axis, pairs, sweep, band):
    from ..identify import core, frf as frf_mod

    nperseg = frf_mod.default_nperseg(pairs[0].fs_hz, o.resolution_hz)
    return core.identify_axis(axis, pairs, band, n_modes=o.n_modes, sweep=sweep, fit_delay=o.fit_delay,
                              nperseg=nperseg, unit_static_gain=not o.free_gain), nperseg


def _axis_summary(axis, kind, band, sweep, end, result):
    s = {"axis": axis, "kind": kind, "band_hz": list(band), "fit": _fit_dict(result.fit, result.bands),
         "static_gain_measured": result.static_gain, "recordings": [_pair_dict(p) for p in result.pairs]}
    if sweep is not None:
        s["sweep_max_hz"] = sweep.max_freq_hz
        s["sweep_max_from"] = end
    return s


def identify_axis(o):
    """One axis (``[dynamics.<axis>]``), and an H-frame's racking with ``--racking``."""
    from ..identify.toml_out import axis_table

    axis = _axis(o)
    if o.racking and axis != "x":
        raise click.UsageError("--racking needs --axis x (racking is excited by x motion)")
    kind, recs, column, sweep, end, band = _setup(o, axis, o.recordings)
    pairs = _pairs(recs, kind, column, sweep, band, o.command_samples)
    result, nperseg = _fit_axis(o, axis, pairs, sweep, band)
    fit = result.fit
    sources = ", ".join(os.path.basename(p) for p in o.recordings)
    tables = {axis: axis_table(axis, fit, write_delay=o.fit_delay, bands=result.bands, comment=(
        f"identified by gcode-fbs identify from {sources}\n"
        f"fit {band[0]:g}-{band[1]:g} Hz; accuracy (Eq. 3.80) magnitude {fit.accuracy_mag_pct:.1f}%, "
        f"phase {fit.accuracy_phase_pct:.1f}%; uncertainty from the fit's covariance"
        + (" and the spread of the recordings" if result.per_recording else "")))}
    summary = _axis_summary(axis, kind, band, sweep, end, result)
    rack = theta = None
    if o.racking:
        rack, theta = _racking(o, kind, sweep, band, nperseg, fit, tables, summary)
    plot = None
    if o.plot_path is not None:
        plot = (result, (rack, theta) if rack is not None else None)
    return tables, summary, plot


def _racking(o, kind, sweep, band, nperseg, fit, tables, summary):
    from ..identify import core
    from ..identify.racking import fit_racking
    from ..identify.toml_out import racking_table
    from ..identify.uncertainty import COVERAGE, band as make_band

    recs = _read(o.racking, kind)
    p1 = _pairs(recs[:1], kind, o.racking_sensor_axis, sweep, band, o.command_samples)
    p2 = _pairs(recs[1:], kind, o.racking_sensor_axis, sweep, band, o.command_samples)
    rack, theta, (a1, a2) = core.identify_racking(p1, p2, fit.modes, band, p1_x_mm=o.p1_x_mm, p2_x_mm=o.p2_x_mm,
                                                  sweep=sweep, nperseg=nperseg, x_delay_s=fit.delay_s)
    if o.pivot_x_mm is not None:
        rack, theta = fit_racking(core.frf_of(list(a1), nperseg), core.frf_of(list(a2), nperseg), fit.modes,
                                  band, p1_x_mm=o.p1_x_mm, p2_x_mm=o.p2_x_mm, x_delay_s=fit.delay_s,
                                  pivot_x_mm=o.pivot_x_mm)
    rb = make_band(COVERAGE * rack.freq_rel_std, COVERAGE * rack.damping_log_std)
    tables["racking"] = racking_table(rack, band=rb, comment=(
        f"racking from {os.path.basename(o.racking[0])} (P1, x = {o.p1_x_mm:g} mm) and "
        f"{os.path.basename(o.racking[1])} (P2, x = {o.p2_x_mm:g} mm), Eq. 2.7; accuracy magnitude "
        f"{rack.accuracy_mag_pct:.1f}%, phase {rack.accuracy_phase_pct:.1f}%"))
    summary["racking"] = {
        "freq_hz": rack.freq_hz, "damping": rack.damping, "gain_rad_per_mm_s2": rack.gain_rad_per_mm_s2,
        "pivot_x_mm": rack.pivot_x_mm, **_band_dict(rb),
        "accuracy_pct": {"magnitude": rack.accuracy_mag_pct, "phase": rack.accuracy_phase_pct,
                         "complex": rack.accuracy_complex_pct},
        "recordings": [_pair_dict(p) for p in (*a1, *a2)]}
    return rack, theta


# ----------------------------------------------------------------------------- payload

def identify_payload(o):
    """A bed-slinger's axis at several known payloads -> the empty axis and ``[payload]``."""
    from ..identify.payload import fit_payload_law
    from ..identify.toml_out import axis_table, payload_table

    axis = _axis(o)
    kind, recs, column, sweep, end, band = _setup(o, axis, o.recordings)
    groups: dict[float, list] = {}
    for rec, kg in zip(recs, o.payload_kg):
        groups.setdefault(float(kg), []).append(rec)
    fits, per_payload = [], []
    for kg, group in sorted(groups.items()):
        result, _ = _fit_axis(o, axis, _pairs(group, kind, column, sweep, band, o.command_samples), sweep, band)
        fits.append((kg, result.fit))
        per_payload.append({"payload_kg": kg, **_axis_summary(axis, kind, band, sweep, end, result)})
    law = fit_payload_law(fits, o.payload_law)
    from ..identify.fit import ModalFit

    empty = ModalFit(law.modes, 0.0, float("nan"), float("nan"), float("nan"), freq_hz=fits[0][1].freq_hz)
    masses = ", ".join(f"{kg:g}" for kg in sorted(groups))
    tables = {axis: axis_table(axis, empty, bands=law.bands, comment=(
        f"identified by gcode-fbs identify at payloads {masses} kg: the empty axis ([payload] scales it)\n"
        f"fit {band[0]:g}-{band[1]:g} Hz; largest miss of the payload law {100 * law.freq_residual:.2f}% "
        f"in frequency")),
              "payload": payload_table(axis, law.empty_mass_kg, law.law, comment=(
                  f"payload law from {len(groups)} payloads ({masses} kg): stiffness fixed"
                  + (", damping coefficient fixed" if law.law == "fixed-k-c" else ", damping ratio fixed")))}
    summary = {"axis": axis, "kind": kind, "band_hz": list(band), "payload": {
        "empty_mass_kg": law.empty_mass_kg, "law": law.law, "freq_residual": law.freq_residual},
        "fit": _fit_dict(empty, law.bands), "payloads": per_payload}
    return tables, summary, None


# ----------------------------------------------------------------------------- delta

def identify_delta(o, base):
    """A delta's ``[dynamics.delta]`` from Klipper recordings at several points (names carry them)."""
    import numpy as np

    from ..identify import core, frf as frf_mod
    from ..identify.delta_fit import PointFrf, fit_delta
    from ..identify.recordings import RecordingError, parse_klipper_name
    from ..identify.toml_out import delta_table

    if o.racking or o.payload_kg or o.plot_path:
        raise click.UsageError("--racking, --payload-kg and --plot are not used for a delta")
    if _kind(o, o.recordings) != "klipper":
        raise click.UsageError("a delta is identified from Klipper raw_data recordings of a multi-point "
                               "TEST_RESONANCES (their file names carry the points)")
    names = []
    for p in o.recordings:
        name = parse_klipper_name(p)
        if name is None or name.point_mm is None:
            raise RecordingError(
                "the file name carries no test point: a delta needs recordings at several points, named as "
                "Klipper names a multi-point test's (raw_data_<axis>_<x>_<y>_<z>_<name>.csv, "
                "[resonance_tester] probe_points)", path=str(p))
        names.append(name)
    recs = _read(o.recordings, "klipper")
    cols = [rec.accel_mm_s2 @ np.asarray(n.direction) for rec, n in zip(recs, names)]
    axis = "z" if all(abs(n.direction[2]) > 0.99 for n in names) else "x"
    sweep, end = _sweep(o, axis, [(r.path, c) for r, c in zip(recs, cols)], [r.fs_hz for r in recs])
    band = _band(o, sweep)
    _check_nyquist(band, recs[0].fs_hz)
    nperseg = frf_mod.default_nperseg(recs[0].fs_hz, o.resolution_hz)
    measured, pairs = [], []
    for rec, col, n in zip(recs, cols, names):
        pair = core.align_klipper(col, rec.fs_hz, sweep, band, path=rec.path)
        frf = core.frf_of([pair], nperseg)
        core._check(frf, band, rec.path)
        measured.append(PointFrf(n.point_mm, n.direction, frf.band(*band), rec.path))
        pairs.append(pair)
    fit = fit_delta(base.dynamics, measured, band)
    if not 0.5 <= fit.sensor_gain <= 2.0:
        raise RecordingError(f"the measured acceleration is {fit.sensor_gain:.2f} times the model's at low "
                             f"frequency: check --accel-per-hz and the sensor's scale")
    points = sorted({n.point_mm for n in names})
    tables = {"delta": delta_table(fit.params, band=fit.band, comment=(
        f"identified by gcode-fbs identify from {len(recs)} recordings at {len(points)} points; masses and "
        f"geometry as {base.name}\nfit {band[0]:g}-{band[1]:g} Hz; worst accuracy (Eq. 3.80) magnitude "
        f"{min(a[0] for a in fit.accuracy_pct):.1f}%; uncertainty from the fit's covariance"))}
    summary = {"kind": "delta", "band_hz": list(band), "sweep_max_hz": sweep.max_freq_hz, "sweep_max_from": end,
               "sensor_gain": fit.sensor_gain, "uncertainty": _band_dict(fit.band),
               "params": {k: getattr(fit.params, k) for k in ("k_n_m", "c_n_s_m", "b_n_s_m", "be_n_s_m",
                                                              "ke_n_m", "d0_s2", "d1_s", "d2_s")},
               "recordings": [{**_pair_dict(p), "point_mm": list(m.point_mm), "direction": list(m.direction),
                               "delay_s": tau, "accuracy_pct": dict(zip(("magnitude", "phase", "complex"), a))}
                              for p, m, tau, a in zip(pairs, measured, fit.delays_s, fit.accuracy_pct)]}
    return tables, summary, None


# ----------------------------------------------------------------------------- output

def write_outputs(o, base, tables, summary, plot) -> None:
    """The TOML (a whole profile with ``--profile``), the plot, and the summary."""
    if base is not None:
        from ..identify.toml_out import merge_into_profile
        from ..profiles.loader import parse_profile

        text = merge_into_profile(base.path.read_text(encoding="utf-8"), tables)
        # the written profile must load: check it now (e.g. racking on a non-H-frame base)
        parse_profile(text, o.output or f"{base.path.name} with identified dynamics")
    else:
        text = "\n".join(tables.values())
    if plot is not None:
        from ..identify.plot import render_png

        _write_atomic(o.plot_path, render_png(plot[0], racking=plot[1]))
    if o.output is not None:
        _write_atomic(o.output, text)
    if o.as_json:
        if o.output is not None:
            summary["output"] = o.output
        click.echo(json.dumps(summary, indent=2))
    elif o.output is None:
        click.echo(text, nl=False)
        click.echo(summary_text(summary), err=True)
    else:
        click.echo(summary_text(summary))
        click.echo(f"wrote {o.output}")


def _write_atomic(path: str, data: str | bytes) -> None:
    """Write ``data`` (text as UTF-8) to ``path`` through a temporary file renamed into place."""
    write_atomically(path, lambda fh: fh.write(data.encode("utf-8") if isinstance(data, str) else data))


def _band_dict(b) -> dict:
    return {"freq_tolerance": b.freq_tolerance, "damping_scale": list(b.damping_scale)}


def _fit_dict(fit, bands=()):
    return {
        "modes": [{"freq_hz": m.freq_hz, "damping": m.damping, "gain": m.gain,
                   **(_band_dict(bands[i]) if i < len(bands) else {})} for i, m in enumerate(fit.modes)],
        "delay_s": fit.delay_s,
        "accuracy_pct": {"magnitude": fit.accuracy_mag_pct, "phase": fit.accuracy_phase_pct,
                         "complex": fit.accuracy_complex_pct},
    }


def _pair_dict(p):
    d = {"path": p.path, "fs_hz": p.fs_hz, "samples": int(p.measured_mm_s2.size)}
    if p.correlation == p.correlation:  # aligned Klipper recording
        d["offset_s"] = p.offset_s
        d["correlation"] = p.correlation
    return d


def _band_text(m) -> str:
    if "freq_tolerance" not in m:
        return ""
    lo, hi = m["damping_scale"]
    return f" (+-{100 * m['freq_tolerance']:.1f}% in frequency, damping x{lo:g}..x{hi:g})"


def summary_text(s) -> str:
    """The summary in words (what the JSON holds)."""
    lines = []
    for r in s.get("recordings", ()):
        extra = (f", test starts {r['offset_s']:.4f} s into the recording (cross-correlation "
                 f"{r['correlation']:.2f})") if "offset_s" in r else ""
        at = f" at {tuple(r['point_mm'])} mm" if "point_mm" in r else ""
        lines.append(f"{r['path']}: {r['samples']} samples at {r['fs_hz']:.1f} Hz{at}{extra}")
    if s.get("sweep_max_from") in ("inferred", "default"):
        how = "read from the recording" if s["sweep_max_from"] == "inferred" else "Klipper's default"
        lines.append(f"sweep end {s['sweep_max_hz']:g} Hz ({how}; --sweep-max-hz to set it)")
    if s.get("kind") == "delta":
        for k, v in s["params"].items():
            lines.append(f"delta {k} = {v}")
        lines.append(f"delta modes{_band_text(s['uncertainty'])}; sensor gain {s['sensor_gain']:.4f}")
        return "\n".join(lines)
    f = s["fit"]
    for i, m in enumerate(f["modes"]):
        lines.append(f"{s['axis']} mode {i + 1}: {m['freq_hz']:.2f} Hz, damping {m['damping']:.4f}, "
                     f"gain {m['gain']:.4f}{_band_text(m)}")
    if "payload" in s:
        p = s["payload"]
        lines.append(f"payload law {p['law']}: empty moving mass {p['empty_mass_kg']:.4g} kg (modes above: "
                     f"empty axis); largest miss {100 * p['freq_residual']:.2f}% in frequency")
        return "\n".join(lines)
    if f["delay_s"]:
        lines.append(f"{s['axis']} delay: {1e3 * f['delay_s']:.3f} ms")
    lines.append(f"measured static gain {s['static_gain_measured']:.4f} (sensor scale x command level)")
    a = f["accuracy_pct"]
    lines.append(f"fit accuracy (Eq. 3.80, {s['band_hz'][0]:g}-{s['band_hz'][1]:g} Hz): magnitude "
                 f"{a['magnitude']:.1f}%, phase {a['phase']:.1f}%")
    if "racking" in s:
        r = s["racking"]
        lines.append(f"racking: {r['freq_hz']:.2f} Hz, damping {r['damping']:.4f}, gain "
                     f"{r['gain_rad_per_mm_s2']:.4g} rad/(mm/s^2), pivot x {r['pivot_x_mm']:.1f} mm; "
                     f"accuracy magnitude {r['accuracy_pct']['magnitude']:.1f}%, phase "
                     f"{r['accuracy_pct']['phase']:.1f}%{_band_text(r)}")
    return "\n".join(lines)
