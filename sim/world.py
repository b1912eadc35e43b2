"""The world of each env: its layout, pymunk space, padded geometry and moving obstacles.

:class:`WorldGeometry` holds, for N envs at once, what the other parts of a step read:

* the per-env :class:`World` (layout, start/goal sampler, true robot, pymunk space with the
  static shapes, the robot's body and footprint, per-episode randomization draws);
* the geometry padded to one array per kind, ``seg_pad`` (N, S, 4) and ``circ_pad``
  (N, C, 3), which the raycaster and the broad phase read (unused slots: degenerate
  segments and zero-radius circles far away);
* moving obstacles (circles going back and forth on a segment), as flat (N, K) arrays.

Big maps are cropped: only the edges within range + 2 m of the robot are raycast and put into
pymunk, re-cropped when the robot has moved :data:`RECROP_DISTANCE_M`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import pymunk

from mapless.runtime.profiles import RobotProfile
from mapless.sim.layout import Layout
from mapless.sim.sampling import StartGoalSampler, line_of_sight

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

#: Worlds with more edges than this raycast only those near the robot.
CROP_EDGE_COUNT = 400
#: Re-crop when the robot is this far from where the crop was made (m).
RECROP_DISTANCE_M = 1.0
#: Padding for unused geometry slots: degenerate segments / zero circles far away.
FAR = 1.0e6


def circumscribed_radius(robot: RobotProfile) -> float:
    """Radius of the smallest origin-centred circle containing the footprint."""
    r = robot.footprint_radius_m
    for x, y in robot.footprint:
        r = max(r, math.hypot(x, y))
    return float(r)


@dataclass
class World:
    """One env's episode: its layout, pymunk space, true robot and randomization draws."""

    layout: Layout
    sampler: StartGoalSampler
    robot: RobotProfile  # true (possibly scaled) robot
    radius: float  # circumscribed radius of the true footprint
    space: pymunk.Space = field(repr=False)
    body: pymunk.Body = field(repr=False)
    shape: pymunk.Shape = field(repr=False)
    moving_bodies: list[pymunk.Body] = field(default_factory=list, repr=False)
    static_body: pymunk.Body | None = field(default=None, repr=False)
    static_shapes: list[pymunk.Shape] = field(default_factory=list, repr=False)
    edges: F64 = field(default_factory=lambda: np.zeros((0, 4)))
    #: what pymunk collides with, as edges: ``edges`` for maps, every polygon edge otherwise
    collision_edges: F64 = field(default_factory=lambda: np.zeros((0, 4)))
    #: the true footprint polygon (P, 2) in the robot frame (P = 0: a disc)
    footprint: F64 = field(default_factory=lambda: np.zeros((0, 2)))
    anchor: F64 = field(default_factory=lambda: np.zeros(2))
    mount_error: float = 0.0
    range_bias: float = 0.0
    range_clip: float = math.inf
    sensor_delay: int = 0
    actuation_delay: int = 0
    scale: float = 1.0


def point_segment_distance(p: F64, a: F64, b: F64) -> float:
    """Distance from point p to segment a-b (all (2,))."""
    e = b - a
    ll = float(e @ e)
    u = 0.0 if ll == 0 else float(np.clip((p - a) @ e / ll, 0.0, 1.0))
    return float(np.hypot(*(p - a - u * e)))


def edges_near(edges: F64, center: F64, radius: float) -> F64:
    """The edges (E, 4) that come within ``radius`` of ``center``."""
    ax, ay = edges[:, 0], edges[:, 1]
    ex, ey = edges[:, 2] - ax, edges[:, 3] - ay
    ll = np.maximum(ex * ex + ey * ey, 1e-18)
    u = np.clip(((center[0] - ax) * ex + (center[1] - ay) * ey) / ll, 0.0, 1.0)
    d = np.hypot(center[0] - ax - u * ex, center[1] - ay - u * ey)
    return np.asarray(edges[d <= radius], dtype=np.float64)


