"""Test helpers: a compensator run in pushes, the max contour error of its command through the plant, and a
profile with its uncertainty bands at zero width."""

from __future__ import annotations

import numpy as np

from gcode_fbs import compensation
from gcode_fbs.dynamics.simulate import simulate_plant
from gcode_fbs.metrics import contour_error_mm


def run(profile, mode, planned, options=None, chunk=2500):
    """The command of ``mode`` on ``planned`` (samples x axes), pushed ``chunk`` rows at a time."""
    comp = compensation.build(mode, profile, dict(options or {}))
    parts = [comp.push(planned[i:i + chunk]) for i in range(0, planned.shape[0], chunk)]
    parts.append(comp.finish())
    return np.concatenate(parts)


def max_contour_um(profile, cmd, traj, verts):
    """Max contour error (µm) of ``cmd`` through the profile's plant against the path ``verts``, from the
    first sample where ``traj`` moves."""
    out = simulate_plant(profile, cmd)
    moving = np.flatnonzero(np.any(np.diff(traj, axis=0) != 0, axis=1))
    e = contour_error_mm(out[moving[0]:, :2], verts[:-1, :2], verts[1:, :2])
    return 1e3 * float(e.max())


def zero_band_profile(profile):
    """``profile`` with every mode's frequency band and damping range of zero width (the robust solves'
    model set then the nominal model alone)."""
    from gcode_fbs.profiles.loader import parse_profile  # noqa: PLC0415

    out = []
    for line in profile.path.read_text().splitlines():
        if line.strip().startswith(("freq_tolerance", "damping_scale")):
            continue
        out.append(line)
        if line.startswith("[dynamics."):
            out += ["freq_tolerance = 0.0", "damping_scale = [1.0, 1.0]"]
    return parse_profile("\n".join(out) + "\n", profile.path)
