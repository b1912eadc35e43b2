"""Geodesic goal distance: the length of the shortest collision-free path to the goal.

Training-only privileged information for the ``geodesic`` rewards (:mod:`mapless.sim.rewards`):
the simulator knows the layout, so it can measure progress along the way around a wall
instead of in a straight line through it. The policy still sees only the contract's state.

One field per episode (:func:`goal_field`): 8-connected shortest path lengths from the goal
over a ≈0.1 m grid of the cells where the robot's circumscribed disk is clear, computed by
alternating forward/backward Gauss-Seidel sweeps (a chamfer distance transform with
obstacles; it converges to the same lengths as :func:`mapless.sim.sampling.wavefront`, in a
few sweeps instead of one per cell of path). :meth:`GoalField.distance` turns it into a
continuous distance at any point: the smallest (cell length + straight line to the cell
centre) over the cells near the point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.sim.kernels import use_numba
from mapless.sim.layout import Layout
from mapless.sim.sampling import coarse_clear, wavefront

F64 = npt.NDArray[np.float64]
Bool = npt.NDArray[np.bool_]

#: Cell size of the field (m).
FIELD_RES_M = 0.1
#: Half-width (cells) of the window :meth:`GoalField.distance` searches.
WINDOW = 2


def _sweeps(dist: F64, ok: Bool) -> None:
    """Gauss-Seidel chamfer sweeps in place on the padded (H + 2, W + 2) ``dist`` until no
    length changes (cells not ``ok`` stay +inf)."""
    h = dist.shape[0] - 2
    w = dist.shape[1] - 2
    diag = math.sqrt(2.0)
    changed = True
    while changed:
        changed = False
        for r in range(1, h + 1):
            for c in range(1, w + 1):
                if not ok[r, c]:
                    continue
                b = min(
                    dist[r, c],
                    dist[r - 1, c - 1] + diag, dist[r - 1, c] + 1.0,
                    dist[r - 1, c + 1] + diag, dist[r, c - 1] + 1.0,
                )  # fmt: skip
                if b < dist[r, c]:
                    dist[r, c] = b
                    changed = True
        for r in range(h, 0, -1):
            for c in range(w, 0, -1):
                if not ok[r, c]:
                    continue
                b = min(
                    dist[r, c],
                    dist[r + 1, c + 1] + diag, dist[r + 1, c] + 1.0,
                    dist[r + 1, c - 1] + diag, dist[r, c + 1] + 1.0,
                )  # fmt: skip
                if b < dist[r, c]:
                    dist[r, c] = b
                    changed = True


def _lookup(field: F64, ox: float, oy: float, res: float, x: float, y: float, k: int) -> float:
    """min over the cells within ``k`` of (x, y)'s cell of (length · res + |p − centre|);
    NaN when none of them is reachable."""
    h, w = field.shape
    r0 = math.floor((y - oy) / res)
    c0 = math.floor((x - ox) / res)
    best = np.inf
    for r in range(max(r0 - k, 0), min(r0 + k + 1, h)):
        cy = oy + (r + 0.5) * res
        for c in range(max(c0 - k, 0), min(c0 + k + 1, w)):
            f = field[r, c]
            if f < np.inf:
                cx = ox + (c + 0.5) * res
                d = f * res + math.sqrt((x - cx) ** 2 + (y - cy) ** 2)
                if d < best:
                    best = d
    return best if best < np.inf else np.nan


_compiled: dict[str, Any] = {}


def _kernel(name: str) -> Any:
    func = {"sweeps": _sweeps, "lookup": _lookup}[name]
    if not use_numba():
        return func
    if name not in _compiled:
        import numba

        _compiled[name] = numba.njit(cache=True, nogil=True)(func)
    return _compiled[name]


@dataclass(frozen=True)
class GoalField:
    """Path lengths (in cells) to one goal on a grid; +inf where unreachable or blocked."""

    lengths: F64
    origin: tuple[float, float]
    res: float

    def distance(self, xy: npt.ArrayLike) -> float:
        """Geodesic distance (m) from ``xy`` to the goal; NaN if no nearby cell reaches it."""
        p = np.asarray(xy, dtype=np.float64)
        return distance_at(self, float(p[0]), float(p[1]))


def distance_at(f: GoalField, x: float, y: float) -> float:
    """:meth:`GoalField.distance` at (x, y) (the simulator's per-step call)."""
    lookup = _kernel("lookup")
    ox, oy = f.origin
    d: float = lookup(f.lengths, ox, oy, f.res, x, y, WINDOW)
    if d != d:  # NaN: squeezed off the clear grid (touching distance): look wider
        d = lookup(f.lengths, ox, oy, f.res, x, y, 3 * WINDOW)
    return d


def distances_at(fields: list[GoalField | None], xy: list[list[float]]) -> F64:
    """:func:`distance_at` of ``fields[k]`` at ``xy[k]`` for every k (NaN where the field
    is None): the simulator's per-step call for a batch, the kernel looked up once."""
    lookup = _kernel("lookup")
    out = np.full(len(fields), np.nan)
    for k, f in enumerate(fields):
        if f is None:
            continue
        x, y = xy[k]
        ox, oy = f.origin
        d = lookup(f.lengths, ox, oy, f.res, x, y, WINDOW)
        if d != d:  # as distance_at
            d = lookup(f.lengths, ox, oy, f.res, x, y, 3 * WINDOW)
        out[k] = d
    return out


def clear_grid(layout: Layout, radius_m: float) -> tuple[Bool, float]:
    """The coarse grid of cells where a disk of ``radius_m`` is clear, and its cell size."""
    factor = max(1, round(FIELD_RES_M / layout.grid_res))
    return coarse_clear(layout.clear(radius_m), factor), layout.grid_res * factor


def goal_field(layout: Layout, goal: npt.ArrayLike, radius_m: float) -> GoalField | None:
    """The geodesic field of ``goal`` for a robot of circumscribed radius ``radius_m``.

    None if no clear cell lies within 0.3 m of the goal (the reward then falls back to the
    straight-line distance).
    """
    free, res = clear_grid(layout, radius_m)
    g = np.asarray(goal, dtype=np.float64)
    ox, oy = layout.grid_origin
    h, w = free.shape
    r, c = int((g[1] - oy) // res), int((g[0] - ox) // res)
    best: tuple[float, int, int] | None = None
    for dr in range(-3, 4):
        for dc in range(-3, 4):
            rr, cc = r + dr, c + dc
            if 0 <= rr < h and 0 <= cc < w and free[rr, cc]:
                cand = (math.hypot(dr, dc), rr, cc)
                best = cand if best is None or cand < best else best
    if best is None:
        return None
    _, gr, gc = best
    if use_numba():
        dist = np.full((h + 2, w + 2), np.inf)
        ok = np.zeros((h + 2, w + 2), dtype=bool)
        ok[1:-1, 1:-1] = free
        dist[gr + 1, gc + 1] = 0.0
        _kernel("sweeps")(dist, ok)
        lengths = dist[1:-1, 1:-1].copy()
    else:
        lengths = wavefront(free, (gr, gc), float(h * w))
    return GoalField(lengths, (ox, oy), res)


__all__ = ["FIELD_RES_M", "GoalField", "clear_grid", "distance_at", "distances_at", "goal_field"]
