"""Static worlds: convex polygons, circles and one-sided edges, plus a traversability grid.

Every scenario (the paper's room, procedural layouts, map_server maps) produces a
:class:`Layout`. Raycasting uses its edges and circles; pymunk collision uses its polygons
(or edges, for maps) and circles; start/goal sampling uses its ``free`` grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from mapless.sim.errors import SimError
from mapless.sim.gridkernels import stamp_obstacles
from mapless.sim.kernels import use_numba

F64 = npt.NDArray[np.float64]
Bool = npt.NDArray[np.bool_]


def box(cx: float, cy: float, w: float, h: float, yaw: float = 0.0) -> F64:
    """A rectangle centred at (cx, cy), width w (x), height h (y), as a CCW (4, 2) polygon."""
    hx, hy = w / 2.0, h / 2.0
    pts = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    return np.asarray(pts @ rot.T + np.array([cx, cy]), dtype=np.float64)


def _next(q: F64) -> F64:
    """Vertices shifted by one: q[i + 1] (cyclic)."""
    return np.concatenate((q[1:], q[:1]))


def ccw(poly: F64) -> F64:
    """The polygon with counter-clockwise vertex order."""
    q = np.asarray(poly, dtype=np.float64)
    n = _next(q)
    area2 = float(np.sum(q[:, 0] * n[:, 1] - n[:, 0] * q[:, 1]))
    return q if area2 > 0 else q[::-1].copy()


def _edges_of(q: F64) -> F64:
    """Edges (ax, ay, bx, by) of an already counter-clockwise polygon."""
    return np.concatenate([q, _next(q)], axis=1)


def polygon_edges(polys: list[F64]) -> F64:
    """One-sided edges (ax, ay, bx, by) of CCW polygons: the outside is on each edge's right."""
    if not polys:
        return np.zeros((0, 4))
    return np.concatenate([_edges_of(ccw(p)) for p in polys], axis=0)


def point_segment_distance(points: F64, edges: F64) -> F64:
    """(P, E) distances from points (P, 2) to segments (E, 4)."""
    px = points[:, 0:1]
    py = points[:, 1:2]
    ax, ay = edges[None, :, 0], edges[None, :, 1]
    ex, ey = edges[None, :, 2] - ax, edges[None, :, 3] - ay
    ll = np.maximum(ex * ex + ey * ey, 1e-18)
    u = np.minimum(np.maximum(((px - ax) * ex + (py - ay) * ey) / ll, 0.0), 1.0)
    return np.asarray(np.hypot(px - ax - u * ex, py - ay - u * ey), dtype=np.float64)


def points_in_polygons(points: F64, polys: list[F64]) -> Bool:
    """(P,) True where a point lies inside any of the convex polygons."""
    if not polys or points.shape[0] == 0:
        return np.zeros(points.shape[0], dtype=bool)
    edges = [_edges_of(ccw(p)) for p in polys]
    return _inside_edges(points, np.concatenate(edges), [e.shape[0] for e in edges])


def _inside_edges(points: F64, edges: F64, sizes: list[int]) -> Bool:
    """Points inside any convex polygon given by its CCW edges (consecutive groups of sizes)."""
    ax, ay = edges[None, :, 0], edges[None, :, 1]
    ex, ey = edges[None, :, 2] - ax, edges[None, :, 3] - ay
    cross = ex * (points[:, 1:2] - ay) - ey * (points[:, 0:1] - ax)
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1])).astype(np.int64)
    worst = np.minimum.reduceat(cross, starts, axis=1)  # (P, polygons)
    return np.asarray((worst >= 0.0).any(axis=1), dtype=bool)


