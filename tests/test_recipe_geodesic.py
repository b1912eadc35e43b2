"""The geodesic goal distance (sim/geodesic.py) and the rewards built on it (sim/rewards.py)."""

from __future__ import annotations

import numpy as np
import pytest

from mapless.sim.config import SimConfig
from mapless.sim.core import BatchSim
from mapless.sim.geodesic import clear_grid, goal_field
from mapless.sim.layout import box, polygon_layout, walls_around
from mapless.sim.rewards import GEODESIC_REWARDS, REWARDS, RewardInputs, get_reward
from mapless.sim.sampling import wavefront
from mapless.sim.scenarios import procedural_layout

RADIUS = 0.105


def two_rooms():
    """A 6 × 3 m box split at x = 0 by a wall with a 1 m door at y ∈ [0.5, 1.5]."""
    bounds = (-3.0, -1.5, 3.0, 1.5)
    polys = [*walls_around(bounds), box(0.0, -0.5, 0.1, 2.0)]
    return polygon_layout("two-rooms", bounds, polys, np.zeros((0, 3)))


def test_field_equals_the_wavefront_lengths() -> None:
    layout = procedural_layout(1_000_005)
    f = goal_field(layout, (2.0, -2.0), RADIUS)
    assert f is not None
    free, _ = clear_grid(layout, RADIUS)
    goal_cell = np.unravel_index(np.nanargmin(f.lengths), f.lengths.shape)
    ref = wavefront(free, (int(goal_cell[0]), int(goal_cell[1])), 1e9)
    assert (np.isfinite(ref) == np.isfinite(f.lengths)).all()
    finite = np.isfinite(ref)
    np.testing.assert_allclose(f.lengths[finite], ref[finite], atol=1e-9)


def test_goal_behind_a_wall_is_farther_than_the_straight_line() -> None:
    layout = two_rooms()
    goal = np.array([1.0, -1.0])
    f = goal_field(layout, goal, RADIUS)
    assert f is not None
    here = np.array([-1.0, -1.0])  # 2 m away through the wall; the way round is via the door
    straight = float(np.hypot(*(goal - here)))
    way_round = 2 * float(np.hypot(1.0, 1.6))  # round the wall's end (0, 0.5) at the robot radius
    assert f.distance(here) > 1.5 * straight
    # 8-connected lengths overestimate by up to 8% (octile), the grid adds the inflation
    assert way_round < f.distance(here) < 1.2 * way_round
    # in the open, near the goal, it is the straight line
    assert f.distance(goal + np.array([0.5, 0.3])) == pytest.approx(np.hypot(0.5, 0.3), abs=0.12)
    # a step towards the door (away from the goal in a straight line) is geodesic progress
    step = np.array([0.0, 0.05])
    assert f.distance(here + step) < f.distance(here)
    assert np.hypot(*(goal - here - step)) > straight


def test_geodesic_reward_pays_for_the_detour() -> None:
    n = 2
    base = dict(
        prev_distance=np.full(n, 2.0),
        distance=np.full(n, 2.01),  # straight line: a little farther
        reached=np.zeros(n, bool),
        collided=np.zeros(n, bool),
        timed_out=np.zeros(n, bool),
        steps=np.ones(n, np.int64),
        max_steps=300,
        min_range=np.full(n, 2.0),
        step_length=0.044,
    )
    shaped = get_reward("shaped")(RewardInputs(**base))  # type: ignore[arg-type]
    geo_in = RewardInputs(
        **base,  # type: ignore[arg-type]
        prev_geodesic=np.array([4.5, 4.5]),
        geodesic=np.array([4.46, np.nan]),  # env 1 unknown: falls back to the straight line
    )
    geo = get_reward("geodesic")(geo_in)
    assert (shaped < 0).all()
    assert geo[0] > 0
    assert geo[1] == pytest.approx(shaped[1])
    # terminal terms as in the shaped reward
    done = RewardInputs(**{**base, "reached": np.array([True, False])})  # type: ignore[arg-type]
    assert get_reward("geodesic")(done)[0] == get_reward("shaped")(done)[0]
    assert GEODESIC_REWARDS <= set(REWARDS)


@pytest.mark.parametrize("reward", sorted(GEODESIC_REWARDS))
def test_simulator_feeds_the_geodesic_reward(reward: str) -> None:
    sim = BatchSim(SimConfig(scenario="procedural", reward=reward, sensor="lds01_frontal"), 4)
    for i in range(4):
        sim.seed_env(i, np.random.default_rng(i))
    sim.reset_envs(np.arange(4))
    assert np.isfinite(sim.geo_distance).all()
    # the shortest path is never shorter than the straight line (less the grid's slack)
    assert (sim.geo_distance >= sim.distance - 0.15).all()
    for _ in range(5):
        _, r, *_ = sim.step(np.tile([0.3, 0.3], (4, 1)))
        assert np.isfinite(r).all()
    # the paper's and the default rewards do not compute it
    plain = BatchSim(SimConfig(scenario="procedural", sensor="lds01_frontal"), 1)
    assert not plain.geodesic
