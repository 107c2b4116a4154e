"""``gcode-fbs profiles [list]`` and ``gcode-fbs profiles show NAME``: the machine profiles."""

from __future__ import annotations

import dataclasses
import math
import textwrap
from typing import Any

import click
import numpy as np

from ..profiles import list_profiles, load_profile, profile_dir

_W = 28  # width of the label column


def _num(v: float) -> str:
    return "unlimited" if math.isinf(v) else f"{v:g}"


def unit_of(name: str) -> str:
    """The unit a field name's suffix announces (``velocity_mm_s`` -> ``mm/s``)."""
    table = [
        ("_mm_s3", "mm/s^3"), ("_mm_s2", "mm/s^2"), ("_mm_s", "mm/s"), ("_per_mm_s2", "per mm/s^2"),
        ("_n_s_m", "N s/m"), ("_n_m", "N/m"), ("_kg", "kg"), ("_mm", "mm"), ("_rad", "rad"), ("_deg", "deg"),
        ("_hz", "Hz"), ("_s", "s"), ("_s2", "s^-2"),
    ]
    if name.startswith("steps_per_mm"):
        return "steps/mm"
    if name.startswith("steps_per_rad"):
        return "steps/rad"
    for suffix, unit in table:
        if name.endswith(suffix):
            return unit
    return ""


def _row(label: str, value: str) -> str:
    return f"  {label:<{_W}} {value}"


def _value(name: str, v: Any) -> str:
    unit = unit_of(name)
    if isinstance(v, float) or isinstance(v, int) and not isinstance(v, bool):
        text = _num(float(v))
    elif isinstance(v, tuple) and all(isinstance(x, (int, float)) for x in v):
        text = "[" + ", ".join(_num(float(x)) for x in v) + "]"
    else:
        text = str(v)
    return f"{text} {unit}" if unit and text != "unlimited" else text


def _lti_line(g: Any, gain_unit: str) -> str:
    modes = ", ".join(f"{f:.4g} Hz (damping {z:.3g})" for f, z in g.modal_summary())
    delay = f", delay {g.delay_samples} sample(s)" if g.delay_samples else ""
    return f"order {g.order}, poles at {modes or 'none'}, static gain {g.dc_gain():.4g} {gain_unit}{delay}"


_DELTA_UNITS = {"d0_s2": "1/s^2", "d1_s": "1/s", "d2_s": "1/s", "be_n_s_m": "N s/m", "ke_n_m": "N/m"}


def _z_modes(poles: np.ndarray, dt_s: float) -> str:
    """Frequencies and damping of the upper-half-plane z-poles (origin poles skipped)."""
    modes = []
    for zp in poles:
        if abs(zp) < 1e-12 or zp.imag < -1e-12:
            continue
        sp = np.log(complex(zp)) / dt_s
        modes.append((abs(sp) / (2 * math.pi), -sp.real / abs(sp)))
    return ", ".join(f"{f:.4g} Hz ({z:.3g})" for f, z in sorted(modes))


def _delta_lines(p: Any) -> list[str]:
    d = p.dynamics
    out = []
    params = getattr(d, "params", None)
    if params is not None and dataclasses.is_dataclass(params):
        for f in dataclasses.fields(params):
            v = getattr(params, f.name)
            unit = _DELTA_UNITS.get(f.name) or unit_of(f.name)
            out.append(_row(f.name, f"{_value('', v)} {unit}".rstrip()))
    gqd = getattr(d, "gqd", None)
    if gqd is not None:
        out.append(_row("Gqd (carriage, Eq. 3.40)", _lti_line(gqd, "mm/mm")))
    if hasattr(d, "poles"):
        from ..dynamics.frf import default_operating_point

        at = default_operating_point(p)
        out.append(_row(f"modes at {', '.join(f'{v:g}' for v in at)} mm", _z_modes(d.poles(np.asarray(at)), p.sample_period_s)))
    if not out:
        out.append(_row("model", type(d).__name__))
    return out


def _uncertainty_lines(p: Any) -> list[str]:
    """Each dynamics table's model uncertainty (freq_tolerance, damping_scale) and the payload law."""
    out = []
    for name, bands in getattr(p, "uncertainty", {}).items():
        for i, b in enumerate(bands):
            label = f"{name} mode {i + 1}" if name in ("x", "y", "z") else f"{name} (all modes)"
            out.append(_row(f"uncert. {label}", f"frequency +-{100 * b.freq_tolerance:g} %, damping "
                                                f"x{b.damping_scale[0]:g} .. x{b.damping_scale[1]:g}"))
    pay = getattr(p, "payload", None)
    if pay is not None:
        out.append("payload")
        out.append(_row("axis", pay.axis))
        out.append(_row("empty_mass_kg", _value("empty_mass_kg", pay.empty_mass_kg)))
        out.append(_row("law", pay.law + (" (f, damping ~ 1/sqrt(mass))" if pay.law == "fixed-k-c"
                                          else " (f ~ 1/sqrt(mass), damping ratio fixed)")))
    return out


