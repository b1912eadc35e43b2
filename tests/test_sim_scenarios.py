"""Scenario validity: free starts and goals, reachable goals (checked by an independent grid
search), procedural train/test splits, and every shared map."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest
from conftest import MAPS, require_shared

from mapless.sim.core import circumscribed_radius
from mapless.sim.env import make_env
from mapless.sim.layout import Layout, point_segment_distance, points_in_polygons
from mapless.sim.scenarios import TEST_SEEDS, TRAIN_SEEDS, procedural_layout


def shortest_path_length(
    free: np.ndarray, layout: Layout, a: np.ndarray, b: np.ndarray, limit: float
) -> float:
    """A* (8-connected, metres) over cells where the robot centre may be; inf beyond limit."""
    res = layout.grid_res
    h, w = free.shape
    ra, ca = layout.world_to_cell(a)
    rb, cb = layout.world_to_cell(b)
    start, goal = (int(ra), int(ca)), (int(rb), int(cb))
    best = {start: 0.0}
    heap = [(0.0, 0.0, start)]
    moves = [
        (dr, dc, math.hypot(dr, dc) * res) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc
    ]
    while heap:
        _f, g, cell = heapq.heappop(heap)
        if cell == goal:
            return g
        if g > best.get(cell, math.inf):
            continue
        r, c = cell
        for dr, dc, cost in moves:
            nr, nc = r + dr, c + dc
            if not (0 <= nr < h and 0 <= nc < w) or not free[nr, nc]:
                continue
            ng = g + cost
            if ng > limit or ng >= best.get((nr, nc), math.inf):
                continue
            best[(nr, nc)] = ng
            hcost = math.hypot(nr - goal[0], nc - goal[1]) * res
            heapq.heappush(heap, (ng + hcost, ng, (nr, nc)))
    return math.inf


def footprint_clearance(layout: Layout, xy: np.ndarray) -> float:
    """Exact distance from a point to the nearest obstacle surface (polygons, circles, map)."""
    d = math.inf
    if layout.polygons:
        if points_in_polygons(xy[None], layout.polygons)[0]:
            return -1.0
        from mapless.sim.layout import polygon_edges

        d = min(d, float(point_segment_distance(xy[None], polygon_edges(layout.polygons)).min()))
    if len(layout.circles):
        c = layout.circles
        d = min(d, float((np.hypot(c[:, 0] - xy[0], c[:, 1] - xy[1]) - c[:, 2]).min()))
    if layout.edges_are_collision:
        d = min(d, float(point_segment_distance(xy[None], layout.edges).min()))
        r, c = layout.world_to_cell(xy)
        if not layout.free[r, c]:
            return -1.0
    return d


def check_episodes(scenario: str, n: int, seed: int, **config) -> None:
    env = make_env(scenario, **config)
    sim = env.sim
    radius = circumscribed_radius(sim.robot)
    for k in range(n):
        env.reset(seed=seed + k)
        layout = sim.worlds[0].layout
        start, goal = sim.pose[0].copy(), sim.goal[0].copy()
        for point in (start[:2], goal):
            assert footprint_clearance(layout, point) > radius, (scenario, k, point)
        d = float(np.hypot(*(goal - start[:2])))
        assert sim.goals.min_distance_m <= d <= sim.goals.max_distance_m
        # independent grid search over cells a disk of the robot's radius fits in
        free = layout.clear(radius)
        limit = sim.goals.max_path_ratio * d + 4 * layout.grid_res
        length = shortest_path_length(free, layout, start[:2], goal, limit)
        assert length <= limit, (scenario, k, d, length)
        # the pymunk footprint does not touch anything at the start
        w = sim.worlds[0]
        w.body.position = (float(start[0]), float(start[1]))
        w.body.angle = float(start[2])
        assert not w.space.shape_query(w.shape)


@pytest.mark.parametrize("scenario", ["paper", "easy"])
def test_room_scenarios_give_free_reachable_episodes(scenario: str) -> None:
    check_episodes(scenario, 12, seed=100)


@pytest.mark.parametrize("split", ["train", "test"])
def test_procedural_scenarios_give_free_reachable_episodes(split: str) -> None:
    check_episodes("procedural", 8, seed=300, split=split)


def test_paper_fixed_start_goal() -> None:
    env = make_env("paper", fixed_start_goal=True)
    env.reset(seed=1)
    a = (env.sim.pose[0].copy(), env.sim.goal[0].copy())
    env.reset(seed=2)
    assert np.array_equal(a[0], env.sim.pose[0]) and np.array_equal(a[1], env.sim.goal[0])


def test_procedural_layouts_are_seeded_and_splits_disjoint() -> None:
    assert set(TRAIN_SEEDS).isdisjoint(TEST_SEEDS)
    a, b = procedural_layout(11), procedural_layout(11)
    assert a is b  # cached, and deterministic:
    procedural_layout.cache_clear()
    c = procedural_layout(11)
    assert np.array_equal(a.edges, c.edges) and np.array_equal(a.circles, c.circles)
    assert not np.array_equal(procedural_layout(12).edges.shape, c.edges.shape) or not np.allclose(
        procedural_layout(12).edges[:4], c.edges[:4]
    )
    names = {"train": set(), "test": set()}
    for split in names:
        env = make_env("procedural", split=split)
        for k in range(6):
            env.reset(seed=k)
            names[split].add(env.sim.worlds[0].layout.name)
    seeds = {s: {int(n.rsplit("-", 1)[1]) for n in v} for s, v in names.items()}
    assert all(x in TRAIN_SEEDS for x in seeds["train"])
    assert all(x in TEST_SEEDS for x in seeds["test"])
    assert len(seeds["train"]) > 1  # layouts vary between episodes


def test_procedural_layouts_have_rooms_doors_and_clutter() -> None:
    layouts = [procedural_layout(s) for s in range(10)]
    assert all(len(lay.polygons) > 4 for lay in layouts)  # more than the four outer walls
    assert sum(len(lay.circles) for lay in layouts) > 0


@pytest.mark.parametrize("name", sorted(MAPS))
def test_each_shared_map_loads_and_yields_valid_episodes(name: str) -> None:
    path = require_shared(MAPS[name])
    check_episodes("map", 3, seed=7, map_yaml=str(path))
    env = make_env("map", map_yaml=str(path))
    env.reset(seed=1)
    for _ in range(30):
        obs, _r, term, trunc, _ = env.step(np.array([0.5, 0.6], np.float32))
        assert np.isfinite(obs).all()
        if term or trunc:
            break


def test_episodes_per_layout_keeps_the_layout_for_that_many_episodes() -> None:
    env = make_env("procedural", episodes_per_layout=3)
    env.reset(seed=5)
    names = [env.sim.worlds[0].layout.name]
    starts = [env.sim.pose[0].copy()]
    for _ in range(5):
        env.reset()
        names.append(env.sim.worlds[0].layout.name)
        starts.append(env.sim.pose[0].copy())
    assert names[0] == names[1] == names[2] != names[3]
    assert names[3] == names[4] == names[5]
    assert not np.array_equal(starts[0], starts[1])  # new start and goal each episode
