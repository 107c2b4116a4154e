"""The Cura post-processing script: settings, layer splitting, a real gcode-fbs run."""

from __future__ import annotations

import importlib.util
import json
import pathlib
import shlex
import sys

import pytest

from gcode_fbs.output.firmware_lines import is_inserted

from conftest import SLICER_GCODE

SCRIPT = pathlib.Path(__file__).resolve().parents[2] / "gcode_fbs" / "integrations" / "cura" / "GcodeFbs.py"
CLI = f"{shlex.quote(sys.executable)} -c 'from gcode_fbs.cli import main; main()'"


def _load_standalone():
    """Load the file on its own, as Cura does (outside the gcode_fbs package)."""
    spec = importlib.util.spec_from_file_location("GcodeFbs", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def cura():
    return _load_standalone()


def _cura_layers(n_layers=4):
    text = (SLICER_GCODE / "cura_prism120x20_ender5_m82.gcode").read_text()
    lines = text.splitlines(keepends=True)
    marks = [i for i, ln in enumerate(lines) if ln.startswith(";LAYER:")]
    end = marks[n_layers]
    short = "".join(lines[:end]) + "M84\n;End of Gcode\n"
    # Cura's data: the header block, the start G-code, then one element per layer
    head_end = text.index(";Generated with Cura")
    return [short[:head_end], *_split(short[head_end:])]


def _split(text):
    parts, cur = [], []
    for ln in text.splitlines(keepends=True):
        if ln.startswith(";LAYER:") and cur:
            parts.append("".join(cur))
            cur = []
        cur.append(ln)
    return parts + (["".join(cur)] if cur else [])


def test_script_is_self_contained_and_declares_settings(cura):
    assert "gcode_fbs" not in "".join(
        ln for ln in SCRIPT.read_text().splitlines() if ln.startswith(("import", "from"))
    )
    s = cura.GcodeFbs()
    data = json.loads(s.getSettingDataString())
    assert data["key"] == "GcodeFbs" and data["version"] == 2
    assert set(data["settings"]) == {"profile", "compensation", "command", "on_failure"}
    comp = data["settings"]["compensation"]
    assert comp["type"] == "enum" and comp["default_value"] in comp["options"]
    assert {"auto", "none", "fbs"} <= set(comp["options"])


def test_split_layers_round_trip(cura):
    text = "; head\nG28\n;LAYER:0\nG1 X1\n;LAYER:1\nG1 X2\n;LAYER:10\nG1 X3\nM84\n"
    parts = cura.split_layers(text)
    assert "".join(parts) == text
    assert [p.splitlines()[0] for p in parts] == ["; head", ";LAYER:0", ";LAYER:1", ";LAYER:10"]
    assert cura.split_layers(";LAYER:0\nG1\n") == [";LAYER:0\nG1\n"]


def test_cli_options_match_the_package(cura):
    from gcode_fbs import compensation

    names = set(compensation.names()) | {"auto"}
    assert set(cura.COMPENSATIONS) <= names


def test_real_conversion_of_cura_layers(cura):
    layers = _cura_layers()
    out = cura.convert_layers(layers, profile="hframe_ender5", compensation="none", command=CLI, timeout_s=120)
    text = "".join(out)
    assert text.startswith("; gcode-fbs ") and "compensation: none" in text.split(";LAYER:")[0]
    marks_in = [ln for ln in "".join(layers).splitlines() if ln.startswith(";LAYER:")]
    marks_out = [ln for ln in text.splitlines() if ln.startswith(";LAYER:")]
    assert marks_out == marks_in == [";LAYER:0", ";LAYER:1", ";LAYER:2", ";LAYER:3"]
    assert len(out) == len(marks_in) + 1 and all(p.startswith(";LAYER:") for p in out[1:])
    # every non-motion line of Cura's survives, in order
    keep_in = [ln for ln in "".join(layers).splitlines() if ln.startswith(("M", ";TYPE", ";LAYER"))]
    # (the writer's own firmware lines, tagged INSERTED_TAG, come on top of Cura's)
    keep_out = [ln for ln in text.splitlines()
                if ln.startswith(("M", ";TYPE", ";LAYER")) and not is_inserted(ln)]
    assert keep_out == keep_in


def test_failure_keeps_or_aborts(cura):
    layers = ["G28\n", ";LAYER:0\nG1 X1 Y1 F3000\n"]
    with pytest.raises(RuntimeError, match="nonexistent_profile"):
        cura.convert_layers(layers, profile="nonexistent_profile", command=CLI, timeout_s=60)
    with pytest.raises(RuntimeError, match="not found"):
        cura.convert_layers(layers, profile="p", command="/no/such/gcode-fbs")
    s = cura.GcodeFbs()
    s._values = {"profile": "nonexistent_profile", "command": CLI}
    kept = s.execute(layers)
    assert kept[0].startswith(cura.FAILED_MARK) and kept[0].endswith("G28\n") and kept[1:] == layers[1:]
    s._values["on_failure"] = "abort"
    with pytest.raises(RuntimeError):
        s.execute(layers)
