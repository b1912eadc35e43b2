"""Learnability on the simulator: PPO must learn the easy scenario in a short run.

Sized for <= 2 minutes on 2 shared cores (it takes ~10-30 s when the machine is quiet). The
threshold is a real assertion: an untrained policy reaches the goal in few held-out episodes.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from mapless.train.config import TrainConfig
from mapless.train.envs import make_vec_env
from mapless.train.evaluate import evaluate, torch_policy
from mapless.train.models import ActorCritic, ModelConfig
from mapless.train.ppo import PPOConfig
from mapless.train.trainer import train

pytest.importorskip("mapless.sim.env")

HELDOUT_SEED = 7_000_000
HELDOUT_EPISODES = 60


def _heldout_success(model: ActorCritic) -> float:
    env = make_vec_env("easy", HELDOUT_EPISODES, HELDOUT_SEED)
    return evaluate(env, torch_policy(model), HELDOUT_EPISODES, HELDOUT_SEED).success_rate


@pytest.mark.timeout(240)
def test_ppo_learns_easy_scenario(tmp_path: Path) -> None:
    config = TrainConfig(
        scenario="easy",
        seed=1,
        total_steps=300_000,
        time_budget_s=110.0,
        eval_every=4,
        eval_episodes=20,
        target_success=0.9,
        final_eval_episodes=0,
        run_dir=str(tmp_path / "easy"),
        progress=False,
        tensorboard=False,
        model=ModelConfig(arch="residual"),
        ppo=PPOConfig(num_envs=32, num_steps=64, learning_rate=1e-3),
    )
    untrained = _heldout_success(ActorCritic(ModelConfig(arch="residual")))
    result = train(config)
    assert result.reached_target, result.evals
    from mapless.train.checkpoint import load_checkpoint

    model, _ = load_checkpoint(tmp_path / "easy" / "best.pt")
    trained = _heldout_success(model)
    assert untrained < 0.5
    assert trained >= 0.8, (trained, untrained)
