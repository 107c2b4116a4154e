"""``gcode-fbs simulate``: plan a file, compensate it with each mode, run the plant simulator, report errors.

The work is :mod:`gcode_fbs.simulation` (a library); this module parses the options and prints.
"""

from __future__ import annotations

import json

import click

from .. import compensation as comp_table
from ..simulation import compare_modes, simulate_file
from ..simulation.plot import plot_modes
from ..simulation.report import carriage_table, firmware_table, mode_table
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
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON.")
@click.option("--plot", "plot_path", default=None, type=click.Path(dir_okay=False),
              help="Draw the path and the contour error along it per mode (needs matplotlib).")
def command(input_path, profile_name, modes_csv, compare, option_pairs, shaper_freq, shaper_damping, baseline_at,
            firmware, as_json, plot_path):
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
    modes = list(dict.fromkeys(comp_table.resolve(m, profile.kind) for m in modes))
    res = simulate_file(profile, input_path, modes, options, firmware=firmware, keep_curves=bool(plot_path))
    planned, results, duration_s = res.pop("planned"), res["modes"], res["duration_s"]
    curves = res.pop("curves")
    if plot_path:
        plot_modes(plot_path, planned, profile.sample_period_s, curves)
    if as_json:
        click.echo(json.dumps(res, indent=2))
    else:
        click.echo(f"{input_path}: profile {profile.name} ({profile.kind}), {planned.shape[0]} samples")
        click.echo(mode_table(results, duration_s))
        if profile.kind == "delta":
            click.echo(carriage_table(results))
        if firmware:
            click.echo(firmware_table(results, firmware))
