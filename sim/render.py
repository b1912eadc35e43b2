"""rgb_array rendering with Pillow: obstacles, robot, LiDAR beams, sectors, goal, trajectory."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw

from mapless.runtime.contract import FRONTAL_FOV_RAD, N_SECTORS

if TYPE_CHECKING:
    from mapless.sim.core import BatchSim

#: Largest area drawn around the robot and goal for big maps (m).
VIEW_MAX_M = 12.0

BG = (250, 250, 247)
OBSTACLE = (70, 74, 82)
BLOCKED_CELL = (120, 124, 130)
ROBOT = (40, 110, 220)
BEAM = (235, 120, 110)
HIT = (200, 40, 40)
SECTOR = (60, 170, 90)
GOAL = (20, 160, 60)
TRAIL = (30, 60, 160)
MOVING = (240, 150, 30)


def _view(sim: BatchSim, i: int) -> tuple[float, float, float, float]:
    w = sim.worlds[i]
    assert w is not None
    xmin, ymin, xmax, ymax = w.layout.bounds
    if max(xmax - xmin, ymax - ymin) <= VIEW_MAX_M:
        return xmin, ymin, xmax, ymax
    pts = np.array([*sim.trajectories[i], tuple(sim.goal[i]), tuple(sim.pose[i, :2])])
    c = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    half = max(0.5 * float((pts.max(axis=0) - pts.min(axis=0)).max()) + 2.5, 4.0)
    half = min(half, VIEW_MAX_M / 2)
    return c[0] - half, c[1] - half, c[0] + half, c[1] + half


def render_world(
    sim: BatchSim, i: int = 0, size: int = 420, beam_stride: int = 4
) -> npt.NDArray[np.uint8]:
    """An RGB image (size, size, 3) of env i of a :class:`~mapless.sim.core.BatchSim`."""
    w = sim.worlds[i]
    if w is None:
        return np.full((size, size, 3), 255, dtype=np.uint8)
    xmin, ymin, xmax, ymax = _view(sim, i)
    span = max(xmax - xmin, ymax - ymin)
    scale = (size - 20) / span
    ox = 10 + 0.5 * ((size - 20) - (xmax - xmin) * scale)
    oy = 10 + 0.5 * ((size - 20) - (ymax - ymin) * scale)

    def px(x: float, y: float) -> tuple[float, float]:
        return ox + (x - xmin) * scale, size - (oy + (y - ymin) * scale)

    layout = w.layout
    if layout.edges_are_collision:
        # draw the blocked cells of the map inside the view
        res = layout.grid_res
        gx0, gy0 = layout.grid_origin
        c0 = max(int((xmin - gx0) / res), 0)
        r0 = max(int((ymin - gy0) / res), 0)
        c1 = min(int((xmax - gx0) / res) + 1, layout.free.shape[1])
        r1 = min(int((ymax - gy0) / res) + 1, layout.free.shape[0])
        sub = ~layout.free[r0:r1, c0:c1]
        rgb = np.empty((*sub.shape, 3), dtype=np.uint8)
        rgb[:] = BG
        rgb[sub] = BLOCKED_CELL
        tile = Image.fromarray(rgb[::-1])
        x0p, y1p = px(gx0 + c0 * res, gy0 + r0 * res)
        x1p, y0p = px(gx0 + c1 * res, gy0 + r1 * res)
        tw, th = max(round(x1p - x0p), 1), max(round(y1p - y0p), 1)
        img = Image.new("RGB", (size, size), BG)
        img.paste(tile.resize((tw, th), Image.Resampling.NEAREST), (round(x0p), round(y0p)))
    else:
        img = Image.new("RGB", (size, size), BG)
    draw = ImageDraw.Draw(img)
    for poly in layout.polygons:
        draw.polygon([px(float(x), float(y)) for x, y in poly], fill=OBSTACLE)
    for cx, cy, r in layout.circles:
        a, b = px(cx - r, cy + r), px(cx + r, cy - r)
        draw.ellipse([a, b], fill=OBSTACLE)
    for cx, cy in sim.mov_pos[i] if sim.n_moving else []:
        r = sim.config.moving_obstacle_radius_m
        draw.ellipse([px(cx - r, cy + r), px(cx + r, cy - r)], fill=MOVING)
    # goal
    gx, gy = sim.goal[i]
    tol = sim.config.goal_tolerance_m
    draw.ellipse([px(gx - tol, gy + tol), px(gx + tol, gy - tol)], outline=GOAL, width=2)
    draw.ellipse([px(gx - 0.04, gy + 0.04), px(gx + 0.04, gy - 0.04)], fill=GOAL)
    # beams (what the sensor measured, in the true sensor frame)
    s = sim.sensor
    x, y, yaw = sim.pose[i]
    sx = x + math.cos(yaw) * s.mount_x_m - math.sin(yaw) * s.mount_y_m
    sy = y + math.sin(yaw) * s.mount_x_m + math.cos(yaw) * s.mount_y_m
    ranges = sim.ranges[i]
    angles = yaw + s.mount_yaw_rad + sim.mount_error[i] + s.beam_angles()
    for k in range(0, s.n_beams, beam_stride):
        r = float(ranges[k])
        if not math.isfinite(r) or r < s.range_min_m:
            continue
        ex, ey = sx + r * math.cos(angles[k]), sy + r * math.sin(angles[k])
        draw.line([px(sx, sy), px(ex, ey)], fill=BEAM, width=1)
        draw.ellipse([px(ex - 0.025, ey + 0.025), px(ex + 0.025, ey - 0.025)], fill=HIT)
    # sectors: wedge outlines at each sector's distance, around the nominal sensor frame
    width = FRONTAL_FOV_RAD / N_SECTORS
    for k in range(N_SECTORS):
        d = float(sim.sectors[i, k])
        a0 = yaw + s.mount_yaw_rad - FRONTAL_FOV_RAD / 2 + k * width
        arc = [
            (sx + d * math.cos(a0 + t * width), sy + d * math.sin(a0 + t * width))
            for t in np.linspace(0, 1, 6)
        ]
        draw.line([px(sx, sy), *[px(*p) for p in arc], px(sx, sy)], fill=SECTOR, width=2)
    # trajectory
    trail = sim.trajectories[i]
    if len(trail) > 1:
        draw.line([px(x, y) for x, y in trail], fill=TRAIL, width=3)
    # robot footprint and heading
    robot = w.robot
    c, sn = math.cos(yaw), math.sin(yaw)
    if robot.footprint:
        pts = [(x + c * fx - sn * fy, y + sn * fx + c * fy) for fx, fy in robot.footprint]
        draw.polygon([px(*p) for p in pts], fill=ROBOT)
    else:
        r = robot.footprint_radius_m
        draw.ellipse([px(x - r, y + r), px(x + r, y - r)], fill=ROBOT)
    draw.line([px(x, y), px(x + 0.15 * c, y + 0.15 * sn)], fill=(255, 255, 255), width=2)
    draw.text((6, 4), f"{layout.name}  step {int(sim.steps[i])}", fill=(0, 0, 0))
    return np.asarray(img, dtype=np.uint8)
