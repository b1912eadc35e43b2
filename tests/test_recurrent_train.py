"""Training the recurrent actor (``mapless train --recurrent H``): the rollout's stored hidden
states and episode starts reproduce its log-probabilities in the update, the trainer learns
the toy task with it and its checkpoints reload, evaluation carries and resets the hidden
state per env, and the feed-forward config is unchanged."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
import torch

from mapless.train.checkpoint import load_checkpoint
from mapless.train.config import TrainConfig, add_config_arguments, config_from_args
from mapless.train.envs import make_vec_env
from mapless.train.errors import TrainError
from mapless.train.evaluate import evaluate, torch_policy
from mapless.train.models import ModelConfig
from mapless.train.ppo import PPOConfig
from mapless.train.recurrent import RecurrentActorCritic, RecurrentTorchPolicy
from mapless.train.trainer import BEST, Trainer


def _config(tmp_path: Path, **kwargs: object) -> TrainConfig:
    ppo = PPOConfig(num_envs=8, num_steps=32, num_minibatches=2)
    defaults: dict[str, object] = {
        "scenario": "toy",
        "total_steps": 8000,
        "eval_every": 4,
        "eval_episodes": 20,
        "final_eval_episodes": 0,
        "run_dir": str(tmp_path),
        "progress": False,
        "tensorboard": False,
        "model": ModelConfig(width=32, depth=1, recurrent=8),
        "ppo": ppo,
    }
    defaults.update(kwargs)
    return TrainConfig(**defaults)  # type: ignore[arg-type]


def test_update_recomputes_the_rollout_over_sequences(tmp_path: Path) -> None:
    trainer = Trainer(_config(tmp_path))
    trainer.start_segment(3)
    trainer.collect()
    trainer.collect()  # the second rollout starts mid-episode: initial_hidden is not zero
    memory, buffer = trainer.memory, trainer.buffer
    assert memory is not None and isinstance(trainer.model, RecurrentActorCritic)
    assert memory.starts.any() and (~buffer.valid).any() and np.abs(memory.initial_hidden).max()
    with torch.no_grad():
        features = trainer.model.sequence(
            torch.as_tensor(buffer.obs),
            torch.as_tensor(memory.initial_hidden),
            torch.as_tensor(memory.starts),
        )
        logprob, _, value = trainer.model.evaluate_actions(
            features, torch.as_tensor(buffer.actions)
        )
    np.testing.assert_allclose(logprob.numpy(), buffer.logprobs, atol=1e-4)
    np.testing.assert_allclose(value.numpy(), buffer.values, atol=1e-5)
    # without the resets at episode starts the recomputation would not match
    with torch.no_grad():
        wrong = trainer.model.sequence(
            torch.as_tensor(buffer.obs),
            torch.as_tensor(memory.initial_hidden),
            torch.zeros_like(torch.as_tensor(memory.starts)),
        )
        wrong_values = trainer.model.value(wrong).numpy()
    assert not np.allclose(wrong_values, buffer.values, atol=1e-4)


def test_trainer_learns_the_toy_task_and_checkpoints_reload(tmp_path: Path) -> None:
    result = Trainer(_config(tmp_path)).run()
    assert result.best_success >= 0.8, result.evals
    # the toy env has no contract (the simulator's carries recurrent: test_recurrent.py)
    model, checkpoint = load_checkpoint(tmp_path / BEST)
    assert isinstance(model, RecurrentActorCritic) and checkpoint["model_config"]["recurrent"] == 8
    env = make_vec_env("toy", 20, 0)  # the trainer's test episodes, as its eval env ran them
    try:
        again = evaluate(env, torch_policy(model), 20, 500_000)
    finally:
        env.close()
    assert again.success_rate == result.best_success


def test_evaluation_resets_the_hidden_state_per_episode() -> None:
    torch.manual_seed(0)
    model = RecurrentActorCritic(
        ModelConfig(width=16, depth=0, recurrent=4, obs_dim=2, action_dim=1)
    )
    with torch.no_grad():
        model.actor[-1].weight.mul_(100.0)
    policy = torch_policy(model)
    assert isinstance(policy, RecurrentTorchPolicy)
    results = []
    for batch in (1, 5, 5):  # the third run starts with the second's hidden state left over
        env = make_vec_env("toy", batch, 0)
        try:
            r = evaluate(env, policy, 10, 7)
        finally:
            env.close()
        results.append((r.outcomes, r.lengths))
    assert results[0] == results[1] == results[2]


def test_feed_forward_config_is_unchanged_and_the_flag_sets_the_variant() -> None:
    data = TrainConfig().to_dict()
    assert "recurrent" not in data["model"] and "recurrent" not in ModelConfig().to_dict()
    assert TrainConfig().contract_variant() == {}
    parser = argparse.ArgumentParser()
    add_config_arguments(parser)
    config = config_from_args(parser.parse_args(["--recurrent", "64"]))
    assert config.model.recurrent == 64 and config.contract_variant() == {"recurrent": 64}
    assert TrainConfig.from_dict(config.to_dict()) == config


def test_recurrent_update_needs_whole_envs_per_minibatch(tmp_path: Path) -> None:
    config = _config(tmp_path, ppo=PPOConfig(num_envs=2, num_steps=8, num_minibatches=4))
    trainer = Trainer(config)
    trainer.start_segment(0)
    with pytest.raises(TrainError, match="minibatches by environments"):
        trainer._iteration()
