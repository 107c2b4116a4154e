"""``gcode-fbs simulate``: plan a file, compensate it with each mode, run the plant simulator, report errors.

The work is :mod:`gcode_fbs.simulation` (a library); this module parses the options and prints.
"""

from __future__ import annotations

import json
import math

import click

from .. import compensation as comp_table
from ..simulation import compare_modes, simulate_file
from ..simulation.mismatch import DEFAULT_DAMPING_SCALES, DEFAULT_FREQ_SCALES, sweep
from ..simulation.plant import plant_of
from ..simulation.plot import plot_mismatch, plot_modes
from ..simulation.report import carriage_table, effort_table, firmware_table, mismatch_table, mode_table, payload_table
from ._options import parse_options


@click.command("simulate")
@click.argument("input_path", metavar="INPUT", type=click.Path(exists=True, dir_okay=False))
@click.option("--profile", "profile_name", required=True, help="Machine profile: a shipped name or a .toml path.")
@click.option("--compensation", "modes_csv", default="auto", show_default=True,
              help="Comma-separated modes to simulate (auto = the best for the machine).")
@click.option("--compare", is_flag=True, help="Simulate none, the best input shaper and every FBS mode the profile supports.")
@click.option("--option", "option_pairs", multiple=True, metavar="KEY=VALUE",
              help="Setting for the compensators (e.g. knot_spacing=4, window_points=auto); repeatable.")
@click.option("--shaper-freq", default=None, metavar="X[,Y]",
              help="Input-shaper frequencies in Hz for the shaper modes (default: the profile's modes).")
@click.option("--shaper-damping", type=float, default=None, help="Input-shaper design damping ratio.")
@click.option("--baseline-at", default=None, metavar="X,Y,Z",
              help="Delta fbs-baseline: where the frozen model is taken (default the bed centre).")
@click.option("--firmware", type=click.Choice(["marlin", "klipper"]), default=None,
              help="Also run each mode's timed G-code through a model of this firmware's planner and report "
                   "the contour error that survives.")
@click.option("--plant", "plant_name", default=None, metavar="PROFILE",
              help="Run the commands (computed on --profile) on this profile's plant (same machine kind).")
@click.option("--mismatch", is_flag=True,
              help="Also sweep the plant's frequency and damping scales (all modes together and each alone) and "
                   "print each mode's max/RMS contour error.")
@click.option("--freq-scales", default=None, metavar="LIST|LO:HI:STEP",
              help="Frequency scales for --mismatch (default 0.8:1.2:0.05).")
@click.option("--damping-scales", default=None, metavar="LIST", help="Damping scales for --mismatch (default 0.5,1,2).")
@click.option("--plant-modes", default=None, metavar="LIST",
              help="--mismatch groups: all and / or plant mode names (default: all and each mode of the machine).")
@click.option("--no-written", is_flag=True,
              help="Skip decoding each mode's written G1s (their peak actuator effort; costs one process run per mode).")
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON.")
@click.option("--plot", "plot_path", default=None, type=click.Path(dir_okay=False),
              help="Draw the path and the contour error along it per mode (needs matplotlib).")
def command(input_path, profile_name, modes_csv, compare, option_pairs, shaper_freq, shaper_damping, baseline_at,
            firmware, plant_name, mismatch, freq_scales, damping_scales, plant_modes, no_written, as_json, plot_path):
    """Simulate INPUT on the profile's machine with each compensation mode and report the errors."""
    from ..profiles import load_profile  # noqa: PLC0415
    from ..shapers import shaper_options_from_cli  # noqa: PLC0415

    profile = load_profile(profile_name)
    options = parse_options(option_pairs)
    options.update(shaper_options_from_cli(shaper_freq, shaper_damping))
    if baseline_at is not None:
        options["baseline_at"] = baseline_at
    if compare:
        modes = compare_modes(profile)
    else:
        modes = [m.strip() for m in modes_csv.split(",") if m.strip()]
        if not modes:
            raise click.BadParameter("no mode given", param_hint="--compensation")
    modes = list(dict.fromkeys(comp_table.resolve(m, profile.kind, profile) for m in modes))
    plant = plant_of(profile, load_profile(plant_name) if plant_name else None)
    grid = _grid(freq_scales, damping_scales, plant_modes) if mismatch else None
    run = simulate_file(profile, input_path, modes, options, firmware=firmware, plant=plant,
                        keep_curves=bool(plot_path) and not mismatch, written=not no_written)
    doc, results = run.report, run.report["modes"]
    if mismatch:
        doc["mismatch"] = sweep(run.plant, run.commands, run.kind, run.segs, freq_scales=grid[0], damping_scales=grid[1],
                                groups=grid[2])
    if plot_path:
        if mismatch:
            plot_mismatch(plot_path, doc["mismatch"])
        else:
            plot_modes(plot_path, run.planned, profile.sample_period_s, run.curves)
    if as_json:
        click.echo(json.dumps(doc, indent=2))
        return
    plant_note = "" if plant.label == profile.name else f" on the plant of {plant.label}"
    click.echo(f"{input_path}: profile {profile.name} ({profile.kind}){plant_note}, {run.planned.shape[0]} samples")
    click.echo(mode_table(results, doc["duration_s"]))
    click.echo(effort_table(results))
    if doc.get("payload"):
        click.echo(payload_table(results, doc["payload"]))
    if profile.kind == "delta":
        click.echo(carriage_table(results))
    if firmware:
        click.echo(firmware_table(results, firmware))
    if mismatch:
        click.echo(mismatch_table(doc["mismatch"]))


def _floats(text: str, what: str) -> list[float]:
    try:
        if ":" in text:
            lo, hi, step = (float(v) for v in text.split(":"))
            n = int(round((hi - lo) / step))
            if step <= 0 or n < 0 or n > 1000:
                raise ValueError
            vals = [round(lo + i * step, 10) for i in range(n + 1)]
        else:
            vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise click.BadParameter(f"{text!r}: give comma-separated numbers or LO:HI:STEP", param_hint=what) from None
    if not vals or not all(v > 0 and math.isfinite(v) for v in vals):
        raise click.BadParameter(f"{text!r}: the scales must be numbers > 0", param_hint=what)
    return vals


def _grid(freq_scales, damping_scales, plant_modes):
    fs = _floats(freq_scales, "--freq-scales") if freq_scales else list(DEFAULT_FREQ_SCALES)
    ds = _floats(damping_scales, "--damping-scales") if damping_scales else list(DEFAULT_DAMPING_SCALES)
    groups = [g.strip() for g in plant_modes.split(",") if g.strip()] if plant_modes else None
    return fs, ds, groups
