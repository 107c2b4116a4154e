"""Any edit of a profile either loads or gives a ProfileError, never another exception."""

from __future__ import annotations

import copy
import math
import pathlib
import tomllib

import numpy as np
import pytest

from gcode_fbs.errors import ProfileError
from gcode_fbs.profiles import list_profiles, profile_dir
from gcode_fbs.profiles.loader import _build

N_EDITS = 40  # per profile; raise for a longer sweep

VALUES = [0, -1, 1, 0.5, -0.5, 1e9, -1e9, math.inf, -math.inf, math.nan, True, "", "auto", "x", [], [1.0],
          [1.0, 2.0], [2.0, 1.0], [1.0, 2.0, 3.0], [[1.0]], {}, {"a": 1}, [{"freq_hz": 1.0}], 1e-300]


def test_degenerate_delta_geometry_is_a_profile_error():
    if "delta_mp_pro" not in list_profiles():
        pytest.skip("no delta profile shipped yet")
    doc = tomllib.loads((profile_dir() / "delta_mp_pro.toml").read_text())
    doc["kinematics"]["radius_mm"] = 1e-300  # found by the sweep below: a singular Jacobian
    with pytest.raises(ProfileError, match=r"^kinematics|^dynamics\.delta"):
        _build(doc, pathlib.Path("delta_mp_pro.toml"))


def _leaves(doc, prefix=()):
    """Paths to every value (descending into tables and lists of tables)."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield prefix + (k,)
            yield from _leaves(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            if isinstance(v, dict):
                yield from _leaves(v, prefix + (i,))


def _set(doc, path, value):
    node = doc
    for k in path[:-1]:
        node = node[k]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value


_DELETE = object()


@pytest.mark.parametrize("name", list_profiles())
def test_random_edits_give_profile_errors_only(name):
    doc = tomllib.loads((profile_dir() / f"{name}.toml").read_text())
    paths = list(_leaves(doc))
    rng = np.random.default_rng(sum(map(ord, name)))
    outcomes = {"loaded": 0, "rejected": 0}
    for _ in range(N_EDITS):
        edited = copy.deepcopy(doc)
        path = paths[rng.integers(len(paths))]
        choice = rng.integers(len(VALUES) + 2)
        if choice == len(VALUES):
            value = _DELETE
        elif choice == len(VALUES) + 1:
            path = path[:-1] + ("no_such_key",)
            value = 1.0
        else:
            value = copy.deepcopy(VALUES[choice])
        try:
            _set(edited, path, value)
        except (KeyError, IndexError, TypeError):
            continue
        try:
            _build(edited, pathlib.Path(f"{name}.toml"))
            outcomes["loaded"] += 1
        except ProfileError as exc:
            assert str(exc).strip(), path
            outcomes["rejected"] += 1
    assert outcomes["rejected"] > N_EDITS // 3  # most random edits are invalid, and say so
