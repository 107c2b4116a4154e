"""Read a profile's TOML, validate every value, build the machine's models.

The file layout is documented in ``profiles/*.toml`` and DEVELOPING.md.  Every
problem raises one :class:`~gcode_fbs.errors.ProfileError` that names the file,
the line where it can be found, ``section.key``, the value and the allowed range.

Delta profiles delegate their ``[kinematics]`` and ``[dynamics.delta]`` tables to
:func:`.delta.parse_kinematics` and :func:`.delta.parse_dynamics`.
"""

from __future__ import annotations

import os
import pathlib
import re
import tomllib
from dataclasses import fields
from typing import Any

from ..dynamics.hframe import HFrameDynamics, racking_lti
from ..dynamics.lti import CartesianDynamics, DiscreteLTI
from ..errors import ProfileError
from ..limits import MotionLimits
from ..machines.cartesian import CartesianKinematics
from ..machines.hframe import HFrameKinematics
from .actuators import parse_actuators
from .delta import DYNAMICS_KEYS as DELTA_DYNAMICS_KEYS, parse_dynamics, parse_kinematics
from .schema import (
    check_keys,
    fail,
    get_float,
    get_float_list,
    get_int,
    get_interval,
    get_str,
    get_table,
    get_table_list,
    get_vector3,
)
from .settings import (
    FIRMWARES,
    JUNCTIONS,
    KINDS,
    PAYLOAD_LAWS,
    RESTORES,
    ExtruderSettings,
    FbsSettings,
    FirmwareSettings,
    ModeUncertainty,
    PayloadSettings,
    Profile,
    SafetySettings,
    WriterSettings,
)

__all__ = ["load_profile", "list_profiles", "profile_dir", "parse_profile"]

#: Where the shipped profiles live (the repository's ``profiles/`` folder);
#: ``GCODE_FBS_PROFILE_DIR`` overrides it.
# A source checkout (or editable install) reads the repo's top-level profiles/; a
# wheel carries a copy in gcode_fbs/_shipped_profiles/ (setup.py copies it at build time).
_REPO_DIR = pathlib.Path(__file__).resolve().parents[2] / "profiles"
_WHEEL_DIR = pathlib.Path(__file__).resolve().parents[1] / "_shipped_profiles"
_IN_CHECKOUT = (_REPO_DIR.parent / "pyproject.toml").is_file() and _REPO_DIR.is_dir()
_DEFAULT_DIR = _REPO_DIR if _IN_CHECKOUT else _WHEEL_DIR

SECTIONS = ("machine", "travel", "limits", "kinematics", "dynamics", "fbs", "writer", "safety", "firmware", "extruder",
            "payload", "actuators")
#: model uncertainty keys: per mode in a ``modes`` list, or for a whole table (racking, delta, a
#: continuous/discrete model, or a default for the table's modes)
UNCERTAINTY_KEYS = ("freq_tolerance", "damping_scale")
DYNAMICS_KEYS = {"cartesian": ("x", "y", "z"), "hframe": ("x", "y", "z", "racking"), "delta": ("delta",)}

_cache: dict[tuple[str, int, int], Profile] = {}


def profile_dir() -> pathlib.Path:
    """The folder of shipped profiles."""
    env = os.environ.get("GCODE_FBS_PROFILE_DIR")
    return pathlib.Path(env) if env else _DEFAULT_DIR


def list_profiles() -> list[str]:
    """Names of the shipped profiles, sorted."""
    return sorted(p.stem for p in profile_dir().glob("*.toml"))


def _resolve(name_or_path: str | os.PathLike) -> pathlib.Path:
    text = os.fspath(name_or_path)
    looks_like_path = isinstance(name_or_path, os.PathLike) or text.endswith(".toml") or os.sep in text or "/" in text
    if looks_like_path:
        path = pathlib.Path(text)
        if path.is_file():
            return path
        shipped = profile_dir() / path.name
        if path.name == text and shipped.is_file():  # "hframe_ender5.toml": a shipped file by its name
            return shipped
        raise ProfileError(f"profile file not found: {text}")
    path = profile_dir() / f"{text}.toml"
    if not path.is_file():
        shipped = ", ".join(list_profiles()) or "(none)"
        raise ProfileError(f"unknown profile {text!r}; shipped profiles: {shipped} (or give a path to a .toml file)")
    return path


