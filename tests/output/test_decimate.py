"""output/decimate.py: the curvature bound's second difference, computed in cache-sized blocks."""

from __future__ import annotations

import numpy as np
import pytest

from gcode_fbs.output import decimate as D


def _whole(pos: np.ndarray) -> np.ndarray:
    """The second difference by whole-array passes (the operations of the blocked one, in the same order)."""
    out = np.zeros(pos.shape[0])
    if pos.shape[0] < 3:
        return out
    d2 = pos[2:] - 2.0 * pos[1:-1]
    d2 += pos[:-2]
    r = d2[:, 0] * d2[:, 0]
    for k in range(1, min(3, pos.shape[1])):
        r += d2[:, k] * d2[:, k]
    r = np.sqrt(r)
    for k in range(3, pos.shape[1]):
        r = np.maximum(r, np.abs(d2[:, k]))
    out[1:-1] = r
    return out


@pytest.mark.parametrize("cols", [3, 4])
def test_second_difference_blocks_equal_whole_array_passes(cols):
    rng = np.random.default_rng(19)
    B = D._BLOCK
    for n in (0, 1, 2, 3, 4, 17, B - 1, B, B + 1, B + 2, B + 3, 2 * B + 5):
        pos = np.cumsum(rng.normal(size=(n, cols)), axis=0) * 10 ** rng.uniform(-3, 2)
        got = D.second_difference(pos)
        assert got.tobytes() == _whole(pos).tobytes(), n
        if n >= 3:  # and the definition, to rounding: |p[k+1] - 2 p[k] + p[k-1]| (xyz), max with |e|'s
            d2 = pos[2:] - 2 * pos[1:-1] + pos[:-2]
            ref = np.sqrt((d2[:, :3] ** 2).sum(axis=1))
            if cols > 3:
                ref = np.maximum(ref, np.abs(d2[:, 3]))
            assert got[0] == got[-1] == 0.0
            np.testing.assert_allclose(got[1:-1], ref, rtol=1e-12, atol=1e-12 * np.abs(pos).max())
