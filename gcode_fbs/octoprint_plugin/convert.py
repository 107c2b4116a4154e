"""The plugin's side of a conversion: the choices it offers and the child process it runs.

Nothing here imports OctoPrint or numpy: profiles are listed by file name and read
with :func:`gcode_fbs.profiles.load_profile` only to validate a choice.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import threading
from collections.abc import Callable

from .. import compensation as comp_table
from ..errors import GcodeFbsError
from .jobs import Cancelled

#: The environment of a conversion process, over OctoPrint's own (the CLI's settings).
CHILD_ENV = {"OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "GCODE_FBS_OCTOPRINT_CHILD": "1"}
USER_PROFILE_SUFFIX = ".toml"


# ---------------------------------------------------------------------- choices


def profile_choices(user_dir: str | os.PathLike | None) -> list[dict]:
    """The profiles a user can choose: the shipped ones by name, then ``*.toml`` in ``user_dir``.

    Each entry is ``{"value", "label", "kind"}``; ``kind`` is None when the file does not
    load (its ``error`` says why), so the page can show it without offering it.
    """
    from ..profiles import list_profiles, load_profile  # noqa: PLC0415

    out = []
    for name in list_profiles():
        out.append(_choice(name, f"{name} (shipped)", lambda n=name: load_profile(n)))
    if user_dir is not None and pathlib.Path(user_dir).is_dir():
        for path in sorted(pathlib.Path(user_dir).glob("*" + USER_PROFILE_SUFFIX)):
            out.append(_choice(path.name, f"{path.stem} (yours: {path.name})", lambda p=path: load_profile(p)))
    return out


def _choice(value: str, label: str, load: Callable) -> dict:
    try:
        profile = load()
    except GcodeFbsError as exc:
        return {"value": value, "label": label, "kind": None, "error": str(exc)}
    return {"value": value, "label": label, "kind": profile.kind, "machine": profile.name,
            "auto": comp_table.resolve("auto", profile.kind, profile)}


def mode_choices(kind: str) -> list[dict]:
    """The compensation modes a machine kind supports (``auto`` first, naming what it picks)."""
    picks = comp_table.AUTO[kind]
    if kind in comp_table.AUTO_PAYLOAD:  # a bed-slinger profile ([payload]) schedules on the print's mass
        picks += f"; {comp_table.AUTO_PAYLOAD[kind]} on a profile with [payload]"
    modes = [{"value": "auto", "label": f"auto (best for a {kind} machine: {picks})"}]
    modes += [{"value": s.name, "label": f"{s.name}: {s.summary}"} for s in comp_table.TABLE if kind in s.kinds]
    return modes


def resolve_profile(value: str, user_dir: str | os.PathLike | None) -> str:
    """The argument for ``load_profile``: a shipped name, or the path of a user profile file."""
    if value.endswith(USER_PROFILE_SUFFIX) and user_dir is not None and "/" not in value and os.sep not in value:
        candidate = pathlib.Path(user_dir) / value
        if candidate.is_file():
            return str(candidate)
    return value


def validate(profile_value: str, mode: str, user_dir: str | os.PathLike | None) -> str | None:
    """None when the pair is usable, else the one-line reason it is not."""
    from ..profiles import load_profile  # noqa: PLC0415

    if not profile_value:
        return "no machine profile chosen"
    if "/" in profile_value or os.sep in profile_value:
        return f"profile {profile_value!r}: choose a shipped profile or a .toml file in the plugin's profiles folder"
    try:
        profile = load_profile(resolve_profile(profile_value, user_dir))
    except GcodeFbsError as exc:
        return str(exc)
    try:
        comp_table.resolve(mode, profile.kind)
    except GcodeFbsError as exc:
        return str(exc)
    return None


# ---------------------------------------------------------------------- the child process


def convert_in_child(
    src: str,
    dst: str,
    *,
    profile: str,
    compensation: str,
    progress: Callable[[int, int], None],
    stop: threading.Event | None = None,
    on_start: Callable[[subprocess.Popen], None] | None = None,
) -> dict:
    """Run :mod:`gcode_fbs.octoprint_plugin.child` on one file; returns the pipeline's summary.

    Raises :class:`gcode_fbs.errors.GcodeFbsError` with the child's one-line reason on a
    failed conversion, :class:`Cancelled` when ``stop`` was set (the child is ended).
    """
    job = json.dumps({"src": os.path.abspath(src), "dst": os.path.abspath(dst), "profile": profile, "compensation": compensation,
                      "parent_pid": os.getpid()})
    env = {**os.environ, **CHILD_ENV}
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcode_fbs.octoprint_plugin.child", job],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
    )
    if on_start is not None:
        on_start(proc)
    stderr_tail: list[bytes] = []
    drain = threading.Thread(target=lambda: stderr_tail.extend(proc.stderr.read().splitlines()[-5:]), daemon=True)
    drain.start()
    killer = None
    if stop is not None:
        def _kill_on_stop() -> None:
            while proc.poll() is None:
                if stop.wait(0.2):
                    proc.kill()
                    return

        killer = threading.Thread(target=_kill_on_stop, daemon=True)
        killer.start()
    final = None
    try:
        for raw in proc.stdout:
            try:
                msg = json.loads(raw)
            except ValueError:
                continue
            if msg.get("type") == "progress":
                progress(int(msg.get("done", 0)), int(msg.get("total", 0)))
            elif msg.get("type") in ("done", "failed"):
                final = msg
    finally:
        proc.stdout.close()
        rc = proc.wait()
        drain.join(5.0)
    if stop is not None and stop.is_set() and final is None:
        raise Cancelled("stopped")
    if final is None:
        tail = b" ".join(stderr_tail).decode("utf-8", "replace").strip()
        raise GcodeFbsError(f"the conversion process ended without a result (exit {rc}){': ' + tail if tail else ''}")
    if final["type"] == "failed":
        raise GcodeFbsError(final.get("message") or "failed")
    return dict(final.get("summary") or {})
