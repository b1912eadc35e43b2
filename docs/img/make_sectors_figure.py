"""Draw docs/img/sectors.png: the 9 frontal sectors of the scan → state contract.

Run from the repository root: ``.venv/bin/python docs/img/make_sectors_figure.py``.
Top-down view, robot at the origin, x (forward) pointing up and y (left) pointing to the
left of the page, so counter-clockwise bearings (REP 103) turn to the left.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import Circle, FancyArrow, Wedge

from mapless.runtime.contract import N_SECTORS

OUT = Path(__file__).resolve().parent / "sectors.png"


def page_xy(bearing_deg: float, radius: float) -> tuple[float, float]:
    """A point at a bearing (0 = forward, +90 = left) and distance, in page coordinates."""
    b = math.radians(bearing_deg)
    return -radius * math.sin(b), radius * math.cos(b)


def main() -> None:
    width = 180.0 / N_SECTORS
    fig, ax = plt.subplots(figsize=(7.0, 5.2), dpi=120)
    colors = plt.get_cmap("viridis")
    ax.add_patch(Wedge((0, 0), 0.7, 180, 360, color="0.92", zorder=0))
    ax.text(0, -0.42, "rear half: beams ignored", ha="center", va="center", color="0.4")
    for k in range(N_SECTORS):
        lo = -90.0 + k * width
        # matplotlib's wedge angles are page angles: bearing + 90°.
        wedge = Wedge(
            (0, 0), 1.0, lo + 90.0, lo + width + 90.0, facecolor=colors(k / 8), alpha=0.55
        )
        wedge.set_edgecolor("white")
        ax.add_patch(wedge)
        x, y = page_xy(lo + width / 2, 0.78)
        ax.text(x, y, str(k), ha="center", va="center", fontsize=15, weight="bold")
        x, y = page_xy(lo, 1.09)
        ax.text(x, y, f"{lo:+.0f}°", ha="center", va="center", fontsize=8)
    x, y = page_xy(90.0, 1.09)
    ax.text(x, y, "+90°", ha="center", va="center", fontsize=8)
    ax.add_patch(Circle((0, 0), 0.12, facecolor="white", edgecolor="black", zorder=3))
    ax.add_patch(FancyArrow(0, 0, 0, 0.32, width=0.012, color="crimson", zorder=4))
    ax.add_patch(FancyArrow(0, 0, -0.32, 0, width=0.012, color="seagreen", zorder=4))
    ax.text(0.03, 0.36, "x (forward)", color="crimson", fontsize=9)
    ax.text(-0.34, 0.04, "y (left)", color="seagreen", fontsize=9, ha="right")
    ax.text(1.0, -0.16, "right (sector 0)", ha="center", va="center", fontsize=9)
    ax.text(-1.0, -0.16, "left (sector 8)", ha="center", va="center", fontsize=9)
    ax.set_title(
        "9 sectors over the frontal 180° (bearings CCW > 0, REP 103)\n"
        "sector k = [−90° + 20°k, −70° + 20°k); +90° belongs to sector 8",
        fontsize=10,
    )
    ax.set_xlim(-1.55, 1.55)
    ax.set_ylim(-0.75, 1.2)
    ax.set_aspect("equal")
    ax.axis("off")
    fig.tight_layout()
    fig.savefig(OUT)
    plt.close(fig)


if __name__ == "__main__":
    main()