@dataclass
class Layout:
    """A static world.

    Attributes:
        name: for messages and renders.
        bounds: (xmin, ymin, xmax, ymax) of the area of interest (rendering, sampling).
        polygons: convex obstacle polygons (pymunk Poly shapes; their edges are raycast).
        circles: (C, 3) cx, cy, radius.
        edges: (E, 4) one-sided edges for raycasting (free side on the right). For polygon
            worlds these are the polygons' edges; for maps the obstacle-cell boundaries.
        edges_are_collision: True for maps: pymunk collides with the edges (as thin
            segments) instead of polygons.
        free: traversability grid (rows = y, from ``grid_origin`` upward), True where a
            cell is known free space before inflating by the robot (maps); for polygon
            worlds it only marks the area inside ``bounds``, the obstacles being applied
            exactly by :meth:`clear`.
        grid_origin: world (x, y) of cell (0, 0)'s lower-left corner.
        grid_res: cell size in metres.
        map_frame: for maps, the map_server origin (x, y, yaw): the layout is the image's
            own frame, which is the map frame rotated by ``yaw`` about (x, y). (0, 0, 0)
            for every other world.
    """

    name: str
    bounds: tuple[float, float, float, float]
    polygons: list[F64] = field(default_factory=list)
    circles: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    edges: F64 = field(default_factory=lambda: np.zeros((0, 4)))
    edges_are_collision: bool = False
    free: Bool = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    grid_origin: tuple[float, float] = (0.0, 0.0)
    grid_res: float = 0.05
    map_frame: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _clear_cache: dict[float, Bool] = field(default_factory=dict, repr=False)
    _polygon_edges: list[F64] = field(default_factory=list, repr=False)

    def polygon_edges(self) -> F64:
        """Every edge of every obstacle polygon, hidden ones included (cached)."""
        if not self._polygon_edges:
            self._polygon_edges.append(polygon_edges(self.polygons))
        return self._polygon_edges[0]

    def from_map_frame(self, x: float, y: float, yaw: float = 0.0) -> tuple[float, float, float]:
        """A pose given in the map frame, in the layout's frame (see ``map_frame``)."""
        ox, oy, oyaw = self.map_frame
        if oyaw == 0.0:
            return (x, y, yaw)
        c, s = math.cos(oyaw), math.sin(oyaw)
        dx, dy = x - ox, y - oy
        rel = yaw - oyaw
        return (
            ox + c * dx + s * dy,
            oy - s * dx + c * dy,
            math.atan2(math.sin(rel), math.cos(rel)),
        )

    def to_map_frame(self, x: float, y: float, yaw: float = 0.0) -> tuple[float, float, float]:
        """A pose in the layout's frame, in the map frame (inverse of :meth:`from_map_frame`)."""
        ox, oy, oyaw = self.map_frame
        if oyaw == 0.0:
            return (x, y, yaw)
        c, s = math.cos(oyaw), math.sin(oyaw)
        dx, dy = x - ox, y - oy
        rel = yaw + oyaw
        return (
            ox + c * dx - s * dy,
            oy + s * dx + c * dy,
            math.atan2(math.sin(rel), math.cos(rel)),
        )

    def cell_centers(self) -> F64:
        """(H, W, 2) world coordinates of every grid cell's centre."""
        h, w = self.free.shape
        xs = self.grid_origin[0] + (np.arange(w) + 0.5) * self.grid_res
        ys = self.grid_origin[1] + (np.arange(h) + 0.5) * self.grid_res
        gx, gy = np.meshgrid(xs, ys)
        return np.stack([gx, gy], axis=-1)

    def world_to_cell(
        self, xy: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """(row, col) of the cells containing world points (..., 2)."""
        p = np.asarray(xy, dtype=np.float64)
        col = np.floor((p[..., 0] - self.grid_origin[0]) / self.grid_res).astype(np.int64)
        row = np.floor((p[..., 1] - self.grid_origin[1]) / self.grid_res).astype(np.int64)
        return row, col

    def clear(self, radius: float) -> Bool:
        """Cells whose centre is at least ``radius`` from every obstacle and in known free space.

        A robot of circumscribed radius ``radius`` centred at such a cell's centre touches
        nothing. Polygon worlds are checked exactly per cell centre (each obstacle only
        against the cells near it); map worlds dilate the blocked cells by ``radius``.
        Cached per radius.
        """
        key = round(float(radius), 4)
        if key in self._clear_cache:
            return self._clear_cache[key]
        if self.polygons or len(self.circles):
            clear = self.free.copy()
            if use_numba():  # the same cells, in one compiled call (sim/gridkernels.py)
                stamp_obstacles(
                    clear, self.polygons, self.circles, radius, self.grid_origin, self.grid_res
                )
            else:
                for poly in self.polygons:
                    self._stamp(clear, poly, None, radius)
                for c in self.circles:
                    self._stamp(clear, None, c, radius)
        else:
            clear = ~dilate(~self.free, radius, self.grid_res)
        self._clear_cache[key] = clear
        return clear

    def _stamp(self, mask: Bool, poly: F64 | None, circle: F64 | None, radius: float) -> None:
        """Set False the cells whose centre is inside, or within ``radius`` of, one obstacle."""
        if poly is not None:
            lo = poly.min(axis=0) - radius
            hi = poly.max(axis=0) + radius
        else:
            assert circle is not None
            lo = circle[:2] - circle[2] - radius
            hi = circle[:2] + circle[2] + radius
        res = self.grid_res
        ox, oy = self.grid_origin
        h, w = mask.shape
        c0 = max(math.floor((lo[0] - ox) / res), 0)
        c1 = min(math.ceil((hi[0] - ox) / res) + 1, w)
        r0 = max(math.floor((lo[1] - oy) / res), 0)
        r1 = min(math.ceil((hi[1] - oy) / res) + 1, h)
        if c1 <= c0 or r1 <= r0:
            return
        xs = ox + (np.arange(c0, c1) + 0.5) * res
        ys = oy + (np.arange(r0, r1) + 0.5) * res
        gx, gy = np.meshgrid(xs, ys)
        pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
        if poly is not None:
            edges = _edges_of(poly)  # layout polygons are stored counter-clockwise
            near = point_segment_distance(pts, edges).min(axis=1) < radius
            near |= _inside_edges(pts, edges, [edges.shape[0]])
        else:
            assert circle is not None
            near = np.hypot(pts[:, 0] - circle[0], pts[:, 1] - circle[1]) < circle[2] + radius
        mask[r0:r1, c0:c1] &= ~near.reshape(r1 - r0, c1 - c0)


def dilate(blocked: Bool, radius: float, res: float) -> Bool:
    """Cells whose centre is within ``radius`` of any blocked cell (cells are squares)."""
    r_cells = math.ceil(radius / res + 0.5)
    h, w = blocked.shape
    out = blocked.copy()
    padded = np.pad(blocked, r_cells, constant_values=True)
    for dy in range(-r_cells, r_cells + 1):
        for dx in range(-r_cells, r_cells + 1):
            ddx = max(abs(dx) - 0.5, 0.0) * res
            ddy = max(abs(dy) - 0.5, 0.0) * res
            if (dx or dy) and math.hypot(ddx, ddy) < radius:
                out |= padded[r_cells + dy : r_cells + dy + h, r_cells + dx : r_cells + dx + w]
    return out


def visible_edges(edges: F64, polys: list[F64], bounds: tuple[float, float, float, float]) -> F64:
    """Drop edges no ray from free space can reach: their outside is inside another obstacle
    or outside ``bounds`` (e.g. the outer faces of the room's walls)."""
    if edges.shape[0] == 0:
        return edges
    ex = edges[:, 2] - edges[:, 0]
    ey = edges[:, 3] - edges[:, 1]
    ln = np.maximum(np.hypot(ex, ey), 1e-12)
    nx, ny = ey / ln, -ex / ln  # outward normal (free side on the right)
    hidden = np.ones(edges.shape[0], dtype=bool)
    xmin, ymin, xmax, ymax = bounds
    # points_in_polygons(pts, polys) for the three sample points, the polygons' edges built once
    poly_edges = [_edges_of(ccw(p)) for p in polys]
    sizes = [e.shape[0] for e in poly_edges]
    all_edges = np.concatenate(poly_edges) if polys else np.zeros((0, 4))
    for u in (0.02, 0.5, 0.98):
        px = edges[:, 0] + u * ex + 1e-4 * nx
        py = edges[:, 1] + u * ey + 1e-4 * ny
        pts = np.stack([px, py], axis=1)
        out = (px < xmin) | (px > xmax) | (py < ymin) | (py > ymax)
        inside = _inside_edges(pts, all_edges, sizes) if polys else np.zeros(pts.shape[0], bool)
        hidden &= out | inside
    return edges[~hidden]


def polygon_layout(
    name: str,
    bounds: tuple[float, float, float, float],
    polygons: list[F64],
    circles: F64 | None = None,
    grid_res: float = 0.05,
) -> Layout:
    """A layout of convex polygons and circles; the free grid covers ``bounds``."""
    xmin, ymin, xmax, ymax = bounds
    if not (xmax > xmin and ymax > ymin):
        raise SimError(
            f"layout {name!r}: bounds must have xmax > xmin and ymax > ymin, got {bounds}"
        )
    w = math.ceil((xmax - xmin) / grid_res)
    h = math.ceil((ymax - ymin) / grid_res)
    circ = (
        np.zeros((0, 3))
        if circles is None
        else np.asarray(circles, dtype=np.float64).reshape(-1, 3)
    )
    polys = [ccw(np.asarray(p, dtype=np.float64)) for p in polygons]
    layout = Layout(
        name=name,
        bounds=bounds,
        polygons=polys,
        circles=circ,
        edges=visible_edges(polygon_edges(polys), polys, bounds),
        free=np.ones((h, w), dtype=bool),
        grid_origin=(xmin, ymin),
        grid_res=grid_res,
    )
    # ``free`` stays "inside the bounds": clear() removes every obstacle (and its inflation)
    # exactly from the geometry, so stamping the obstacles' interiors here too would be wasted
    return layout


def walls_around(bounds: tuple[float, float, float, float], thickness: float = 0.1) -> list[F64]:
    """Four wall rectangles whose inner faces are exactly the edges of ``bounds``."""
    xmin, ymin, xmax, ymax = bounds
    t = thickness
    w = xmax - xmin
    h = ymax - ymin
    cx = (xmin + xmax) / 2
    cy = (ymin + ymax) / 2
    return [
        box(cx, ymin - t / 2, w + 2 * t, t),
        box(cx, ymax + t / 2, w + 2 * t, t),
        box(xmin - t / 2, cy, t, h + 2 * t),
        box(xmax + t / 2, cy, t, h + 2 * t),
    ]
