"""Named training recipes: complete :class:`~mapless.train.config.TrainConfig` presets.

``mapless train --recipe NAME`` starts from the preset; any option given on the command line
overrides it. The defaults of :class:`TrainConfig` stay those of the paper's experiment and
of the portable tests; a recipe only names what differs from them. ``make train`` runs
``mapless train --recipe transfer``, the recipe of the shipped policy (docs/training.md,
docs/results.md: what each of its changes does).
"""

from __future__ import annotations

from typing import Any

from mapless.train.config import TrainConfig
from mapless.train.errors import TrainError

#: recipe name -> TrainConfig fields that differ from the defaults (nested: "model", "ppo").
RECIPES: dict[str, dict[str, Any]] = {
    "transfer": {
        "scenario": "procedural",
        "reward": "geodesic",
        "hard_goal_fraction": 0.4,
        "domain_randomization": True,
        "sensor": "lds01_frontal",
        "sim_workers": 2,
        "total_steps": 4_000_000,
        "time_budget_s": 0.0,
        "stop_at_target": False,
        "eval_every": 10,
        "eval_episodes": 40,
        "final_eval_maps": True,
        "final_eval_map_episodes": 50,
        "run_dir": "runs/transfer",
        "model": {"arch": "residual"},
        "ppo": {},
    },
}


def recipe_config(name: str) -> TrainConfig:
    """The TrainConfig of a recipe."""
    if name not in RECIPES:
        raise TrainError(f"unknown recipe {name!r}; available: {sorted(RECIPES)}")
    data = TrainConfig().to_dict()
    for key, value in RECIPES[name].items():
        if isinstance(value, dict):
            data[key].update(value)
        else:
            data[key] = value
    return TrainConfig.from_dict(data)


__all__ = ["RECIPES", "recipe_config"]
