"""Shaped vs paper reward: train PPO with each, plot test success against env steps.

    .venv/bin/python docs/img/make_reward_figure.py --run --budget-s 150   # train, then plot
    .venv/bin/python docs/img/make_reward_figure.py                        # plot existing runs

Runs go to runs/reward_cmp/<scenario>-<reward>-<seed>; the figure to docs/img/sim_rewards.png.
Every run uses the default PPO config of mapless.train, the same seed for both rewards, and
evaluates 40 fixed test episodes every 2 updates.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

RUNS = Path("runs/reward_cmp")
CASES = [("easy", 1), ("easy", 2), ("paper", 1)]


def train_all(budget_s: float) -> None:
    from mapless.train.config import TrainConfig
    from mapless.train.trainer import train

    for scenario, seed in CASES:
        for reward in ("shaped", "paper"):
            train(
                TrainConfig(
                    scenario=scenario, reward=reward, seed=seed, total_steps=10_000_000,
                    time_budget_s=budget_s if scenario == "paper" else budget_s * 2 / 3,
                    eval_every=2, eval_episodes=40, stop_at_target=False,
                    final_eval_episodes=0, progress=False, tensorboard=False,
                    run_dir=str(RUNS / f"{scenario}-{reward}-{seed}"),
                )
            )  # fmt: skip


def curve(path: Path) -> tuple[list[int], list[float]]:
    with (path / "evals.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    return [int(r["global_step"]) for r in rows], [float(r["success_rate"]) for r in rows]


def plot() -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    for ax, scenario in zip(axes, ("easy", "paper"), strict=True):
        for reward, color in (("shaped", "tab:blue"), ("paper", "tab:orange")):
            for scen, seed in CASES:
                run = RUNS / f"{scen}-{reward}-{seed}"
                if scen != scenario or not (run / "evals.csv").exists():
                    continue
                x, y = curve(run)
                ax.plot(x, y, color=color, alpha=0.9 if seed == 1 else 0.5,
                        label=f"{reward} (seed {seed})")  # fmt: skip
        ax.axhline(0.8, color="grey", lw=0.8, ls="--")
        ax.set_title(f"scenario {scenario!r}")
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("test success (40 fixed episodes)")
    fig.tight_layout()
    fig.savefig("docs/img/sim_rewards.png", dpi=110)


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--run", action="store_true")
    parser.add_argument("--budget-s", type=float, default=150.0)
    args = parser.parse_args()
    if args.run:
        train_all(args.budget_s)
    plot()