class WorldGeometry:
    """The worlds of N envs and their geometry as padded arrays (see the module docstring).

    Args:
        n_envs: N.
        n_moving: moving obstacles per env (K).
        moving_radius_m, moving_speed_mps: of every moving obstacle.
        crop_radius_m: big layouts keep the edges within this distance of the robot.
    """

    def __init__(
        self,
        n_envs: int,
        n_moving: int,
        moving_radius_m: float,
        moving_speed_mps: float,
        crop_radius_m: float,
    ) -> None:
        n, k = n_envs, n_moving
        self.n = n
        self.worlds: list[World | None] = [None] * n
        self.n_moving = k
        self.moving_radius_m = moving_radius_m
        self.moving_speed_mps = moving_speed_mps
        self.crop_radius_m = crop_radius_m
        self.mov_a = np.zeros((n, k, 2))
        self.mov_b = np.zeros((n, k, 2))
        self.mov_s = np.zeros((n, k))
        self.mov_dir = np.ones((n, k))
        self.mov_len = np.ones((n, k))
        self.mov_pos = np.zeros((n, k, 2))
        self.seg_pad = np.full((n, 0, 4), FAR)
        #: (N, S', 4) the collision edges (:attr:`World.collision_edges`), padded alike
        self.col_pad = np.full((n, 0, 4), FAR)
        self.circ_pad = np.full((n, k, 3), FAR)
        self.circ_pad[..., 2] = 0.0
        self.n_static_circles = 0
        self.has_big_layout = False
        #: (N, P, 2) each env's true footprint polygon (P = 0: disc robots) and its disc
        #: radius, for the compiled collision pre-check
        self.footprints = np.zeros((n, 0, 2))
        self.footprint_radius = np.zeros(n)
        #: one pymunk space of static shapes per layout (by identity), shared by every env
        #: on that layout while it has no moving obstacles and is not cropped (see
        #: :meth:`fill_space`)
        self.shared_spaces: dict[int, tuple[Layout, pymunk.Space]] = {}

    # ------------------------------------------------------------------ building

    def build(
        self,
        layout: Layout,
        sampler: StartGoalSampler,
        robot: RobotProfile,
        scale: float,
        start: F64,
        previous: World | None = None,
    ) -> World:
        """A new episode's world around ``start`` (reusing what ``previous`` allows)."""
        space = self.shared_space(layout) if self.shares(layout) else pymunk.Space()
        if previous is not None and (previous.robot is robot or previous.robot == robot):
            body, shape = previous.body, previous.shape  # never added to a space: reusable
            radius, footprint = previous.radius, previous.footprint
        else:
            body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            if robot.footprint:
                shape = pymunk.Poly(body, [(float(x), float(y)) for x, y in robot.footprint])
            else:
                shape = pymunk.Circle(body, robot.footprint_radius_m)
            radius = circumscribed_radius(robot)
            footprint = np.asarray(robot.footprint, dtype=np.float64).reshape(-1, 2)
            footprint.setflags(write=False)
        world = World(
            layout=layout,
            sampler=sampler,
            robot=robot,
            radius=radius,
            space=space,
            body=body,
            shape=shape,
            scale=scale,
            footprint=footprint,
        )
        self.fill_space(world, start[:2], previous, space)
        return world

    def fill_space(
        self,
        world: World,
        center: F64,
        previous: World | None = None,
        space: pymunk.Space | None = None,
    ) -> None:
        """(Re)build the world's pymunk space and local edge set around ``center``.

        Worlds without moving obstacles on an uncropped layout share one space of the
        layout's static shapes (:attr:`shared_spaces`): the simulator only asks it
        ``shape_query`` of a footprint that is not in the space, which reads the shapes and
        changes nothing, so every env sees what a space of its own would give. Otherwise
        every episode (and every re-crop) gets a new ``pymunk.Space`` (``space``, if given,
        must be a fresh one), and the static shapes of the env's previous episode are moved
        into it when the layout is the same and uncropped (building shapes is the expensive
        part, not the space).
        """
        layout = world.layout
        edges = layout.edges
        cropped = edges.shape[0] > CROP_EDGE_COUNT
        if cropped:
            edges = edges_near(edges, center, self.crop_radius_m)
        world.edges = edges
        world.collision_edges = edges if layout.edges_are_collision else layout.polygon_edges()
        world.anchor = np.array(center, dtype=np.float64)
        if self.shares(layout):
            world.space = self.shared_space(layout)
            world.static_body, world.static_shapes = None, []
            world.moving_bodies = []
            return
        if space is None:
            space = pymunk.Space()  # fresh: Chipmunk keeps hidden contact caches
        if (
            previous is not None
            and previous.layout is layout
            and not cropped
            and previous.static_body is not None
        ):
            static, shapes = previous.static_body, previous.static_shapes
            previous.space.remove(static, *shapes)
            previous.static_body = None
        else:
            static, *shapes = self.static_shapes(layout, edges)
        space.add(static, *shapes)
        world.static_body = static
        world.static_shapes = shapes
        bodies = []
        for _ in range(self.n_moving):
            mb = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            space.add(mb, pymunk.Circle(mb, self.moving_radius_m))
            bodies.append(mb)
        world.space = space
        world.moving_bodies = bodies

    #: At most this many shared spaces are kept (procedural layouts change per episode).
    MAX_SHARED_SPACES = 64

    def shares(self, layout: Layout) -> bool:
        """Whether worlds on ``layout`` use the shared space (see :meth:`fill_space`)."""
        return self.n_moving == 0 and layout.edges.shape[0] <= CROP_EDGE_COUNT

    def shared_space(self, layout: Layout) -> pymunk.Space:
        """The space of ``layout``'s static shapes that its worlds share (built once)."""
        shared = self.shared_spaces.get(id(layout))
        if shared is None or shared[0] is not layout:
            shared = (layout, pymunk.Space())
            shared[1].add(*self.static_shapes(layout, layout.edges))
            self.shared_spaces[id(layout)] = shared
            while len(self.shared_spaces) > self.MAX_SHARED_SPACES:
                self.shared_spaces.pop(next(iter(self.shared_spaces)))
        return shared[1]

    @staticmethod
    def static_shapes(layout: Layout, edges: F64) -> list[Any]:
        """A static body followed by its shapes: ``edges`` as segments (maps) or the
        layout's polygons, and its circles."""
        static = pymunk.Body(body_type=pymunk.Body.STATIC)
        shapes: list[pymunk.Shape] = []
        if layout.edges_are_collision:
            shapes += [pymunk.Segment(static, (e[0], e[1]), (e[2], e[3]), 0.0) for e in edges]
        else:
            shapes += [pymunk.Poly(static, [tuple(p) for p in poly]) for poly in layout.polygons]
        shapes += [
            pymunk.Circle(static, float(c[2]), (float(c[0]), float(c[1]))) for c in layout.circles
        ]
        return [static, *shapes]

    def place(self, i: int, world: World) -> None:
        """Make ``world`` env i's and write its geometry into the padded arrays."""
        previous = self.worlds[i]
        self.worlds[i] = world
        if (
            previous is None
            or previous.edges is not world.edges
            or previous.collision_edges is not world.collision_edges
            or previous.layout.circles is not world.layout.circles
        ):  # (the same arrays as the previous episode's: its rows already hold them)
            self.set_geometry(i)
        fp = world.footprint
        if fp.shape[0] != self.footprints.shape[1]:  # the first world (one profile per sim)
            self.footprints = np.zeros((self.n, fp.shape[0], 2))
        self.footprints[i] = fp
        self.footprint_radius[i] = world.robot.footprint_radius_m
        if world.layout.edges.shape[0] > CROP_EDGE_COUNT:
            self.has_big_layout = True

    def set_geometry(self, i: int) -> None:
        """Write env i's local edges and circles into the padded per-env geometry arrays."""
        w = self.worlds[i]
        assert w is not None
        ne = w.edges.shape[0]
        nc = w.layout.circles.shape[0]
        if ne > self.seg_pad.shape[1]:
            grown = np.full((self.n, ne, 4), FAR)
            grown[:, : self.seg_pad.shape[1]] = self.seg_pad
            self.seg_pad = grown
        if nc > self.n_static_circles:
            k = self.n_moving
            grown = np.full((self.n, nc + k, 3), FAR)
            grown[..., 2] = 0.0
            grown[:, : self.n_static_circles] = self.circ_pad[:, : self.n_static_circles]
            grown[:, nc:] = self.circ_pad[:, self.n_static_circles :]
            self.circ_pad = grown
            self.n_static_circles = nc
        self.seg_pad[i] = FAR
        self.seg_pad[i, :ne] = w.edges
        nce = w.collision_edges.shape[0]
        if nce > self.col_pad.shape[1]:
            grown = np.full((self.n, nce, 4), FAR)
            grown[:, : self.col_pad.shape[1]] = self.col_pad
            self.col_pad = grown
        self.col_pad[i] = FAR
        self.col_pad[i, :nce] = w.collision_edges
        self.circ_pad[i, : self.n_static_circles] = (FAR, FAR, 0.0)
        self.circ_pad[i, :nc] = w.layout.circles

    def recrop(self, pose: F64) -> list[int]:
        """Re-crop the big worlds whose robot moved away from the crop; the envs re-cropped."""
        if not self.has_big_layout:
            return []
        done = []
        for i, w in enumerate(self.worlds):
            if w is None or w.layout.edges.shape[0] <= CROP_EDGE_COUNT:
                continue
            if float(np.hypot(*(pose[i, :2] - w.anchor))) > RECROP_DISTANCE_M:
                self.fill_space(w, pose[i, :2])
                self.set_geometry(i)
                done.append(i)
        return done

    # ------------------------------------------------------------------ moving obstacles

    def reset_moving(
        self,
        i: int,
        rng: np.random.Generator,
        sampler: StartGoalSampler,
        start: F64,
        goal: F64,
        body_radius: float,
    ) -> None:
        """Draw env i's moving obstacles' paths, away from the start and the goal."""
        k = self.n_moving
        if k == 0:
            return
        r_obs = self.moving_radius_m
        clear = sampler.layout.clear(r_obs + 0.02)
        centers = sampler.layout.cell_centers().reshape(-1, 2)[np.flatnonzero(clear.reshape(-1))]
        keep = body_radius + r_obs + 0.3
        for j in range(k):
            for _ in range(100):
                a = centers[rng.integers(centers.shape[0])]
                ang = rng.uniform(-math.pi, math.pi)
                length = rng.uniform(1.0, 3.0)
                b = a + length * np.array([math.cos(ang), math.sin(ang)])
                if not line_of_sight(clear, sampler.layout, a, b):
                    continue
                if (
                    point_segment_distance(start[:2], a, b) < keep
                    or point_segment_distance(goal, a, b) < r_obs + 0.3
                ):
                    continue
                break
            else:
                a = b = np.array([1e6 + 10 * j, 1e6])  # nowhere to put it: park it far away
                length = 1.0
            self.mov_a[i, j] = a
            self.mov_b[i, j] = b
            self.mov_len[i, j] = max(float(np.hypot(*(b - a))), 1e-6)
            self.mov_s[i, j] = rng.uniform(0, self.mov_len[i, j])
            self.mov_dir[i, j] = 1.0 if rng.random() < 0.5 else -1.0
        self.update_moving_pos(np.array([i]))

    def update_moving_pos(self, envs: I64) -> None:
        """Positions of the listed envs' obstacles from their path coordinates."""
        u = (self.mov_s[envs] / self.mov_len[envs])[..., None]
        self.mov_pos[envs] = self.mov_a[envs] * (1 - u) + self.mov_b[envs] * u

    def advance_moving(self, dt: F64) -> tuple[F64, F64]:
        """Move obstacles by dt (per env); returns (positions before, after)."""
        before = self.mov_pos.copy()
        s = self.mov_s + self.mov_dir * self.moving_speed_mps * dt[:, None]
        over = s > self.mov_len
        s = np.where(over, 2 * self.mov_len - s, s)
        self.mov_dir = np.where(over, -1.0, self.mov_dir)
        under = s < 0
        s = np.where(under, -s, s)
        self.mov_dir = np.where(under, 1.0, self.mov_dir)
        self.mov_s = np.clip(s, 0, self.mov_len)
        self.update_moving_pos(np.arange(self.n))
        return before, self.mov_pos.copy()

    def write_moving(self) -> None:
        """Write the moving obstacles' current positions into ``circ_pad``."""
        if self.n_moving:
            self.circ_pad[:, self.n_static_circles :, 0:2] = self.mov_pos
            self.circ_pad[:, self.n_static_circles :, 2] = self.moving_radius_m
