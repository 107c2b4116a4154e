"""The delta's window solves on the model grid (fbs/delta/grid.py) against the per-window solve.

The grid path folds every model's past prediction into one operator per grid point; the
per-window path (``DeltaLpvStream._solve_window`` on the same cached factorisations) predicts
the past through each model's modal form and forms the right-hand side window by window.  The
two are the same algebra in another order, so the commands agree to rounding.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_delta_effort_robust import _plan, _random_delta_gcode

from gcode_fbs import compensation
from gcode_fbs.profiles import load_profile

PROFILE = load_profile("delta_mp_pro")


def _run(mode, planned, options, fast, chunk=3000):
    comp = compensation.build(mode, PROFILE, dict(options))
    st = comp.core
    assert st._fast_grid
    st._fast_grid = fast  # False: the per-window solve on the cached factorisations
    parts = [comp.push(planned[i:i + chunk]) for i in range(0, planned.shape[0], chunk)] + [comp.finish()]
    return np.concatenate(parts), st


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    f = tmp_path_factory.mktemp("grid") / "r.gcode"
    f.write_text(_random_delta_gcode(np.random.default_rng(21), 7, 110.0))
    return _plan(PROFILE, f)


@pytest.mark.parametrize("mode, options", [
    ("lpv-robust", {}),  # the effort ladder on
    ("lpv-robust", {"effort": "off"}),
    ("lpv-robust", {"effort": "off", "robust_corners": "band"}),  # corners predicted one by one
    ("lpv", {"model_grid_mm": 2.0}),
    ("lpv-switch", {"model_grid_mm": 2.0}),
    ("lpv-single", {"model_grid_mm": 3.0}),
])
def test_grid_operators_equal_the_per_window_solve(planned, mode, options):
    fast, st_f = _run(mode, planned, options, True)
    slow, st_s = _run(mode, planned, options, False)
    assert fast.shape == slow.shape == planned.shape
    assert np.abs(fast - planned).max() > 1e-3  # the compensation acts
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-9)
    assert st_f.windows == st_s.windows
    np.testing.assert_allclose(np.frombuffer(st_f.switch_mismatch_mm), np.frombuffer(st_s.switch_mismatch_mm),
                               rtol=0, atol=1e-10)
    if mode == "lpv-robust" and not options:
        assert st_f.limiters()["a"].rungs == st_s.limiters()["a"].rungs


def test_tail_response_is_the_modal_past_of_the_tail():
    """Psi p_tail (GridWindows._tail_responses) against DeltaLpvStream._modal_past with a zero modal state."""
    comp = compensation.build("lpv", PROFILE, {})
    st = comp.core
    models = st._window_models(np.array([[-70.0, 20.0, 30.0], [35.0, 60.0, 30.0]]))
    psi = st._tail_responses(models)
    rng = np.random.default_rng(4)
    st._zeta = np.zeros(3, dtype=complex)
    for w in range(2):
        mdl = st._take(models, w)
        cp = rng.normal(size=(st._m, 3))
        tail = st._tail_mat @ cp
        y = st._modal_past(mdl, tail, st._LC, np.zeros(mdl["lam"].shape[0] - st._nf, dtype=complex))  # (3, L_C)
        np.testing.assert_allclose(psi[w] @ cp.ravel(), y.T.ravel(), rtol=0, atol=1e-12 * np.abs(y).max())


def test_grid_cache_eviction_keeps_the_batchs_points(planned):
    """A cache smaller than the grid points a run visits: the points of the batch being solved are never
    evicted (the oldest others are), and a rebuilt point gives the same operators: the same command."""
    full, st = _run("lpv-robust", planned, {"effort": "off"}, True)
    comp = compensation.build("lpv-robust", PROFILE, {"effort": "off"})
    comp.core._cache_size = 2
    small = np.concatenate([comp.push(planned[i:i + 3000]) for i in range(0, planned.shape[0], 3000)] + [comp.finish()])
    assert len(comp.core._cache) < len(st._cache)  # points were evicted and rebuilt
    np.testing.assert_array_equal(small, full)
