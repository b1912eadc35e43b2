"""PNG plots of a replay: sectors over time, policy vs recorded commands, the path.

matplotlib (the ``replay`` extra) is imported only when plots are written.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import N_SECTORS
from mapless.runtime.controller import ControllerState
from mapless.runtime.replay.table import STATES, StepTable

#: Plots of longer bags show every k-th scan, keeping at most this many.
PLOT_MAX_POINTS = 20_000


def write_plots(table: StepTable, out: Path, title: str, max_range_m: float = 3.5) -> list[str]:
    """Write sectors.png, commands.png (and trajectory.png with poses); return the names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stride = max(1, table.n // PLOT_MAX_POINTS)  # long bags: every stride-th scan

    def c(name: str) -> npt.NDArray[Any]:
        every: npt.NDArray[Any] = table.column(name)[::stride]
        return every

    t = (c("bag_time_ns") - c("bag_time_ns")[0]) * 1e-9
    written = []

    fig, ax = plt.subplots(figsize=(10, 3.6), constrained_layout=True)
    # Blind sectors (no valid reading) in grey, not as the max-range value the contract gives
    # them, so "nothing seen" and "nothing there" look different.
    blind = c("blind")
    sectors = np.where(np.isfinite(c("sectors")) & ~blind, c("sectors"), np.nan).T
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="#b0b0b0")
    extent = (float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1.0, -0.5, 8.5)
    image = ax.imshow(
        np.ma.masked_invalid(sectors),
        aspect="auto",
        origin="lower",
        extent=extent,
        cmap=cmap,
        vmin=0.0,
        vmax=max_range_m,
        interpolation="nearest",
    )
    if blind.any():
        ax.plot([], [], "s", color="#b0b0b0", label="blind (no valid reading)")
    faulted = c("state") == STATES.index(ControllerState.FAULT)
    if faulted.any():
        ax.plot(
            t[faulted],
            np.full(int(faulted.sum()), -0.7),
            "|",
            color="black",
            ms=4,
            label="controller fault",
        )
    ax.set_ylim(-1.0, 9.0)
    ax.set_yticks(range(N_SECTORS), [f"{-80 + 20 * k:+d}°" for k in range(N_SECTORS)])
    ax.set_xlabel("recording time (s)")
    ax.set_ylabel("sector (bearing)")
    ax.set_title(f"{title}: closest distance per sector (right −90° … left +90°)")
    fig.colorbar(image, ax=ax, label="distance (m)")
    if blind.any() or faulted.any():
        ax.legend(loc="upper right", fontsize=7)
    fig.savefig(out / "sectors.png", dpi=110)
    plt.close(fig)
    written.append("sectors.png")

    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True, constrained_layout=True)
    rec = c("recorded")
    for ax, k, name, unit in ((axes[0], 0, "linear_x", "m/s"), (axes[1], 1, "angular_z", "rad/s")):
        ax.step(t, c(name), where="post", label="policy (mapless)", color="C0")
        if np.isfinite(rec[:, k]).any():
            ax.step(t, rec[:, k], where="post", label="recorded", color="C1", alpha=0.8)
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[1].set_xlabel("recording time (s)")
    axes[0].set_title(f"{title}: commanded velocities, policy vs recorded")
    fig.savefig(out / "commands.png", dpi=110)
    plt.close(fig)
    written.append("commands.png")

    pose = c("pose")
    if np.isfinite(pose[:, 0]).sum() > 1 and np.ptp(pose[np.isfinite(pose[:, 0]), :2]) > 0:
        fig, ax = plt.subplots(figsize=(5, 5), constrained_layout=True)
        ax.plot(pose[:, 0], pose[:, 1], "-", color="C0", label="odometry")
        ax.plot(pose[0, 0], pose[0, 1], "o", color="C2", label="start")
        goal = table.goal
        if goal is not None:
            ax.plot(goal[0], goal[1], "*", color="C3", ms=12, label="goal")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m, odometry frame)")
        ax.set_ylabel("y (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f"{title}: path")
        fig.savefig(out / "trajectory.png", dpi=110)
        plt.close(fig)
        written.append("trajectory.png")
    return written