def load_profile(name_or_path: str | os.PathLike) -> Profile:
    """Load a shipped profile by name, or a profile file by path.

    Parameters
    ----------
    name_or_path : str or path-like
        ``"hframe_ender5"`` (a file in :func:`profile_dir`) or a path to a ``.toml``.

    Returns
    -------
    Profile
        Frozen; the same object is returned again while the file is unchanged.

    Raises
    ------
    ProfileError
        Unknown name, unreadable file, invalid TOML, unknown key, value out of
        range, unstable model ... (one message naming file, line and key).
    """
    path = _resolve(name_or_path)
    try:
        st = path.stat()
        data = path.read_bytes()
    except OSError as exc:
        raise ProfileError(f"cannot read profile: {exc.strerror or exc}", path=str(path)) from exc
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    if key in _cache:
        return _cache[key]
    profile = parse_profile(data.decode("utf-8", errors="replace"), path)
    _cache[key] = profile
    return profile


def parse_profile(text: str, path: pathlib.Path | str = "<profile>") -> Profile:
    """Validate the TOML ``text`` of a profile and build it (``path`` is used in messages)."""
    path = pathlib.Path(path)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"\(at line (\d+), column \d+\)", msg)
        raise ProfileError(f"invalid TOML: {msg}", path=str(path), line=int(m.group(1)) if m else None) from exc
    try:
        return _build(doc, path)
    except ProfileError as exc:
        key_path = getattr(exc, "key_path", None)
        line = _find_line(text, key_path) if key_path else None
        raise exc.located(path=str(path), line=line) from None


# ---- line lookup (best effort) ------------------------------------------------------
_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")


def _find_line(text: str, key_path: str) -> int | None:
    """1-based line of ``key_path`` (e.g. ``"dynamics.x.modes[0].freq_hz"``) in the TOML text."""
    parts = [p for p in re.sub(r"\[\d+\]", "", key_path).split(".") if p]
    if not parts:
        return None
    lines = text.splitlines()
    headers: list[tuple[int, str]] = [(0, "")]
    for i, line in enumerate(lines):
        m = _HEADER.match(line)
        if m:
            headers.append((i, m.group(1).replace(" ", "").replace('"', "")))
    best: tuple[int, int] | None = None  # (prefix length, header index)
    for h, (_, name) in enumerate(headers):
        hp = name.split(".") if name else []
        if hp == parts[: len(hp)] and (best is None or len(hp) > best[0]):
            best = (len(hp), h)
    if best is None:
        return None
    depth, h = best
    start = headers[h][0] + (1 if h > 0 else 0)
    end = headers[h + 1][0] if h + 1 < len(headers) else len(lines)
    rest = parts[depth:]
    if not rest:
        return headers[h][0] + 1 if h > 0 else None
    # the first line of the table that assigns the first remaining key, then the last one after it
    first = re.compile(rf"^\s*{re.escape(rest[0])}\s*=")
    last = re.compile(rf"(^|[\s{{,]){re.escape(rest[-1])}\s*=")
    for i in range(start, end):
        if first.search(lines[i]):
            for j in range(i, end):
                if last.search(lines[j]):
                    return j + 1
            return i + 1
    # a table named by the key itself, e.g. an unknown section [dynamcs.x] for "dynamcs"
    dotted = ".".join(parts)
    for i, name in headers[1:]:
        if name == dotted or name.startswith(dotted + "."):
            return i + 1
    return headers[h][0] + 1 if h > 0 else None


