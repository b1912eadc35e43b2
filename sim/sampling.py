"""Start and goal sampling with a reachability guarantee.

The goal is drawn uniformly (by rejection) among free cells whose straight-line distance from
the start is in [min, max] and that a robot-sized disk can reach by a path no longer than
``max_path_ratio`` times the straight line. A goal in line of sight (the straight segment
stays in inflated free space) is accepted at once; otherwise an 8-connected wavefront on a
≈0.1 m grid gives the path length.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mapless.sim.errors import SimError
from mapless.sim.kernels import _dispatcher, use_numba, wavefront_kernel
from mapless.sim.layout import Layout

F64 = npt.NDArray[np.float64]
Bool = npt.NDArray[np.bool_]
I64 = npt.NDArray[np.int64]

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


def _lines_clear(clear: Bool, ox: float, oy: float, res: float, a: F64, b: F64, out: Bool) -> None:
    """Compiled :func:`line_of_sight_many` (numba): out[k] says whether every sample point of
    a[k]→b[k] lies in a clear cell. The same arithmetic in the same order as the numpy
    version (one sample count for all segments from the longest, ``linspace`` points
    i·(1/(n − 1)) with the last exactly 1, a·(1 − u) + b·u, ``floor`` of the cell
    coordinates), so the same answers; tests/test_sim_sampling_speed.py compares them."""
    longest = 0.0
    for j in range(a.shape[0]):
        longest = max(longest, math.hypot(b[j, 0] - a[j, 0], b[j, 1] - a[j, 1]))
    n = max(2, math.ceil(longest / (res * 0.5)) + 1)
    step = 1.0 / (n - 1)
    h, w = clear.shape
    for j in range(a.shape[0]):
        ok = True
        for i in range(n):
            u = 1.0 if i == n - 1 else i * step
            col = math.floor((a[j, 0] * (1 - u) + b[j, 0] * u - ox) / res)
            row = math.floor((a[j, 1] * (1 - u) + b[j, 1] * u - oy) / res)
            if row < 0 or col < 0 or row >= h or col >= w or not clear[row, col]:
                ok = False
                break
        out[j] = ok


def _waypoints(
    centers: F64, sx: float, sy: float, gx: float, gy: float, budget: float, index: I64
) -> int:
    """Compiled selection of :meth:`StartGoalSampler.waypoints` (numba): writes the chosen
    rows of ``centers`` into ``index`` and returns how many (the same sums of two
    ``hypot`` as the numpy version decide, so the same rows). ``hypot`` is slow; the
    square roots, within 1e-15 of it relative, decide every centre more than 1e-9 (relative)
    away from the budget and leave only the others to ``hypot``."""
    m = 0
    sure_in = budget * (1.0 - 1e-9)
    sure_out = budget * (1.0 + 1e-9)
    for j in range(centers.shape[0]):
        ax = centers[j, 0] - sx
        ay = centers[j, 1] - sy
        bx = centers[j, 0] - gx
        by = centers[j, 1] - gy
        rough = math.sqrt(ax * ax + ay * ay) + math.sqrt(bx * bx + by * by)
        if rough > sure_out:
            continue
        if rough > sure_in and math.hypot(ax, ay) + math.hypot(bx, by) > budget:
            continue
        index[m] = j
        m += 1
    stride = max(1, m // 32)
    count = 0
    for k in range(0, m, stride):
        index[count] = index[k]
        count += 1
    return count


def _lines_clear_compiled(clear: Bool, layout: Layout, a: F64, b: F64) -> Bool:
    out = np.empty(a.shape[0], dtype=np.bool_)
    ox, oy = layout.grid_origin
    _dispatcher(_lines_clear)(clear, float(ox), float(oy), float(layout.grid_res), a, b, out)
    return out


def line_of_sight(clear: Bool, layout: Layout, a: F64, b: F64) -> bool:
    """True if every point of segment a→b lies in a clear cell (sampled at res/2)."""
    if use_numba():
        pair = np.empty((2, 1, 2))
        pair[0, 0] = a
        pair[1, 0] = b
        return bool(_lines_clear_compiled(clear, layout, pair[0], pair[1])[0])
    length = float(np.hypot(*(b - a)))
    n = max(2, math.ceil(length / (layout.grid_res * 0.5)) + 1)
    u = np.linspace(0.0, 1.0, n)[:, None]
    pts = a[None, :] * (1 - u) + b[None, :] * u
    row, col = layout.world_to_cell(pts)
    h, w = clear.shape
    if (row < 0).any() or (col < 0).any() or (row >= h).any() or (col >= w).any():
        return False
    return bool(clear[row, col].all())


def line_of_sight_many(clear: Bool, layout: Layout, a: F64, b: F64) -> Bool:
    """Vectorized :func:`line_of_sight` for segments a[k]→b[k], (K, 2) each."""
    if use_numba():
        return _lines_clear_compiled(
            clear, layout, np.ascontiguousarray(a, np.float64), np.ascontiguousarray(b, np.float64)
        )
    length = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
    n = max(2, math.ceil(float(length.max(initial=0.0)) / (layout.grid_res * 0.5)) + 1)
    u = np.linspace(0.0, 1.0, n)[None, :, None]
    pts = a[:, None, :] * (1 - u) + b[:, None, :] * u
    row, col = layout.world_to_cell(pts)
    h, w = clear.shape
    inside = (row >= 0) & (col >= 0) & (row < h) & (col < w)
    ok = np.zeros(row.shape, dtype=bool)
    ok[inside] = clear[row[inside], col[inside]]
    return np.asarray(ok.all(axis=1), dtype=bool)


def coarsen(clear: Bool, factor: int) -> Bool:
    """Min-pool: a coarse cell is clear only if all its fine cells are."""
    if factor <= 1:
        return clear
    h, w = clear.shape
    hh, ww = h // factor, w // factor
    # the AND of the factor² strided views: what .all() over the (factor, factor) blocks of a
    # reshape gives, without numpy's slow reduction over two inner axes
    out = clear[0 : hh * factor : factor, 0 : ww * factor : factor].copy()
    for dy in range(factor):
        for dx in range(factor):
            if dy or dx:
                out &= clear[dy : hh * factor : factor, dx : ww * factor : factor]
    return out


#: coarse_clear's results: id(fine grid) -> (the fine grid, factor, the coarse grid)
_COARSE: OrderedDict[tuple[int, int], tuple[Bool, Bool]] = OrderedDict()
_COARSE_MAX = 256


def coarse_clear(clear: Bool, factor: int) -> Bool:
    """:func:`coarsen` of a grid that does not change (``Layout.clear``'s cached grids),
    cached: a layout's sampler and every geodesic field of its episodes share one coarse
    grid. The result is read-only."""
    key = (id(clear), factor)
    hit = _COARSE.get(key)
    if hit is not None and hit[0] is clear:
        _COARSE.move_to_end(key)
        return hit[1]
    coarse = coarsen(clear, factor)
    if coarse is clear:
        return clear
    coarse.setflags(write=False)
    _COARSE[key] = (clear, coarse)
    while len(_COARSE) > _COARSE_MAX:
        _COARSE.popitem(last=False)
    return coarse


def wavefront(
    clear: Bool, start: tuple[int, int], max_cost: float, target: tuple[int, int] | None = None
) -> F64:
    """8-connected shortest path lengths (in cells) from ``start`` over clear cells.

    Cells farther than ``max_cost`` (or unreachable) are +inf. With ``target``, stops as
    soon as the target has a finite length (every finite value is the length of a real path).
    """
    h, w = clear.shape
    dist = np.full((h + 2, w + 2), np.inf)
    ok = np.zeros((h + 2, w + 2), dtype=bool)
    ok[1:-1, 1:-1] = clear
    r, c = start
    if not (0 <= r < h and 0 <= c < w) or not ok[r + 1, c + 1]:
        return dist[1:-1, 1:-1]
    dist[r + 1, c + 1] = 0.0
    inner = (slice(1, -1), slice(1, -1))
    steps = [
        (dy, dx, SQRT2 if dx and dy else 1.0) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dx or dy
    ]
    sweeps = int(max_cost) + 2
    if use_numba():
        tr, tc = target if target is not None else (-1, -1)
        wavefront_kernel()(dist, ok, float(max_cost), sweeps, int(tr), int(tc))
        return dist[1:-1, 1:-1]
    blocked = ~ok[inner]
    for _ in range(sweeps):
        cur = dist[inner]
        best = cur.copy()
        for dy, dx, wgt in steps:
            shifted = dist[1 + dy : h + 1 + dy, 1 + dx : w + 1 + dx]
            np.minimum(best, shifted + wgt, out=best)
        best[blocked] = np.inf
        best[best > max_cost] = np.inf
        if np.array_equal(best, cur):
            break
        dist[inner] = best
        if target is not None and np.isfinite(best[target]):
            break
    return dist[1:-1, 1:-1]


def _cell_centers(layout: Layout, flat_index: npt.NDArray[np.intp]) -> F64:
    """``layout.cell_centers().reshape(-1, 2)[flat_index]`` (the same values), without
    building the centres of the whole grid."""
    h, w = layout.free.shape
    rows, cols = np.divmod(flat_index, w)
    res = layout.grid_res
    out = np.empty((flat_index.size, 2))
    out[:, 0] = (layout.grid_origin[0] + (np.arange(w) + 0.5) * res)[cols]
    out[:, 1] = (layout.grid_origin[1] + (np.arange(h) + 0.5) * res)[rows]
    return out


class StartGoalSampler:
    """Draws (start pose, goal) pairs for one layout and robot radius."""

    #: Memory budget of the per-start path-length cache of one sampler (bytes).
    FIELD_CACHE_BYTES = 48 * 2**20

    def __init__(
        self, layout: Layout, robot_radius_m: float, goals: GoalSpec, cache_fields: bool = False
    ) -> None:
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
        self.centers = _cell_centers(layout, self.clear_idx)
        self.factor = max(1, round(0.1 / layout.grid_res))
        self.coarse = coarse_clear(self.clear, self.factor)
        # Layouts used for many episodes (paper, easy) cache a coarse (0.2 m) path-length
        # field per start cell: after warm-up most non-line-of-sight goals cost one lookup.
        # The coarse test is conservative; when it fails, the exact test below decides.
        self.field_factor = 2 * self.factor
        self.field_grid = coarse_clear(self.clear, self.field_factor)
        self.cache_fields = cache_fields and self.field_grid.size <= 40_000
        self.max_fields = max(16, self.FIELD_CACHE_BYTES // max(4 * self.field_grid.size, 1))
        self.fields: OrderedDict[tuple[int, int], npt.NDArray[np.float32]] = OrderedDict()

    def _field(self, cell: tuple[int, int]) -> npt.NDArray[np.float32]:
        f = self.fields.get(cell)
        if f is None:
            res = self.layout.grid_res * self.field_factor
            max_cost = self.goals.max_path_ratio * self.goals.max_distance_m / res + 2.0
            f = wavefront(self.field_grid, cell, max_cost).astype(np.float32)
            self.fields[cell] = f
            if len(self.fields) > self.max_fields:
                self.fields.popitem(last=False)
        else:
            self.fields.move_to_end(cell)
        return f

    def _jitter(self, cell_xy: F64, rng: np.random.Generator) -> F64:
        # stay within the cell; the clearance margin covers half a cell diagonal
        half = 0.5 * self.layout.grid_res
        return np.asarray(cell_xy + rng.uniform(-half, half, size=2), dtype=np.float64)

    def is_clear(self, xy: F64) -> bool:
        """Whether a robot centred at xy (with the margin) is clear of every obstacle."""
        row, col = self.layout.world_to_cell(xy)
        h, w = self.clear.shape
        return bool(0 <= row < h and 0 <= col < w and self.clear[row, col])

    def path_bound_ok(self, start: F64, goal: F64) -> bool:
        """True if a path of length <= max_path_ratio × |goal − start| exists (grid search)."""
        d = float(np.hypot(*(goal - start)))
        if line_of_sight(self.clear, self.layout, start, goal):
            return True
        budget = self.goals.max_path_ratio * d
        if self.cache_fields:
            res = self.layout.grid_res * self.field_factor
            ox, oy = self.layout.grid_origin
            h, w = self.field_grid.shape
            sr, sc = int((start[1] - oy) // res), int((start[0] - ox) // res)
            gr, gc = int((goal[1] - oy) // res), int((goal[0] - ox) // res)
            if 0 <= sr < h and 0 <= sc < w and 0 <= gr < h and 0 <= gc < w:
                # start → its cell centre → grid path → goal cell centre → goal; the first
                # and last legs stay inside clear coarse cells
                off_s = math.hypot(
                    start[0] - ox - (sc + 0.5) * res, start[1] - oy - (sr + 0.5) * res
                )
                off_g = math.hypot(goal[0] - ox - (gc + 0.5) * res, goal[1] - oy - (gr + 0.5) * res)
                if self._field((sr, sc))[gr, gc] * res + off_s + off_g <= budget:
                    return True
        # fast sufficient test: one intermediate waypoint with both legs in line of sight
        via = self.waypoints(start, goal, budget)
        if via.shape[0]:
            first = line_of_sight_many(
                self.clear, self.layout, np.repeat(start[None], via.shape[0], 0), via
            )
            via = via[first]
            if (
                via.shape[0]
                and line_of_sight_many(
                    self.clear, self.layout, via, np.repeat(goal[None], via.shape[0], 0)
                ).any()
            ):
                return True
        res = self.layout.grid_res * self.factor
        # the path lies inside the ellipse with foci start, goal and major axis = budget
        a = budget / 2.0
        b = math.sqrt(max(a * a - (d / 2.0) ** 2, 0.0))
        phi = math.atan2(goal[1] - start[1], goal[0] - start[0])
        hx = math.hypot(a * math.cos(phi), b * math.sin(phi)) + res
        hy = math.hypot(a * math.sin(phi), b * math.cos(phi)) + res
        center = 0.5 * (start + goal)
        ox, oy = self.layout.grid_origin
        h, w = self.coarse.shape
        c0 = max(int((center[0] - hx - ox) // res), 0)
        c1 = min(int((center[0] + hx - ox) // res) + 1, w)
        r0 = max(int((center[1] - hy - oy) // res), 0)
        r1 = min(int((center[1] + hy - oy) // res) + 1, h)
        if c1 <= c0 or r1 <= r0:
            return False
        window = self.coarse[r0:r1, c0:c1]
        sr = int((start[1] - oy) // res) - r0
        sc = int((start[0] - ox) // res) - c0
        gr = int((goal[1] - oy) // res) - r0
        gc = int((goal[0] - ox) // res) - c0
        if not (0 <= gr < window.shape[0] and 0 <= gc < window.shape[1]):
            return False
        # cell-to-cell lengths; one cell of slack for the offsets of start/goal in their cells
        geo = wavefront(window, (sr, sc), budget / res + 1.0, target=(gr, gc))
        return bool(geo[gr, gc] * res <= budget + res)

    def waypoints(self, start: F64, goal: F64, budget: float) -> F64:
        """Every ``len // 32``-th clear cell centre whose path start → centre → goal is no
        longer than ``budget`` (in the order of :attr:`centers`)."""
        if use_numba():
            index = np.empty(self.centers.shape[0], dtype=np.int64)
            count = _dispatcher(_waypoints)(
                self.centers, float(start[0]), float(start[1]), float(goal[0]),
                float(goal[1]), float(budget), index,
            )  # fmt: skip
            return np.asarray(self.centers[index[:count]], dtype=np.float64)
        via = self.centers[
            np.hypot(self.centers[:, 0] - start[0], self.centers[:, 1] - start[1])
            + np.hypot(self.centers[:, 0] - goal[0], self.centers[:, 1] - goal[1])
            <= budget
        ]
        return np.asarray(via[:: max(1, via.shape[0] // 32)], dtype=np.float64)

    def sample(
        self,
        rng: np.random.Generator,
        start: tuple[float, float, float] | None = None,
        goal: tuple[float, float] | None = None,
        tries: int = 60,
    ) -> tuple[F64, F64]:
        """A start pose (x, y, yaw) and a goal (x, y); fixed ones are used as given."""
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
            lo, hi = g.min_distance_m + 0.05, g.max_distance_m - 0.05
            # Rejection sampling: uniform over free cells in the distance annulus. A batch of
            # random cells usually contains enough candidates; otherwise list them all.
            draw = self.centers[rng.integers(self.centers.shape[0], size=64)]
            d = np.hypot(draw[:, 0] - s_xy[0], draw[:, 1] - s_xy[1])
            pool = draw[(d >= lo) & (d <= hi)]
            if pool.shape[0] < 12:
                d = np.hypot(self.centers[:, 0] - s_xy[0], self.centers[:, 1] - s_xy[1])
                allc = self.centers[(d >= lo) & (d <= hi)]
                if allc.shape[0] == 0:
                    if start is not None:
                        break
                    continue
                pool = allc[rng.integers(allc.shape[0], size=12)]
            for cell in pool[:12]:
                gxy = self._jitter(cell, rng)
                if self.path_bound_ok(s_xy, gxy):
                    return np.array([s_xy[0], s_xy[1], yaw]), gxy
        raise SimError(
            f"could not sample a reachable goal {g.min_distance_m}–{g.max_distance_m} m from "
            f"the start in layout {self.layout.name!r} after {tries} tries; widen the distance "
            "range or check the map's free space"
        )
