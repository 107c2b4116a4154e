"""The delta LPV window solve's blocked N_C (fbs.delta.lpv._factor) against the full matrix of fbs.delta.window."""

from __future__ import annotations

import numpy as np
import pytest

from gcode_fbs.fbs.builders import build_delta
from gcode_fbs.fbs.delta.window import current_matrix, past_matrix
from gcode_fbs.profiles import load_profile

PROFILE = load_profile("delta_mp_pro")
OPTS: dict = {}
XYZ = np.array([[0.0, 0.0, 30.0], [-80.0, 0.0, 30.0], [40.0, 69.0, 120.0], [90.0, -60.0, 5.0]])


def _reordered(st, F):
    """``N_C`` of :func:`current_matrix` (rows (o, rho), columns (i, c)) reordered to the stream's
    (rows (rho, o), columns (c, i))."""
    N = current_matrix(F, st.geom)
    LC, n = st.geom.window_points, st.geom.n_cur
    rows = (np.arange(3)[None, :] * LC + np.arange(LC)[:, None]).ravel()
    cols = (np.arange(3)[None, :] * n + np.arange(n)[:, None]).ravel()
    return N[rows][:, cols]


@pytest.mark.parametrize("mode", ["lpv", "lpv-switch"])
def test_blocked_normal_equations_equal_the_full_matrix(mode):
    st = build_delta(PROFILE, mode, OPTS).core
    models = st._window_models(XYZ)
    batch = st._prepare(models["F"])
    rng = np.random.default_rng(7)
    for w in range(XYZ.shape[0]):
        N = _reordered(st, models["F"][w])
        prep = st._factor(batch, w)
        q = rng.standard_normal(N.shape[0])
        ref = N.T @ q
        np.testing.assert_allclose(st._nt_apply(prep, q), ref, rtol=0, atol=1e-12 * np.abs(ref).max())
        s = prep["s"]
        np.testing.assert_allclose(s, 1.0 / np.linalg.norm(N, axis=0), rtol=1e-12)
        Ns = N * s
        G = Ns.T @ Ns
        if mode == "lpv":  # CholeskyQR: R^T R = S N^T N S (Eq. 4.25)
            R = prep["R"]
            assert np.allclose(R, np.triu(R))
            np.testing.assert_allclose(R.T @ R, G, rtol=0, atol=1e-12)
        else:  # pseudo-inverse (Eq. 4.22)
            np.testing.assert_allclose(prep["Ginv"] @ G, np.eye(G.shape[0]), rtol=0, atol=1e-6)
            p = s * (prep["Ginv"] @ (s * (N.T @ q)))
            ref_p = np.linalg.lstsq(N, q, rcond=None)[0]
            np.testing.assert_allclose(N @ p, N @ ref_p, rtol=0, atol=1e-9 * np.abs(q).max())


def test_switching_columns_equal_the_past_matrix():
    st = build_delta(PROFILE, "lpv", OPTS).core
    models = st._window_models(XYZ)
    batch = st._prepare(models["F"])
    nsw = st.geom.switch_coefficients
    LC = st.geom.window_points
    for w in range(XYZ.shape[0]):
        A = past_matrix(models["F"][w], st.geom, nsw)  # N_2,PC (Eq. 4.14), rows (o, rho)
        rows0 = np.arange(3) * LC
        C = np.concatenate([A[rows0], A[rows0 + 1] - A[rows0]])
        M = batch["M"][w]
        # M r is A dp for the dp of the KKT system (Eq. 4.19) with C dp = r, minimal ||A dp||
        r = np.random.default_rng(w).standard_normal(C.shape[0])
        K = np.block([[A.T @ A, C.T], [C, np.zeros((C.shape[0], C.shape[0]))]])
        sol = np.linalg.solve(K, np.concatenate([np.zeros(A.shape[1]), r]))
        ref = A @ sol[:A.shape[1]]
        np.testing.assert_allclose(M @ r, ref, rtol=0, atol=1e-9 * np.abs(ref).max())