# ---- sections -------------------------------------------------------------------------
def _build(doc: dict, path: pathlib.Path) -> Profile:
    check_keys(doc, SECTIONS, "", required=("machine",))
    machine = get_table(doc, "machine", "")
    check_keys(machine, ("name", "kind", "description", "assumptions", "sample_period_s", "home_mm"), "machine",
               required=("kind",))
    kind = get_str(machine, "kind", "machine", choices=KINDS)
    name = get_str(machine, "name", "machine", default=path.stem)
    description = get_str(machine, "description", "machine", default="")
    assumptions = get_str(machine, "assumptions", "machine", default="")
    dt_s = get_float(machine, "sample_period_s", "machine", min=1e-5, max=0.1, unit="s", default=0.001)
    home_mm = get_vector3(machine, "home_mm", "machine", unit="mm", default=(0.0, 0.0, 0.0))

    limits, junction = _limits(get_table(doc, "limits", "", default={}))
    kin_sec = get_table(doc, "kinematics", "", default={})
    dyn_sec = get_table(doc, "dynamics", "", default={})
    check_keys(dyn_sec, DYNAMICS_KEYS[kind], "dynamics")

    if kind == "delta":
        kinematics, dynamics, tmin, tmax = _delta(doc, kin_sec, dyn_sec, dt_s)
    else:
        if "travel" not in doc:
            raise fail("travel", None, "is missing: a cartesian or hframe profile needs [travel] x_mm, y_mm, z_mm")
        tmin, tmax = _travel(get_table(doc, "travel", ""))
        kinematics = _kinematics(kind, kin_sec, tmin, tmax)
        dynamics = _cartesian_dynamics(dyn_sec, dt_s) if kind == "cartesian" else _hframe_dynamics(dyn_sec, dt_s)

    if not all(lo - 1e-9 <= h <= hi + 1e-9 for h, lo, hi in zip(home_mm, tmin, tmax)):
        raise fail("machine", "home_mm", f"= {list(home_mm)!r} is outside the travel {list(tmin)}..{list(tmax)} (mm)")
    if not bool(kinematics.reachable(home_mm)):
        raise fail("machine", "home_mm", f"= {list(home_mm)!r} is not reachable by the kinematics")

    return Profile(
        name=name, path=path, kind=kind, description=description, assumptions=assumptions,
        sample_period_s=dt_s, limits=limits, junction=junction, home_mm=home_mm,
        travel_min_mm=tmin, travel_max_mm=tmax, kinematics=kinematics, dynamics=dynamics,
        fbs=_fbs(get_table(doc, "fbs", "", default={})),
        writer=_writer(get_table(doc, "writer", "", default={})),
        safety=_safety(get_table(doc, "safety", "", default={})),
        firmware=_firmware(get_table(doc, "firmware", "", default={}), limits),
        extruder=_extruder(get_table(doc, "extruder", "", default={})),
        uncertainty=_uncertainty(dyn_sec),
        payload=_payload(get_table(doc, "payload", "", default=None), kind, dyn_sec),
        actuators=parse_actuators(get_table(doc, "actuators", "", default={}), kind, limits),
    )


def _travel(sec: dict) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    check_keys(sec, ("x_mm", "y_mm", "z_mm"), "travel", required=("x_mm", "y_mm", "z_mm"))
    lims = [get_interval(sec, k, "travel", min=-1e4, max=1e4, unit="mm") for k in ("x_mm", "y_mm", "z_mm")]
    return tuple(iv[0] for iv in lims), tuple(iv[1] for iv in lims)  # type: ignore[return-value]


def _limits(sec: dict) -> tuple[MotionLimits, str]:
    names = [f.name for f in fields(MotionLimits)]
    check_keys(sec, names + ["junction"], "limits")
    junction = get_str(sec, "junction", "limits", choices=JUNCTIONS, default="deviation")
    values = {}
    for n in names:
        unit = n.rsplit("_", 1)[-1] if n.endswith(("_mm", "_mm_s", "_mm_s2", "_mm_s3")) else ""
        unit = {"mm": "mm", "s": "mm/s", "s2": "mm/s^2", "s3": "mm/s^3"}.get(unit, "")
        if n in sec:
            values[n] = get_float(sec, n, "limits", min=0.0, min_inclusive=False, allow_inf=True,
                                  unit=(unit + ", inf for unlimited") if unit else "inf for unlimited")
    return MotionLimits(**values).validate("limits"), junction


