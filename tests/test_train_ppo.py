"""mapless.train.ppo: GAE, loss pieces, truncation bootstrapping, learning on a toy env."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from torch import nn

from mapless.train.models import ActorCritic, ModelConfig
from mapless.train.ppo import (
    NEXT_STEP,
    SAME_STEP,
    PPOConfig,
    RolloutBuffer,
    RolloutState,
    annealed_learning_rate,
    approx_kl,
    autoreset_mode,
    clip_fraction,
    clipped_surrogate_loss,
    collect_rollout,
    compute_gae,
    explained_variance,
    normalize_advantages,
    ppo_update,
    value_loss,
)
from mapless.train.toy_envs import CounterEnv, PointGoalEnv


def _reference_gae(rewards, values, next_values, terms, ends, gamma, lam):  # type: ignore[no-untyped-def]
    """Plain per-env, per-step loop: A_t = sum_k (γλ)^k δ_{t+k} up to the episode's end."""
    t_max, n = rewards.shape
    adv = np.zeros((t_max, n))
    for i in range(n):
        for t in range(t_max):
            total, weight = 0.0, 1.0
            for k in range(t, t_max):
                bootstrap = 0.0 if terms[k, i] else next_values[k, i]
                delta = rewards[k, i] + gamma * bootstrap - values[k, i]
                total += weight * delta
                if ends[k, i] or terms[k, i]:
                    break
                weight *= gamma * lam
            adv[t, i] = total
    return adv


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gae_matches_reference_loop(seed: int) -> None:
    rng = np.random.default_rng(seed)
    t_max, n = 17, 5
    rewards = rng.normal(size=(t_max, n))
    values = rng.normal(size=(t_max, n))
    next_values = rng.normal(size=(t_max, n))
    terms = rng.random((t_max, n)) < 0.1
    truncs = (rng.random((t_max, n)) < 0.1) & ~terms
    ends = terms | truncs
    adv, ret = compute_gae(rewards, values, next_values, terms, ends, 0.97, 0.9)
    expected = _reference_gae(rewards, values, next_values, terms, ends, 0.97, 0.9)
    np.testing.assert_allclose(adv, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, expected + values, rtol=1e-5, atol=1e-5)


def test_gae_hand_case() -> None:
    # one env, 3 steps: truncation at step 1 (bootstrap 10), termination at step 2
    rewards = np.array([[1.0], [2.0], [3.0]])
    values = np.array([[0.5], [1.0], [2.0]])
    next_values = np.array([[1.0], [10.0], [99.0]])
    terms = np.array([[False], [False], [True]])
    ends = np.array([[False], [True], [True]])
    adv, ret = compute_gae(rewards, values, next_values, terms, ends, 0.5, 1.0)
    d1 = 2.0 + 0.5 * 10.0 - 1.0  # 6
    d0 = 1.0 + 0.5 * 1.0 - 0.5  # 1
    d2 = 3.0 - 2.0  # 1, no bootstrap
    np.testing.assert_allclose(adv[:, 0], [d0 + 0.5 * d1, d1, d2])
    np.testing.assert_allclose(ret[:, 0], [4.5, 7.0, 3.0])


def test_clipped_surrogate_hand_case() -> None:
    ratio = torch.tensor([0.5, 1.0, 1.5])
    adv = torch.tensor([1.0, -1.0, 2.0])
    # max(-Aρ, -A clip(ρ)) = max([-0.5, 1, -3], [-0.8, 1, -2.4]) = [-0.5, 1, -2.4]
    loss = clipped_surrogate_loss(ratio, adv, 0.2)
    assert float(loss) == pytest.approx((-0.5 + 1.0 - 2.4) / 3)
    assert float(clip_fraction(ratio, 0.2)) == pytest.approx(2 / 3)


def test_value_loss_hand_case() -> None:
    new = torch.tensor([1.0, 2.0])
    old = torch.tensor([0.0, 2.5])
    ret = torch.tensor([2.0, 2.0])
    assert float(value_loss(new, old, ret)) == pytest.approx(0.25)
    # clipped: V_clip = [0.2, 2.3] -> sq err [3.24, 0.09]; max with [1, 0] -> [3.24, 0.09]
    assert float(value_loss(new, old, ret, 0.2)) == pytest.approx(0.5 * (3.24 + 0.09) / 2)


def test_kl_advantage_norm_explained_variance_lr() -> None:
    logratio = torch.tensor([0.0, math.log(2.0)])
    assert float(approx_kl(logratio)) == pytest.approx((2.0 - 1.0 - math.log(2.0)) / 2)
    adv = normalize_advantages(torch.tensor([1.0, 2.0, 3.0, 10.0]))
    assert float(adv.mean()) == pytest.approx(0.0, abs=1e-6)
    assert float(adv.std()) == pytest.approx(1.0, abs=1e-6)
    y = np.array([1.0, 2.0, 4.0])
    assert explained_variance(y, y) == pytest.approx(1.0)
    assert explained_variance(np.full(3, y.mean()), y) == pytest.approx(0.0)
    assert math.isnan(explained_variance(y, np.ones(3)))
    assert annealed_learning_rate(1e-3, 0.0) == 1e-3
    assert annealed_learning_rate(1e-3, 0.75) == pytest.approx(2.5e-4)
    assert annealed_learning_rate(1e-3, 2.0) == 0.0


