"""Named recipes (train/recipes.py) and ``mapless train --recipe``."""

from __future__ import annotations

import argparse

import pytest

from mapless.train.cli import config_from_cli, configure
from mapless.train.config import TrainConfig
from mapless.train.errors import TrainError
from mapless.train.recipes import RECIPES, recipe_config


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    configure(parser)
    return parser.parse_args(argv)


def test_transfer_recipe_differs_from_the_defaults_only_where_it_says() -> None:
    config = recipe_config("transfer")
    default = TrainConfig()
    assert config.reward == "geodesic" and default.reward == "shaped"
    assert config.scenario == "procedural" and default.scenario == "paper"
    assert config.domain_randomization and not default.domain_randomization
    assert config.hard_goal_fraction == 0.4 and default.hard_goal_fraction == 0.0
    named = set(RECIPES["transfer"]) - {"model", "ppo"}
    for key, value in default.to_dict().items():
        if key not in named and key not in ("model", "ppo"):
            assert getattr(config, key) == value, key
    assert config.ppo == default.ppo.__class__(
        **{**default.ppo.to_dict(), **RECIPES["transfer"]["ppo"]}
    )


def test_cli_recipe_with_overrides() -> None:
    config = config_from_cli(parse(["--recipe", "transfer", "--seed", "3", "--num-envs", "8"]))
    assert config.seed == 3 and config.ppo.num_envs == 8
    assert config.reward == "geodesic"
    # without --recipe the paper defaults stay as they are
    assert config_from_cli(parse([])) == TrainConfig()


def test_recipe_and_config_together_are_refused(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = TrainConfig().save(tmp_path / "config.json")
    with pytest.raises(TrainError, match="not both"):
        config_from_cli(parse(["--recipe", "transfer", "--config", str(path)]))
    with pytest.raises(TrainError, match="unknown recipe"):
        recipe_config("nope")
    with pytest.raises(SystemExit):
        parse(["--recipe", "nope"])
