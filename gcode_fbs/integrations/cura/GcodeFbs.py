"""Cura post-processing script: compensate the sliced G-code with gcode-fbs.

Install: copy this file into Cura's post-processing scripts folder
(``<Cura configuration folder>/scripts/``, opened by *Help > Show Configuration
Folder*), restart Cura, then *Extensions > Post Processing > Modify G-Code > Add a
script > gcode-fbs compensation*.  gcode-fbs itself must be installed in a Python
on the same computer (``pip install gcode-fbs``); the script runs its command
line, ``gcode-fbs process`` (the "gcode-fbs command" setting), so it does not need
Cura's own Python to have numpy or scipy.

The file is self-contained on purpose: Cura loads it on its own, outside the
``gcode_fbs`` package.  ``convert_layers`` is the whole behaviour; the ``Script``
subclass only reads its settings and calls it.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import tempfile

try:  # inside Cura: PostProcessingPlugin/scripts/GcodeFbs.py
    from ..Script import Script  # type: ignore[import-not-found]
except (ImportError, ValueError):  # outside Cura (tests, or imported from the gcode_fbs package)

    class Script:  # minimal stand-in with the two methods this script uses
        """Import-time stand-in for Cura's ``Script`` base class."""

        def __init__(self) -> None:
            self._values: dict = {}

        def getSettingValueByKey(self, key):  # noqa: N802 - Cura's API name
            return self._values.get(key)


COMPENSATIONS = {
    "auto": "Auto (best for the machine kind)",
    "none": "None (timed G-code only)",
    "fbs": "FBS",
    "fbs-racking": "FBS with racking (H-frame)",
    "fbs-racking-coupled": "FBS with coupled racking (H-frame)",
    "lpv": "LPV FBS (delta)",
    "fbs-baseline": "LTI FBS at the bed centre (delta)",
    "zv": "ZV input shaper",
    "mzv": "MZV input shaper",
    "zvd": "ZVD input shaper",
    "ei": "EI input shaper",
    "2hump_ei": "2-hump EI input shaper",
    "3hump_ei": "3-hump EI input shaper",
}

LAYER_MARK = ";LAYER:"
FAILED_MARK = ";gcode-fbs: FAILED, this G-code is NOT compensated: "


def setting_data() -> dict:
    """The settings Cura shows for this script."""
    return {
        "name": "gcode-fbs compensation",
        "key": "GcodeFbs",
        "metadata": {},
        "version": 2,
        "settings": {
            "profile": {
                "label": "Machine profile",
                "description": "gcode-fbs machine profile: a shipped name (e.g. hframe_ender5) or a path to a .toml file.",
                "type": "str",
                "default_value": "cartesian_generic",
            },
            "compensation": {
                "label": "Compensation",
                "description": "What gcode-fbs compensates (as 'gcode-fbs process --compensation').",
                "type": "enum",
                "options": dict(COMPENSATIONS),
                "default_value": "auto",
            },
            "command": {
                "label": "gcode-fbs command",
                "description": "How to run gcode-fbs (a full path if it is not on PATH).",
                "type": "str",
                "default_value": "gcode-fbs",
            },
            "on_failure": {
                "label": "On failure",
                "description": "Keep the uncompensated G-code (with a comment saying so) or stop the export.",
                "type": "enum",
                "options": {"keep": "Keep the original G-code", "abort": "Stop the export"},
                "default_value": "keep",
            },
        },
    }


def split_layers(text: str) -> list[str]:
    """Split G-code text before every ``;LAYER:`` line (the shape of Cura's ``data`` list)."""
    parts: list[str] = []
    current: list[str] = []
    for line in text.splitlines(keepends=True):
        if line.startswith(LAYER_MARK) and current:
            parts.append("".join(current))
            current = []
        current.append(line)
    if current:
        parts.append("".join(current))
    return parts


def convert_layers(
    layers: list[str],
    *,
    profile: str,
    compensation: str = "auto",
    command: str | list[str] = "gcode-fbs",
    timeout_s: float | None = None,
) -> list[str]:
    """Run ``gcode-fbs process`` on Cura's layer list and return the processed layers.

    Parameters
    ----------
    layers : list of str
        Cura's ``data``: G-code text, one element per layer (plus start/end blocks).
    profile, compensation : str
        Passed to ``--profile`` / ``--compensation``.
    command : str or list of str
        The gcode-fbs executable (a string is split like a shell command line).
    timeout_s : float, optional

    Returns
    -------
    list of str
        The compensated G-code split again before each ``;LAYER:`` line.

    Raises
    ------
    RuntimeError
        With gcode-fbs's one-line error message when it fails.
    """
    argv0 = shlex.split(command) if isinstance(command, str) else list(command)
    if compensation not in COMPENSATIONS:
        raise RuntimeError(f"unknown compensation {compensation!r}")
    with tempfile.TemporaryDirectory(prefix="gcode-fbs-cura-") as tmp:
        src = os.path.join(tmp, "cura.gcode")
        dst = os.path.join(tmp, "cura_fbs.gcode")
        with open(src, "w", encoding="utf-8", newline="") as fh:
            fh.write("".join(layers))
        argv = [*argv0, "process", src, "-o", dst, "--profile", profile, "--compensation", compensation, "--quiet"]
        try:
            proc = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s)
        except FileNotFoundError:
            raise RuntimeError(f"gcode-fbs not found: {argv0[0]!r} (install it, or set the command)") from None
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"gcode-fbs took longer than {timeout_s} s") from None
        if proc.returncode != 0 or not os.path.isfile(dst):
            lines = [ln for ln in (proc.stderr or "").splitlines() if ln.strip()]
            reason = lines[-1] if lines else f"exit code {proc.returncode}"
            raise RuntimeError(reason.replace(src, "<sliced G-code>"))
        with open(dst, encoding="utf-8", newline="") as fh:
            return split_layers(fh.read())


class GcodeFbs(Script):
    """Cura ``Script``: compensate the whole print with gcode-fbs."""

    def getSettingDataString(self) -> str:  # noqa: N802 - Cura's API name
        return json.dumps(setting_data())

    def execute(self, data: list[str]) -> list[str]:
        profile = self.getSettingValueByKey("profile") or "cartesian_generic"
        compensation = self.getSettingValueByKey("compensation") or "auto"
        command = self.getSettingValueByKey("command") or "gcode-fbs"
        on_failure = self.getSettingValueByKey("on_failure") or "keep"
        try:
            return convert_layers(list(data), profile=profile, compensation=compensation, command=command)
        except RuntimeError as exc:
            if on_failure == "abort":
                raise
            try:  # tell Cura's log when running inside Cura
                from UM.Logger import Logger  # type: ignore[import-not-found]

                Logger.log("e", "gcode-fbs failed: %s", exc)
            except ImportError:
                pass
            out = list(data)
            if out:
                out[0] = f"{FAILED_MARK}{exc}\n" + out[0]
            return out
