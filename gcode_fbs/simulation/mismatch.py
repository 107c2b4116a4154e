"""``simulate --mismatch``: each mode's command, computed once on the nominal model, run on scaled plants.

The grid: every frequency scale times every damping scale, for all plant modes together
(``all``) and for each plant mode alone (:func:`gcode_fbs.dynamics.mismatch.plant_modes`:
an H-frame's x, y and racking, a Cartesian machine's axes, a delta's mechanical part).
The commands do not change with the plant, so each mode is compensated once and each
grid point costs one plant simulation per mode (the nominal point is simulated once and
shared by every group).  The error is the contour error over the printing samples when
the file prints, else over all samples (``measured``).

:func:`error_band` reads the sweep the way a shaper's sensitivity curve is read: the
range of frequency scales around 1 within which a mode's error stays under a limit.
"""

from __future__ import annotations

import numpy as np

from ..dynamics.mismatch import plant_modes
from ..errors import ProfileError
from ..metrics import summarize_um
from .run import EXTRUDE, contour_errors

__all__ = ["DEFAULT_DAMPING_SCALES", "DEFAULT_FREQ_SCALES", "error_band", "sweep"]

#: x0.80 .. x1.20 in steps of 0.05.
DEFAULT_FREQ_SCALES: tuple[float, ...] = tuple(round(0.8 + 0.05 * i, 2) for i in range(9))
DEFAULT_DAMPING_SCALES: tuple[float, ...] = (0.5, 1.0, 2.0)


def _measure(plant, commands: dict, kind: np.ndarray, segs: dict, printing: bool) -> dict:
    out = {}
    for mode, cmd in commands.items():
        nozzle, _ = plant.simulate(cmd)
        ce_all, ce_print, on_print = contour_errors(nozzle, kind, segs)
        e = summarize_um(ce_print, on_print) if printing else summarize_um(ce_all)
        out[mode] = {"rms_um": e.rms_um, "max_um": e.max_um}
    return out


def sweep(plant, commands: dict, kind: np.ndarray, segs: dict, *, freq_scales=DEFAULT_FREQ_SCALES,
          damping_scales=DEFAULT_DAMPING_SCALES, groups: list | None = None) -> dict:
    """Contour error of each command on ``plant`` scaled over the grid.

    Parameters
    ----------
    plant : Plant
        The nominal plant (:mod:`gcode_fbs.simulation.plant`).
    commands : dict
        Mode -> command (N, 3), computed on the nominal model.
    kind, segs
        The planned samples' move kinds and the file's path (:class:`~.run.SimulationRun`).
    groups : list of str, optional
        ``"all"`` and / or plant mode names (default: ``all`` and every plant mode; the one
        plant mode alone when there is only one).

    Returns
    -------
    dict
        ``{"measured": "printing"|"all", "freq_scales", "damping_scales", "groups",
        "rows": [{"group", "freq_scale", "damping_scale", "modes": {mode: {"rms_um", "max_um"}}}]}``.
    """
    names = plant_modes(plant.profile.dynamics)
    if groups is None:  # one plant mode (the delta's): "all" would repeat it
        groups = names if len(names) == 1 else ["all"] + names
    groups = list(groups)
    for g in groups:
        if g != "all" and g not in names:
            raise ProfileError(f"unknown plant mode {g!r}; {plant.profile.name} has: all, {', '.join(names)}")
    printing = bool(segs["printing"].any() and np.any(np.asarray(kind) == EXTRUDE))
    nominal = None
    rows = []
    for g in groups:
        for sd in damping_scales:
            for sf in freq_scales:
                if sf == 1.0 and sd == 1.0:
                    if nominal is None:
                        nominal = _measure(plant, commands, kind, segs, printing)
                    res = nominal
                else:
                    res = _measure(plant.scaled(sf, sd, None if g == "all" else g), commands, kind, segs, printing)
                rows.append({"group": g, "freq_scale": float(sf), "damping_scale": float(sd), "modes": res})
    return {"measured": "printing" if printing else "all", "freq_scales": [float(f) for f in freq_scales],
            "damping_scales": [float(d) for d in damping_scales], "groups": groups, "rows": rows}


def error_band(freq_scales, errors_um, limit_um: float) -> tuple[float, float] | None:
    """The frequency-scale interval around 1 on which ``errors_um`` stays at or under ``limit_um``.

    The errors at the grid points are interpolated linearly between them; the band ends
    where the interpolated error crosses the limit (or at the grid's end).  None when the
    error at scale 1 (interpolated) is already over the limit.
    """
    f = np.asarray(freq_scales, float)
    e = np.asarray(errors_um, float)
    order = np.argsort(f)
    f, e = f[order], e[order]
    if not (f[0] <= 1.0 <= f[-1]) or np.interp(1.0, f, e) > limit_um:
        return None
    e1 = float(np.interp(1.0, f, e))

    def edge(side: np.ndarray) -> float:
        prev_f, prev_e = 1.0, e1
        for fi, ei in zip(f[side], e[side]):
            if ei > limit_um:  # the linear crossing between the previous point and this one
                return float(prev_f + (limit_um - prev_e) / (ei - prev_e) * (fi - prev_f))
            prev_f, prev_e = float(fi), float(ei)
        return prev_f

    up = np.flatnonzero(f > 1.0)
    down = np.flatnonzero(f < 1.0)[::-1]
    return edge(down), edge(up)
