"""Typed getters for profile sections: range checks, unknown keys rejected.

Every parser of a profile section (this package's loader, and the kind-specific
parsers such as ``gcode_fbs.profiles.delta.parse_kinematics``) reads its values
through these helpers, so every message has the same shape::

    FILE: dynamics.x.modes[0].freq_hz = -3.0 is out of range; allowed: > 0 (Hz)

Conventions
-----------
``section``
    The ``dict`` that :mod:`tomllib` produced for one TOML table.
``where``
    The dotted name of that table inside the file, e.g. ``"dynamics.delta"``
    (``"dynamics.x.modes[0]"`` for an element of an array of tables).  The
    helpers name a value as ``f"{where}.{key}"``.  They do **not** know the file:
    the loader catches :class:`~gcode_fbs.errors.ProfileError` and fills in the
    path (``err.located(path=...)``), so a parser only passes ``where`` along.
``default``
    :data:`REQUIRED` (the default) makes a missing key an error; any other value,
    including ``None``, is returned as is when the key is absent.

Each error raised here carries the attribute ``key_path`` (``"where.key"``) so
the loader can point at the line of the file that holds the key.

Examples
--------
>>> sec = {"mass_kg": 0.2}
>>> check_keys(sec, {"mass_kg", "stiffness_n_m"}, "dynamics.delta")
>>> get_float(sec, "mass_kg", "dynamics.delta", min=0.0, min_inclusive=False, unit="kg")
0.2
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

from ..errors import ProfileError

__all__ = [
    "REQUIRED",
    "fail",
    "join",
    "check_keys",
    "get_float",
    "get_int",
    "get_str",
    "get_bool",
    "get_float_list",
    "get_vector3",
    "get_interval",
    "get_table",
    "get_table_list",
    "describe_range",
]


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: Sentinel default: the key must be present.
REQUIRED: Any = _Required()


def join(where: str, key: str) -> str:
    """The dotted name of ``key`` inside table ``where`` (``where`` may be empty)."""
    return f"{where}.{key}" if where else key


def fail(where: str, key: str | None, message: str) -> ProfileError:
    """A :class:`ProfileError` about ``where.key`` (returned, for ``raise fail(...)``).

    Parameters
    ----------
    where : str
        Dotted table name, e.g. ``"dynamics.delta"``.
    key : str or None
        The key inside the table, or None when the message is about the table.
    message : str
        The text after the name, e.g. ``"= -1 is out of range; allowed: > 0"``.
    """
    name = join(where, key) if key is not None else (where or "profile")
    sep = " " if message.startswith(("=", "is ", "must ")) else ": "
    err = ProfileError(f"{name}{sep}{message}")
    err.key_path = name  # type: ignore[attr-defined]
    return err


def describe_range(
    min: float | None = None,
    max: float | None = None,
    *,
    min_inclusive: bool = True,
    max_inclusive: bool = True,
    unit: str = "",
) -> str:
    """Words for an allowed range, e.g. ``"> 0 and <= 1 (s)"``."""
    parts = []
    if min is not None:
        parts.append(f"{'>=' if min_inclusive else '>'} {min:g}")
    if max is not None:
        parts.append(f"{'<=' if max_inclusive else '<'} {max:g}")
    text = " and ".join(parts) if parts else "any finite number"
    return f"{text} ({unit})" if unit else text


def check_keys(section: Any, allowed: Iterable[str], where: str, *, required: Iterable[str] = ()) -> None:
    """Reject keys not in ``allowed`` and report missing ``required`` keys.

    An unknown key's message suggests the closest allowed key (typos).

    Raises
    ------
    ProfileError
        Naming ``where.key`` and listing the allowed keys.
    """
    if not isinstance(section, dict):
        raise fail(where, None, f"must be a table, got {_type_name(section)} {section!r}")
    allowed = sorted(set(allowed))
    for key in section:
        if key not in allowed:
            hint = _closest(key, allowed)
            hint_text = f" (did you mean {hint!r}?)" if hint else ""
            raise fail(
                where, key, f"unknown key{hint_text}; allowed in [{where}]: {', '.join(allowed) or '(none)'}"
            )
    for key in required:
        if key not in section:
            raise fail(where, key, "is missing (required)")


def _type_name(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a table"}.get(type(value), type(value).__name__)


def _closest(key: str, allowed: Sequence[str]) -> str | None:
    import difflib

    match = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
    return match[0] if match else None


def _lookup(section: dict, key: str, where: str, default: Any) -> tuple[bool, Any]:
    if key in section:
        return True, section[key]
    if default is REQUIRED:
        raise fail(where, key, "is missing (required)")
    return False, default


def _check_number(
    value: Any,
    name_where: str,
    key: str,
    *,
    min: float | None,
    max: float | None,
    min_inclusive: bool,
    max_inclusive: bool,
    allow_inf: bool,
    unit: str,
) -> float:
    allowed = describe_range(min, max, min_inclusive=min_inclusive, max_inclusive=max_inclusive, unit=unit)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise fail(name_where, key, f"= {value!r} must be a number ({allowed}), got {_type_name(value)}")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise fail(name_where, key, f"= {value!r} must be finite; allowed: {allowed}")
    bad = (
        (min is not None and (v < min or (v == min and not min_inclusive)))
        or (max is not None and (v > max or (v == max and not max_inclusive)))
    )
    if bad:
        raise fail(name_where, key, f"= {value!r} is out of range; allowed: {allowed}")
    return v


def get_float(
    section: dict,
    key: str,
    where: str,
    *,
    min: float | None = None,
    max: float | None = None,
    min_inclusive: bool = True,
    max_inclusive: bool = True,
    allow_inf: bool = False,
    unit: str = "",
    default: Any = REQUIRED,
) -> float:
    """A number (int or float, not bool) within ``[min, max]``.

    Parameters
    ----------
    section, key, where
        The table, the key in it, and the table's dotted name (see module doc).
    min, max : float or None
        Bounds (None: unbounded); ``min_inclusive``/``max_inclusive`` choose
        ``>=``/``>`` and ``<=``/``<``.
    allow_inf : bool
        Accept ``inf`` (TOML's ``inf``) e.g. for "unlimited".
    unit : str
        Shown in the message after the allowed range.
    default
        Returned when the key is absent; :data:`REQUIRED` makes it an error.

    Returns
    -------
    float
    """
    present, value = _lookup(section, key, where, default)
    if not present:
        return value
    return _check_number(value, where, key, min=min, max=max, min_inclusive=min_inclusive,
                         max_inclusive=max_inclusive, allow_inf=allow_inf, unit=unit)


def get_int(
    section: dict,
    key: str,
    where: str,
    *,
    min: int | None = None,
    max: int | None = None,
    unit: str = "",
    default: Any = REQUIRED,
) -> int:
    """An integer (not bool, not float) within ``[min, max]`` (inclusive)."""
    present, value = _lookup(section, key, where, default)
    if not present:
        return value
    allowed = describe_range(min, max, unit=unit)
    if isinstance(value, bool) or not isinstance(value, int):
        raise fail(where, key, f"= {value!r} must be an integer ({allowed}), got {_type_name(value)}")
    if (min is not None and value < min) or (max is not None and value > max):
        raise fail(where, key, f"= {value!r} is out of range; allowed: integer {allowed}")
    return value


def get_str(
    section: dict,
    key: str,
    where: str,
    *,
    choices: Iterable[str] | None = None,
    default: Any = REQUIRED,
) -> str:
    """A string, one of ``choices`` if given."""
    present, value = _lookup(section, key, where, default)
    if not present:
        return value
    if not isinstance(value, str):
        raise fail(where, key, f"= {value!r} must be a string, got {_type_name(value)}")
    if choices is not None:
        choices = list(choices)
        if value not in choices:
            raise fail(where, key, f"= {value!r} is not allowed; choose from: {', '.join(choices)}")
    return value


def get_bool(section: dict, key: str, where: str, *, default: Any = REQUIRED) -> bool:
    """A TOML boolean (``true``/``false``)."""
    present, value = _lookup(section, key, where, default)
    if not present:
        return value
    if not isinstance(value, bool):
        raise fail(where, key, f"= {value!r} must be true or false, got {_type_name(value)}")
    return value


def get_float_list(
    section: dict,
    key: str,
    where: str,
    *,
    length: int | None = None,
    min_length: int | None = None,
    min: float | None = None,
    max: float | None = None,
    min_inclusive: bool = True,
    max_inclusive: bool = True,
    unit: str = "",
    default: Any = REQUIRED,
) -> tuple[float, ...]:
    """A list of numbers, each within the bounds; exact ``length`` or at least ``min_length``.

    Element ``i`` is named ``where.key[i]`` in messages.
    """
    present, value = _lookup(section, key, where, default)
    if not present:
        return value
    if not isinstance(value, list):
        raise fail(where, key, f"= {value!r} must be a list of numbers, got {_type_name(value)}")
    if length is not None and len(value) != length:
        raise fail(where, key, f"= {value!r} must have exactly {length} numbers, got {len(value)}")
    if min_length is not None and len(value) < min_length:
        raise fail(where, key, f"= {value!r} must have at least {min_length} number(s), got {len(value)}")
    return tuple(
        _check_number(v, where, f"{key}[{i}]", min=min, max=max, min_inclusive=min_inclusive,
                      max_inclusive=max_inclusive, allow_inf=False, unit=unit)
        for i, v in enumerate(value)
    )


def get_vector3(section: dict, key: str, where: str, *, unit: str = "", default: Any = REQUIRED,
                min: float | None = None, max: float | None = None) -> tuple[float, float, float]:
    """Three finite numbers, e.g. a position ``[x, y, z]``."""
    return get_float_list(section, key, where, length=3, unit=unit, default=default, min=min, max=max)


def get_interval(
    section: dict,
    key: str,
    where: str,
    *,
    min: float | None = None,
    max: float | None = None,
    unit: str = "",
    default: Any = REQUIRED,
) -> tuple[float, float]:
    """Two numbers ``[lo, hi]`` with ``lo < hi``, both within the bounds."""
    present, _ = _lookup(section, key, where, default)
    if not present:
        return default
    lo, hi = get_float_list(section, key, where, length=2, min=min, max=max, unit=unit)
    if not lo < hi:
        raise fail(where, key, f"= {section[key]!r} must be [low, high] with low < high ({unit or 'any unit'})")
    return lo, hi


def get_table(section: dict, key: str, where: str, *, default: Any = REQUIRED) -> dict:
    """A sub-table (TOML ``[where.key]`` or an inline table ``key = {...}``)."""
    present, value = _lookup(section, key, where, default)
    if not present:
        return value
    if not isinstance(value, dict):
        raise fail(where, key, f"= {value!r} must be a table, got {_type_name(value)}")
    return value


def get_table_list(section: dict, key: str, where: str, *, min_length: int = 1,
                   default: Any = REQUIRED) -> list[tuple[dict, str]]:
    """A list of tables (``key = [{...}, {...}]`` or ``[[where.key]]``).

    Returns
    -------
    list of (dict, str)
        Each table with its own ``where`` name, ``"where.key[i]"``, to pass on.
    """
    present, value = _lookup(section, key, where, default)
    if not present:
        return value
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise fail(where, key, f"= {value!r} must be a list of tables like [{{ name = value }}, ...]")
    if len(value) < min_length:
        raise fail(where, key, f"must hold at least {min_length} table(s), got {len(value)}")
    return [(v, f"{join(where, key)}[{i}]") for i, v in enumerate(value)]
