"""Uniform B-spline bases sampled at the trajectory's sample instants (Sec. 2.3, App. B).

Time is measured in samples (``t = k`` at sample ``k``), so a knot spacing of
``L`` samples is ``L * Ts`` seconds.  Two knot layouts are provided:

* the open-ended knot vector of App. B, Eq. (B.1): ``m + 1`` knots at 0 and then
  ``(j - m) L`` -- the first basis functions are clamped at ``t = 0`` so the
  spline may start at any value;
* the *uniform* layout used by the streaming compensators: every basis function
  is a shift of one cardinal B-spline, basis ``j`` living on ``(j L, (j + m + 1) L)``.
  A print starts at rest, so the coefficients of the basis functions before
  ``t = 0`` are fixed to the rest position; the command then starts exactly at
  rest with ``m - 1`` continuous derivatives (no jump at ``t = 0``), and every
  window of the limited-preview solve sees the same matrices (Eq. B.3 pre-inverted
  once).  Over ``t >= 0`` the uniform layout spans the same spline space as
  Eq. (B.1) restricted to splines that start at rest with zero derivatives.

The normalised, clamped-at-both-ends knot vector of Eq. (2.11) serves the
full-preview FBS of Eq. (2.16) with a given number of basis functions.

The basis values come from the Cox-de Boor recursion of :func:`_basis_rows`, the same
floating-point operations in the same order as ``scipy.interpolate.BSpline`` (whose
import costs ~0.5 s of every run: tests compare the two bit for bit).
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import as_strided, sliding_window_view


def _check(degree: int, knot_spacing: int) -> None:
    if int(degree) != degree or degree < 0:
        raise ValueError(f"B-spline degree must be an integer >= 0, got {degree!r}")
    if int(knot_spacing) != knot_spacing or knot_spacing < 1:
        raise ValueError(f"knot spacing must be an integer >= 1 sample, got {knot_spacing!r}")


def _basis_rows(x: np.ndarray, knots: np.ndarray, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``degree + 1`` non-zero basis functions at each ``x`` (Cox-de Boor, Eq. 2.10).

    ``x`` must lie in ``[knots[degree], knots[n]]`` with ``n = knots.size - degree - 1``.
    Returns ``(values (len(x), degree + 1), first (len(x),))``: row ``i`` holds the basis
    functions ``first[i] .. first[i] + degree``.  The span ``ell`` is the last knot
    ``<= x`` within ``[degree, n - 1]`` (the right end belongs to the last span), and each
    step is ``h[i-1] += w (t_b - x)``, ``h[i] = w (x - t_a)`` with ``w = h_old[i-1] / (t_b - t_a)``
    (``h[i] = 0`` where ``t_b == t_a``): scipy's de Boor evaluation, operation for operation.
    """
    x = np.asarray(x, dtype=float)
    t = np.asarray(knots, dtype=float)
    n = t.size - degree - 1
    ell = np.clip(np.searchsorted(t, x, side="right") - 1, degree, n - 1)
    h = np.zeros((degree + 1, x.size))
    h[0] = 1.0
    for j in range(1, degree + 1):
        hh = h[:j].copy()
        h[0] = 0.0
        for i in range(1, j + 1):
            xb = t[ell + i]
            xa = t[ell + i - j]
            same = xb == xa
            with np.errstate(divide="ignore", invalid="ignore"):
                w = hh[i - 1] / (xb - xa)
                h[i - 1] = np.where(same, h[i - 1], h[i - 1] + w * (xb - x))
                h[i] = np.where(same, 0.0, w * (x - xa))
    return h.T, ell - degree


def _design_matrix(x: np.ndarray, knots: np.ndarray, degree: int, n_basis: int) -> np.ndarray:
    """Dense ``(len(x), n_basis)`` matrix of the basis functions of ``knots`` at ``x``."""
    vals, first = _basis_rows(x, knots, degree)
    out = np.zeros((vals.shape[0], n_basis))
    rows = np.arange(vals.shape[0])[:, None]
    out[rows, first[:, None] + np.arange(degree + 1)] = vals
    return out


def open_knots(degree: int, knot_spacing: int, n_basis: int) -> np.ndarray:
    """Open-ended knot vector of Eq. (B.1), in samples.

    Parameters
    ----------
    degree : int
        B-spline degree ``m``.
    knot_spacing : int
        ``L``, samples between knots.
    n_basis : int
        Number of basis functions (``n + 1``); the vector has ``n_basis + m + 1`` knots.

    Returns
    -------
    ndarray, shape (n_basis + degree + 1,)
        ``g_j = 0`` for ``j <= m`` and ``(j - m) L`` after (Eq. B.1).
    """
    _check(degree, knot_spacing)
    j = np.arange(n_basis + degree + 1)
    return np.where(j <= degree, 0.0, (j - degree) * float(knot_spacing))


def open_basis_matrix(n_samples: int, degree: int, knot_spacing: int, n_basis: int) -> np.ndarray:
    """Basis matrix ``N`` (Eq. 2.9) of the open-ended knots (Eq. B.1) at ``t = 0 .. n_samples - 1``.

    Samples beyond the last fully supported knot span are left zero (the
    spline is open-ended: later basis functions are not part of this matrix).

    Returns
    -------
    ndarray, shape (n_samples, n_basis)
    """
    knots = open_knots(degree, knot_spacing, n_basis)
    t = np.arange(n_samples, dtype=float)
    out = np.zeros((n_samples, n_basis))
    inside = t < knots[n_basis]  # the spline is fully defined up to knot n (B.1)
    if inside.any():
        out[inside] = _design_matrix(t[inside], knots, degree, n_basis)
    return out


