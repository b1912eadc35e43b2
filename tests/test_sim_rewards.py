"""Reward functions: golden values for every term."""

from __future__ import annotations

import numpy as np
import pytest

from mapless.sim.errors import SimError
from mapless.sim.rewards import RewardInputs, get_reward, paper_reward, shaped_reward

STEP = 0.22 * 0.2  # Burger max speed × control period


def inputs(**kw: object) -> RewardInputs:
    base = dict(
        prev_distance=np.array([3.0]),
        distance=np.array([3.0 - STEP]),
        reached=np.array([False]),
        collided=np.array([False]),
        timed_out=np.array([False]),
        steps=np.array([10]),
        max_steps=300,
        min_range=np.array([2.0]),
        step_length=STEP,
    )
    base.update(kw)
    return RewardInputs(**base)  # type: ignore[arg-type]


def test_paper_reward_terms() -> None:
    assert paper_reward(inputs())[0] == pytest.approx(10 * STEP)
    goal = inputs(reached=np.array([True]), distance=np.array([0.1]), steps=np.array([60]))
    assert paper_reward(goal)[0] == pytest.approx(500 + 500 * (1 - 60 / 300))
    crash = inputs(collided=np.array([True]), distance=np.array([2.0]))
    assert paper_reward(crash)[0] == pytest.approx(-200 - 10 * 2.0)
    late = inputs(timed_out=np.array([True]), distance=np.array([1.5]), steps=np.array([300]))
    assert paper_reward(late)[0] == pytest.approx(-400 - 10 * 1.5)
    # shorter episodes earn a larger goal bonus
    fast = inputs(reached=np.array([True]), steps=np.array([30]))
    assert paper_reward(fast)[0] > paper_reward(goal)[0]


def test_shaped_reward_terms() -> None:
    full_speed = shaped_reward(inputs())[0]
    assert full_speed == pytest.approx(0.1 - 0.005)
    backwards = shaped_reward(inputs(distance=np.array([3.0 + STEP])))[0]
    assert backwards == pytest.approx(-0.1 - 0.005)
    near = shaped_reward(inputs(min_range=np.array([0.15])))[0]
    assert near == pytest.approx(full_speed - 0.02 * 0.5)
    assert shaped_reward(inputs(reached=np.array([True])))[0] == 10.0
    assert shaped_reward(inputs(collided=np.array([True])))[0] == -10.0
    # a goal reached in the same step as a contact counts as the goal
    both = inputs(reached=np.array([True]), collided=np.array([True]))
    assert shaped_reward(both)[0] == 10.0 and paper_reward(both)[0] > 500


def test_rewards_by_name() -> None:
    assert get_reward("paper") is paper_reward and get_reward("shaped") is shaped_reward
    with pytest.raises(SimError, match="unknown reward"):
        get_reward("sparse")


def test_shaped_dense_keeps_the_first_weights() -> None:
    dense = get_reward("shaped_dense")
    assert dense(inputs())[0] == pytest.approx(1.0 - 0.01)
    assert shaped_reward(inputs())[0] == pytest.approx(0.1 - 0.005)  # default untouched
