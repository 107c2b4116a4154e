"""Writing identified models as the ``[dynamics.*]`` tables of a profile (TOML text).

The layout is the profile contract's: ``[dynamics.x]`` / ``[dynamics.y]`` with
``modes = [{ freq_hz, damping, gain }, ...]`` and an optional ``delay_s``;
``[dynamics.racking]`` with ``freq_hz``, ``damping``, ``gain_rad_per_mm_s2``,
``pivot_x_mm``.  :func:`merge_into_profile` replaces those tables in an existing
profile's text and leaves every other line (comments included) as it was.
"""

from __future__ import annotations

import re

from .fit import ModalFit
from .racking import RackingFit


def _num(x: float) -> str:
    """A TOML float with enough digits to round-trip what the fit resolves."""
    text = f"{x:.6g}"
    if "e" not in text and "." not in text and "inf" not in text and "nan" not in text:
        text += ".0"
    return text


def band_keys(band) -> str:
    """``freq_tolerance = .., damping_scale = [.., ..]`` of a ModeUncertainty (inline-table text)."""
    lo, hi = band.damping_scale
    return f"freq_tolerance = {_num(band.freq_tolerance)}, damping_scale = [{_num(lo)}, {_num(hi)}]"


def band_lines(band) -> list[str]:
    """The same keys as lines of a table (``[dynamics.racking]``, ``[dynamics.delta]``)."""
    lo, hi = band.damping_scale
    return [f"freq_tolerance = {_num(band.freq_tolerance)}", f"damping_scale = [{_num(lo)}, {_num(hi)}]"]


def axis_table(axis: str, fit: ModalFit, *, write_delay: bool = False, comment: str = "", bands=()) -> str:
    """``[dynamics.<axis>]`` for a modal fit, with each mode's uncertainty ``bands`` if given."""
    lines = []
    if comment:
        lines += [f"# {c}" for c in comment.splitlines()]
    lines.append(f"[dynamics.{axis}]")
    modes = ",\n  ".join(
        f"{{ freq_hz = {_num(m.freq_hz)}, damping = {_num(m.damping)}, gain = {_num(m.gain)}"
        + (f", {band_keys(bands[i])}" if i < len(bands) else "") + " }"
        for i, m in enumerate(fit.modes))
    lines.append(f"modes = [{modes}]" if len(fit.modes) == 1 else f"modes = [\n  {modes},\n]")
    if write_delay and fit.delay_s != 0.0:
        lines.append(f"delay_s = {_num(fit.delay_s)}")
    return "\n".join(lines) + "\n"


def racking_table(fit: RackingFit, *, comment: str = "", band=None) -> str:
    """``[dynamics.racking]`` for a racking fit (and its mode's uncertainty ``band``)."""
    lines = [f"# {c}" for c in comment.splitlines()] if comment else []
    lines += [
        "[dynamics.racking]",
        f"freq_hz = {_num(fit.freq_hz)}",
        f"damping = {_num(fit.damping)}",
        f"gain_rad_per_mm_s2 = {_num(fit.gain_rad_per_mm_s2)}",
        f"pivot_x_mm = {_num(fit.pivot_x_mm)}",
    ]
    if band is not None:
        lines += band_lines(band)
    return "\n".join(lines) + "\n"


#: [dynamics.delta] keys (gcode_fbs.profiles.delta.parse_dynamics) -> DeltaParameters fields
DELTA_KEYS = (("m_c_kg", "m_c_kg"), ("m_f_kg", "m_f_kg"), ("m1_kg", "m1_kg"), ("m2_kg", "m2_kg"),
              ("c_n_s_m", "c_n_s_m"), ("b_n_s_m", "b_n_s_m"), ("k_n_m", "k_n_m"), ("be_n_s_m", "be_n_s_m"),
              ("ke_n_m", "ke_n_m"), ("d0_per_s2", "d0_s2"), ("d1_per_s", "d1_s"), ("d2_per_s", "d2_s"),
              ("delta_mm", "delta_mm"), ("de_mm", "de_mm"))


def delta_table(params, *, comment: str = "", band=None) -> str:
    """``[dynamics.delta]`` for a :class:`~gcode_fbs.dynamics.delta.DeltaParameters` (and the model's band)."""
    lines = [f"# {c}" for c in comment.splitlines()] if comment else []
    lines.append("[dynamics.delta]")
    for key, name in DELTA_KEYS:
        v = getattr(params, name)
        lines.append(f"{key} = " + (f"[{', '.join(_num(x) for x in v)}]" if isinstance(v, tuple) else _num(v)))
    if band is not None:
        lines += band_lines(band)
    return "\n".join(lines) + "\n"


def payload_table(axis: str, empty_mass_kg: float, law: str, *, comment: str = "") -> str:
    """``[payload]``: the axis, its empty moving mass and the payload law."""
    lines = [f"# {c}" for c in comment.splitlines()] if comment else []
    lines += ["[payload]", f'axis = "{axis}"', f"empty_mass_kg = {_num(empty_mass_kg)}", f'law = "{law}"']
    return "\n".join(lines) + "\n"


#: top-level tables :func:`merge_into_profile` replaces by their own name
TOP_LEVEL = ("payload",)
_HEADER = re.compile(r"^\s*\[\[?\s*([A-Za-z0-9_.\-\"' ]+?)\s*\]\]?\s*(#.*)?$")


def merge_into_profile(profile_text: str, tables: dict[str, str]) -> str:
    """Replace (or append) ``[dynamics.<name>]`` tables in a profile's TOML text.

    Parameters
    ----------
    profile_text : str
        The base profile.
    tables : dict
        ``name -> table text`` as made by :func:`axis_table` / :func:`racking_table` /
        :func:`payload_table` (``name`` is ``'x'``, ``'y'``, ``'racking'``, ``'delta'`` for
        ``[dynamics.<name>]``, or ``'payload'`` for ``[payload]``).

    Returns
    -------
    str
        The profile with those tables replaced in place (or appended at the end of
        the file when the base has none); other tables untouched.
    """
    lines = profile_text.splitlines(keepends=True)
    out: list[str] = []
    placed: set[str] = set()
    skipping = False
    # comments and blank lines met while skipping a replaced table: they belong to
    # the next table if no more key lines of the skipped one follow
    held: list[str] = []
    for line in lines:
        m = _HEADER.match(line)
        if m:
            name = m.group(1).replace(" ", "")
            key = name[len("dynamics."):] if name.startswith("dynamics.") else (name if name in TOP_LEVEL else None)
            out.extend(held)
            held = []
            if key in tables:
                if key not in placed:
                    out.append(tables[key])
                    placed.add(key)
                skipping = True
                continue
            skipping = False
            out.append(line)
            continue
        if skipping:
            stripped = line.strip()
            if not stripped or stripped.startswith("#"):
                held.append(line)
            else:
                held = []
            continue
        out.append(line)
    out.extend(held)
    text = "".join(out)
    missing = [k for k in tables if k not in placed]
    if missing:
        if text and not text.endswith("\n"):
            text += "\n"
        text += "".join("\n" + tables[k] for k in missing)
    return text
