"""Scenarios: where episodes happen. Each builds a :class:`~mapless.sim.layout.Layout`.

* ``paper``: the paper's setting, a 6 × 6 m enclosed room with six fixed obstacles.
* ``easy``: an open 5 × 5 m room with two small pillars and short goals (learnability test).
* ``procedural``: rooms, doors, corridors and clutter generated from a layout seed.
  Training seeds and held-out test seeds are disjoint (:data:`TRAIN_SEEDS`, :data:`TEST_SEEDS`).
* ``map``: a ROS map_server map (``map_yaml=PATH``).
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np

from mapless.sim.errors import SimError
from mapless.sim.layout import F64, Layout, box, polygon_layout, walls_around
from mapless.sim.maps import load_map_yaml, map_layout

#: Layout seeds used for training (``split="train"``).
TRAIN_SEEDS = range(0, 100_000)
#: Held-out layout seeds for testing (``split="test"``), disjoint from :data:`TRAIN_SEEDS`.
TEST_SEEDS = range(1_000_000, 1_001_000)

SCENARIOS = ("paper", "easy", "procedural", "map")

#: The paper scenario's fixed start pose and goal (``fixed_start_goal=True``).
PAPER_FIXED_START = (-2.3, -2.3, math.pi / 4)
PAPER_FIXED_GOAL = (2.2, 2.2)


@functools.lru_cache(maxsize=4)
def paper_layout() -> Layout:
    """A 6 × 6 m room with boxes and pillars, in the spirit of the paper's Flatland world."""
    bounds = (-3.0, -3.0, 3.0, 3.0)
    polys = walls_around(bounds)
    polys += [
        box(-1.2, 1.3, 0.8, 0.5),
        box(1.3, -1.0, 0.6, 1.0),
        box(0.2, 0.3, 0.5, 0.5, yaw=0.5),
        box(-1.6, -1.2, 0.4, 0.9),
        box(1.6, 1.7, 1.0, 0.3),
    ]
    circles = np.array([[0.0, -1.9, 0.25], [-0.2, 2.1, 0.2], [2.0, 0.4, 0.18]])
    return polygon_layout("paper", bounds, polys, circles)


@functools.lru_cache(maxsize=4)
def easy_layout() -> Layout:
    """A 5 × 5 m open room with two thin pillars near the corners."""
    bounds = (-2.5, -2.5, 2.5, 2.5)
    polys = walls_around(bounds)
    circles = np.array([[1.6, 1.6, 0.12], [-1.6, -1.5, 0.12]])
    return polygon_layout("easy", bounds, polys, circles)


def _wall_with_doors(
    rng: np.random.Generator,
    axis: str,
    pos: float,
    lo: float,
    hi: float,
    n_doors: int,
    thickness: float,
) -> tuple[list[F64], list[float]]:
    """Wall rectangles along x (axis='x', at y=pos) or y from lo to hi with door gaps."""
    length = hi - lo
    widths = [float(rng.uniform(0.8, 1.2)) for _ in range(n_doors)]
    centers: list[float] = []
    for wd in widths:
        for _ in range(20):
            c = float(rng.uniform(lo + wd / 2 + 0.15, hi - wd / 2 - 0.15))
            if all(abs(c - o) > (wd + 0.6) for o in centers):
                centers.append(c)
                break
    gaps = sorted((c - wd / 2, c + wd / 2) for c, wd in zip(centers, widths, strict=False))
    pieces: list[F64] = []
    start = lo
    for g0, g1 in [*gaps, (hi, hi)]:
        if g0 - start > 0.02:
            mid = (start + g0) / 2
            seg_len = g0 - start
            if axis == "x":
                pieces.append(box(mid, pos, seg_len, thickness))
            else:
                pieces.append(box(pos, mid, thickness, seg_len))
        start = g1
    del length
    return pieces, centers


