"""Learnability on the simulator: PPO must learn the easy scenario in a short, fixed budget.

Portable by design (issue 11 item 1): seeded training takes another trajectory on another CPU
(BLAS kernels, thread counts), so the assertion must hold for every trajectory PPO can take,
not for the one a particular machine happens to follow. Hence:

* a fixed step budget (36 updates, 73,728 env-steps) and the *final* weights, not the first
  checkpoint that got lucky on the 20 training-time test episodes;
* 200 held-out episodes (seeds 7,000,000+), so one evaluation's binomial spread is ~2 points;
* a threshold with a wide margin below every measured trajectory.

Measured on the AMD EPYC 2-core VM (loaded), same config, 200 held-out episodes: seeds 2-6
after 24 updates 0.84-0.945; after 36 updates (this test) 0.925-0.945, median 0.935; after 48
updates 0.935-0.955 (seed 1: 0.955 after 49 updates). The threshold 0.8 is 12 points under
the worst of them (about 6 binomial standard deviations). An untrained policy reaches 0.0 on
the same episodes (three initializations, 200 episodes; the test checks 50), so the test can
fail. Takes ~40-140 s on 2 shared cores (136 s at load average ~6; the old test had a 110 s
time budget plus its evaluations).
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("mapless.sim.env")

from mapless.train.checkpoint import load_checkpoint
from mapless.train.config import TrainConfig
from mapless.train.envs import make_vec_env
from mapless.train.evaluate import evaluate, torch_policy
from mapless.train.models import ActorCritic, ModelConfig
from mapless.train.ppo import PPOConfig
from mapless.train.trainer import LAST, train

HELDOUT_SEED = 7_000_000
HELDOUT_EPISODES = 200
NUM_ENVS, NUM_STEPS, UPDATES = 32, 64, 36
THRESHOLD = 0.8


def _heldout_success(model: ActorCritic, episodes: int = HELDOUT_EPISODES) -> float:
    env = make_vec_env("easy", min(episodes, 100), HELDOUT_SEED)
    try:
        return evaluate(env, torch_policy(model), episodes, HELDOUT_SEED).success_rate
    finally:
        env.close()


def easy_config(run_dir: Path, seed: int = 1) -> TrainConfig:
    """The learnability run: fixed budget, no early stop, no wall-clock budget."""
    return TrainConfig(
        scenario="easy",
        seed=seed,
        total_steps=NUM_ENVS * NUM_STEPS * UPDATES,
        eval_every=4,
        eval_episodes=20,
        stop_at_target=False,
        final_eval_episodes=0,
        run_dir=str(run_dir),
        progress=False,
        tensorboard=False,
        model=ModelConfig(arch="residual"),
        ppo=PPOConfig(num_envs=NUM_ENVS, num_steps=NUM_STEPS, learning_rate=1e-3),
    )


@pytest.mark.timeout(420)
def test_ppo_learns_easy_scenario(tmp_path: Path) -> None:
    # An untrained policy times out (it needs all 100 steps, so 50 episodes are enough).
    untrained = _heldout_success(ActorCritic(ModelConfig(arch="residual")), episodes=50)
    assert untrained < THRESHOLD, untrained  # the assertion below can fail
    result = train(easy_config(tmp_path / "easy"))
    assert result.stopped == "steps" and result.updates == UPDATES, result.stopped
    model, _ = load_checkpoint(tmp_path / "easy" / LAST)  # final weights, no selection
    trained = _heldout_success(model)
    assert trained >= THRESHOLD, (trained, untrained, [e["success_rate"] for e in result.evals])
