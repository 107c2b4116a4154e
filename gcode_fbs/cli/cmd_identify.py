"""``gcode-fbs identify``: accelerometer recordings -> a profile's dynamics section.

Reads Klipper ``raw_data_*.csv`` recordings of ``TEST_RESONANCES`` (the command
is regenerated from the sweep parameters and aligned by cross-correlation) or
CSVs of commanded and measured acceleration, estimates the FRF (H1, Welch,
coherence), fits stable modes, reports the fit accuracy (Eq. 3.80), and writes
``[dynamics.<axis>]`` (and ``[dynamics.racking]`` for an H-frame) as TOML.
"""

from __future__ import annotations

import json
import os

import click

from ..atomic import write_atomically
from ..errors import GcodeFbsError


def _load(paths, kind, sensor_axis, sweep, band, command_samples="hold"):
    """Aligned (command, measured) pairs from recordings of one ``kind``."""
    from ..identify import core, recordings

    pairs = []
    for path in paths:
        if kind == "klipper":
            rec = recordings.read_klipper_raw(path)
            pairs.append(core.align_klipper(rec.column(sensor_axis), rec.fs_hz, sweep, band, path=str(path)))
        else:
            rec = recordings.read_command_csv(path)
            y = rec.measured_mm_s2 - rec.measured_mm_s2.mean()
            u = rec.commanded_mm_s2 - rec.commanded_mm_s2.mean()
            pairs.append(core.AlignedPair(u, y, rec.fs_hz, path=str(path), input_samples=command_samples))
    return pairs


def _kind_of(paths, kind):
    from ..identify import recordings

    kinds = {recordings.sniff_kind(p) if kind == "auto" else kind for p in paths}
    if len(kinds) > 1:
        raise click.UsageError("mix of Klipper raw_data and commanded/measured CSV recordings; "
                               "identify them separately")
    return kinds.pop()


def _write_atomic(path: str, data: str | bytes) -> None:
    """Write ``data`` (text as UTF-8) to ``path`` through a temporary file renamed into place."""
    write_atomically(path, lambda fh: fh.write(data.encode("utf-8") if isinstance(data, str) else data))