def describe(profile: Any) -> str:
    """A profile in words, every value with its unit."""
    p = profile
    out = [f"{p.name}  ({p.kind})  {p.path}"]
    if p.description:
        out.append(f"  {p.description}")
    out.append("machine")
    out.append(_row("sample period", f"{p.sample_period_s:g} s ({1 / p.sample_period_s:g} Hz)"))
    out.append(_row("home", _value("home_mm", p.home_mm)))
    out.append("travel" + (" (bounding box of the printable cylinder)" if p.kind == "delta" else ""))
    for i, axis in enumerate("xyz"):
        out.append(_row(axis, f"{p.travel_min_mm[i]:g} .. {p.travel_max_mm[i]:g} mm"))
    out.append("limits")
    out.append(_row("junction", p.junction))
    for f in dataclasses.fields(p.limits):
        out.append(_row(f.name, _value(f.name, getattr(p.limits, f.name))))
    out.append("kinematics")
    k = p.kinematics
    out.append(_row("joints", ", ".join(k.joint_names)))
    out.append(_row("steps per joint unit", _value("", tuple(k.steps_per_unit))
                    + (" steps/rad, steps/rad, steps/mm" if p.kind == "hframe" else " steps/mm")))
    out.append(_row("steps_per_mm_e", _value("steps_per_mm_e", k.steps_per_mm_e)))
    if dataclasses.is_dataclass(k):
        skip = {"joint_names", "steps_per_unit", "steps_per_mm_e", "steps_per_rad", "steps_per_mm_z",
                "travel_min_mm", "travel_max_mm"}
        for f in dataclasses.fields(k):
            if f.name not in skip:
                out.append(_row(f.name, _value(f.name, getattr(k, f.name))))
    out.append("dynamics (physical parameters; discrete models by zero-order hold)" if p.kind == "delta"
               else "dynamics (discretised, zero-order hold)")
    d = p.dynamics
    if p.kind == "cartesian":
        for axis, g in d.axes.items():
            out.append(_row(f"G{axis}{axis}", _lti_line(g, "mm/mm")))
    elif p.kind == "hframe":
        out.append(_row("Gxx", _lti_line(d.gxx, "mm/mm")))
        out.append(_row("Gyy", _lti_line(d.gyy, "mm/mm")))
        if d.gzz is not None:
            out.append(_row("Gzz", _lti_line(d.gzz, "mm/mm")))
        out.append(_row("Gxtheta (x cmd -> racking)", _lti_line(d.gxtheta, "rad/mm")))
        if d.racking_mode is not None:
            f_hz, zeta, c_th = d.racking_mode
            out.append(_row("racking mode", f"{f_hz:g} Hz, damping {zeta:g}, gain c_th {c_th:g} rad per mm/s^2"))
        out.append(_row("pivot_x_mm", f"{d.pivot_x_mm:g} mm"))
    else:
        out.extend(_delta_lines(p))
    out.extend(_uncertainty_lines(p))
    out.append("fbs")
    for f in dataclasses.fields(p.fbs):
        v = getattr(p.fbs, f.name)
        unit = {"knot_spacing": "samples", "window_points": "samples"}.get(f.name, "")
        out.append(_row(f.name, "derived from the plant" if v is None else f"{v:g} {unit}".rstrip()))
    out.append("writer")
    out.append(_row("firmware", p.writer.firmware))
    out.append(_row("tolerance_mm", _value("tolerance_mm", p.writer.tolerance_mm)))
    out.append(_row("max_segments_per_s", f"{p.writer.max_segments_per_s:g} segments/s"))
    out.append("safety")
    out.append(_row("max_correction_mm", _value("max_correction_mm", p.safety.max_correction_mm)))
    if p.assumptions:
        out.append("assumptions")
        out.extend(textwrap.wrap(p.assumptions, width=100, initial_indent="  ", subsequent_indent="  "))
    return "\n".join(out)


@click.group("profiles", invoke_without_command=True)
@click.pass_context
def command(ctx: click.Context) -> None:
    """The machine profiles: `list` the shipped ones (the default), `show` one."""
    if ctx.invoked_subcommand is None:
        ctx.invoke(list_command)


@command.command("list")
def list_command() -> None:
    """List the shipped profiles: name, kind, description."""
    names = list_profiles()
    if not names:
        click.echo(f"no profiles in {profile_dir()}")
        return
    rows = []
    for name in names:
        p = load_profile(name)
        rows.append((name, p.kind, p.description))
    width = max(len(r[0]) for r in rows)
    for name, kind, desc in rows:
        click.echo(f"{name:<{width}}  {kind:<9}  {desc}")


@command.command("show")
@click.argument("name")
def show_command(name: str) -> None:
    """Print profile NAME (a shipped name or a path to a .toml) with units."""
    click.echo(describe(load_profile(name)))
