"""Simulator physics: LiDAR ranges, kinematics and collisions against analytic answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from mapless.runtime.contract import compute_sectors_batch
from mapless.sim.env import make_env
from mapless.sim.raycast import FEW_WORLDS, cast_rays_padded
from mapless.sim.sensors import LDS01, LDS01_FRONTAL
from mapless.sim.world import FAR

EASY_WALL = 2.5  # the easy room's inner wall faces are at x, y = ±2.5
PILLARS = np.array([[1.6, 1.6, 0.12], [-1.6, -1.5, 0.12]])


def _analytic_easy_ranges(x: float, y: float, angles: np.ndarray) -> np.ndarray:
    """Ray → first surface in the easy room (walls ±2.5, two pillars), closed form."""
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (EASY_WALL - x) / c, np.where(c < 0, (-EASY_WALL - x) / c, np.inf))
        ty = np.where(s > 0, (EASY_WALL - y) / s, np.where(s < 0, (-EASY_WALL - y) / s, np.inf))
    t = np.minimum(tx, ty)
    for cx, cy, r in PILLARS:
        proj = (cx - x) * c + (cy - y) * s
        perp2 = (cx - x) ** 2 + (cy - y) ** 2 - proj**2
        hit = (perp2 <= r * r) & (proj > 0)
        t = np.where(hit, np.minimum(t, proj - np.sqrt(np.maximum(r * r - perp2, 0))), t)
    return np.where(t > LDS01.range_max_m, np.inf, t)


@pytest.mark.parametrize("pose", [(0.0, 0.0, 0.0), (0.4, -0.7, 1.1), (-1.0, 1.2, -2.5)])
def test_lidar_ranges_match_closed_form_in_known_room(pose: tuple[float, float, float]) -> None:
    env = make_env("easy", start=pose, goal=(2.0, -2.0))
    env.reset(seed=0)
    ranges = env.sim.ranges[0].astype(np.float64)
    expected = _analytic_easy_ranges(pose[0], pose[1], pose[2] + LDS01.beam_angles())
    assert np.array_equal(np.isinf(ranges), np.isinf(expected))
    finite = np.isfinite(expected)
    np.testing.assert_allclose(ranges[finite], expected[finite], atol=1e-5)
    # a corner is 3.54 m away from the centre: beyond the 3.5 m range, so "no return" (+inf)
    if pose == (0.0, 0.0, 0.0):
        assert math.isinf(ranges[135]) and math.isinf(ranges[315])
        assert ranges[0] == pytest.approx(2.5, abs=1e-6)
        assert ranges[45] == pytest.approx(math.hypot(1.6, 1.6) - 0.12, abs=1e-6)


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(-1.5, 1.5),
    y=st.floats(-1.5, 1.5),
    yaw=st.floats(-math.pi, math.pi),
    bx=st.floats(-1.0, 1.0),
    by=st.floats(-1.0, 1.0),
    w=st.floats(0.05, 0.8),
    h=st.floats(0.05, 0.8),
    rot=st.floats(0.0, math.pi),
)
@example(x=0.0, y=0.2, yaw=0.0, bx=1.0, by=0.0, w=0.5, h=0.5, rot=0.0)  # tangent beam
def test_raycaster_matches_brute_force(
    x: float, y: float, yaw: float, bx: float, by: float, w: float, h: float, rot: float
) -> None:
    """The simulator's raycaster equals testing every beam against every segment (two-sided),
    in both of its variants: one world (few numpy calls) and many worlds (compacting)."""
    from mapless.sim.layout import box, polygon_edges, walls_around

    polys = [*walls_around((-2.0, -2.0, 2.0, 2.0)), box(bx + 2.5, by, w, h, rot)]
    edges = polygon_edges(polys)
    n = 360
    inc = 2 * math.pi / n
    circles = np.array([[[bx, by, 0.2], [FAR, FAR, 0.0]]])  # with an unused (padding) slot
    segments = np.concatenate([edges, np.full((3, 4), FAR)])[None]  # and unused segments
    got = cast_rays_padded(np.array([[x, y]]), np.array([yaw]), n, inc, segments, circles)[0]
    # many worlds: the same scene in every world, plus an empty world
    m = FEW_WORLDS + 2
    segs_m = np.repeat(segments, m, axis=0)
    circs_m = np.repeat(circles, m, axis=0)
    segs_m[-1] = FAR
    circs_m[-1, :, 2] = 0.0
    many = cast_rays_padded(np.tile([[x, y]], (m, 1)), np.full(m, yaw), n, inc, segs_m, circs_m)
    assert np.isinf(many[-1]).all()
    np.testing.assert_array_equal(many[:-1], np.tile(got, (m - 1, 1)))
    if math.hypot(x - bx, y - by) <= 0.2:
        return  # sensor inside the circle: not a valid scene
    ang = yaw + inc * np.arange(n)
    d = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    best = np.full(n, np.inf)
    # Beams that graze a segment end or touch the circle tangentially are a tie between hit
    # and miss that rounding decides either way: they are not compared.
    grazing = np.zeros(n, dtype=bool)
    for ax, ay, qx, qy in edges:
        e = np.array([qx - ax, qy - ay])
        den = d[:, 0] * e[1] - d[:, 1] * e[0]
        rel = np.array([ax - x, ay - y])
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (rel[0] * e[1] - rel[1] * e[0]) / den
            u = (rel[0] * d[:, 1] - rel[1] * d[:, 0]) / den
        ok = (t > 0) & (u >= 0) & (u <= 1)
        best = np.where(ok, np.minimum(best, t), best)
        grazing |= (t > 0) & ((np.abs(u) < 1e-9) | (np.abs(u - 1) < 1e-9))
    proj = (bx - x) * d[:, 0] + (by - y) * d[:, 1]
    perp2 = (bx - x) ** 2 + (by - y) ** 2 - proj**2
    hit = (perp2 <= 0.04) & (proj > 0)
    # float32 beam directions (angle error ~6e-8 rad) move perp2 by ~1e-8, and the half chord
    # sqrt(0.04 - perp2) amplifies that beyond the tolerance when it is under 1 cm (a
    # hypothesis-found beam: half chord 2.2 mm, error 2.5e-6 m): near-tangent, not compared.
    grazing |= (np.abs(perp2 - 0.04) < 1e-4) & (proj > 0)
    best = np.where(hit, np.minimum(best, proj - np.sqrt(np.maximum(0.04 - perp2, 0))), best)
    inside_box = False
    from mapless.sim.layout import points_in_polygons

    inside_box = bool(points_in_polygons(np.array([[x, y]]), polys).any())
    if inside_box:
        return
    np.testing.assert_allclose(got[~grazing], best[~grazing], atol=2e-6)


def test_frontal_profile_gives_the_same_sectors_as_full_lds01() -> None:
    full = make_env("paper", sensor="lds01")
    front = make_env("paper", sensor="lds01_frontal")
    full.reset(seed=3)
    front.reset(seed=3)
    for _ in range(20):
        a = np.array([0.6, 0.9], dtype=np.float32)
        _, _, t1, _, _ = full.step(a)
        _, _, t2, _, _ = front.step(a)
        sf = compute_sectors_batch(
            full.sim.ranges, 0.0, LDS01.angle_increment_rad, 0.12, 3.5,
        ).distances  # fmt: skip
        sn = compute_sectors_batch(
            front.sim.ranges, LDS01_FRONTAL.angle_min_rad, LDS01_FRONTAL.angle_increment_rad,
            0.12, 3.5,
        ).distances  # fmt: skip
        np.testing.assert_allclose(sf, sn, atol=2e-5)
        if t1 or t2:
            break


def test_driving_straight_at_a_wall_collides_where_the_footprint_touches_it() -> None:
    env = make_env("easy", start=(0.0, 0.0, 0.0), goal=(-2.0, 0.0), max_steps=400)
    env.reset(seed=0)
    front = max(p[0] for p in env.sim.robot.footprint)  # 0.038 m ahead of the axle
    xs = []
    info: dict = {}
    for _ in range(200):
        _obs, _r, terminated, truncated, info = env.step(np.array([1.0, 1.0], np.float32))
        xs.append(env.sim.pose[0, 0])
        if terminated or truncated:
            break
    assert terminated and info["episode_outcome"] == 2 and info["collision"]
    assert xs[-1] == pytest.approx(EASY_WALL - front, abs=2e-4)
    assert np.all(np.diff(xs) >= 0) and max(xs) <= EASY_WALL - front + 1e-9
    # at full speed (0.22 m/s) it took about (2.5 - 0.038) / 0.044 steps
    assert len(xs) == pytest.approx((EASY_WALL - front) / 0.044, abs=3)


def test_kinematics_speed_acceleration_and_turn_rate() -> None:
    env = make_env("easy", start=(-2.0, 0.0, 0.0), goal=(2.0, 2.0), max_steps=400)
    env.reset(seed=0)
    robot = env.sim.robot
    env.step(np.array([1.0, 1.0], np.float32))
    # accel 1 m/s^2 reaches 0.22 m/s after 0.22 s: the first 0.2 s step covers 0.5·a·t² = 0.02 m
    assert env.sim.pose[0, 0] - (-2.0) == pytest.approx(0.02, abs=1e-9)
    x1 = env.sim.pose[0, 0]
    env.step(np.array([1.0, 1.0], np.float32))
    env.step(np.array([1.0, 1.0], np.float32))
    x3 = env.sim.pose[0, 0]
    # the 0.02 s still accelerating, then full speed: 0.2+0.2 s at 0.22 minus the ramp deficit
    assert x3 - x1 == pytest.approx(0.4 * robot.max_linear_mps - 0.5 * 0.02 * 0.02, abs=1e-9)
    # spinning in place at full differential: limited by max_angular (2.75 rad/s < 2.84)
    env2 = make_env("easy", start=(0.0, 0.0, 0.0), goal=(2.0, 2.0))
    env2.reset(seed=0)
    for _ in range(3):
        env2.step(np.array([-1.0, 1.0], np.float32))
    yaw0 = env2.sim.pose[0, 2]
    env2.step(np.array([-1.0, 1.0], np.float32))
    w = 2 * robot.max_wheel_speed_mps / robot.wheel_separation_m
    expected_rate = min(w, robot.max_angular_radps)
    dyaw = (env2.sim.pose[0, 2] - yaw0 + math.pi) % (2 * math.pi) - math.pi
    assert dyaw / 0.2 == pytest.approx(expected_rate, rel=1e-9)
    assert np.hypot(*env2.sim.pose[0, :2]) < 1e-9
