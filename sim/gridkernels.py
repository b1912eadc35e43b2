"""Compiled (numba) kernels for the layouts' grids: the clearance grid of start/goal sampling.

:meth:`mapless.sim.layout.Layout.clear` marks the grid cells whose centre lies inside, or
within a radius of, an obstacle. Its numpy version stamps one obstacle at a time (a mesh of
the cells in the obstacle's inflated bounding box, distances to every edge as (cells, edges)
arrays); :func:`stamp_obstacles` runs the same arithmetic per cell in one compiled call, so
it marks exactly the same cells (tests/test_sim_speed_paths.py). A new procedural layout
needs this grid at its first episode, which made it the largest part of an episode reset in
training (``mapless train --recipe transfer`` draws a new layout almost every episode).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from mapless.sim.kernels import _dispatcher

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
Bool = npt.NDArray[np.bool_]


def _stamp_grid(
    mask: Bool,
    verts: F64,
    starts: I64,
    counts: I64,
    circles: F64,
    radius: float,
    ox: float,
    oy: float,
    res: float,
) -> None:
    """Clear ``mask`` where a cell centre is inside, or within ``radius`` of, a convex CCW
    polygon (vertices ``verts[starts[p]:starts[p] + counts[p]]``) or within ``radius`` of a
    circle (cx, cy, r). The arithmetic of ``Layout._stamp``: np.maximum / np.minimum as
    comparisons that keep the first operand on ties, ``math.hypot`` (the C library's
    ``hypot``, as ``np.hypot``)."""
    h, w = mask.shape
    for p in range(starts.shape[0]):
        s = starts[p]
        k = counts[p]
        xmin = xmax = verts[s, 0]
        ymin = ymax = verts[s, 1]
        for j in range(s + 1, s + k):
            xmin = min(xmin, verts[j, 0])
            xmax = max(xmax, verts[j, 0])
            ymin = min(ymin, verts[j, 1])
            ymax = max(ymax, verts[j, 1])
        # the cells of the inflated bounding box (Layout._stamp's window)
        c0 = max(math.floor((xmin - radius - ox) / res), 0)
        c1 = min(math.ceil((xmax + radius - ox) / res) + 1, w)
        r0 = max(math.floor((ymin - radius - oy) / res), 0)
        r1 = min(math.ceil((ymax + radius - oy) / res) + 1, h)
        for r in range(r0, r1):
            py = oy + (r + 0.5) * res
            for c in range(c0, c1):
                if not mask[r, c]:
                    continue
                px = ox + (c + 0.5) * res
                near = False
                inside = True
                for e in range(k):
                    ax = verts[s + e, 0]
                    ay = verts[s + e, 1]
                    nxt = s + (e + 1) % k
                    ex = verts[nxt, 0] - ax
                    ey = verts[nxt, 1] - ay
                    ll = ex * ex + ey * ey
                    if not ll >= 1e-18:
                        ll = 1e-18
                    u = ((px - ax) * ex + (py - ay) * ey) / ll
                    if not u >= 0.0:
                        u = 0.0
                    if not u <= 1.0:
                        u = 1.0
                    if math.hypot(px - ax - u * ex, py - ay - u * ey) < radius:
                        near = True
                        break
                    if ex * (py - ay) - ey * (px - ax) < 0.0:
                        inside = False
                if near or inside:
                    mask[r, c] = False
    for q in range(circles.shape[0]):
        cx = circles[q, 0]
        cy = circles[q, 1]
        cr = circles[q, 2]
        c0 = max(math.floor((cx - cr - radius - ox) / res), 0)
        c1 = min(math.ceil((cx + cr + radius - ox) / res) + 1, w)
        r0 = max(math.floor((cy - cr - radius - oy) / res), 0)
        r1 = min(math.ceil((cy + cr + radius - oy) / res) + 1, h)
        for r in range(r0, r1):
            py = oy + (r + 0.5) * res
            for c in range(c0, c1):
                px = ox + (c + 0.5) * res
                if math.hypot(px - cx, py - cy) < cr + radius:
                    mask[r, c] = False


def stamp_obstacles(
    mask: Bool,
    polygons: list[F64],
    circles: F64,
    radius: float,
    origin: tuple[float, float],
    res: float,
) -> None:
    """Clear, in place, the cells of ``mask`` whose centre is inside, or within ``radius``
    of, one of the convex CCW ``polygons`` or ``circles`` (N, 3): ``Layout._stamp`` of every
    obstacle in one compiled call."""
    if polygons:
        verts = np.ascontiguousarray(np.concatenate(polygons), dtype=np.float64)
        counts = np.array([p.shape[0] for p in polygons], dtype=np.int64)
    else:
        verts = np.zeros((0, 2))
        counts = np.zeros(0, dtype=np.int64)
    starts = np.concatenate(([0], np.cumsum(counts)[:-1])).astype(np.int64)
    _dispatcher(_stamp_grid)(
        mask, verts, starts, counts, np.ascontiguousarray(circles, dtype=np.float64).reshape(-1, 3),
        float(radius), float(origin[0]), float(origin[1]), float(res),
    )  # fmt: skip


__all__ = ["stamp_obstacles"]