def _kinematics(kind: str, sec: dict, tmin: tuple, tmax: tuple) -> Any:
    w = "kinematics"
    steps = dict(min=0.0, min_inclusive=False, max=1e7)
    if kind == "cartesian":
        check_keys(sec, ("steps_per_mm_x", "steps_per_mm_y", "steps_per_mm_z", "steps_per_mm_e"), w)
        return CartesianKinematics(
            travel_min_mm=tmin, travel_max_mm=tmax,
            steps_per_unit=tuple(get_float(sec, f"steps_per_mm_{a}", w, unit="steps/mm", default=d, **steps)
                                 for a, d in (("x", 80.0), ("y", 80.0), ("z", 400.0))),
            steps_per_mm_e=get_float(sec, "steps_per_mm_e", w, unit="steps/mm", default=93.0, **steps),
        )
    check_keys(sec, ("pulley_radius_mm", "steps_per_rad", "steps_per_mm_z", "steps_per_mm_e"), w,
               required=("pulley_radius_mm",))
    return HFrameKinematics(
        pulley_radius_mm=get_float(sec, "pulley_radius_mm", w, min=0.0, min_inclusive=False, max=1000.0, unit="mm"),
        travel_min_mm=tmin, travel_max_mm=tmax,
        steps_per_rad=get_float(sec, "steps_per_rad", w, unit="steps/rad", default=500.0, **steps),
        steps_per_mm_z=get_float(sec, "steps_per_mm_z", w, unit="steps/mm", default=400.0, **steps),
        steps_per_mm_e=get_float(sec, "steps_per_mm_e", w, unit="steps/mm", default=93.0, **steps),
    )


def _lti(sec: dict, where: str, dt_s: float, *, gain_unit: str = "mm/mm") -> DiscreteLTI:
    """One LTI block: exactly one of ``modes``, ``continuous``, ``discrete``; optional ``delay_s``."""
    check_keys(sec, ("modes", "continuous", "discrete", "delay_s") + UNCERTAINTY_KEYS, where)
    forms = [k for k in ("modes", "continuous", "discrete") if k in sec]
    if len(forms) != 1:
        raise fail(where, None, f"give exactly one of modes, continuous, discrete (found: {', '.join(forms) or 'none'})")
    delay_s = get_float(sec, "delay_s", where, min=0.0, max=1.0, unit="s", default=0.0)
    try:
        if forms[0] == "modes":
            modes = []
            for m, mw in get_table_list(sec, "modes", where):
                check_keys(m, ("freq_hz", "damping", "gain") + UNCERTAINTY_KEYS, mw, required=("freq_hz", "damping"))
                modes.append((
                    get_float(m, "freq_hz", mw, min=0.0, min_inclusive=False, max=1e5, unit="Hz"),
                    get_float(m, "damping", mw, min=0.0, min_inclusive=False, max=10.0),
                    get_float(m, "gain", mw, default=1.0, unit=gain_unit),
                ))
            return DiscreteLTI.from_modes(modes, dt_s, delay_s=delay_s)
        if forms[0] == "continuous":
            cw = f"{where}.continuous"
            c = get_table(sec, "continuous", where)
            check_keys(c, ("num", "den"), cw, required=("num", "den"))
            return DiscreteLTI.from_continuous(get_float_list(c, "num", cw, min_length=1),
                                               get_float_list(c, "den", cw, min_length=1), dt_s, delay_s=delay_s)
        dw = f"{where}.discrete"
        d = get_table(sec, "discrete", where)
        check_keys(d, ("b", "a"), dw, required=("b", "a"))
        return DiscreteLTI.from_discrete(get_float_list(d, "b", dw, min_length=1),
                                         get_float_list(d, "a", dw, min_length=1), dt_s, delay_s=delay_s)
    except ProfileError as exc:
        if getattr(exc, "key_path", None):
            raise
        raise fail(f"{where}.{forms[0]}", None, exc.message) from None


def _cartesian_dynamics(sec: dict, dt_s: float) -> CartesianDynamics:
    axes = {}
    for axis in ("x", "y", "z"):
        if axis in sec:
            axes[axis] = _lti(get_table(sec, axis, "dynamics"), f"dynamics.{axis}", dt_s)
        elif axis != "z":
            raise fail("dynamics", axis, "is missing: a cartesian profile needs [dynamics.x] and [dynamics.y]")
    return CartesianDynamics(axes=axes)


