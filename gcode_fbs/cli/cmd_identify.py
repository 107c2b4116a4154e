"""``gcode-fbs identify``: accelerometer recordings -> a profile's dynamics, for every kind.

Reads Klipper ``raw_data_*.csv`` recordings of ``TEST_RESONANCES`` (the command
is regenerated from the sweep parameters, Klipper's defaults unless told, the
sweep's end read from the recording, and aligned by cross-correlation) or CSVs
of commanded and measured acceleration, estimates the FRF (H1, Welch,
coherence), fits stable modes, reports the fit accuracy (Eq. 3.80), and writes
TOML with each mode's uncertainty (``freq_tolerance``, ``damping_scale``):

* an axis: ``[dynamics.<axis>]``; with ``--racking`` (H-frame) ``[dynamics.racking]`` too;
* with ``--payload-kg`` per recording (a bed-slinger): the empty axis and ``[payload]``;
* with a delta ``--profile``: ``[dynamics.delta]`` from a multi-point test (the
  points are read from Klipper's file names).

The steps live in :mod:`gcode_fbs.cli._identify_steps`; this module is the options.
"""

from __future__ import annotations

from types import SimpleNamespace

import click

_SENSOR = click.Choice(["x", "y", "z", "-x", "-y", "-z"])
_FILE = click.Path(exists=True, dir_okay=False)

_OPTIONS = [
    click.argument("recordings", nargs=-1, required=True, type=_FILE),
    click.option("--axis", type=click.Choice(["x", "y", "z"]), default=None,
                 help="Axis the recordings excite (the [dynamics.AXIS] table written); default: from "
                      "Klipper's file names (raw_data_AXIS_...). Not used for a delta."),
    click.option("--kind", type=click.Choice(["auto", "klipper", "csv"]), default="auto", show_default=True,
                 help="klipper: raw_data_*.csv (#time,accel_x,accel_y,accel_z); csv: columns time_s, "
                      "commanded_accel_mm_s2, measured_accel_mm_s2; auto: from the header."),
    click.option("--sensor-axis", type=_SENSOR, default=None,
                 help="Klipper: sensor column along the excited axis (default: --axis)."),
    click.option("--sweep-min-hz", type=float, default=5.0, show_default=True,
                 help="Klipper min_freq / FREQ_START."),
    click.option("--sweep-max-hz", type=float, default=None,
                 help="Klipper max_freq / FREQ_END (default: read from the recording, else Klipper's "
                      "135 Hz, 100 Hz for z)."),
    click.option("--accel-per-hz", type=float, default=None,
                 help="Klipper accel_per_hz (mm/s^2 per Hz; default Klipper's 60, accel_per_hz_z 15 for z)."),
    click.option("--hz-per-sec", type=float, default=1.0, show_default=True, help="Klipper hz_per_sec."),
    click.option("--sweeping-accel", type=float, default=None,
                 help="Klipper sweeping_accel (mm/s^2; default Klipper's 400, sweeping_accel_z 50 for z)."),
    click.option("--sweeping-period", type=float, default=1.2, show_default=True,
                 help="Klipper sweeping_period (s); 0 for Klipper releases without sweeping vibrations."),
    click.option("--fit-min-hz", type=float, default=None,
                 help="Lowest frequency fitted (default: 1.5x the sweep start, or 5 Hz for csv)."),
    click.option("--fit-max-hz", type=float, default=None,
                 help="Highest frequency fitted (default: 5 Hz below the sweep end, or 200 Hz for csv)."),
    click.option("--modes", "n_modes", type=click.IntRange(1, 6), default=1, show_default=True,
                 help="Number of modes fitted."),
    click.option("--fit-delay", is_flag=True, help="csv: fit a pure delay and write delay_s."),
    click.option("--command-samples", type=click.Choice(["hold", "point", "mean"]), default="hold",
                 show_default=True,
                 help="csv: what a commanded_accel sample is: a value held until the next sample (a digital "
                      "controller's zero-order hold), the command at that instant, or its mean over the "
                      "sample period."),
    click.option("--free-gain", is_flag=True,
                 help="Write the gains as fitted (default: scaled to a static gain of 1, as a stepper axis "
                      "reaches its command at rest)."),
    click.option("--resolution-hz", type=float, default=0.5, show_default=True,
                 help="FRF frequency spacing (Welch segment length 1/resolution)."),
    click.option("--racking", "racking", nargs=2, type=_FILE, default=None,
                 help="H-frame: recordings at the bridge ends P1 and P2 during the same x sweep "
                      "(y acceleration); writes [dynamics.racking] (Eq. 2.7)."),
    click.option("--p1-x-mm", type=float, default=None, help="x position of sensor P1 (with --racking)."),
    click.option("--p2-x-mm", type=float, default=None, help="x position of sensor P2 (with --racking)."),
    click.option("--racking-sensor-axis", type=_SENSOR, default="y", show_default=True,
                 help="Klipper: sensor column measuring the bridge's y acceleration."),
    click.option("--pivot-x-mm", type=float, default=None,
                 help="Racking pivot instead of the one estimated from P1 and P2."),
    click.option("--payload-kg", "payload_kg", type=float, multiple=True,
                 help="Bed-slinger: the mass on the axis during each recording (give it once per "
                      "recording, in order; two or more different masses); writes the empty axis and "
                      "[payload]."),
    click.option("--payload-law", type=click.Choice(["fixed-k-c", "fixed-k-zeta"]), default="fixed-k-c",
                 show_default=True,
                 help="fixed-k-c: stiffness and damping coefficient fixed (f and damping ratio ~ 1/sqrt(m)); "
                      "fixed-k-zeta: the damping ratio stays."),
    click.option("--profile", "base_profile", default=None,
                 help="Write a whole profile: this profile (name or .toml) with its dynamics tables replaced. "
                      "A delta profile is required for a delta (its geometry and masses)."),
    click.option("-o", "--output", type=click.Path(dir_okay=False, writable=True), default=None,
                 help="Write the TOML here (default: standard output)."),
    click.option("--plot", "plot_path", type=click.Path(dir_okay=False, writable=True), default=None,
                 help="PNG of measured vs fitted FRF (needs matplotlib: pip install 'gcode-fbs[plot]')."),
    click.option("--json", "as_json", is_flag=True, help="Print the results as JSON."),
]


def _identify(recordings, **opts):
    """Identify an axis, an H-frame's racking, a payload law or a delta from accelerometer RECORDINGS.

    Several RECORDINGS of the same axis are averaged.  Examples, Klipper:

      gcode-fbs identify /tmp/raw_data_x_*.csv --axis x -o dynamics.toml --plot x.png

      gcode-fbs identify /tmp/raw_data_y_*.csv --payload-kg 0 --payload-kg 1 -o bed.toml

      gcode-fbs identify /tmp/raw_data_[xy]_*_*_*_*.csv --profile delta_mp_pro -o mine.toml
    """
    from . import _identify_steps as steps

    o = SimpleNamespace(recordings=tuple(recordings), **opts)
    steps.check_usage(o)
    base = steps.base_profile(o)
    if base is not None and base.kind == "delta":
        tables, summary, plot = steps.identify_delta(o, base)
    elif o.payload_kg:
        tables, summary, plot = steps.identify_payload(o)
    else:
        tables, summary, plot = steps.identify_axis(o)
    steps.write_outputs(o, base, tables, summary, plot)


def _with_options(func):
    for option in reversed(_OPTIONS):
        func = option(func)
    return func


command = click.command(name="identify")(_with_options(_identify))
