"""Window solves of the delta LPFBS: pseudo-inverse (Eq. 4.5-4.6), QR (Eq. 4.25-4.29) and the
switching compensation (Eq. 4.10) through its KKT system solved by LU (Eq. 4.14-4.19).

Pure numpy/scipy; every function takes the window's matrices and returns coefficients.
Columns are equilibrated (scaled to unit norm) before the normal equations are
formed; the solution is unchanged, the conditioning is that of the scaled matrix.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from ...errors import CompensationError

__all__ = ["column_scale", "pinv_solve", "qr_factor", "qr_solve", "switching_kkt", "switching_operator"]


def column_scale(N: np.ndarray) -> np.ndarray:
    """``1 / ||N[:, j]||`` (0 for a zero column)."""
    nrm = np.sqrt(np.einsum("ij,ij->j", N, N))
    return _inv(nrm)


def _inv(nrm: np.ndarray) -> np.ndarray:
    return np.where(nrm > 0, 1.0 / np.where(nrm > 0, nrm, 1.0), 0.0)


_potrf = scipy.linalg.lapack.dpotrf
_potrs = scipy.linalg.lapack.dpotrs


def _scale_gram(G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(S G S, s)`` with ``s = 1 / sqrt(diag(G))`` (0 for a zero diagonal); ``G`` is scaled **in place**."""
    s = _inv(np.sqrt(np.diag(G)))
    G *= s[:, None]
    G *= s[None, :]
    return G, s


def _scaled_gram(N: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(S N^T N S, s)`` with ``S = diag(s)`` scaling every column of ``N`` to unit norm (Eq. 4.21)."""
    return _scale_gram(N.T @ N)


def pinv_solve(N: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least squares by the pseudo-inverse of Eq. 4.5: ``p = (N^T N)^-1 N^T y``.

    Parameters
    ----------
    N : ndarray (rows, n)
    y : ndarray (rows,) or (rows, k)

    Returns
    -------
    ndarray (n,) or (n, k)
    """
    G, s = _scaled_gram(N)  # Eq. 4.21
    try:
        Ginv = scipy.linalg.inv(G, check_finite=False)  # Eq. 4.22
    except np.linalg.LinAlgError as exc:
        raise CompensationError(f"window least squares is singular: {exc}") from None
    sv = s if np.ndim(y) == 1 else s[:, None]
    return sv * (Ginv @ (sv * (N.T @ y)))  # Eq. 4.23-4.24


def qr_factor(N: np.ndarray, method: str = "cholesky") -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """The QR factorisation ``N S = Q R`` of Eq. 4.25 (``S`` scales the columns to unit norm).

    ``method='cholesky'`` computes ``R`` as the Cholesky factor of ``S N^T N S``
    (the CholeskyQR algorithm; ``Q = N S R^-1`` is never formed), ``'householder'``
    with LAPACK's Householder QR (``Q`` returned).

    Returns
    -------
    (Q or None, R (n, n) upper triangular, s (n,))
    """
    if method == "householder":
        s = column_scale(N)
        Q, R = scipy.linalg.qr(N * s, mode="economic", check_finite=False)
        return Q, R, s
    if method != "cholesky":
        raise ValueError(f"unknown QR method {method!r}")
    G, s = _scaled_gram(N)
    R, info = _potrf(G, lower=0, clean=1, overwrite_a=1)
    if info != 0:
        raise CompensationError(f"window least squares is rank deficient (QR, Cholesky info {info})")
    return None, R, s


def qr_solve(N: np.ndarray, y: np.ndarray, factor=None, method: str = "cholesky") -> np.ndarray:
    """Least squares by QR: ``w = Q^T y`` (Eq. 4.28), back substitution ``R p = w`` (Eq. 4.26, 4.29)."""
    Q, R, s = qr_factor(N, method) if factor is None else factor
    sv = s if np.ndim(y) == 1 else s[:, None]
    if Q is not None:
        w = Q.T @ y
    else:  # Q^T y = R^-T S N^T y (Eq. 4.28), then R p = w (Eq. 4.29): both triangular solves at once
        x, info = _potrs(R, sv * (N.T @ y), lower=0)
        if info != 0:
            raise CompensationError(f"window least squares: triangular solve failed (info {info})")
        return sv * x
    return sv * scipy.linalg.solve_triangular(R, w, lower=False, check_finite=False)


def _kkt_matrix(A: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The KKT matrix of Eq. 4.19 for columns scaled to unit norm over ``[A; C]``, and the scaling.

    ``[[S A^T A S, S C^T], [C S, 0]]``; batched over any leading axes of ``A`` (..., rows, n)
    and ``C`` (..., k, n).  The Gram is formed from the unscaled ``A`` and scaled after
    (``A`` is the long one).
    """
    s = _inv(np.sqrt(np.einsum("...ij,...ij->...j", A, A) + np.einsum("...ij,...ij->...j", C, C)))
    n, k = A.shape[-1], C.shape[-2]
    Cs = C * s[..., None, :]
    K = np.zeros(A.shape[:-2] + (n + k, n + k))
    K[..., :n, :n] = np.matmul(np.swapaxes(A, -1, -2), A) * (s[..., :, None] * s[..., None, :])
    K[..., :n, n:] = np.swapaxes(Cs, -1, -2)
    K[..., n:, :n] = Cs
    return K, s


def _kkt_solve(K: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.solve(K, rhs)  # LAPACK gesv: LU with partial pivoting (Eq. 4.19)
    except np.linalg.LinAlgError as exc:
        raise CompensationError(f"switching compensation: singular KKT system: {exc}") from None


def switching_kkt(A: np.ndarray, C: np.ndarray, b: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Equality-constrained least squares of Eq. 4.16, ``min ||A x - b||^2 s.t. C x = d``.

    Solved through the KKT system of Eq. 4.19,
    ``[[A^T A, C^T], [C, 0]] [x; lambda] = [A^T b; d]``, by LU factorisation.

    Parameters
    ----------
    A : ndarray (rows, n)
        ``N_2,PC`` restricted to the approximated past coefficients (Eq. 4.14).
    C : ndarray (k, n)
        Position and velocity rows at the window boundary (Eq. 4.15).
    b : ndarray (rows,)
    d : ndarray (k,)

    Returns
    -------
    ndarray (n,)
        ``p_hat_P`` of Eq. 4.10.
    """
    K, s = _kkt_matrix(A, C)
    sol = _kkt_solve(K, np.concatenate([s * (A.T @ b), d]))
    return sol[:A.shape[1]] * s


def switching_operator(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    """The change of the past prediction per boundary mismatch, ``M`` with ``A (p_hat - p_bar) = M r``.

    With ``b = A p_bar`` and ``d = C p_bar + r`` (Eq. 4.14-4.15), the KKT system of
    Eq. 4.19 gives ``p_hat = p_bar + S (K^-1)[:n, n:] r`` (``S`` the column scaling):
    the model alone fixes ``M = A S (K^-1)[:n, n:]``, so it is factorised (LU) once per
    window model and applied to the mismatch ``r`` when the past is known.  Batched over
    any leading axes of ``A`` (..., rows, n) and ``C`` (..., k, n).

    Returns
    -------
    ndarray (..., rows, k)
    """
    K, s = _kkt_matrix(A, C)
    n, k = A.shape[-1], C.shape[-2]
    rhs = np.zeros(K.shape[:-1] + (k,))
    rhs[..., n:, :] = np.eye(k)
    sol = _kkt_solve(K, rhs)
    return np.matmul(A, s[..., :, None] * sol[..., :n, :])
