"""``gcode-fbs frf PROFILE [--at X,Y,Z] [--freq START:STOP:STEP] [--json] [--plot PNG]``."""

from __future__ import annotations

import json
import math
import pathlib

import click
import numpy as np

from ..dynamics.frf import FrequencyResponse, model_frf
from ..output.atomic import write_atomically
from ..profiles import load_profile

MAX_POINTS = 200_000


def parse_at(text: str) -> tuple[float, float, float]:
    """``"X,Y,Z"`` -> three floats (mm)."""
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise click.BadParameter(f"{text!r}: expected X,Y,Z in mm, e.g. 140,150,0", param_hint="--at")
    return values  # type: ignore[return-value]


def parse_freq(text: str, nyquist_hz: float) -> np.ndarray:
    """``"START:STOP:STEP"`` (Hz) -> the frequencies START, START+STEP, ... <= STOP."""
    parts = text.split(":")
    try:
        start, stop, step = (float(p) for p in parts)
    except ValueError:
        raise click.BadParameter(f"{text!r}: expected START:STOP:STEP in Hz, e.g. 1:300:0.5", param_hint="--freq") from None
    if not (math.isfinite(start) and math.isfinite(stop) and math.isfinite(step)):
        raise click.BadParameter(f"{text!r}: values must be finite", param_hint="--freq")
    if not (0 <= start <= stop <= nyquist_hz):
        raise click.BadParameter(f"{text!r}: need 0 <= START <= STOP <= {nyquist_hz:g} Hz (the Nyquist frequency)",
                                 param_hint="--freq")
    if not step > 0:
        raise click.BadParameter(f"{text!r}: STEP must be > 0", param_hint="--freq")
    n = int(math.floor((stop - start) / step * (1 + 1e-12))) + 1
    if n > MAX_POINTS:
        raise click.BadParameter(f"{text!r}: {n} frequencies; at most {MAX_POINTS}", param_hint="--freq")
    return start + step * np.arange(n)


def to_json(profile_name: str, kind: str, resp: FrequencyResponse) -> dict:
    """The JSON document: ``freq_hz`` and ``G[key]`` as ``[re, im]`` pairs."""
    return {
        "profile": profile_name,
        "kind": kind,
        "at_mm": list(resp.at_mm),
        "domain": resp.domain,
        "freq_hz": resp.freq_hz.tolist(),
        "G": {k: np.column_stack([v.real, v.imag]).tolist() for k, v in resp.responses.items()},
        "units": resp.units,
    }


def format_table(resp: FrequencyResponse) -> str:
    """Magnitude and phase (deg) per response, one row per frequency."""
    keys = list(resp.responses)
    head = f"{'freq_hz':>9}" + "".join(f"  {('|' + k + '| ' + resp.units[k]):>20} {'phase_deg':>9}" for k in keys)
    rows = [head]
    for i, f in enumerate(resp.freq_hz):
        row = f"{f:9.3f}"
        for k in keys:
            g = resp.responses[k][i]
            row += f"  {abs(g):20.6g} {math.degrees(np.angle(g)):9.2f}"
        rows.append(row)
    return "\n".join(rows)


def plot(resp: FrequencyResponse, title: str, png: str) -> None:
    """Magnitude (log) and phase of every response into ``png`` (written atomically)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise click.ClickException(
            "--plot needs matplotlib, which is not installed; install it with: pip install 'gcode-fbs[plot]'"
        ) from None
    dest = pathlib.Path(png)
    fig, (ax_mag, ax_ph) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    for k, g in resp.responses.items():
        ax_mag.semilogy(resp.freq_hz, np.abs(g), label=f"{k} ({resp.units[k]})")
        ax_ph.plot(resp.freq_hz, np.degrees(np.unwrap(np.angle(g))), label=k)
    ax_mag.set_ylabel("|G|")
    ax_mag.legend(fontsize="small")
    ax_mag.grid(True, which="both", alpha=0.3)
    ax_ph.set_ylabel("phase (deg)")
    ax_ph.set_xlabel("frequency (Hz)")
    ax_ph.grid(True, alpha=0.3)
    ax_mag.set_title(title)
    fig.tight_layout()
    try:
        write_atomically(dest, lambda fh: fig.savefig(fh, format="png", dpi=120))
    finally:
        plt.close(fig)


@click.command("frf")
@click.argument("profile")
@click.option("--at", "at_text", metavar="X,Y,Z", help="Operating point in mm (default: centre of the travel, lowest z).")
@click.option("--freq", "freq_text", metavar="START:STOP:STEP", default="1:300:1", show_default=True,
              help="Frequencies in Hz (STOP at most the Nyquist frequency).")
@click.option("--json", "as_json", is_flag=True, help="Print freq_hz and G (complex values as [re, im]) as JSON.")
@click.option("--plot", "plot_png", metavar="PNG", type=click.Path(dir_okay=False), help="Draw magnitude and phase into PNG (needs matplotlib).")
def command(profile: str, at_text: str | None, freq_text: str, as_json: bool, plot_png: str | None) -> None:
    """The frequency response of PROFILE's plant model.

    Keys: "xx", "yy" (each axis, mm/mm); H-frame also "x_theta" (racking angle per
    x command, rad/mm) and "x_y" (the y error an x command causes through racking
    at --at's x, mm/mm): the models as discretised (ZOH).  Delta: "AA", "AB", ...
    (joint space, carriage mm/mm; row = output carriage, column = commanded one),
    the continuous model of Eq. 3.38 at the --at configuration.
    """
    p = load_profile(profile)
    freq = parse_freq(freq_text, 0.5 / p.sample_period_s)
    at = parse_at(at_text) if at_text is not None else None
    if at is not None and not bool(p.kinematics.reachable(np.asarray(at))):
        raise click.BadParameter(f"{at_text!r}: the point is outside {p.name}'s workspace "
                                 f"({list(p.travel_min_mm)} .. {list(p.travel_max_mm)} mm)", param_hint="--at")
    try:
        resp = model_frf(p, freq, at)
    except NotImplementedError as exc:
        raise click.ClickException(f"no frequency response for {p.name}: {exc}") from None
    if plot_png:
        plot(resp, f"{p.name} at {', '.join(f'{v:g}' for v in resp.at_mm)} mm", plot_png)
    if as_json:
        click.echo(json.dumps(to_json(p.name, p.kind, resp)))
    elif not plot_png:
        click.echo(f"{p.name} ({p.kind}) at {list(resp.at_mm)} mm")
        click.echo(format_table(resp))
    else:
        click.echo(f"wrote {plot_png}")