def _hframe_dynamics(sec: dict, dt_s: float) -> HFrameDynamics:
    for k in ("x", "y", "racking"):
        if k not in sec:
            raise fail("dynamics", k, "is missing: an hframe profile needs [dynamics.x], [dynamics.y], [dynamics.racking]")
    gxx = _lti(get_table(sec, "x", "dynamics"), "dynamics.x", dt_s)
    gyy = _lti(get_table(sec, "y", "dynamics"), "dynamics.y", dt_s)
    gzz = _lti(get_table(sec, "z", "dynamics"), "dynamics.z", dt_s) if "z" in sec else None
    w = "dynamics.racking"
    r = get_table(sec, "racking", "dynamics")
    modal = ("freq_hz", "damping", "gain_rad_per_mm_s2")
    check_keys(r, modal + ("pivot_x_mm", "continuous", "discrete", "delay_s") + UNCERTAINTY_KEYS, w,
               required=("pivot_x_mm",))
    pivot = get_float(r, "pivot_x_mm", w, min=-1e4, max=1e4, unit="mm")
    if any(k in r for k in modal):
        if "continuous" in r or "discrete" in r:
            raise fail(w, None, "give either freq_hz/damping/gain_rad_per_mm_s2 or a continuous/discrete Gxθ, not both")
        if "delay_s" in r:
            raise fail(w, "delay_s", "is only allowed with a continuous/discrete Gxθ (the modal form takes Gxx's delay)")
        for k in modal:
            if k not in r:
                raise fail(w, k, "is missing (required with the modal racking form)")
        f_hz = get_float(r, "freq_hz", w, min=0.0, min_inclusive=False, max=1e5, unit="Hz")
        zeta = get_float(r, "damping", w, min=0.0, min_inclusive=False, max=10.0)
        c_th = get_float(r, "gain_rad_per_mm_s2", w, min=-1.0, max=1.0, unit="rad per mm/s^2")
        if gxx.continuous is None:
            raise fail(w, None, "the modal racking model needs [dynamics.x] as modes or continuous (it uses s^2 Gxx(s))")
        mode = (f_hz, zeta, c_th)
        try:
            gxtheta = racking_lti(f_hz, zeta, c_th, gxx)
        except ProfileError as exc:
            raise fail(w, None, exc.message) from None
    else:
        mode = None
        gxtheta = _lti({k: v for k, v in r.items() if k != "pivot_x_mm"}, w, dt_s, gain_unit="rad/mm")
    return HFrameDynamics(gxx=gxx, gyy=gyy, gxtheta=gxtheta, pivot_x_mm=pivot, gzz=gzz, racking_mode=mode)


def _delta(doc: dict, kin_sec: dict, dyn_sec: dict, dt_s: float) -> tuple[Any, Any, tuple, tuple]:
    """Delegate to the delta parsers (:mod:`.delta`); the travel box comes from the kinematics."""
    if "delta" not in dyn_sec:
        raise fail("dynamics", "delta", "is missing: a delta profile needs [dynamics.delta]")
    section = "kinematics"
    try:
        kinematics = parse_kinematics(kin_sec, "kinematics")
        section = "dynamics.delta"
        delta_sec = get_table(dyn_sec, "delta", "dynamics")
        # the uncertainty keys are the loader's: name them (and typos of them) among the delta's own
        check_keys(delta_sec, tuple(DELTA_DYNAMICS_KEYS) + UNCERTAINTY_KEYS, "dynamics.delta")
        delta_sec = {k: v for k, v in delta_sec.items() if k not in UNCERTAINTY_KEYS}
        dynamics = parse_dynamics(delta_sec, "dynamics.delta", dt_s, kinematics=kinematics)
    except ProfileError:
        raise
    except (ArithmeticError, ValueError) as exc:  # numerical failure of a degenerate geometry (LinAlgError too)
        raise fail(section, None, f"the delta model cannot be built from these values ({type(exc).__name__}: {exc})") from exc
    if "travel" in doc:
        raise fail("travel", None, "is not used by a delta profile: give printable_radius_mm and z_mm in [kinematics]")
    tmin = tuple(float(v) for v in kinematics.travel_min_mm)
    tmax = tuple(float(v) for v in kinematics.travel_max_mm)
    return kinematics, dynamics, tmin, tmax


