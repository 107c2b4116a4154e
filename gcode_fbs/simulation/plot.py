"""``simulate --plot``: the path and the contour error along it per mode (matplotlib, optional)."""

from __future__ import annotations

import numpy as np

from ..errors import GcodeFbsError


def _pyplot():
    """matplotlib's pyplot on the file-only backend, or a clear error naming the extra to install."""
    try:
        import matplotlib  # noqa: PLC0415

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # noqa: PLC0415
    except ImportError:
        raise GcodeFbsError("--plot needs matplotlib: pip install 'gcode-fbs[plot]'") from None
    return plt


def _save(plt, fig, path: str) -> None:
    """Lay out, write (an unwritable path is a clear error) and close the figure."""
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=120)
    except OSError as exc:
        raise GcodeFbsError(f"cannot write the plot: {exc}", path=path) from None
    finally:
        plt.close(fig)


def plot_modes(path: str, planned: np.ndarray, sample_period_s: float, curves: dict) -> None:
    """Draw the planned path and each mode's simulated path (top), its contour error over time (bottom).

    ``curves``: mode -> (simulated nozzle (N, 3) mm, contour error (N,) mm).
    """
    t_s = np.arange(planned.shape[0]) * sample_period_s
    plt = _pyplot()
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
    _save(plt, fig, path)


def plot_mismatch(path: str, sweep: dict) -> None:
    """Max contour error against the frequency scale, one panel per plant-mode group (damping x1), one line per mode."""
    plt = _pyplot()
    groups = sweep["groups"]
    fig, axes = plt.subplots(len(groups), 1, figsize=(8, 3.2 * len(groups)), squeeze=False)
    sd = 1.0 if 1.0 in sweep["damping_scales"] else sweep["damping_scales"][0]
    for ax, g in zip(axes[:, 0], groups):
        rows = [r for r in sweep["rows"] if r["group"] == g and r["damping_scale"] == sd]
        f = [r["freq_scale"] for r in rows]
        for mode in rows[0]["modes"]:
            ax.plot(f, [r["modes"][mode]["max_um"] for r in rows], marker="o", ms=3, lw=1, label=mode)
        ax.set_title(f"{'all modes' if g == 'all' else g + ' alone'}, damping x{sd:g}", fontsize=9)
        ax.set_xlabel("plant frequency / model frequency")
        ax.set_ylabel("max contour error [um]")
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    _save(plt, fig, path)