def _counter_model() -> ActorCritic:
    """A model whose value is exactly the observation (the step index)."""
    model = ActorCritic(ModelConfig(arch="vanilla", obs_dim=1, action_dim=1))
    critic = nn.Linear(1, 1)
    with torch.no_grad():
        critic.weight.fill_(1.0)
        critic.bias.zero_()
    model.critic = critic
    return model


def _vec(mode: AutoresetMode, **kwargs: int) -> SyncVectorEnv:
    return SyncVectorEnv([lambda: CounterEnv(**kwargs) for _ in range(2)], autoreset_mode=mode)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_truncation_bootstraps_final_obs_value(mode: AutoresetMode) -> None:
    env = _vec(mode, length=3)
    model = _counter_model()
    state = RolloutState.start(env, seed=0)
    assert state.mode == (NEXT_STEP if mode == AutoresetMode.NEXT_STEP else SAME_STEP)
    buffer = RolloutBuffer.empty(8, 2, 1, 1)
    steps = collect_rollout(env, model, state, buffer)
    gamma = 0.9
    _adv, ret = compute_gae(
        buffer.rewards,
        buffer.values,
        buffer.next_values,
        buffer.terminations,
        buffer.episode_ends,
        gamma,
        1.0,
    )
    valid = buffer.valid[:, 0]
    obs = buffer.obs[:, 0, 0][valid]
    ends = buffer.episode_ends[:, 0][valid]
    # real transitions come from obs 0, 1, 2, 0, 1, 2, ...; the one from obs 2 truncates
    assert list(obs[:6]) == [0, 1, 2, 0, 1, 2]
    assert list(ends[:6]) == [False, False, True, False, False, True]
    assert not buffer.terminations.any()
    np.testing.assert_allclose(buffer.next_values[:, 0][valid][ends], 3.0)  # V(final obs)
    r = ret[:, 0][valid]
    np.testing.assert_allclose(r[2], 1 + gamma * 3.0, rtol=1e-6)
    np.testing.assert_allclose(r[1], 1 + gamma * (1 + gamma * 3.0), rtol=1e-6)
    if mode == AutoresetMode.NEXT_STEP:
        assert (~buffer.valid).sum() > 0 and steps == buffer.valid.sum()
        # autoreset steps carry no reward and no episode end
        assert not buffer.rewards[~buffer.valid].any()
    else:
        assert buffer.valid.all() and steps == 16
    assert len(state.episodes) == 2 * (int(valid.sum()) // 3)
    assert all(ep.length == 3 and ep.episode_return == 3.0 for ep in state.episodes)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_termination_never_bootstraps(mode: AutoresetMode) -> None:
    env = _vec(mode, length=10, terminate_at=3)
    model = _counter_model()
    state = RolloutState.start(env, seed=0)
    buffer = RolloutBuffer.empty(8, 2, 1, 1)
    collect_rollout(env, model, state, buffer)
    _, ret = compute_gae(
        buffer.rewards,
        buffer.values,
        buffer.next_values,
        buffer.terminations,
        buffer.episode_ends,
        0.9,
        1.0,
    )
    term = buffer.terminations & buffer.valid
    assert term.any()
    np.testing.assert_allclose(ret[term], 1.0)  # just the reward; V(obs=3) never used


def test_autoreset_mode_detection() -> None:
    env = gym.make_vec("Pendulum-v1", num_envs=2, vectorization_mode="sync")
    assert autoreset_mode(env) == NEXT_STEP


def _train_point_goal(seed: int, updates: int) -> tuple[ActorCritic, list[float]]:
    torch.manual_seed(seed)
    config = PPOConfig(num_envs=8, num_steps=64, learning_rate=3e-3, update_epochs=4)
    env = SyncVectorEnv([lambda: PointGoalEnv() for _ in range(config.num_envs)])
    model = ActorCritic(ModelConfig(arch="vanilla", obs_dim=2, action_dim=1, init_log_std=0.0))
    model.train()
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate, eps=1e-5)
    state = RolloutState.start(env, seed=seed)
    buffer = RolloutBuffer.empty(config.num_steps, config.num_envs, 2, 1)
    rng = np.random.default_rng(seed)
    success: list[float] = []
    for _ in range(updates):
        state.episodes.clear()
        collect_rollout(env, model, state, buffer)
        adv, ret = compute_gae(
            buffer.rewards,
            buffer.values,
            buffer.next_values,
            buffer.terminations,
            buffer.episode_ends,
            config.gamma,
            config.gae_lambda,
        )
        ppo_update(model, optimizer, buffer, adv, ret, config, rng)
        success.append(float(np.mean([ep.outcome == 1 for ep in state.episodes])))
    return model, success


def test_ppo_learns_point_goal() -> None:
    model, success = _train_point_goal(seed=0, updates=25)
    # deterministic policy: move towards the goal from both sides
    with torch.no_grad():
        actions = model.policy_module()(torch.tensor([[0.8, 0.0], [-0.8, 0.0]]))
    assert actions[0, 0] > 0.3 and actions[1, 0] < -0.3
    assert np.mean(success[-3:]) > 0.9, success