def _band(sec: dict, where: str, default: ModeUncertainty) -> ModeUncertainty:
    """``freq_tolerance`` and ``damping_scale`` of one mode (or table), ``default`` where absent."""
    tol = get_float(sec, "freq_tolerance", where, min=0.0, max=0.5, default=default.freq_tolerance)
    scale = get_float_list(sec, "damping_scale", where, length=2, min=0.0, min_inclusive=False, max=100.0,
                           default=default.damping_scale)
    if not scale[0] <= 1.0 <= scale[1]:
        raise fail(where, "damping_scale", f"= {list(scale)!r} must be [low, high] with low <= 1 <= high "
                                           f"(factors on the damping ratio)")
    return ModeUncertainty(tol, (float(scale[0]), float(scale[1])))


def _uncertainty(dyn_sec: dict) -> dict[str, tuple[ModeUncertainty, ...]]:
    """The model uncertainty of every dynamics table (validated where the tables were built)."""
    out = {}
    for name, sec in dyn_sec.items():
        where = f"dynamics.{name}"
        table = _band(sec, where, ModeUncertainty())
        if isinstance(sec.get("modes"), list):
            out[name] = tuple(_band(m, f"{where}.modes[{i}]", table) for i, m in enumerate(sec["modes"]))
        else:
            out[name] = (table,)
    return out


def _payload(sec: dict | None, kind: str, dyn_sec: dict) -> PayloadSettings | None:
    """``[payload]``: axis, empty moving mass, law; the axis must be a ``modes`` table."""
    if sec is None:
        return None
    w = "payload"
    check_keys(sec, ("axis", "empty_mass_kg", "law"), w, required=("axis", "empty_mass_kg"))
    if kind == "delta":
        raise fail(w, None, "is not used by a delta profile (its masses are in [dynamics.delta])")
    axis = get_str(sec, "axis", w, choices=("x", "y", "z"))
    if not isinstance(dyn_sec.get(axis, {}).get("modes"), list):
        raise fail(w, "axis", f"= {axis!r} needs [dynamics.{axis}] as modes (the law scales each mode)")
    mass = get_float(sec, "empty_mass_kg", w, min=0.0, min_inclusive=False, max=1000.0,
                     unit="kg; a mass that is not positive makes the modes unstable")
    axis_sec = dyn_sec[axis]
    # the modes as [dynamics.<axis>] gave them (validated there): the law scales them per payload
    modes = tuple((float(m["freq_hz"]), float(m["damping"]), float(m.get("gain", 1.0))) for m in axis_sec["modes"])
    return PayloadSettings(axis, mass, get_str(sec, "law", w, choices=PAYLOAD_LAWS, default="fixed-k-c"),
                           modes=modes, delay_s=float(axis_sec.get("delay_s", 0.0)))


def _auto_int(sec: dict, key: str, where: str, *, min: int, max: int, default: Any) -> int | None:
    if sec.get(key) == "auto":
        return None
    return get_int(sec, key, where, min=min, max=max, default=default)


def _fbs(sec: dict) -> FbsSettings:
    w = "fbs"
    check_keys(sec, ("degree", "knot_spacing", "window_points", "coefficients", "update", "impulse_tolerance"), w)
    tol = None if sec.get("impulse_tolerance") == "auto" else get_float(
        sec, "impulse_tolerance", w, min=0.0, min_inclusive=False, max=1.0, max_inclusive=False, default=None)
    s = FbsSettings(
        degree=_auto_int(sec, "degree", w, min=1, max=9, default=5),
        knot_spacing=_auto_int(sec, "knot_spacing", w, min=1, max=10000, default=None),
        window_points=_auto_int(sec, "window_points", w, min=1, max=1_000_000, default=None),
        coefficients=_auto_int(sec, "coefficients", w, min=1, max=100_000, default=None),
        update=_auto_int(sec, "update", w, min=1, max=100_000, default=None),
        impulse_tolerance=tol,
    )
    if s.update is not None and s.coefficients is not None and s.update > s.coefficients:
        raise fail(w, "update", f"= {s.update} must not exceed coefficients = {s.coefficients}")
    return s


