"""Point-by-point frozen-model simulation of the delta printer (Sec. 4.3.1).

Each output sample ``k`` uses the impulse response ``h_k`` of the discrete (ZOH)
model linearised at that sample's configuration::

    q[k] = sum_{j>=1} h_k[j] q_d[k-j]                         (frozen model)

It is evaluated in the equivalent displacement form (every ``h_k`` sums to the
identity, ``G(0) = I``)::

    q[k] = q_d[k] + sum_{j>=1} h_k[j] (q_d[k-j] - q_d[k])

so truncation acts on how far the carriage moved, not on its absolute height,
and a machine at rest stays exactly at rest.  Before the first sample the
machine rests at the first command.

In the modal form of the model (:meth:`~.delta.ParameterisedDeltaModel.modal`)
each ``h_k`` is a sum of ``R <= 9`` geometric sequences ``lam_r^(j-1)``:

* the three electrical modes (Gqd_e, the slowest: ``|lam| = exp(-d2/2 T)``) have
  the same pole at every configuration, so their sums are exact first-order
  recursions over the whole past (no truncation, O(1) per sample), weighted by
  the configuration-dependent residues;
* the position-dependent (mechanical) modes are summed over ``n`` past samples,
  ``n`` the smallest count whose neglected tail ``sum_{j>n} |h_k^mech[j]|`` is
  provably below ``truncation_tol`` at every configuration of a block of
  ``block`` samples (a bound from the modal form).  Their effect on the output is then at most
  ``truncation_tol`` times the largest carriage displacement within the tail.

``exact_electrical=False`` truncates every mode at ``n`` (the literal truncated
frozen model).  Evaluation is exact per sample and vectorised; no impulse
response is tabulated or interpolated.

This module depends only on the model (:mod:`.delta`) and
the kinematics, never on FBS code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import signal

from ..errors import PlanningError

__all__ = ["DeltaSimulation", "simulate_delta"]


@dataclass(frozen=True)
class DeltaSimulation:
    """Result of :func:`simulate_delta`.

    Attributes
    ----------
    joints_mm : ndarray (N, 3)
        Simulated carriage positions ``q_A, q_B, q_C``.
    xyz_mm : ndarray (N, 3)
        Simulated nozzle positions, forward kinematics of ``joints_mm``.
    command_joints_mm : ndarray (N, 3)
        Commanded carriage positions (IK of the command).
    n_taps : int
        Past samples summed for the truncated (mechanical) modes (the largest over blocks).
    truncation_tol : float
        The bound on each neglected tail (see module doc).
    """

    joints_mm: np.ndarray
    xyz_mm: np.ndarray
    command_joints_mm: np.ndarray
    n_taps: int
    truncation_tol: float


def simulate_delta(model, kinematics, command_xyz_mm: np.ndarray, *, truncation_tol: float = 1e-9,
                   n_taps: int | None = None, configuration_xyz_mm: np.ndarray | None = None,
                   exact_electrical: bool = True, chunk: int = 32, block: int = 4096) -> DeltaSimulation:
    """Simulate a commanded nozzle trajectory through the frozen delta model.

    Parameters
    ----------
    model : DeltaModel
        The plant (its :meth:`~.delta.DeltaModel.parameterised` form is used).
    kinematics : DeltaKinematics or None
        IK for the command and FK for the output; None: ``model.kinematics``.
    command_xyz_mm : ndarray (N, 3)
        Commanded nozzle positions, one per sample period.
    truncation_tol : float
        Bound on the neglected impulse-response tail (see module doc).
    n_taps : int, optional
        Force the number of past samples instead of deriving it from ``truncation_tol``.
    configuration_xyz_mm : ndarray (N, 3), optional
        Where to linearise each sample (default: the command itself).
    exact_electrical : bool
        Sum the position-independent electrical modes over the whole past (default)
        instead of truncating them at ``n_taps`` too.
    chunk : int
        Samples evaluated together (memory ~ ``chunk * 6 * n * 40`` bytes).
    block : int
        Configurations per modal decomposition (bounds memory on whole prints; each
        block's truncation is chosen for its own worst configuration).

    Returns
    -------
    DeltaSimulation

    Raises
    ------
    PlanningError
        If a command or configuration is outside the reachable workspace
        (naming the sample index).
    """
    kin = kinematics if kinematics is not None else model.kinematics
    cmd = np.asarray(command_xyz_mm, dtype=float)
    if cmd.ndim != 2 or cmd.shape[1] != 3:
        raise ValueError(f"command_xyz_mm must have shape (N, 3), got {cmd.shape}")
    conf = cmd if configuration_xyz_mm is None else np.asarray(configuration_xyz_mm, dtype=float)
    if conf.shape != cmd.shape:
        raise ValueError("configuration_xyz_mm must have the shape of command_xyz_mm")
    for name, arr in (("command", cmd), ("configuration", conf)):
        _check_reachable(kin, name, arr)
    N = cmd.shape[0]
    u = kin.to_joints(cmd)
    if N == 0:
        empty = np.zeros((0, 3))
        return DeltaSimulation(empty, empty, empty, 0, float(truncation_tol))
    pm = model.parameterised()
    v = u - u[0]  # displacement from the initial rest (the past before sample 0 is v = 0)
    y = u.copy()
    series: dict = {}  # exact electrical sums, one per distinct (position-independent) pole
    n_used = 0
    for k0 in range(0, N, block):
        k1 = min(k0 + block, N)
        mf = pm.modal(conf[k0:k1])
        fixed = mf.n_fixed if exact_electrical else 0
        if n_taps is None:
            n = int(np.max(mf.taps_for(truncation_tol, skip=fixed)))  # this block's worst configuration
        else:
            n = int(n_taps)
        n = max(n, 1)
        n_used = max(n_used, n)
        if fixed:
            # sum_{j>=1} lam^(j-1) (v[k-j] - v[k]) over the whole past, by recursion.
            lam_e = mf.lam[0, :fixed]
            for lam in lam_e:
                if lam not in series:
                    z = signal.lfilter([0.0, 1.0], [1.0, -lam], v.astype(complex), axis=0)
                    series[lam] = z - v / (1.0 - lam)  # (N, 3)
            s_e = np.stack([series[lam][k0:k1] for lam in lam_e], axis=1)  # (K, fixed, 3)
            inner = np.einsum("kri,kri->kr", mf.b[:, :fixed], s_e) * mf.weight[:, :fixed]
            y[k0:k1] += np.einsum("kor,kr->ko", mf.c[:, :, :fixed], inner).real
        _add_truncated(y, v, mf, fixed, n, k0, k1, chunk)
    return DeltaSimulation(y, kin.from_joints(y), u, n_used, float(truncation_tol))


def _check_reachable(kin, name: str, arr: np.ndarray) -> None:
    ok = np.asarray(kin.reachable(arr), dtype=bool)
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        x, y, z = arr[i]
        raise PlanningError(f"delta simulation: {name} sample {i} at X{x:.3f} Y{y:.3f} Z{z:.3f} "
                            "is outside the reachable workspace")


def _add_truncated(y: np.ndarray, v: np.ndarray, mf, fixed: int, n: int, k0: int, k1: int, chunk: int) -> None:
    """Add to ``y[k0:k1]`` the truncated modes of block ``mf``: ``n`` past samples ``v[k-n .. k-1]`` per ``k``."""
    lo = k0 - n
    seg = np.concatenate([np.zeros((max(0, -lo), 3)), v[max(0, lo):k1]], axis=0)  # seg[t] = v[lo + t]
    windows = sliding_window_view(seg, n, axis=0)  # windows[k - k0, i, t] = v[k - n + t, i]
    rev = np.arange(n - 1, -1, -1)  # window element t holds v[k - j] with j = n - t
    for c0 in range(0, k1 - k0, chunk):
        c1 = min(c0 + chunk, k1 - k0)
        lam = mf.lam[c0:c1, fixed:]  # (K, R)
        pw = np.empty(lam.shape + (n,), dtype=complex)  # lam^(j-1) at element t = n - j
        pw[..., 0] = 1.0
        if n > 1:
            pw[..., 1:] = lam[..., None]
            np.cumprod(pw, axis=-1, out=pw)
        pw = pw[..., rev]
        wt = windows[c0:c1].transpose(0, 2, 1) - v[k0 + c0:k0 + c1, None, :]  # (K, n, 3): v[k-j] - v[k]
        s = (pw.real @ wt) + 1j * (pw.imag @ wt)  # (K, R, 3)
        inner = np.einsum("kri,kri->kr", mf.b[c0:c1, fixed:], s) * mf.weight[c0:c1, fixed:]
        y[k0 + c0:k0 + c1] += np.einsum("kor,kr->ko", mf.c[c0:c1, :, fixed:], inner).real