@functools.lru_cache(maxsize=512)
def procedural_layout(seed: int) -> Layout:
    """Rooms, doors, an optional corridor and clutter, generated from ``seed`` (cached)."""
    rng = np.random.default_rng([0x6D61706C, int(seed)])
    width = float(rng.uniform(7.0, 11.0))
    height = float(rng.uniform(6.0, 10.0))
    bounds = (-width / 2, -height / 2, width / 2, height / 2)
    t = 0.1
    polys: list[F64] = walls_around(bounds, t)
    doors: list[tuple[float, float]] = []
    leaves: list[tuple[float, float, float, float]] = []
    min_room = 2.2

    def split(region: tuple[float, float, float, float], depth: int) -> None:
        x0, y0, x1, y1 = region
        w, h = x1 - x0, y1 - y0
        can_x = w > 2 * min_room
        can_y = h > 2 * min_room
        if depth >= 3 or not (can_x or can_y) or (depth >= 1 and rng.random() < 0.25):
            leaves.append(region)
            return
        vertical = can_x and (not can_y or w > h or (w == h and rng.random() < 0.5))
        corridor = depth == 0 and rng.random() < 0.5
        if vertical:
            cw = float(rng.uniform(1.2, 1.6)) if corridor and w > 2 * min_room + 1.6 else 0.0
            pos = float(rng.uniform(x0 + min_room, x1 - min_room - cw))
            walls = [pos] if cw == 0.0 else [pos, pos + cw]
            for xw in walls:
                pieces, cs = _wall_with_doors(rng, "y", xw, y0, y1, int(rng.integers(1, 3)), t)
                polys.extend(pieces)
                doors.extend((xw, c) for c in cs)
            if cw:
                leaves.append((pos, y0, pos + cw, y1))
            split((x0, y0, pos, y1), depth + 1)
            split((pos + cw, y0, x1, y1), depth + 1)
        else:
            ch = float(rng.uniform(1.2, 1.6)) if corridor and h > 2 * min_room + 1.6 else 0.0
            pos = float(rng.uniform(y0 + min_room, y1 - min_room - ch))
            walls = [pos] if ch == 0.0 else [pos, pos + ch]
            for yw in walls:
                pieces, cs = _wall_with_doors(rng, "x", yw, x0, x1, int(rng.integers(1, 3)), t)
                polys.extend(pieces)
                doors.extend((c, yw) for c in cs)
            if ch:
                leaves.append((x0, pos, x1, pos + ch))
            split((x0, y0, x1, pos), depth + 1)
            split((x0, pos + ch, x1, y1), depth + 1)

    split(bounds, 0)
    circles: list[list[float]] = []
    door_xy = np.array(doors, dtype=np.float64).reshape(-1, 2)
    for x0, y0, x1, y1 in leaves:
        area = (x1 - x0) * (y1 - y0)
        for _ in range(int(rng.integers(0, 2 + int(area // 4)))):
            size = float(rng.uniform(0.2, 0.6))
            cx = (
                float(rng.uniform(x0 + 0.1 + size, x1 - 0.1 - size))
                if x1 - x0 > 2 * size + 0.3
                else None
            )
            cy = (
                float(rng.uniform(y0 + 0.1 + size, y1 - 0.1 - size))
                if y1 - y0 > 2 * size + 0.3
                else None
            )
            if cx is None or cy is None:
                continue
            if door_xy.size and np.hypot(door_xy[:, 0] - cx, door_xy[:, 1] - cy).min() < 1.0:
                continue
            if rng.random() < 0.35:
                circles.append([cx, cy, size / 2])
            else:
                polys.append(
                    box(cx, cy, size, float(rng.uniform(0.2, 0.6)), float(rng.uniform(0, math.pi)))
                )
    return polygon_layout(
        f"procedural-{seed}", bounds, polys, np.array(circles, dtype=np.float64).reshape(-1, 3)
    )


@functools.lru_cache(maxsize=16)
def _map_layout_cached(path: str) -> Layout:
    return map_layout(load_map_yaml(path))


def map_scenario_layout(map_yaml: str | Path) -> Layout:
    """The layout of a map_server YAML (cached per path)."""
    return _map_layout_cached(str(Path(map_yaml).resolve()))


def seed_range(split: str) -> range:
    """The layout seeds of a split."""
    if split == "train":
        return TRAIN_SEEDS
    if split == "test":
        return TEST_SEEDS
    raise SimError(f"split must be 'train' or 'test', got {split!r}")
