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


@pytest.mark.parametrize("radius", [0.184, 0.3])
def test_compiled_clear_grid_marks_the_cells_of_the_numpy_stamps(
    radius: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Layout.clear through sim/gridkernels.py equals the per-obstacle numpy stamps exactly
    (polygons and circles, cells on both sides of every inflated boundary)."""
    import dataclasses

    from mapless.sim.scenarios import easy_layout

    layouts = [paper_layout(), easy_layout(), *(procedural_layout(s) for s in (3, 11, 1_000_007))]
    for layout in layouts:
        grids = {}
        for kernel in ("numpy", "numba"):
            monkeypatch.setenv("MAPLESS_SIM_KERNEL", kernel)
            fresh = dataclasses.replace(layout, _clear_cache={})  # nothing cached
            grids[kernel] = fresh.clear(radius)
        assert np.array_equal(grids["numpy"], grids["numba"]), layout.name
        assert 0.2 < grids["numba"].mean() < 0.95  # obstacles removed cells, free space stays


def test_sampler_centres_are_the_layout_cell_centres() -> None:
    layout = procedural_layout(5)
    sampler = sampling.StartGoalSampler(layout, 0.134, sampling.GoalSpec())
    expected = layout.cell_centers().reshape(-1, 2)[sampler.clear_idx]
    assert np.array_equal(sampler.centers, expected)


def _randomized_sims(n: int, options: dict) -> tuple:
    """Two identically seeded simulators with the given randomization (numba on both)."""
    from mapless.sim.config import SimConfig
    from mapless.sim.core import BatchSim

    sims = []
    for _ in range(2):
        sim = BatchSim(SimConfig.from_kwargs("paper", randomization=options), n)
        for i in range(n):
            sim.seed_env(i, np.random.default_rng(100 + i))
        sims.append(sim)
    return tuple(sims)


@pytest.mark.parametrize("dropout_value", ["nan", "inf", "zero"])
def test_compiled_sensor_model_equals_the_array_code(dropout_value: str) -> None:
    """The randomized sensor model (clip, bias, noise, range limit, dropout) of
    sim/randkernels.py gives the float32 bits of the numpy version."""
    options = {
        "range_noise_std_m": 0.05,
        "range_bias_max_m": 0.05,
        "dropout_prob": 0.1,
        "dropout_value": dropout_value,
        "max_range_clip_min_m": 1.0,
    }
    n, rng = 6, np.random.default_rng(8)
    compiled, plain = _randomized_sims(n, options)
    plain.sensing.compiled = False
    for sim in (compiled, plain):
        sim.sensing.range_clip[:] = np.linspace(1.0, 3.5, n)
        sim.sensing.range_bias[:] = np.linspace(-0.05, 0.05, n)
    beams = compiled.sensor.n_beams
    envs = np.arange(n)
    for step in range(40):  # past the noise streams' refills
        ranges = rng.uniform(0.0, 4.0, (n, beams)).astype(np.float32)
        ranges[:, ::17] = np.inf
        ranges[:, 5::23] = 0.001  # noise pushes some below zero
        sub = envs if step % 2 else envs[[1, 4]]  # all envs and a reset's subset
        a = compiled.sensing.sensor_model(ranges[sub].copy(), sub)
        b = plain.sensing.sensor_model(ranges[sub].copy(), sub)
        assert a.dtype == b.dtype == np.float32
        np.testing.assert_array_equal(a, b)
    assert np.isinf(a).any() and (a == 0).any()  # the range limit and max(r, 0) both acted
    assert np.isnan(a).any() == (dropout_value == "nan")


@pytest.mark.parametrize("odom_is_truth", [False, True])
def test_compiled_noisy_motion_equals_the_array_code(odom_is_truth: bool) -> None:
    """Wheel noise, slip and scaled robots: the kernel of sim/randkernels.py against the
    numpy motion model (true poses, odometry, speeds, wheels)."""
    from mapless.runtime.profiles import load_profile
    from mapless.sim.motion import Motion

    robot = load_profile("turtlebot3_burger")
    n, k = 48, 4
    rng = np.random.default_rng(9)
    motions = [Motion(robot, n, odom_is_truth=odom_is_truth, wheel_noise=True) for _ in range(2)]
    motions[1].compiled = False
    for i in range(n):
        scale = 1.0 if odom_is_truth else float(rng.uniform(0.95, 1.05))
        for m in motions:
            m.set_robot(i, robot.scaled(scale), 0.14 * scale)
    for _ in range(4):
        wheels = rng.uniform(-0.22, 0.22, (n, 2))
        pose = np.column_stack([rng.uniform(-3, 3, (n, 2)), rng.uniform(-math.pi, math.pi, n)])
        odom = pose + (0.0 if odom_is_truth else rng.normal(0, 0.05, (n, 3)))
        radps = rng.uniform(-8.0, 8.0, (n, 2))
        dt = 0.2 * (1.0 + rng.uniform(-0.1, 0.1, n))
        dts = dt / k
        t = (np.arange(k + 1, dtype=np.float64)[:, None] * dts[None, :])[..., None]
        noise_f = (1.0 + 0.05 * rng.standard_normal((n, 2), dtype=np.float32)).astype(np.float32)
        slip = np.zeros((n, 2)) if odom_is_truth else 0.05 * rng.random((n, 2), np.float32)
        out = [m.substeps(wheels, pose, odom, radps, dt, dts, t, noise_f, slip) for m in motions]
        (
            (end_k, poses_k, odoms_k, speeds_k, *_, vt_k, wt_k),
            (end, poses, odoms, speeds, *_, vt, wt),
        ) = out
        for got, want in ((end_k, end), (poses_k, poses), (odoms_k, odoms), (vt_k, vt), (wt_k, wt)):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        if odom_is_truth:
            assert speeds_k is None and speeds is None and odoms_k is poses_k
        else:
            np.testing.assert_allclose(speeds_k, speeds, rtol=0, atol=1e-12)
            assert np.abs(odoms_k[-1] - poses_k[-1]).max() > 1e-3  # slip: odometry drifts


def test_coarsen_is_the_block_minimum_and_coarse_grids_are_shared() -> None:
    rng = np.random.default_rng(12)
    for _ in range(200):
        h, w = (int(v) for v in rng.integers(1, 50, 2))
        factor = int(rng.integers(1, 6))
        grid = rng.random((h, w)) < rng.uniform(0.6, 0.99)
        hh, ww = h // factor, w // factor
        blocks = grid[: hh * factor, : ww * factor].reshape(hh, factor, ww, factor)
        expected = blocks.all(axis=(1, 3)) if factor > 1 else grid
        assert np.array_equal(sampling.coarsen(grid, factor), expected), (h, w, factor)
    layout = procedural_layout(21)
    clear = layout.clear(0.184)
    first = sampling.coarse_clear(clear, 2)
    assert sampling.coarse_clear(layout.clear(0.184), 2) is first  # one grid per layout
    assert not first.flags.writeable and np.array_equal(first, sampling.coarsen(clear, 2))