def uniform_kernel(degree: int, knot_spacing: int) -> np.ndarray:
    """The cardinal B-spline of degree ``m`` with knots ``0, L, ..., (m + 1) L``, sampled at every sample.

    Returns
    -------
    ndarray, shape ((degree + 1) * knot_spacing + 1,)
        ``B(k)`` for ``k = 0 .. (m + 1) L``; the end values are 0 for ``m >= 1``.
    """
    _check(degree, knot_spacing)
    # scipy's BSpline.basis_element: the knots padded by ``degree`` more on each side
    # (one sample before the first, one after the last), the element's coefficient 1.
    inner = np.arange(degree + 2, dtype=float) * knot_spacing
    knots = np.concatenate([np.full(degree, inner[0] - 1.0), inner, np.full(degree, inner[-1] + 1.0)])
    t = np.arange((degree + 1) * knot_spacing + 1, dtype=float)
    vals, first = _basis_rows(t, knots, degree)
    # basis ``degree`` of the padded knots is the element; a row's entry for it, else 0
    col = degree - first
    inside = (col >= 0) & (col <= degree)
    return np.where(inside, vals[np.arange(t.size), np.clip(col, 0, degree)], 0.0) + 0.0


def uniform_basis_matrix(n_samples: int, degree: int, knot_spacing: int, n_basis: int | None = None) -> np.ndarray:
    """Basis matrix ``N`` of the uniform layout: column ``j`` is ``B(k - j L)``.

    Parameters
    ----------
    n_samples : int
        Rows: samples ``k = 0 .. n_samples - 1``.
    degree, knot_spacing : int
        ``m`` and ``L``.
    n_basis : int, optional
        Columns; by default every basis function that is non-zero on some row.

    Returns
    -------
    ndarray, shape (n_samples, n_basis)
    """
    kernel = uniform_kernel(degree, knot_spacing)
    if n_basis is None:
        n_basis = max(0, -(-(n_samples - 1) // knot_spacing))
    out = np.zeros((n_samples, n_basis))
    for j in range(n_basis):
        lo = j * knot_spacing
        hi = min(n_samples, lo + kernel.size)
        if lo < n_samples:
            out[lo:hi, j] = kernel[: hi - lo]
    return out


def phase_matrix(degree: int, knot_spacing: int) -> np.ndarray:
    """``Phi[r, i] = B(i L + r)``: sample ``q L + r`` of a uniform spline is ``sum_i Phi[r, i] p[q - i]``.

    Returns
    -------
    ndarray, shape (knot_spacing, degree + 1)
    """
    kernel = uniform_kernel(degree, knot_spacing)
    idx = np.arange(degree + 1)[None, :] * knot_spacing + np.arange(knot_spacing)[:, None]
    return kernel[idx]


def evaluate_uniform(coeffs: np.ndarray, degree: int, knot_spacing: int, first_q: int, n_q: int,
                     phase: np.ndarray | None = None) -> np.ndarray:
    """Samples ``k = q L + r`` for ``q = first_q .. first_q + n_q - 1``, ``r = 0 .. L - 1`` of a uniform spline.

    Parameters
    ----------
    coeffs : ndarray, shape (>= first_q + n_q,) with ``coeffs[j + degree]`` the coefficient of basis ``j``
        (the first ``degree`` entries are the coefficients of bases ``-m .. -1``).
    degree, knot_spacing : int
    first_q, n_q : int
        Which knot spans to evaluate.
    phase : ndarray, optional
        :func:`phase_matrix` (pass it to avoid recomputing).

    Returns
    -------
    ndarray, shape (n_q * knot_spacing,)
    """
    if phase is None:
        phase = phase_matrix(degree, knot_spacing)
    if n_q <= 0:
        return np.empty(0)
    # p[q - i] for i = 0..m is coeffs[q - i + m]: windows of coeffs[q .. q + m] reversed.
    c = coeffs[first_q:first_q + n_q + degree]
    if c.ndim == 1 and c.size >= degree + 1:  # sliding_window_view's view, without its overhead
        win = as_strided(c, (c.size - degree, degree + 1), (c.strides[0], c.strides[0]), writeable=False)[:, ::-1]
    else:
        win = sliding_window_view(c, degree + 1)[:, ::-1]
    return (win @ phase.T).ravel()


def normalized_basis_matrix(n_samples: int, degree: int, n_basis: int) -> np.ndarray:
    """Basis matrix of Eq. (2.9)-(2.11): ``n_basis`` functions on ``xi in [0, 1]`` clamped at both ends.

    Returns
    -------
    ndarray, shape (n_samples, n_basis); its rows sum to one.
    """
    if n_basis < degree + 1:
        raise ValueError(f"need at least degree + 1 = {degree + 1} basis functions, got {n_basis}")
    n = n_basis - 1
    j = np.arange(n + degree + 2)
    g = np.clip((j - degree) / (n - degree + 1), 0.0, 1.0)  # Eq. (2.11)
    xi = np.linspace(0.0, 1.0, n_samples)
    return _design_matrix(xi, g, degree, n_basis)
