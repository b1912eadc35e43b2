"""A global planner for the simulator: A* on a layout's occupancy grid, with inflation costs.

It stands in for what a Nav2 planner server publishes on a real robot: a ``nav_msgs/Path``
from the robot to a far goal through a known map, which the node follows with its look-ahead
waypoint (:class:`mapless.runtime.path_follow.PathFollower`). The search runs on a ≈0.1 m
grid, 8-connected, on cells where the robot's circumscribed disk (plus a margin) is clear, and
prefers cells further from obstacles (like Nav2's inflation layer), so the path keeps the
mapless policy away from walls.
"""

from __future__ import annotations

import heapq
import math

import numpy as np
import numpy.typing as npt

from mapless.sim.errors import SimError
from mapless.sim.layout import Layout
from mapless.sim.sampling import coarsen

F64 = npt.NDArray[np.float64]

_MOVES = [
    (dr, dc, math.hypot(dr, dc)) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)
]


def inflation_cost(layout: Layout, radius_m: float, factor: int, bands_m: tuple[float, ...]) -> F64:
    """Extra cost per cell: +1 for each band (distance beyond ``radius_m``) it is within."""
    cost = np.zeros(coarsen(layout.clear(radius_m), factor).shape, dtype=np.float64)
    for band in bands_m:
        cost += ~coarsen(layout.clear(radius_m + band), factor)
    return cost


def astar(
    free: npt.NDArray[np.bool_],
    start: tuple[int, int],
    goal: tuple[int, int],
    extra_cost: F64 | None = None,
) -> list[tuple[int, int]]:
    """Shortest 8-connected path of cells from ``start`` to ``goal`` over ``free`` cells.

    A step costs its length × (1 + extra_cost of the cell entered); diagonal steps may not cut
    a blocked corner. The heuristic (octile distance) is admissible, so the path is optimal.

    Raises:
        SimError: start or goal blocked, or no path.
    """
    h, w = free.shape
    for name, (r, c) in (("start", start), ("goal", goal)):
        if not (0 <= r < h and 0 <= c < w and free[r, c]):
            raise SimError(f"A*: the {name} cell {(r, c)} is not free")
    extra = np.zeros(free.shape) if extra_cost is None else extra_cost
    gr, gc = goal

    def heuristic(r: int, c: int) -> float:
        dr, dc = abs(r - gr), abs(c - gc)
        return max(dr, dc) + (math.sqrt(2.0) - 1.0) * min(dr, dc)

    best = np.full(free.shape, np.inf)
    parent = -np.ones((*free.shape, 2), dtype=np.int64)
    best[start] = 0.0
    frontier = [(heuristic(*start), 0.0, start)]
    while frontier:
        _, g, (r, c) = heapq.heappop(frontier)
        if (r, c) == goal:
            break
        if g > best[r, c]:
            continue
        for dr, dc, length in _MOVES:
            nr, nc = r + dr, c + dc
            if not (0 <= nr < h and 0 <= nc < w and free[nr, nc]):
                continue
            if dr and dc and not (free[r + dr, c] and free[r, c + dc]):
                continue
            ng = g + length * (1.0 + float(extra[nr, nc]))
            if ng < best[nr, nc]:
                best[nr, nc] = ng
                parent[nr, nc] = (r, c)
                heapq.heappush(frontier, (ng + heuristic(nr, nc), ng, (nr, nc)))
    if not math.isfinite(best[goal]):
        raise SimError(f"A*: no path from cell {start} to cell {goal}")
    cells = [goal]
    while cells[-1] != start:
        pr, pc = parent[cells[-1]]
        cells.append((int(pr), int(pc)))
    return cells[::-1]


def plan_path(
    layout: Layout,
    start: npt.ArrayLike,
    goal: npt.ArrayLike,
    robot_radius_m: float,
    *,
    margin_m: float = 0.05,
    resolution_m: float = 0.1,
    spacing_m: float = 0.25,
    inflation_bands_m: tuple[float, ...] = (0.1, 0.2, 0.35),
) -> F64:
    """A collision-free path (N, 2) in world coordinates from ``start`` to ``goal`` (x, y).

    The path starts at ``start``, ends exactly at ``goal``, and has a pose every
    ``spacing_m`` (as a planner's path has one per grid step, thinned).

    Raises:
        SimError: start or goal not clear for the robot, or no path between them.
    """
    factor = max(1, round(resolution_m / layout.grid_res))
    radius = robot_radius_m + margin_m
    free = coarsen(layout.clear(radius), factor)
    extra = inflation_cost(layout, radius, factor, inflation_bands_m)
    res = layout.grid_res * factor
    ox, oy = layout.grid_origin

    def cell(xy: F64) -> tuple[int, int]:
        return int((xy[1] - oy) // res), int((xy[0] - ox) // res)

    s = np.asarray(start, dtype=np.float64)[:2]
    g = np.asarray(goal, dtype=np.float64)[:2]
    cells = astar(free, _nearest_free(free, cell(s)), _nearest_free(free, cell(g)), extra)
    centers = np.array([(ox + (c + 0.5) * res, oy + (r + 0.5) * res) for r, c in cells])
    points = np.vstack([s, centers[1:-1], g]) if len(centers) > 2 else np.vstack([s, g])
    return thin(points, spacing_m)


def _nearest_free(free: npt.NDArray[np.bool_], rc: tuple[int, int]) -> tuple[int, int]:
    """``rc`` if free, else the nearest free cell within 3 cells (a pose near a cell edge)."""
    r, c = rc
    h, w = free.shape
    if 0 <= r < h and 0 <= c < w and free[r, c]:
        return rc
    options = [
        (math.hypot(dr, dc), r + dr, c + dc)
        for dr in range(-3, 4)
        for dc in range(-3, 4)
        if 0 <= r + dr < h and 0 <= c + dc < w and free[r + dr, c + dc]
    ]
    if not options:
        raise SimError(f"A*: no free cell near {rc}")
    _, rr, cc = min(options)
    return rr, cc


def thin(points: F64, spacing_m: float) -> F64:
    """Keep the first and last point and one every ``spacing_m`` of arc length in between."""
    if len(points) <= 2:
        return points
    seg = np.hypot(*np.diff(points, axis=0).T)
    arc = np.concatenate(([0.0], np.cumsum(seg)))
    keep = [0]
    for k in range(1, len(points) - 1):
        if arc[k] - arc[keep[-1]] >= spacing_m:
            keep.append(k)
    keep.append(len(points) - 1)
    return np.asarray(points[keep], dtype=np.float64)


def path_length(points: npt.ArrayLike) -> float:
    """Length of a polyline (m)."""
    p = np.asarray(points, dtype=np.float64)
    return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0


__all__ = ["astar", "inflation_cost", "path_length", "plan_path", "thin"]
