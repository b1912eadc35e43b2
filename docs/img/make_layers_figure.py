"""Draw docs/img/layers.png: the six packages of mapless and which may import which.

    .venv/bin/python docs/img/make_layers_figure.py

The layers are read from pyproject.toml's import-linter contract, so the figure shows the
rule that `make layers` enforces.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import FancyBboxPatch

ROOT = Path(__file__).resolve().parents[2]
OUT = Path(__file__).with_name("layers.png")
WHAT = {
    "mapless.cli": "cli/: the `mapless` command; imports every layer lazily",
    "mapless.bench": "bench/: benchmarks (sim, train, replay, latency, node)",
    "mapless.export": "export/: checkpoint -> ONNX, parity, `inspect` command",
    "mapless.train": "train/: PPO, models, checkpoints, evaluation",
    "mapless.sim": "sim/: batched 2D simulator, Gymnasium envs, maps",
    "mapless.runtime": "runtime/: on the robot: contract, controller, ONNX policy,\n"
    "replay, ROS 2 node (only runtime/ros imports rclpy), assets",
}


def main() -> None:
    contract = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    layers = next(c for c in contract["contracts"] if c["type"] == "layers")["layers"]
    fig, ax = plt.subplots(figsize=(8.2, 6.4))
    ax.set_xlim(0, 10)
    ax.set_ylim(-0.4, len(layers) * 1.1)
    ax.axis("off")
    for i, name in enumerate(reversed(layers)):
        y = i * 1.1
        robot = name == "mapless.runtime"
        ax.add_patch(
            FancyBboxPatch(
                (0.2, y), 9.6, 0.8, boxstyle="round,pad=0.02",
                fc="#d9f0d3" if robot else "#e8eef7", ec="#333333", lw=1.2,
            )
        )  # fmt: skip
        ax.text(
            0.45, y + 0.4, name, va="center", fontsize=11, fontweight="bold", family="monospace"
        )
        ax.text(3.4, y + 0.4, WHAT.get(name, ""), va="center", fontsize=8.5)
        if i:
            ax.annotate(
                "", xy=(1.4, y - 0.29), xytext=(1.4, y + 0.01),
                arrowprops={"arrowstyle": "-|>", "color": "#333333", "lw": 1.4},
            )  # fmt: skip
    ax.set_title(
        "mapless layers: a package may import only the packages below it\n"
        "(no upward import: not lazily, not by string, not by `python -m`)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)
    print(OUT)


if __name__ == "__main__":
    main()
