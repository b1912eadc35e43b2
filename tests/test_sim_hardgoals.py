"""Hard-case start/goal sampling (sim/hardgoals.py): the class it promises, reachability, the
fraction of hard episodes, and that evaluation episodes are drawn exactly as before."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapless.sim.config import SimConfig
from mapless.sim.errors import SimError
from mapless.sim.geodesic import distance_at, goal_field
from mapless.sim.hardgoals import path_ratio, sample_hard
from mapless.sim.layout import polygon_layout, walls_around
from mapless.sim.sampling import GoalSpec, StartGoalSampler, line_of_sight
from mapless.sim.scenarios import TEST_SEEDS, TRAIN_SEEDS, procedural_layout
from mapless.train.config import TrainConfig
from mapless.train.recipes import recipe_config
from mapless.train.trainer import _env_kwargs

RADIUS = 0.13  # about the simulator's clearance radius of the burger (+ margin)
GOALS = GoalSpec()


def sampler_for(layout_seed: int) -> StartGoalSampler:
    return StartGoalSampler(procedural_layout(layout_seed), RADIUS, GOALS)


@settings(max_examples=40, deadline=None)
@given(
    layout_seed=st.integers(TRAIN_SEEDS.start, TRAIN_SEEDS.stop - 1),
    seed=st.integers(0, 2**32 - 1),
    min_ratio=st.sampled_from([1.1, 1.2, 1.3]),
)
def test_hard_pairs_meet_their_class_and_stay_reachable(
    layout_seed: int, seed: int, min_ratio: float
) -> None:
    sampler = sampler_for(layout_seed)
    pair = sample_hard(sampler, np.random.default_rng(seed), min_ratio)
    if pair is None:  # a layout without such pairs near the drawn starts: uniform fallback
        return
    start, goal = pair
    s, g = start[:2], goal
    d = math.hypot(*(g - s))
    # the uniform sampler's rules: clear start and goal, distance range, reachability
    assert sampler.is_clear(s) and sampler.is_clear(g)
    assert GOALS.min_distance_m <= d <= GOALS.max_distance_m
    assert -math.pi <= start[2] <= math.pi
    assert sampler.path_bound_ok(s, g)
    # the hard class: out of line of sight, path ratio at least min_ratio (seen from the start)
    assert not line_of_sight(sampler.clear, sampler.layout, s, g)
    from_start = goal_field(sampler.layout, s, sampler.radius)
    assert from_start is not None
    assert distance_at(from_start, float(g[0]), float(g[1])) / d >= min_ratio
    # the reward's field (around the goal) agrees: reachable, a detour, not beyond the bound
    around_goal = goal_field(sampler.layout, g, sampler.radius)
    assert around_goal is not None
    ratio = path_ratio(around_goal, s, g)
    assert np.isfinite(ratio)
    assert min_ratio - 0.1 <= ratio <= GOALS.max_path_ratio + 0.1


def test_hard_pairs_are_found_in_most_procedural_layouts() -> None:
    found = sum(
        sample_hard(sampler_for(seed), np.random.default_rng(seed), 1.2) is not None
        for seed in range(20)
    )
    assert found >= 16, found


def test_an_open_room_has_no_hard_pairs_and_falls_back_to_uniform() -> None:
    bounds = (-2.5, -2.5, 2.5, 2.5)
    empty = polygon_layout("empty", bounds, walls_around(bounds), np.zeros((0, 3)))
    sampler = StartGoalSampler(empty, RADIUS, GoalSpec(0.8, 2.0))
    assert all(sample_hard(sampler, np.random.default_rng(s), 1.2) is None for s in range(5))
    # the paper's easy room (two pillars) in the simulator: hard episodes where they exist,
    # uniform ones otherwise; every reset succeeds
    from mapless.sim.env import make_vec_env

    env = make_vec_env("easy", num_envs=4, hard_goal_fraction=1.0)
    obs, _ = env.reset(seed=7)
    assert np.isfinite(obs).all()
    env.close()


def pairs(config: SimConfig, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    from mapless.sim.env import NavVecEnv

    env = NavVecEnv(n, config)
    env.reset(seed=seed)
    sim = env.sim
    names = [sim.world.worlds[i].layout.name for i in range(n)]
    out = sim.pose[:, :2].copy(), sim.goal.copy(), names
    env.close()
    return out


def hard_fraction(config: SimConfig, n: int, seed: int) -> float:
    """The fraction of the first episodes of ``n`` envs that are in the hard class (ratio 1.2)."""
    from mapless.sim.env import NavVecEnv

    env = NavVecEnv(n, config)
    env.reset(seed=seed)
    sim = env.sim
    hard = 0
    for i in range(n):
        sampler = sim.world.worlds[i].sampler
        s, g = sim.pose[i, :2], sim.goal[i]
        f = goal_field(sampler.layout, s, sampler.radius)
        assert f is not None
        ratio = distance_at(f, float(g[0]), float(g[1])) / math.hypot(*(g - s))
        hard += ratio >= 1.2 and not line_of_sight(sampler.clear, sampler.layout, s, g)
    env.close()
    return hard / n


def test_the_fraction_of_hard_episodes_follows_the_option() -> None:
    base = SimConfig(scenario="procedural", reward="geodesic")
    uniform = hard_fraction(base, 48, 11)
    hard = hard_fraction(SimConfig(scenario="procedural", hard_goal_fraction=0.6), 48, 11)
    assert uniform < 0.3, uniform  # about 12% of the training split's uniform draws
    assert hard > 0.5, hard
    assert hard > uniform + 0.3


def test_the_layouts_and_the_other_episodes_are_unchanged() -> None:
    base = pairs(SimConfig(scenario="procedural"), 32, 5)
    mixed = pairs(SimConfig(scenario="procedural", hard_goal_fraction=0.5), 32, 5)
    assert base[2] == mixed[2]  # the layout stream does not depend on the option
    same = np.all(base[0] == mixed[0], axis=1) & np.all(base[1] == mixed[1], axis=1)
    assert 0 < same.sum() < 32  # the episodes not drawn hard keep their uniform pair


def test_heldout_episodes_never_reach_the_hard_sampler(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without the option (what evaluation builds) reset never calls the hard-case sampler and
    draws its pairs from the episode's start/goal generator, as before the option existed."""
    import mapless.sim.core as core

    def refuse(*args: object) -> None:
        raise AssertionError("hard-case sampler called without the option")

    heldout = SimConfig(scenario="procedural", split="test")
    reference = pairs(heldout, 16, TEST_SEEDS.start)
    monkeypatch.setattr(core, "sample_hard", refuse)
    starts, goals, names = pairs(heldout, 16, TEST_SEEDS.start)
    assert all(int(n.split("-")[1]) in TEST_SEEDS for n in names)
    np.testing.assert_array_equal(starts, reference[0])
    np.testing.assert_array_equal(goals, reference[1])
    with pytest.raises(AssertionError, match="hard-case sampler called"):
        pairs(SimConfig(scenario="procedural", split="test", hard_goal_fraction=1.0), 4, 1)


def test_only_the_training_envs_get_the_option() -> None:
    config = TrainConfig(scenario="procedural", hard_goal_fraction=0.4)
    assert _env_kwargs(config)["hard_goal_fraction"] == 0.4
    assert "hard_goal_fraction" not in _env_kwargs(config, training=False)
    assert _env_kwargs(config, training=False) == _env_kwargs(
        TrainConfig(scenario="procedural"), training=False
    )
    assert "hard_goal_fraction" not in _env_kwargs(recipe_config("transfer"), training=False)


def test_bad_options_are_refused() -> None:
    with pytest.raises(SimError, match="hard_goal_fraction"):
        SimConfig(scenario="procedural", hard_goal_fraction=1.5)
    with pytest.raises(SimError, match="hard_min_path_ratio"):
        SimConfig(scenario="procedural", hard_min_path_ratio=2.0)
