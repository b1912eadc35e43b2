"""Start and goal sampling with a reachability guarantee.

The goal is drawn uniformly (by rejection) among free cells whose straight-line distance from
the start is in [min, max] and that a robot-sized disk can reach by a path no longer than
``max_path_ratio`` times the straight line. A goal in line of sight (the straight segment
stays in inflated free space) is accepted at once; otherwise an 8-connected wavefront on a
≈0.1 m grid gives the path length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mapless.sim.errors import SimError
from mapless.sim.layout import Layout

F64 = npt.NDArray[np.float64]
Bool = npt.NDArray[np.bool_]

SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class GoalSpec:
    """How goals are drawn.

    Attributes:
        min_distance_m, max_distance_m: straight-line start-to-goal distance range.
        max_path_ratio: the shortest collision-free path may be at most this times the
            straight-line distance (a mapless policy is a local navigator).
        clearance_margin_m: extra free space around the robot's circumscribed radius at the
            start and goal.
    """

    min_distance_m: float = 1.0
    max_distance_m: float = 5.0
    max_path_ratio: float = 1.5
    clearance_margin_m: float = 0.05

    def __post_init__(self) -> None:
        if not (0 < self.min_distance_m <= self.max_distance_m):
            raise SimError(
                "goal distance range must satisfy 0 < min_distance_m <= max_distance_m, got "
                f"{self.min_distance_m}..{self.max_distance_m}"
            )
        if self.max_path_ratio < 1.0:
            raise SimError(f"max_path_ratio must be >= 1, got {self.max_path_ratio}")


def line_of_sight(clear: Bool, layout: Layout, a: F64, b: F64) -> bool:
    """True if every point of segment a→b lies in a clear cell (sampled at res/2)."""
    length = float(np.hypot(*(b - a)))
    n = max(2, math.ceil(length / (layout.grid_res * 0.5)) + 1)
    u = np.linspace(0.0, 1.0, n)[:, None]
    pts = a[None, :] * (1 - u) + b[None, :] * u
    row, col = layout.world_to_cell(pts)
    h, w = clear.shape
    if (row < 0).any() or (col < 0).any() or (row >= h).any() or (col >= w).any():
        return False
    return bool(clear[row, col].all())


def coarsen(clear: Bool, factor: int) -> Bool:
    """Min-pool: a coarse cell is clear only if all its fine cells are."""
    if factor <= 1:
        return clear
    h, w = clear.shape
    hh, ww = h // factor, w // factor
    c = clear[: hh * factor, : ww * factor].reshape(hh, factor, ww, factor)
    return np.asarray(c.all(axis=(1, 3)), dtype=bool)


def wavefront(clear: Bool, start: tuple[int, int], max_cost: float) -> F64:
    """8-connected shortest path lengths (in cells) from ``start`` over clear cells.

    Cells farther than ``max_cost`` (or unreachable) are +inf.
    """
    h, w = clear.shape
    dist = np.full((h + 2, w + 2), np.inf)
    ok = np.zeros((h + 2, w + 2), dtype=bool)
    ok[1:-1, 1:-1] = clear
    r, c = start
    if not ok[r + 1, c + 1]:
        return dist[1:-1, 1:-1]
    dist[r + 1, c + 1] = 0.0
    inner = (slice(1, -1), slice(1, -1))
    steps = [
        (dy, dx, SQRT2 if dx and dy else 1.0) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dx or dy
    ]
    okin = ok[inner]
    for _ in range(int(max_cost) + 2):
        cur = dist[inner]
        best = cur.copy()
        for dy, dx, wgt in steps:
            shifted = dist[1 + dy : h + 1 + dy, 1 + dx : w + 1 + dx]
            np.minimum(best, shifted + wgt, out=best)
        best[~okin] = np.inf
        best[best > max_cost] = np.inf
        if np.array_equal(best, cur):
            break
        dist[inner] = best
    return dist[1:-1, 1:-1]


class StartGoalSampler:
    """Draws (start pose, goal) pairs for one layout and robot radius."""

    def __init__(self, layout: Layout, robot_radius_m: float, goals: GoalSpec) -> None:
        self.layout = layout
        self.goals = goals
        self.radius = robot_radius_m + goals.clearance_margin_m
        self.clear = layout.clear(self.radius)
        self.clear_idx = np.flatnonzero(self.clear.reshape(-1))
        if self.clear_idx.size == 0:
            raise SimError(
                f"layout {layout.name!r} has no free space for a robot of radius "
                f"{robot_radius_m:.3f} m (+{goals.clearance_margin_m} m margin)"
            )
        self.centers = layout.cell_centers().reshape(-1, 2)[self.clear_idx]
        self.factor = max(1, round(0.1 / layout.grid_res))
        self.coarse = coarsen(self.clear, self.factor)

    def _jitter(self, cell_xy: F64, rng: np.random.Generator) -> F64:
        # stay within the cell; the clearance margin covers half a cell diagonal
        half = 0.5 * self.layout.grid_res
        return cell_xy + rng.uniform(-half, half, size=2)

    def is_clear(self, xy: F64) -> bool:
        row, col = self.layout.world_to_cell(xy)
        h, w = self.clear.shape
        return bool(0 <= row < h and 0 <= col < w and self.clear[row, col])

    def reachable(self, start: F64, goal: F64, geo: F64 | None = None) -> tuple[bool, F64 | None]:
        """Whether goal is reachable within the path ratio; returns the wavefront it used."""
        d = float(np.hypot(*(goal - start)))
        if line_of_sight(self.clear, self.layout, start, goal):
            return True, geo
        if geo is None:
            geo = self.geodesic(start)
        res = self.layout.grid_res * self.factor
        row, col = self.layout.world_to_cell(goal)
        row, col = int(row) // self.factor, int(col) // self.factor
        h, w = geo.shape
        if not (0 <= row < h and 0 <= col < w):
            return False, geo
        return bool(geo[row, col] * res <= self.goals.max_path_ratio * d), geo

    def geodesic(self, start: F64) -> F64:
        row, col = self.layout.world_to_cell(start)
        res = self.layout.grid_res * self.factor
        max_cost = self.goals.max_path_ratio * self.goals.max_distance_m / res
        return wavefront(self.coarse, (int(row) // self.factor, int(col) // self.factor), max_cost)

    def sample(
        self,
        rng: np.random.Generator,
        start: tuple[float, float, float] | None = None,
        goal: tuple[float, float] | None = None,
        tries: int = 60,
    ) -> tuple[F64, F64]:
        """A start pose (x, y, yaw) and a goal (x, y); fixed ones are checked, not drawn."""
        g = self.goals
        for _ in range(tries):
            if start is None:
                s_xy = self._jitter(self.centers[rng.integers(self.centers.shape[0])], rng)
                yaw = float(rng.uniform(-math.pi, math.pi))
            else:
                s_xy = np.array(start[:2], dtype=np.float64)
                yaw = float(start[2])
            if goal is not None:
                return np.array([s_xy[0], s_xy[1], yaw]), np.array(goal[:2], dtype=np.float64)
            d = np.hypot(self.centers[:, 0] - s_xy[0], self.centers[:, 1] - s_xy[1])
            cand = np.flatnonzero((d >= g.min_distance_m + 0.05) & (d <= g.max_distance_m - 0.05))
            geo: F64 | None = None
            for _ in range(12 if cand.size else 0):
                gxy = self._jitter(self.centers[cand[rng.integers(cand.size)]], rng)
                ok, geo = self.reachable(s_xy, gxy, geo)
                if ok:
                    return np.array([s_xy[0], s_xy[1], yaw]), gxy
            if start is not None and cand.size == 0:
                break
        raise SimError(
            f"could not sample a reachable goal {g.min_distance_m}–{g.max_distance_m} m from "
            f"the start in layout {self.layout.name!r} after {tries} tries; widen the distance "
            "range or check the map's free space"
        )