def _writer(sec: dict) -> WriterSettings:
    w = "writer"
    check_keys(sec, ("firmware", "tolerance_mm", "max_segments_per_s"), w)
    return WriterSettings(
        firmware=get_str(sec, "firmware", w, choices=FIRMWARES, default="marlin"),
        tolerance_mm=get_float(sec, "tolerance_mm", w, min=0.0, min_inclusive=False, max=1.0, unit="mm", default=0.005),
        max_segments_per_s=get_float(sec, "max_segments_per_s", w, min=0.0, min_inclusive=False, max=1e5,
                                     unit="segments/s", default=400.0),
    )


def _safety(sec: dict) -> SafetySettings:
    check_keys(sec, ("max_correction_mm",), "safety")
    return SafetySettings(max_correction_mm=get_float(sec, "max_correction_mm", "safety", min=0.0,
                                                      min_inclusive=False, max=50.0, unit="mm", default=0.3))


def _firmware(sec: dict, limits: MotionLimits) -> FirmwareSettings:
    """``[firmware]``: the normal limits (none may be below the planned ones) and the per-move rules."""
    w = "firmware"
    keys = ("accel_mm_s2", "travel_accel_mm_s2", "axis_accel_mm_s2", "axis_accel_z_mm_s2", "velocity_mm_s",
            "square_corner_velocity_mm_s",
            "minimum_cruise_ratio", "min_segment_time_us", "restore", "min_steps_per_segment",
            "max_extrude_cross_section_mm2")
    check_keys(sec, keys, w)
    vals: dict[str, Any] = {}
    for key, unit in (("accel_mm_s2", "mm/s^2"), ("travel_accel_mm_s2", "mm/s^2"), ("axis_accel_mm_s2", "mm/s^2"),
                      ("axis_accel_z_mm_s2", "mm/s^2"), ("velocity_mm_s", "mm/s")):
        if key in sec:
            vals[key] = get_float(sec, key, w, min=0.0, min_inclusive=False, max=1e7, unit=unit)
    vals["square_corner_velocity_mm_s"] = get_float(sec, "square_corner_velocity_mm_s", w, min=0.0, max=1e4,
                                                    unit="mm/s", default=5.0)
    vals["minimum_cruise_ratio"] = get_float(sec, "minimum_cruise_ratio", w, min=0.0, max=0.99, default=0.5)
    vals["min_segment_time_us"] = get_float(sec, "min_segment_time_us", w, min=0.0, max=1e6, unit="us",
                                            default=20000.0)
    vals["restore"] = get_str(sec, "restore", w, choices=RESTORES, default="values")
    vals["min_steps_per_segment"] = get_int(sec, "min_steps_per_segment", w, min=1, max=1000, default=6)
    if "max_extrude_cross_section_mm2" in sec:
        vals["max_extrude_cross_section_mm2"] = get_float(sec, "max_extrude_cross_section_mm2", w, min=0.0,
                                                          min_inclusive=False, max=1e4, unit="mm^2")
    return FirmwareSettings(**vals)


def _extruder(sec: dict) -> ExtruderSettings:
    w = "extruder"
    check_keys(sec, ("nozzle_diameter_mm", "filament_diameter_mm", "filament_density_g_cm3"), w)
    nozzle = get_float(sec, "nozzle_diameter_mm", w, min=0.05, max=5.0, unit="mm", default=0.4)
    filament = get_float(sec, "filament_diameter_mm", w, min=0.5, max=5.0, unit="mm", default=1.75)
    if filament < nozzle:
        raise fail(w, "filament_diameter_mm", f"= {filament:g} is below the nozzle diameter {nozzle:g} mm")
    density = get_float(sec, "filament_density_g_cm3", w, min=0.0, min_inclusive=False, max=25.0, unit="g/cm^3",
                        default=1.24)
    return ExtruderSettings(nozzle_diameter_mm=nozzle, filament_diameter_mm=filament, filament_density_g_cm3=density)
