"""Switching compensation (Sec. 4.2.3, Eq. 4.10-4.19) with a window boundary on a corner."""

from __future__ import annotations

import io

import numpy as np
import pytest

from gcode_fbs import compensation as comp_table
from gcode_fbs.dynamics.delta_simulate import simulate_delta
from gcode_fbs.errors import CompensationError
from gcode_fbs.gcode.reader import read_events
from gcode_fbs.metrics import contour_error_mm
from gcode_fbs.planning import plan_trajectory
from gcode_fbs.profiles import load_profile

PROFILE = load_profile("delta_mp_pro")
OPTS: dict = {}


def test_switch_coefficients_below_two_are_refused():
    # Eq. 4.17: the 6 boundary rows of C need at least 6 unknowns (3 carriages x 2 coefficients)
    with pytest.raises(CompensationError, match="switch_coefficients must be >= 2"):
        comp_table.build("lpv-switch", PROFILE, {**OPTS, "switch_coefficients": 1})
    comp_table.build("lpv-switch", PROFILE, {**OPTS, "switch_coefficients": 2})


def _corner_on_boundary(centre=(-80.0, 0.0), side_mm=40.0):
    """An L-shaped path with its 90 degree corner exactly on the first row of a window."""
    cx, cy = centre
    h = side_mm / 2
    verts = np.array([[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h]])
    text = ["G90", "M83", "G28", "G4 P0"] + [f"G1 X{x:.4f} Y{y:.4f} F9000" for x, y in verts[1:]]
    start = (verts[0, 0], verts[0, 1], 30.0, 0.0)
    traj = plan_trajectory(read_events(io.BytesIO(("\n".join(text) + "\n").encode()), home_mm=start[:3]),
                           PROFILE.limits, junction="square-corner", sample_period_s=PROFILE.sample_period_s,
                           pad_start_s=0.3, pad_end_s=0.3, initial_position_mm=start, keep_pieces=False)
    xyz = np.asarray(traj.xyz_mm, float)
    sp = np.linalg.norm(np.diff(xyz[:, :2], axis=0), axis=1)
    moving = np.flatnonzero(sp > 0)
    inner = moving[(moving > moving[0] + 50) & (moving < moving[-1] - 50)]
    corner = int(inner[np.argmin(sp[inner])])
    adv = PROFILE.fbs.update * PROFILE.fbs.knot_spacing
    shift = (1 - corner) % adv  # window J starts at sample J L + 1 and advances n_up L
    xyz = np.concatenate([np.repeat(xyz[:1], shift, axis=0), xyz])
    return xyz, np.column_stack([verts, np.full(3, 30.0)]), corner + shift


def test_switching_with_a_corner_on_a_window_boundary_is_applied_and_bounded():
    # The thesis (Sec. 4.3.1) finds (d) clearly better than (c) when a switch coincides with a
    # corner.  Not reproduced here (measured: benchmarks/bench_delta_table41.py, "window boundary on
    # a corner": switch/single 0.98 .. 1.02 on the squares, better in half the cases; this path
    # 1.002).  The boundary mismatch r of Eq. 4.10 is real at a corner (up to ~9 um; median over
    # all windows 0.03 um) and the correction removes it at the boundary, but model 2's error
    # against the frozen plant there is a modal ringing that lasts tens of rows, which a
    # position/velocity match (or one with acceleration and jerk added) does not follow; the
    # motion moves by at most ~0.5 um and the error not consistently down.  What must hold: the
    # correction is applied and does not amplify (2-4 switch coefficients do: see
    # gcode_fbs.fbs.delta.settings).
    xyz, verts, k0 = _corner_on_boundary()
    assert (k0 - 1) % (PROFILE.fbs.update * PROFILE.fbs.knot_spacing) == 0
    out = {}
    for mode in ("lpv-single", "lpv-switch"):
        comp = comp_table.build(mode, PROFILE, OPTS)
        cmd = np.concatenate([comp.push(xyz), comp.finish()])
        ce = contour_error_mm(simulate_delta(PROFILE.dynamics, PROFILE.kinematics, cmd).xyz_mm,
                              verts[:-1], verts[1:])
        out[mode] = (cmd, float(np.sqrt(np.mean(ce ** 2))))
    diff = np.abs(out["lpv-switch"][0] - out["lpv-single"][0]).max()
    assert diff > 1e-7  # the switching correction is applied
    ratio = out["lpv-switch"][1] / out["lpv-single"][1]
    assert 0.9 < ratio < 1.1, ratio