def _fit_dict(fit):
    return {
        "modes": [{"freq_hz": m.freq_hz, "damping": m.damping, "gain": m.gain} for m in fit.modes],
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


@click.command(name="identify")
@click.argument("recordings", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("--axis", type=click.Choice(["x", "y"]), required=True,
              help="Axis the recordings excite (the [dynamics.AXIS] table written).")
@click.option("--kind", type=click.Choice(["auto", "klipper", "csv"]), default="auto", show_default=True,
              help="klipper: raw_data_*.csv (#time,accel_x,accel_y,accel_z); csv: columns time_s, "
                   "commanded_accel_mm_s2, measured_accel_mm_s2; auto: from the header.")
@click.option("--sensor-axis", type=click.Choice(["x", "y", "z", "-x", "-y", "-z"]), default=None,
              help="Klipper: sensor column along the excited axis (default: --axis).")
@click.option("--sweep-min-hz", type=float, default=5.0, show_default=True, help="Klipper min_freq / FREQ_START.")
@click.option("--sweep-max-hz", type=float, default=200.0, show_default=True, help="Klipper max_freq / FREQ_END.")
@click.option("--accel-per-hz", type=float, default=60.0, show_default=True, help="Klipper accel_per_hz (mm/s^2 per Hz).")
@click.option("--hz-per-sec", type=float, default=1.0, show_default=True, help="Klipper hz_per_sec.")
@click.option("--sweeping-accel", type=float, default=400.0, show_default=True,
              help="Klipper sweeping_accel (mm/s^2).")
@click.option("--sweeping-period", type=float, default=1.2, show_default=True,
              help="Klipper sweeping_period (s); 0 for Klipper releases without sweeping vibrations.")
@click.option("--fit-min-hz", type=float, default=None,
              help="Lowest frequency fitted (default: 1.5x the sweep start, or 5 Hz for csv).")
@click.option("--fit-max-hz", type=float, default=None,
              help="Highest frequency fitted (default: 5 Hz below the sweep end, or 200 Hz for csv).")
@click.option("--modes", "n_modes", type=click.IntRange(1, 6), default=1, show_default=True,
              help="Number of modes fitted.")
@click.option("--fit-delay", is_flag=True, help="csv: fit a pure delay and write delay_s.")
@click.option("--command-samples", type=click.Choice(["hold", "point", "mean"]), default="hold", show_default=True,
              help="csv: what a commanded_accel sample is: a value held until the next sample (a digital "
                   "controller's zero-order hold), the command at that instant, or its mean over the "
                   "sample period.")
@click.option("--free-gain", is_flag=True,
              help="Write the gains as fitted (default: scaled to a static gain of 1, as a stepper axis "
                   "reaches its command at rest).")
@click.option("--resolution-hz", type=float, default=0.5, show_default=True,
              help="FRF frequency spacing (Welch segment length 1/resolution).")
@click.option("--racking", "racking", nargs=2, type=click.Path(exists=True, dir_okay=False), default=None,
              help="H-frame: recordings at the bridge ends P1 and P2 during the same x sweep "
                   "(y acceleration); writes [dynamics.racking] (Eq. 2.7).")
@click.option("--p1-x-mm", type=float, default=None, help="x position of sensor P1 (with --racking).")
@click.option("--p2-x-mm", type=float, default=None, help="x position of sensor P2 (with --racking).")
@click.option("--racking-sensor-axis", type=click.Choice(["x", "y", "z", "-x", "-y", "-z"]), default="y",
              show_default=True, help="Klipper: sensor column measuring the bridge's y acceleration.")
@click.option("--pivot-x-mm", type=float, default=None,
              help="Racking pivot instead of the one estimated from P1 and P2.")
@click.option("--profile", "base_profile", default=None,
              help="Write a whole profile: this profile (name or .toml) with its dynamics tables replaced.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, writable=True), default=None,
              help="Write the TOML here (default: standard output).")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False, writable=True), default=None,
              help="PNG of measured vs fitted FRF (needs matplotlib: pip install 'gcode-fbs[plot]').")
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON.")
def command(recordings, axis, kind, sensor_axis, sweep_min_hz, sweep_max_hz, accel_per_hz, hz_per_sec,
            sweeping_accel, sweeping_period, fit_min_hz, fit_max_hz, n_modes, fit_delay, command_samples,
            free_gain, resolution_hz,
            racking, p1_x_mm, p2_x_mm, racking_sensor_axis, pivot_x_mm, base_profile, output, plot_path,
            as_json):
    """Identify an axis (and H-frame racking) from accelerometer RECORDINGS.

    Several RECORDINGS of the same axis are averaged.  Example, Klipper:

      gcode-fbs identify /tmp/raw_data_x_*.csv --axis x -o dynamics.toml --plot x.png
    """
    from ..identify import core, frf as frf_mod
    from ..identify.excitation import KlipperSweep
    from ..identify.toml_out import axis_table, merge_into_profile, racking_table

    if plot_path is not None:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise click.UsageError("--plot needs matplotlib, which is not installed: "
                                   "pip install 'gcode-fbs[plot]'") from None
    if racking and axis != "x":
        raise click.UsageError("--racking needs --axis x (racking is excited by x motion)")
    if racking and (p1_x_mm is None or p2_x_mm is None):
        raise click.UsageError("--racking needs --p1-x-mm and --p2-x-mm (the sensors' x positions)")
    if resolution_hz <= 0:
        raise click.UsageError("--resolution-hz must be > 0")

    kind_used = _kind_of(list(recordings) + list(racking or ()), kind)
    sweep = None
    if kind_used == "klipper":
        if fit_delay:
            raise click.UsageError("--fit-delay needs csv recordings: a Klipper recording's clock is "
                                   "not the command's, so a delay is absorbed by the alignment")
        try:
            sweep = KlipperSweep(sweep_min_hz, sweep_max_hz, accel_per_hz, hz_per_sec,
                                 sweeping_accel, sweeping_period)
        except GcodeFbsError as exc:
            raise click.UsageError(str(exc)) from None
        lo = fit_min_hz if fit_min_hz is not None else max(1.5 * sweep_min_hz, sweep_min_hz + 2.0)
        hi = fit_max_hz if fit_max_hz is not None else max(sweep_max_hz - 5.0, lo + 1.0)
    else:
        lo = fit_min_hz if fit_min_hz is not None else 5.0
        hi = fit_max_hz if fit_max_hz is not None else 200.0
    if not 0 < lo < hi:
        raise click.UsageError(f"the fit band {lo:g}-{hi:g} Hz is empty")
    band = (float(lo), float(hi))

    pairs = _load(recordings, kind_used, sensor_axis or axis, sweep, band, command_samples)
    fs = pairs[0].fs_hz
    if hi >= 0.5 * fs:
        raise click.UsageError(f"--fit-max-hz {hi:g} Hz is not below the Nyquist frequency "
                               f"{0.5 * fs:g} Hz of the recordings")
    nperseg = frf_mod.default_nperseg(fs, resolution_hz)
    result = core.identify_axis(axis, pairs, band, n_modes=n_modes, sweep=sweep, fit_delay=fit_delay,
                                nperseg=nperseg, unit_static_gain=not free_gain)
    fit = result.fit
    sources = ", ".join(os.path.basename(p) for p in recordings)
    tables = {axis: axis_table(axis, fit, write_delay=fit_delay, comment=(
        f"identified by gcode-fbs identify from {sources}\n"
        f"fit {band[0]:g}-{band[1]:g} Hz; accuracy (Eq. 3.80) magnitude {fit.accuracy_mag_pct:.1f}%, "
        f"phase {fit.accuracy_phase_pct:.1f}%"))}
    summary = {"axis": axis, "kind": kind_used, "band_hz": list(band), "fit": _fit_dict(fit),
               "static_gain_measured": result.static_gain,
               "recordings": [_pair_dict(p) for p in result.pairs]}

    rack = None
    if racking:
        p1 = _load([racking[0]], kind_used, racking_sensor_axis, sweep, band, command_samples)
        p2 = _load([racking[1]], kind_used, racking_sensor_axis, sweep, band, command_samples)
        rack, theta, (a1, a2) = core.identify_racking(
            p1, p2, fit.modes, band, p1_x_mm=p1_x_mm, p2_x_mm=p2_x_mm, sweep=sweep, nperseg=nperseg,
            x_delay_s=fit.delay_s)
        if pivot_x_mm is not None:
            from ..identify.racking import fit_racking
            rack, theta = fit_racking(core.frf_of(list(a1), nperseg), core.frf_of(list(a2), nperseg),
                                      fit.modes, band, p1_x_mm=p1_x_mm, p2_x_mm=p2_x_mm,
                                      x_delay_s=fit.delay_s, pivot_x_mm=pivot_x_mm)
        tables["racking"] = racking_table(rack, comment=(
            f"racking from {os.path.basename(racking[0])} (P1, x = {p1_x_mm:g} mm) and "
            f"{os.path.basename(racking[1])} (P2, x = {p2_x_mm:g} mm), Eq. 2.7; accuracy magnitude "
            f"{rack.accuracy_mag_pct:.1f}%, phase {rack.accuracy_phase_pct:.1f}%"))
        summary["racking"] = {
            "freq_hz": rack.freq_hz, "damping": rack.damping,
            "gain_rad_per_mm_s2": rack.gain_rad_per_mm_s2, "pivot_x_mm": rack.pivot_x_mm,
            "accuracy_pct": {"magnitude": rack.accuracy_mag_pct, "phase": rack.accuracy_phase_pct,
                             "complex": rack.accuracy_complex_pct},
            "recordings": [_pair_dict(p) for p in (*a1, *a2)]}

    if base_profile is not None:
        from ..profiles import load_profile

        from ..profiles.loader import parse_profile

        base = load_profile(base_profile)
        text = merge_into_profile(base.path.read_text(encoding="utf-8"), tables)
        # the written profile must load: check it now (e.g. racking on a non-H-frame base)
        parse_profile(text, output or f"{base.path.name} with identified dynamics")
    else:
        text = "".join(tables[k] + ("\n" if i < len(tables) - 1 else "") for i, k in enumerate(tables))

    if plot_path is not None:
        from ..identify.plot import render_png

        _write_atomic(plot_path, render_png(result, racking=(rack, theta) if rack is not None else None))

    if output is not None:
        _write_atomic(output, text)
    if as_json:
        if output is not None:
            summary["output"] = output
        click.echo(json.dumps(summary, indent=2))
    elif output is None:
        click.echo(text, nl=False)
        click.echo(_summary_text(summary), err=True)
    else:
        click.echo(_summary_text(summary))
        click.echo(f"wrote {output}")


def _summary_text(s) -> str:
    lines = []
    for r in s["recordings"]:
        extra = (f", test starts {r['offset_s']:.4f} s into the recording (cross-correlation "
                 f"{r['correlation']:.2f})") if "offset_s" in r else ""
        lines.append(f"{r['path']}: {r['samples']} samples at {r['fs_hz']:.1f} Hz{extra}")
    f = s["fit"]
    for i, m in enumerate(f["modes"]):
        lines.append(f"{s['axis']} mode {i + 1}: {m['freq_hz']:.2f} Hz, damping {m['damping']:.4f}, "
                     f"gain {m['gain']:.4f}")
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
                     f"{r['accuracy_pct']['phase']:.1f}%")
    return "\n".join(lines)
