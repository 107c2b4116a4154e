"""``simulate --plot``: the path and the contour error along it per mode (matplotlib, optional)."""

from __future__ import annotations

import numpy as np

from ..errors import GcodeFbsError


def plot_modes(path: str, planned: np.ndarray, sample_period_s: float, curves: dict) -> None:
    """Draw the planned path and each mode's simulated path (top), its contour error over time (bottom).

    ``curves``: mode -> (simulated nozzle (N, 3) mm, contour error (N,) mm).
    """
    t_s = np.arange(planned.shape[0]) * sample_period_s
    try:
        import matplotlib  # noqa: PLC0415

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # noqa: PLC0415
    except ImportError:
        raise GcodeFbsError("--plot needs matplotlib: pip install 'gcode-fbs[plot]'") from None
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(9, 9))
    ax0.plot(planned[:, 0], planned[:, 1], "k-", lw=0.8, label="planned path")
    for mode, (out, ce) in curves.items():
        ax0.plot(out[:, 0], out[:, 1], lw=0.8, label=f"simulated: {mode}")
        ax1.plot(t_s, ce * 1e3, lw=0.8, label=mode)
    ax0.set_xlabel("x [mm]")
    ax0.set_ylabel("y [mm]")
    ax0.set_aspect("equal", adjustable="datalim")
    ax0.legend(fontsize=8)
    ax1.set_xlabel("time [s]")
    ax1.set_ylabel("contour error [um]")
    ax1.set_yscale("symlog", linthresh=1.0)
    ax1.legend(fontsize=8)
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=120)
    except OSError as exc:
        raise GcodeFbsError(f"cannot write the plot: {exc}", path=path) from None
    finally:
        plt.close(fig)
