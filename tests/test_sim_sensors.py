"""Sensor profiles, mount yaw and moving obstacles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapless.sim.env import make_env
from mapless.sim.errors import SimError
from mapless.sim.sensors import GENERIC_180, LDS01, SENSOR_PROFILES, get_sensor


def test_profiles_have_their_published_geometry() -> None:
    assert (LDS01.n_beams, LDS01.range_min_m, LDS01.range_max_m, LDS01.rate_hz) == (
        360, 0.12, 3.5, 5.0,
    )  # fmt: skip
    assert LDS01.angle_min_rad == 0.0
    assert LDS01.angle_increment_rad * 360 == pytest.approx(2 * math.pi)
    assert GENERIC_180.angle_min_rad == pytest.approx(-math.pi / 2)
    assert GENERIC_180.angle_max_rad == pytest.approx(math.pi / 2)
    assert set(SENSOR_PROFILES) >= {"lds01", "lds01_frontal", "generic_180"}
    custom = get_sensor({"name": "lds01", "n_beams": 720, "angle_increment_rad": math.pi / 360})
    assert custom.n_beams == 720 and custom.range_max_m == 3.5
    with pytest.raises(SimError, match="span more than 360"):
        get_sensor({"n_beams": 400})
    with pytest.raises(SimError, match="unknown sensor fields"):
        get_sensor({"fov": 3.0})


def test_generic_180_scan_shape_and_range() -> None:
    env = make_env("paper", sensor="generic_180")
    obs, _ = env.reset(seed=0)
    ranges = env.sim.ranges[0]
    assert ranges.shape == (512,) and obs.shape == (14,)
    finite = ranges[np.isfinite(ranges)]
    assert finite.size and finite.max() <= 5.6


def test_backwards_mounted_lidar_gives_the_same_sectors() -> None:
    """A LiDAR mounted with yaw π: the contract's mount yaw turns its beams back to front."""
    front = make_env("paper", sensor="lds01")
    back = make_env("paper", sensor={"name": "lds01", "mount_yaw_rad": math.pi})
    o1, _ = front.reset(seed=4)
    o2, _ = back.reset(seed=4)
    np.testing.assert_allclose(o1, o2, atol=2e-5)
    r1, r2 = front.sim.ranges[0], back.sim.ranges[0]
    np.testing.assert_allclose(np.roll(r1, -180), r2, atol=2e-5)  # the raw scan is rotated


def test_moving_obstacles_move_are_seen_and_collide() -> None:
    env = make_env("easy", moving_obstacles=3, moving_obstacle_speed_mps=0.3, max_steps=400)
    env.reset(seed=2)
    sim = env.sim
    assert sim.mov_pos[0].shape == (3, 2)
    scans = []
    path = np.zeros(3)
    for _ in range(10):
        before = sim.mov_pos[0].copy()
        env.step(np.zeros(2, np.float32))
        path += np.hypot(*(sim.mov_pos[0] - before).T)
        scans.append(sim.ranges[0].copy())
    # 2 s at 0.3 m/s; a reflection at a patrol end shortens a step's displacement
    assert np.all(path > 0.4) and np.all(path <= 0.6 + 1e-9)
    assert not np.array_equal(scans[0], scans[-1])  # the standing robot sees them move
    # put obstacle 0 on a patrol through the standing robot: it must hit the robot's front
    env = make_env(
        "easy",
        moving_obstacles=1,
        moving_obstacle_speed_mps=0.3,
        start=(0.0, 0.0, 0.0),
        goal=(-2.0, -2.0),
    )
    env.reset(seed=0)
    sim = env.sim
    sim.world.mov_a[0, 0] = (1.2, 0.0)
    sim.world.mov_b[0, 0] = (-1.2, 0.0)
    sim.world.mov_len[0, 0] = 2.4
    sim.world.mov_s[0, 0] = 0.0
    sim.world.mov_dir[0, 0] = 1.0
    sim.world.update_moving_pos(np.array([0]))
    for k in range(40):  # noqa: B007 (k is the step count after the loop)
        *_, term, _trunc, info = env.step(np.zeros(2, np.float32))
        if term:
            break
    assert term and info["collision"]
    # contact when the obstacle's edge reaches the footprint's front face (x = 0.038)
    gap = 1.2 - 0.15 - 0.038
    assert k + 1 == pytest.approx(gap / (0.3 * 0.2), abs=1.0)
    assert float(sim.mov_pos[0, 0, 0]) == pytest.approx(0.038 + 0.15, abs=0.07)
