"""The simulator's speed paths give exactly what the plain paths give.

* start/goal sampling's compiled line-of-sight and via-waypoint kernels vs their numpy versions;
* the narrow phase's callback-free Chipmunk query vs ``Space.shape_query``;
* worlds sharing one pymunk space per layout vs worlds with a space of their own;
* the batched sectors (one gather, shortcut rows) vs the contract's per-scan path, on batches
  that mix shortcut rows with rows holding every kind of invalid reading.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapless.runtime.contract import SectorSpec, compute_sectors, compute_sectors_batch
from mapless.sim import sampling
from mapless.sim.scenarios import paper_layout, procedural_layout

pytest.importorskip("numba", reason="numba (the sim extra) is not installed")


def _segments(layout: object, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    x0, y0, x1, y1 = layout.bounds  # type: ignore[attr-defined]
    rng = np.random.default_rng(seed)
    lo, hi = [x0 - 0.5, y0 - 0.5], [x1 + 0.5, y1 + 0.5]
    a = rng.uniform(lo, hi, (n, 2))
    b = rng.uniform(lo, hi, (n, 2))
    b[::2] = a[::2] + rng.normal(0.0, 0.4, (n // 2 + n % 2, 2))  # short ones too
    return a, b


@pytest.mark.parametrize("layout", [paper_layout(), procedural_layout(3)], ids=lambda x: x.name)
def test_compiled_line_of_sight_equals_numpy(
    layout: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    clear = layout.clear(0.16)  # type: ignore[attr-defined]
    a, b = _segments(layout, 3000, 0)
    answers = {}
    for kernel in ("numpy", "numba"):
        monkeypatch.setenv("MAPLESS_SIM_KERNEL", kernel)
        one = [sampling.line_of_sight(clear, layout, a[k], b[k]) for k in range(len(a))]  # type: ignore[arg-type]
        many = [
            sampling.line_of_sight_many(clear, layout, a[k : k + 32], b[k : k + 32])  # type: ignore[arg-type]
            for k in range(0, len(a), 32)
        ]
        answers[kernel] = (np.array(one), np.concatenate(many))
    assert np.array_equal(answers["numpy"][0], answers["numba"][0])
    assert np.array_equal(answers["numpy"][1], answers["numba"][1])
    assert 0.05 < answers["numpy"][0].mean() < 0.95  # both answers occur


def test_compiled_waypoints_and_path_test_equal_numpy(monkeypatch: pytest.MonkeyPatch) -> None:
    layout = paper_layout()
    sampler = sampling.StartGoalSampler(layout, 0.11, sampling.GoalSpec())
    centers = sampler.centers
    rng = np.random.default_rng(1)
    accepted = 0
    for _ in range(400):
        start = centers[rng.integers(len(centers))] + rng.uniform(-0.02, 0.02, 2)
        goal = centers[rng.integers(len(centers))] + rng.uniform(-0.02, 0.02, 2)
        budget = 1.5 * math.hypot(*(goal - start)) * rng.uniform(0.7, 1.3)
        out = {}
        for kernel in ("numpy", "numba"):
            monkeypatch.setenv("MAPLESS_SIM_KERNEL", kernel)
            out[kernel] = (
                sampler.waypoints(start, goal, budget),
                sampler.path_bound_ok(start, goal),
            )
        np.testing.assert_array_equal(out["numpy"][0], out["numba"][0])
        assert out["numpy"][1] == out["numba"][1]
        accepted += out["numba"][1]
    assert 0 < accepted < 400


def test_callback_free_query_equals_shape_query() -> None:
    from mapless.sim.collisions import shape_overlaps
    from mapless.sim.env import make_env

    env = make_env("paper")
    env.reset(seed=0)
    world = env.sim.worlds[0]
    assert world is not None
    x0, y0, x1, y1 = world.layout.bounds
    rng = np.random.default_rng(2)
    hits = 0
    for _ in range(2000):
        world.body.position = (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
        world.body.angle = float(rng.uniform(-math.pi, math.pi))
        expected = bool(world.space.shape_query(world.shape))
        assert shape_overlaps(world.space, world.shape) == expected
        hits += expected
    assert 50 < hits < 1950


def test_envs_on_one_layout_share_one_space_and_moving_obstacles_get_their_own() -> None:
    from mapless.sim.env import make_vec_env

    venv = make_vec_env("paper", num_envs=3)
    venv.reset(seed=0)
    spaces = {id(w.space) for w in venv.sim.worlds if w is not None}
    assert len(spaces) == 1
    venv.close()
    venv = make_vec_env("paper", num_envs=3, moving_obstacles=1)
    venv.reset(seed=0)
    spaces = {id(w.space) for w in venv.sim.worlds if w is not None}
    assert len(spaces) == 3
    venv.close()


def test_shared_space_episodes_equal_own_space_episodes(monkeypatch: pytest.MonkeyPatch) -> None:
    """The same seeds and actions give the same steps whether the worlds share the layout's
    space or each build their own (as before the shared spaces)."""
    from mapless.sim import world as world_module
    from mapless.sim.env import make_vec_env

    def run() -> list[np.ndarray]:
        venv = make_vec_env("paper", num_envs=4)
        obs, _ = venv.reset(seed=5)
        rng = np.random.default_rng(3)
        out = [obs]
        for _ in range(150):
            obs, rew, term, trunc, _ = venv.step(rng.uniform(-0.3, 1.0, (4, 2)))
            out += [obs, rew, term, trunc]
        venv.close()
        return out

    shared = run()
    monkeypatch.setattr(world_module.WorldGeometry, "shares", lambda self, layout: False)
    own = run()
    assert any(np.any(x) for x in own[3::4])  # at least one episode ended
    for a, b in zip(shared, own, strict=True):
        np.testing.assert_array_equal(a, b)


def test_batched_sectors_with_mixed_rows_equal_the_per_scan_path() -> None:
    rng = np.random.default_rng(4)
    n, beams = 64, 360
    angle_min, inc = 0.0, 2 * math.pi / beams
    spec = SectorSpec()
    ranges = rng.uniform(0.13, 3.4, (n, beams)).astype(np.float32)
    ranges[rng.random((n, beams)) < 0.2] = np.inf  # shortcut rows: valid or +inf
    specials = [np.nan, -np.inf, 0.05, 7.0, -1.0, 3.499]
    for row in range(0, n, 3):  # every third row: some invalid readings
        cols = rng.integers(0, beams, 4)
        ranges[row, cols] = rng.choice(specials, 4)
    ranges[1, :] = np.nan  # a blind row
    ranges[2, :] = 9.0  # every reading above range_max
    ranges[4, :90] = -np.inf
    batch = compute_sectors_batch(ranges, angle_min, inc, 0.12, 3.5, spec)

    class Scan:
        angle_min = 0.0
        angle_increment = inc
        range_min = 0.12
        range_max = 3.5

    for i in range(n):
        scan = Scan()
        scan.ranges = ranges[i]  # type: ignore[attr-defined]
        one = compute_sectors(scan, spec)  # type: ignore[arg-type]
        np.testing.assert_array_equal(batch.distances[i], one.distances, err_msg=f"row {i}")
        np.testing.assert_array_equal(batch.blind[i], one.blind, err_msg=f"row {i}")
        assert bool(batch.fault[i]) == one.fault
    assert batch.fault[1] and batch.fault[2] and not batch.fault[0]
