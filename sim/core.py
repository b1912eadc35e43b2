"""The batched simulator core: N independent worlds stepped together with numpy.

Both the single :class:`~mapless.sim.env.NavEnv` (N = 1) and the vector
:class:`~mapless.sim.env.NavVecEnv` are thin wrappers around :class:`BatchSim`, which is why
their trajectories agree exactly for the same seeds.

Per control step (``control_period_s``, 0.2 s):

1. actions → wheel commands with the contract's ``actions_to_commands`` (nominal profile);
2. optional actuation latency; the true wheels approach the commanded speed under the
   profile's acceleration limit, integrated exactly (arcs) over ``substeps`` substeps;
3. collisions: a numpy broad phase (clearance vs. the distance the footprint can sweep)
   selects the worlds that might touch something; for those, pymunk contact detection
   (``Space.shape_query`` of the footprint polygon) checks every substep and bisects the
   contact time, and the robot stops at the last contact-free pose;
4. LiDAR: vectorized raycasting, sensor randomization, optional sensor latency;
5. the contract's ``compute_sectors_batch`` and ``build_states`` give the 14-dim state.

One world (N = 1) takes the contract's per-scan functions instead (``actions_to_commands`` on
one action, ``sectors_from_ranges`` on one scan, ``build_state``; each equals its batch row
exactly), a raycaster variant with few numpy calls, and the motor model in Python floats: the
same operations in the same order, so single and batched trajectories stay bit-identical
while the single env pays far less numpy per-call overhead.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import pymunk

from mapless.runtime.contract import (
    Contract,
    actions_to_commands,
    build_state,
    build_states,
    compute_sectors_batch,
    sector_layout,
    sectors_from_ranges,
)
from mapless.runtime.profiles import RobotProfile, load_profile
from mapless.sim.config import SimConfig
from mapless.sim.errors import SimError
from mapless.sim.layout import Layout
from mapless.sim.noise import StepNoise, normal, uniform
from mapless.sim.raycast import cast_rays_padded
from mapless.sim.rewards import RewardInputs, get_reward
from mapless.sim.sampling import GoalSpec, StartGoalSampler, line_of_sight
from mapless.sim.scenarios import (
    PAPER_FIXED_GOAL,
    PAPER_FIXED_START,
    easy_layout,
    map_scenario_layout,
    paper_layout,
    procedural_layout,
    seed_range,
)

log = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
Bool = npt.NDArray[np.bool_]

OUTCOME_RUNNING, OUTCOME_GOAL, OUTCOME_COLLISION, OUTCOME_TIMEOUT = 0, 1, 2, 3
OUTCOME_NAMES = ("running", "goal", "collision", "timeout")

#: Worlds with more edges than this raycast only those near the robot.
CROP_EDGE_COUNT = 400
#: Re-crop when the robot is this far from where the crop was made (m).
RECROP_DISTANCE_M = 1.0
BISECTION_ITERATIONS = 9
#: Padding for unused geometry slots: degenerate segments / zero circles far away.
FAR = 1.0e6
# indices into the per-reset seed vector
_S_LAYOUT, _S_STARTGOAL, _S_MOVING, _S_EPISODE = 0, 1, 2, 3
_EPISODE_OPTIONS = (
    "range_bias_max_m",
    "max_range_clip_min_m",
    "mount_yaw_error_max_rad",
    "sensor_latency_max_steps",
    "actuation_latency_max_steps",
    "profile_scale_max",
)


def circumscribed_radius(robot: RobotProfile) -> float:
    """Radius of the smallest origin-centred circle containing the footprint."""
    r = robot.footprint_radius_m
    for x, y in robot.footprint:
        r = max(r, math.hypot(x, y))
    return r


def integrate_substeps(pose: F64, v: F64, w: F64, dt: F64) -> F64:
    """Poses after each of K substeps, (K + 1, N, 3), from pose (N, 3), v, w (K, N), dt (N,).

    Same arcs as :func:`integrate`, accumulated with cumulative sums.
    """
    dth = w * dt[None]
    theta = pose[None, :, 2] + np.concatenate([np.zeros((1, pose.shape[0])), np.cumsum(dth, 0)])
    mid = theta[:-1] + 0.5 * dth
    half = 0.5 * dth
    nonzero = half != 0.0
    safe = np.where(nonzero, half, 1.0)
    chord = v * dt[None] * np.where(nonzero, np.sin(safe) / safe, 1.0)
    out = np.empty((v.shape[0] + 1, pose.shape[0], 3))
    out[0] = pose
    out[1:, :, 0] = pose[None, :, 0] + np.cumsum(chord * np.cos(mid), 0)
    out[1:, :, 1] = pose[None, :, 1] + np.cumsum(chord * np.sin(mid), 0)
    out[1:, :, 2] = np.mod(theta[1:] + math.pi, 2 * math.pi) - math.pi
    return out


def integrate(pose: F64, v: F64, w: F64, dt: F64) -> F64:
    """Exact unicycle integration over dt with constant v, w (arcs); pose (N, 3)."""
    half = 0.5 * w * dt
    chord = v * dt * np.sinc(half / math.pi)
    out = np.empty_like(pose)
    mid = pose[:, 2] + half
    out[:, 0] = pose[:, 0] + chord * np.cos(mid)
    out[:, 1] = pose[:, 1] + chord * np.sin(mid)
    out[:, 2] = np.mod(pose[:, 2] + w * dt + math.pi, 2 * math.pi) - math.pi
    return out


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
    anchor: F64 = field(default_factory=lambda: np.zeros(2))
    mount_error: float = 0.0
    range_bias: float = 0.0
    range_clip: float = math.inf
    sensor_delay: int = 0
    actuation_delay: int = 0
    scale: float = 1.0


class BatchSim:
    """N worlds stepped together. See the module docstring for one step's pipeline."""

    def __init__(self, config: SimConfig, n_envs: int) -> None:
        if n_envs < 1:
            raise SimError(f"num_envs must be >= 1, got {n_envs}")
        self.config = config
        self.n = n_envs
        self.robot = load_profile(config.robot)
        self.contract = Contract.for_profile(self.robot)
        self.sensor = config.sensor_config
        self.spec = self.contract.sector_spec(self.sensor.mount_yaw_rad)
        self.rand = config.rand
        self.reward_fn = get_reward(config.reward)
        self.goals = GoalSpec(
            min_distance_m=float(config.min_goal_distance_m or 1.0),
            max_distance_m=float(config.max_goal_distance_m or 5.0),
            max_path_ratio=config.max_path_ratio,
        )
        self.max_steps = int(config.max_steps or 300)
        self.dt = self.contract.control_period_s
        self.step_length = self.robot.max_linear_mps * self.dt
        b = self.sensor.n_beams
        n = n_envs
        self.rngs: list[np.random.Generator | None] = [None] * n
        self.worlds: list[World | None] = [None] * n
        self.pose = np.zeros((n, 3))  # true pose
        self.odom = np.zeros((n, 3))  # what the robot's odometry says
        self.wheels = np.zeros((n, 2))  # true rim speeds (m/s)
        self.prev_action = np.zeros((n, 2))
        self.goal = np.zeros((n, 2))
        self.steps = np.zeros(n, dtype=np.int64)
        self.ep_return = np.zeros(n)
        self.distance = np.zeros(n)
        self.ranges = np.full((n, b), np.inf, dtype=np.float32)  # latest observed scan
        self.sectors = np.zeros((n, 9), dtype=np.float32)
        self.trajectories: list[list[tuple[float, float]]] = [[] for _ in range(n)]
        self.record_trajectories = False
        # latency queues
        r = self.rand
        self.act_queue = np.zeros((n, r.actuation_latency_max_steps + 1, 2))
        self.scan_queue = np.full((n, r.sensor_latency_max_steps + 1, b), np.inf, np.float32)
        self.act_delay = np.zeros(n, dtype=np.int64)
        self.scan_delay = np.zeros(n, dtype=np.int64)
        # per-env true robot parameters
        self.true_radius = np.full(n, self.robot.wheel_radius_m)
        self.true_sep = np.full(n, self.robot.wheel_separation_m)
        self.true_max_wheel = np.full(n, self.robot.max_wheel_speed_mps)
        self.true_accel = np.full(n, self.robot.max_wheel_accel_mps2)
        self.body_radius = np.full(n, circumscribed_radius(self.robot))
        self.mount_error = np.zeros(n)
        self.range_bias = np.zeros(n)
        self.range_clip = np.full(n, np.inf)
        # per-step noise streams (only for options that are on)
        self.noise: dict[str, StepNoise] = {}
        if r.range_noise_std_m > 0:
            self.noise["range_noise"] = StepNoise(n, (b,), normal)
        if r.dropout_prob > 0:
            self.noise["dropout"] = StepNoise(n, (b,), uniform)
        if r.wheel_noise_std > 0:
            self.noise["wheel_noise"] = StepNoise(n, (2,), normal)
        if r.slip_max > 0:
            self.noise["slip"] = StepNoise(n, (2,), uniform)
        if r.control_jitter > 0:
            self.noise["jitter"] = StepNoise(n, (1,), uniform)
        # moving obstacles: flat arrays over all envs
        k = config.moving_obstacles
        self.n_moving = k
        self.mov_a = np.zeros((n, k, 2))
        self.mov_b = np.zeros((n, k, 2))
        self.mov_s = np.zeros((n, k))
        self.mov_dir = np.ones((n, k))
        self.mov_len = np.ones((n, k))
        self.mov_pos = np.zeros((n, k, 2))
        self._odom_is_truth = r.slip_max == 0 and r.profile_scale_max == 0
        self.layout_uses = np.zeros(n, dtype=np.int64)
        self._dt_nominal = np.full(n, self.dt)
        self._ones2 = np.ones((n, 2))
        self._zeros2 = np.zeros((n, 2))
        self.seg_pad = np.full((n, 0, 4), FAR)
        self.circ_pad = np.full((n, k, 3), FAR)
        self.circ_pad[..., 2] = 0.0
        self.n_static_circles = 0
        self.has_big_layout = False
        self.max_clearance_radius = circumscribed_radius(
            self.robot.scaled(1.0 + r.profile_scale_max)
        )
        self._all_envs = np.arange(n)
        self._dts_nominal = self._dt_nominal / config.substeps
        self._t_nominal = (
            np.arange(config.substeps + 1, dtype=np.float64)[:, None] * self._dts_nominal[None, :]
        )[..., None]
        # broad-phase clearance bounds (see _broad_phase)
        self._anchor_xy = np.zeros((n, 2))
        self._anchor_clear = np.full(n, -math.inf)
        self._sensor_noise = bool(
            r.max_range_clip_min_m > 0
            or r.range_bias_max_m > 0
            or "range_noise" in self.noise
            or "dropout" in self.noise
        )
        self._all_envs.setflags(write=False)
        s = self.sensor
        self._sector_layout = sector_layout(
            float(s.angle_min_rad),
            float(s.angle_increment_rad),
            int(s.n_beams),
            float(self.spec.mount_yaw_rad),
        )

    # ------------------------------------------------------------------ seeding / reset

    def seed_env(self, i: int, rng: np.random.Generator) -> None:
        """Give env i a freshly seeded generator (its ``np_random``)."""
        self.rngs[i] = rng
        seeds = rng.integers(0, 2**63 - 1, size=8)
        for j, name in enumerate(("range_noise", "dropout", "wheel_noise", "slip", "jitter")):
            if name in self.noise:
                self.noise[name].seed(i, int(seeds[j]))

    def _layout(self, seed: int) -> Layout:
        c = self.config
        if c.scenario == "paper":
            return paper_layout()
        if c.scenario == "easy":
            return easy_layout()
        if c.scenario == "procedural":
            if c.layout_seed is not None:
                return procedural_layout(int(c.layout_seed))
            seeds = seed_range(c.split)
            rng = np.random.default_rng(seed)
            return procedural_layout(int(seeds[int(rng.integers(len(seeds)))]))
        if c.scenario == "map":
            return map_scenario_layout(str(c.map_yaml))
        raise SimError(f"unknown scenario {c.scenario!r}")

    #: Start/goal samplers by (layout, robot radius, goal spec), least recently used first.
    _samplers: OrderedDict[tuple[int, float, GoalSpec], StartGoalSampler] = OrderedDict()  # noqa: RUF012
    #: At most this many samplers are kept (each holds grids of its layout: ~0.3 MB).
    MAX_SAMPLERS = 256

    def _sampler(self, layout: Layout) -> StartGoalSampler:
        key = (id(layout), round(self.max_clearance_radius, 4), self.goals)
        s = BatchSim._samplers.get(key)
        if s is None or s.layout is not layout:
            cache = self.config.scenario in ("paper", "easy")
            s = StartGoalSampler(layout, self.max_clearance_radius, self.goals, cache_fields=cache)
            BatchSim._samplers[key] = s
            while len(BatchSim._samplers) > self.MAX_SAMPLERS:
                BatchSim._samplers.popitem(last=False)
        else:
            BatchSim._samplers.move_to_end(key)
        return s

    def reset_env(self, i: int) -> None:
        """Start a new episode in env i (using and advancing its generator)."""
        rng = self.rngs[i]
        if rng is None:
            rng = np.random.default_rng()
            self.seed_env(i, rng)
        assert rng is not None
        seeds = rng.integers(0, 2**63 - 1, size=16)
        c = self.config
        r = self.rand
        previous = self.worlds[i]
        if (
            previous is not None
            and c.scenario == "procedural"
            and self.layout_uses[i] < c.episodes_per_layout
        ):
            layout = previous.layout  # keep the layout for a few episodes (option)
            self.layout_uses[i] += 1
        else:
            layout = self._layout(int(seeds[_S_LAYOUT]))
            self.layout_uses[i] = 1
        sampler = self._sampler(layout)
        # per-episode randomization: one draw per option, always all of them, so turning
        # one option on never changes another's value
        if any(getattr(r, name) for name in _EPISODE_OPTIONS):
            draws = np.random.default_rng(int(seeds[_S_EPISODE])).random(len(_EPISODE_OPTIONS))
        else:
            draws = np.zeros(len(_EPISODE_OPTIONS))
        ep = {name: float(v) for name, v in zip(_EPISODE_OPTIONS, draws, strict=True)}
        scale = 1.0 + r.profile_scale_max * (2.0 * ep["profile_scale_max"] - 1.0)
        true_robot = self.robot.scaled(scale) if r.profile_scale_max > 0 else self.robot
        start = c.start
        goal = c.goal
        if c.fixed_start_goal:
            start = start or PAPER_FIXED_START
            goal = goal or PAPER_FIXED_GOAL
        if layout.map_frame[2] != 0.0:
            # fixed poses are given in the map frame; the layout is the image's frame
            if start is not None:
                start = layout.from_map_frame(*start)
            if goal is not None:
                goal = layout.from_map_frame(*goal)[:2]
        start_pose, goal_xy = sampler.sample(
            np.random.default_rng(int(seeds[_S_STARTGOAL])), start=start, goal=goal
        )
        world = self._build_world(layout, sampler, true_robot, scale, start_pose, self.worlds[i])
        world.range_bias = r.range_bias_max_m * (2.0 * ep["range_bias_max_m"] - 1.0)
        if r.max_range_clip_min_m > 0:
            lo = min(r.max_range_clip_min_m, self.sensor.range_max_m)
            world.range_clip = lo + (self.sensor.range_max_m - lo) * ep["max_range_clip_min_m"]
        world.mount_error = r.mount_yaw_error_max_rad * (2.0 * ep["mount_yaw_error_max_rad"] - 1)
        n_sensor = r.sensor_latency_max_steps + 1
        n_act = r.actuation_latency_max_steps + 1
        world.sensor_delay = math.floor(ep["sensor_latency_max_steps"] * n_sensor)
        world.actuation_delay = math.floor(ep["actuation_latency_max_steps"] * n_act)
        self.worlds[i] = world
        self.pose[i] = start_pose
        self.odom[i] = start_pose
        self.goal[i] = goal_xy
        self.wheels[i] = 0.0
        self.prev_action[i] = 0.0
        self.steps[i] = 0
        self.ep_return[i] = 0.0
        self.act_queue[i] = 0.0
        self.act_delay[i] = world.actuation_delay
        self.scan_delay[i] = world.sensor_delay
        self.true_radius[i] = true_robot.wheel_radius_m
        self.true_sep[i] = true_robot.wheel_separation_m
        self.true_max_wheel[i] = true_robot.max_wheel_speed_mps
        self.true_accel[i] = true_robot.max_wheel_accel_mps2
        self.body_radius[i] = world.radius
        self.mount_error[i] = world.mount_error
        self.range_bias[i] = world.range_bias
        self.range_clip[i] = world.range_clip
        if self.n_moving:
            rng_moving = np.random.default_rng(int(seeds[_S_MOVING]))
            self._reset_moving(i, rng_moving, sampler, start_pose, goal_xy)
        self.trajectories[i] = [(float(start_pose[0]), float(start_pose[1]))]
        self._set_geometry(i)
        if layout.edges.shape[0] > CROP_EDGE_COUNT:
            self.has_big_layout = True

    def _build_world(
        self,
        layout: Layout,
        sampler: StartGoalSampler,
        robot: RobotProfile,
        scale: float,
        start: F64,
        previous: World | None = None,
    ) -> World:
        space = pymunk.Space()
        if previous is not None and previous.robot == robot:
            body, shape = previous.body, previous.shape  # never added to a space: reusable
        else:
            body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            if robot.footprint:
                shape = pymunk.Poly(body, [tuple(p) for p in robot.footprint])
            else:
                shape = pymunk.Circle(body, robot.footprint_radius_m)
        world = World(
            layout=layout,
            sampler=sampler,
            robot=robot,
            radius=circumscribed_radius(robot),
            space=space,
            body=body,
            shape=shape,
            scale=scale,
        )
        self._fill_space(world, start[:2], previous)
        return world

    def _fill_space(self, world: World, center: F64, previous: World | None = None) -> None:
        """(Re)build the world's pymunk space and local edge set around ``center``.

        Every episode (and every re-crop) gets a new ``pymunk.Space``. The static shapes of
        the env's previous episode are moved into it when the layout is the same and
        uncropped (building shapes is the expensive part, not the space).
        """
        layout = world.layout
        space = pymunk.Space()  # fresh: Chipmunk keeps hidden contact caches
        edges = layout.edges
        cropped = edges.shape[0] > CROP_EDGE_COUNT
        if cropped:
            edges = _edges_near(edges, center, self.sensor.range_max_m + 2 * RECROP_DISTANCE_M)
        world.edges = edges
        world.anchor = np.array(center, dtype=np.float64)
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
            static = pymunk.Body(body_type=pymunk.Body.STATIC)
            shapes = []
            if layout.edges_are_collision:
                shapes += [pymunk.Segment(static, (e[0], e[1]), (e[2], e[3]), 0.0) for e in edges]
            else:
                shapes += [
                    pymunk.Poly(static, [tuple(p) for p in poly]) for poly in layout.polygons
                ]
            shapes += [
                pymunk.Circle(static, float(c[2]), (float(c[0]), float(c[1])))
                for c in layout.circles
            ]
        space.add(static, *shapes)
        world.static_body = static
        world.static_shapes = shapes
        bodies = []
        for _ in range(self.n_moving):
            mb = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            space.add(mb, pymunk.Circle(mb, self.config.moving_obstacle_radius_m))
            bodies.append(mb)
        world.space = space
        world.moving_bodies = bodies

    def _reset_moving(
        self, i: int, rng: np.random.Generator, sampler: StartGoalSampler, start: F64, goal: F64
    ) -> None:
        k = self.n_moving
        if k == 0:
            return
        r_obs = self.config.moving_obstacle_radius_m
        clear = sampler.layout.clear(r_obs + 0.02)
        centers = sampler.layout.cell_centers().reshape(-1, 2)[np.flatnonzero(clear.reshape(-1))]
        keep = self.body_radius[i] + r_obs + 0.3
        for j in range(k):
            for _ in range(100):
                a = centers[rng.integers(centers.shape[0])]
                ang = rng.uniform(-math.pi, math.pi)
                length = rng.uniform(1.0, 3.0)
                b = a + length * np.array([math.cos(ang), math.sin(ang)])
                if not line_of_sight(clear, sampler.layout, a, b):
                    continue
                if (
                    _point_seg_dist(start[:2], a, b) < keep
                    or _point_seg_dist(goal, a, b) < r_obs + 0.3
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
        self._update_moving_pos(np.array([i]))

    def _update_moving_pos(self, envs: I64) -> None:
        u = (self.mov_s[envs] / self.mov_len[envs])[..., None]
        self.mov_pos[envs] = self.mov_a[envs] * (1 - u) + self.mov_b[envs] * u

    def _advance_moving(self, dt: F64) -> tuple[F64, F64]:
        """Move obstacles by dt (per env); returns (positions before, after)."""
        before = self.mov_pos.copy()
        s = self.mov_s + self.mov_dir * self.config.moving_obstacle_speed_mps * dt[:, None]
        over = s > self.mov_len
        s = np.where(over, 2 * self.mov_len - s, s)
        self.mov_dir = np.where(over, -1.0, self.mov_dir)
        under = s < 0
        s = np.where(under, -s, s)
        self.mov_dir = np.where(under, 1.0, self.mov_dir)
        self.mov_s = np.clip(s, 0, self.mov_len)
        self._update_moving_pos(np.arange(self.n))
        return before, self.mov_pos.copy()

    # ------------------------------------------------------------------ geometry

    def _set_geometry(self, i: int) -> None:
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
        self._anchor_clear[i] = -math.inf  # the geometry changed: no clearance bound
        self.circ_pad[i, : self.n_static_circles] = (FAR, FAR, 0.0)
        self.circ_pad[i, :nc] = w.layout.circles

    def _geometry(self, envs: I64 | None = None) -> tuple[I64, F64, I64, F64]:
        """Flat (seg_env, segments, circ_env, circles) of the listed envs (indexed 0..len-1)."""
        if self.n_moving:
            self.circ_pad[:, self.n_static_circles :, 0:2] = self.mov_pos
            self.circ_pad[:, self.n_static_circles :, 2] = self.config.moving_obstacle_radius_m
        segs = self.seg_pad if envs is None else self.seg_pad[envs]
        circs = self.circ_pad if envs is None else self.circ_pad[envs]
        m = segs.shape[0]
        seg_env = np.repeat(np.arange(m, dtype=np.int64), segs.shape[1])
        circ_env = np.repeat(np.arange(m, dtype=np.int64), circs.shape[1])
        return seg_env, segs.reshape(-1, 4), circ_env, circs.reshape(-1, 3)

    def _maybe_recrop(self) -> None:
        if not self.has_big_layout:
            return
        for i, w in enumerate(self.worlds):
            if w is None or w.layout.edges.shape[0] <= CROP_EDGE_COUNT:
                continue
            if float(np.hypot(*(self.pose[i, :2] - w.anchor))) > RECROP_DISTANCE_M:
                self._fill_space(w, self.pose[i, :2])
                self._set_geometry(i)

    # ------------------------------------------------------------------ sensing

    def scan(self, envs: I64 | None = None) -> npt.NDArray[np.float32]:
        """Simulated LaserScan ranges of the listed envs (after sensor randomization)."""
        if envs is None:
            envs = np.arange(self.n)
        if self.n_moving:
            self._geometry()  # writes the moving obstacles' positions into circ_pad
        full = envs.size == self.n
        segs = self.seg_pad if full else self.seg_pad[envs]
        circs = self.circ_pad if full else self.circ_pad[envs]
        s = self.sensor
        pose = self.pose if full else self.pose[envs]
        yaw = pose[:, 2]
        c, sn = np.cos(yaw), np.sin(yaw)
        # x + c·mx − sn·my, y + sn·mx + c·my, evaluated in this order (as one expression)
        origins = np.empty((envs.size, 2))
        np.add(pose[:, 0], c * s.mount_x_m, out=origins[:, 0])
        origins[:, 0] -= sn * s.mount_y_m
        np.add(pose[:, 1], sn * s.mount_x_m, out=origins[:, 1])
        origins[:, 1] += c * s.mount_y_m
        mount_error = self.mount_error if full else self.mount_error[envs]
        base = yaw + s.mount_yaw_rad + mount_error + s.angle_min_rad
        ranges = cast_rays_padded(origins, base, s.n_beams, s.angle_increment_rad, segs, circs)
        return self._sensor_model(ranges, envs)

    def _sensor_model(self, ranges: npt.NDArray[np.float32], envs: I64) -> npt.NDArray[np.float32]:
        r = self.rand
        s = self.sensor
        out = ranges
        if not self._sensor_noise:
            # raycast ranges are >= 0 (np.maximum(out, 0) would return them unchanged)
            np.copyto(out, np.float32(np.inf), where=out > np.float32(s.range_max_m))
            return out
        if r.max_range_clip_min_m > 0:
            out = np.where(out > self.range_clip[envs, None].astype(np.float32), np.inf, out)
        if r.range_bias_max_m > 0:
            out = out + self.range_bias[envs, None].astype(np.float32)
        if "range_noise" in self.noise:
            out = out + np.float32(r.range_noise_std_m) * self.noise["range_noise"].take(envs)
        out = np.where(out > np.float32(s.range_max_m), np.float32(np.inf), np.maximum(out, 0))
        if "dropout" in self.noise:
            drop = self.noise["dropout"].take(envs) < np.float32(r.dropout_prob)
            value = {"nan": np.nan, "inf": np.inf, "zero": 0.0}[r.dropout_value]
            out = np.where(drop, np.float32(value), out)
        return np.asarray(out, dtype=np.float32)

    def _observe(self, envs: I64, fresh: npt.NDArray[np.float32], reset: bool) -> None:
        """Push fresh scans through the sensor-latency queue and build sectors."""
        if self.scan_queue.shape[1] > 1:
            if reset:
                self.scan_queue[envs] = fresh[:, None, :]
            else:
                self.scan_queue[envs] = np.roll(self.scan_queue[envs], 1, axis=1)
                self.scan_queue[envs, 0] = fresh
            observed = self.scan_queue[envs, self.scan_delay[envs]]
        else:
            observed = fresh
        if envs.size == self.n:
            self.ranges[...] = observed
        else:
            self.ranges[envs] = observed
        s = self.sensor
        if envs.size == 1:
            # one scan: the contract's per-scan path (what compute_sectors runs; it equals
            # the batch row exactly, tests/test_contract_properties.py)
            one = sectors_from_ranges(
                observed[0],
                self._sector_layout,
                s.range_min_m,
                s.range_max_m,
                self.spec.max_range_m,
            )
            self.sectors[int(envs[0])] = one.distances
            return
        sec = compute_sectors_batch(
            observed,
            s.angle_min_rad,
            s.angle_increment_rad,
            s.range_min_m,
            s.range_max_m,
            self.spec,
        )
        self.sectors[envs] = sec.distances

    def observations(self, envs: I64 | None = None) -> npt.NDArray[np.float32]:
        """The contract state (N, 14) from the latest sectors, odometry, goal, action."""
        if envs is None:
            envs = self._all_envs
        if envs.size == 1:
            # the contract's per-scan build_state (equals the build_states row exactly)
            i = int(envs[0])
            state = build_state(
                self.sectors[i], self.odom[i], self.goal[i], self.prev_action[i], self.contract
            )
            return state[None]
        return build_states(
            self.sectors[envs],
            self.odom[envs],
            self.goal[envs],
            self.prev_action[envs],
            self.contract,
        )

    def reset_envs(self, envs: I64) -> npt.NDArray[np.float32]:
        """Reset the listed envs; returns their observations."""
        for i in envs.tolist():
            self.reset_env(i)
        self._observe(envs, self.scan(envs), reset=True)
        dist = np.hypot(*(self.goal[envs] - self.odom[envs, :2]).T)
        self.distance[envs] = dist
        return self.observations(envs)

    # ------------------------------------------------------------------ stepping

    def step(
        self, actions: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.float32], F64, Bool, Bool, dict[str, Any]]:
        """Advance every env one control period. Returns obs, reward, terminated, truncated, info.

        Envs that finish are NOT reset here (the vector env does that).
        """
        a = np.asarray(actions, dtype=np.float64).reshape(self.n, 2)
        n = self.n
        all_envs = self._all_envs
        if n == 1:
            # the contract's one-action path (equals the batch row exactly)
            one = actions_to_commands(a[0], self.robot)
            cmd_action = one.action[None]
            radps = one.wheel_radps[None]
        else:
            cmd = actions_to_commands(a, self.robot)
            cmd_action = cmd.action
            radps = cmd.wheel_radps
        if self.act_queue.shape[1] > 1:
            self.act_queue = np.roll(self.act_queue, 1, axis=1)
            self.act_queue[:, 0] = radps
            radps = self.act_queue[all_envs, self.act_delay]
        dt = self._dt_nominal
        if "jitter" in self.noise:
            dt = dt * (
                1.0
                + self.rand.control_jitter * (2.0 * self.noise["jitter"].take(all_envs)[:, 0] - 1.0)
            )
        noise_f = self._ones2
        if "wheel_noise" in self.noise:
            noise_f = 1.0 + self.rand.wheel_noise_std * self.noise["wheel_noise"].take(all_envs)
        slip = self._zeros2
        if "slip" in self.noise:
            slip = self.rand.slip_max * self.noise["slip"].take(all_envs)
        k_sub = self.config.substeps
        if dt is self._dt_nominal:
            dts, t = self._dts_nominal, self._t_nominal
        else:
            dts = dt / k_sub
            t = (np.arange(k_sub + 1, dtype=np.float64)[:, None] * dts[None, :])[..., None]
        # Each wheel approaches its target at the acceleration limit a, then holds it:
        # w(t) = w0 + clip(target − w0, ±a·t). Its exact mean over every substep drives the
        # substep's arc, so distances are exact for straight motion.
        if n == 1 and self._odom_is_truth and "wheel_noise" not in self.noise:
            wheel_end, v, w, poses = self._motion_one(radps, dt, dts)
            odoms = poses
            speeds = None
            v_true, w_true = v, w
        else:
            wheel_end, poses, odoms, speeds, v, w, v_true, w_true = self._motion(
                radps, dt, dts, t, noise_f, slip
            )
        sweep = ((np.abs(v_true) + np.abs(w_true) * self.body_radius) * dts).sum(axis=0)
        wheels = wheel_end
        self.wheels = wheels
        mov_before = mov_after = None
        if self.n_moving:
            mov_before, mov_after = self._advance_moving(dt)
            sweep += self.config.moving_obstacle_speed_mps * dt
        # ---- collisions: numpy broad phase, pymunk narrow phase
        if self.n_moving:
            self._geometry()  # write the obstacles' new positions into circ_pad
        return self._collide_and_observe(
            cmd_action, dt, dts, poses, odoms, speeds, v, w, sweep, mov_before, mov_after
        )

    def _motion(
        self, radps: F64, dt: F64, dts: F64, t: F64, noise_f: F64, slip: F64
    ) -> tuple[F64, F64, F64, F64 | None, F64, F64, F64, F64]:
        """Motor model and arcs for all envs: wheels at the end, poses, odometry, speeds."""
        n = self.n
        limit = self.true_max_wheel[:, None]
        target = np.minimum(np.maximum(radps * self.true_radius[:, None], -limit), limit)
        accel = self.true_accel[None, :, None]
        delta = (target - self.wheels)[None]
        t_sat = np.abs(delta) / accel
        area = self.wheels[None] * t + np.where(
            t < t_sat, np.sign(delta) * accel * t * t / 2.0, delta * (t - t_sat / 2.0)
        )
        wheel_k = (area[1:] - area[:-1]) / dts[None, :, None]  # mean rim speed per substep
        budget = (self.true_accel * dt)[:, None]
        wheel_end = self.wheels + np.minimum(np.maximum(delta[0], -budget), budget)
        turning = wheel_k * noise_f[None] if "wheel_noise" in self.noise else wheel_k
        if self._odom_is_truth:
            # no slip, no robot scaling: odometry integrates exactly the true motion
            v = 0.5 * (turning[..., 0] + turning[..., 1])
            w = (turning[..., 1] - turning[..., 0]) / self.true_sep
            poses = integrate_substeps(self.pose, v, w, dts)
            odoms = poses
            speeds = None  # (K, 4, N), stacked below only if the narrow phase runs
            v_true, w_true = v, w
        else:
            ground = turning * (1.0 - slip)[None]
            enc = turning * (self.robot.wheel_radius_m / self.true_radius)[None, :, None]
            # true motion and odometry integrated together: columns [0, n) true, [n, 2n) odom
            v = np.concatenate(
                [0.5 * (ground[..., 0] + ground[..., 1]), 0.5 * (enc[..., 0] + enc[..., 1])],
                axis=1,
            )
            w = np.concatenate(
                [
                    (ground[..., 1] - ground[..., 0]) / self.true_sep,
                    (enc[..., 1] - enc[..., 0]) / self.robot.wheel_separation_m,
                ],
                axis=1,
            )
            both = integrate_substeps(np.concatenate([self.pose, self.odom]), v, w, np.tile(dts, 2))
            poses = both[:, :n]
            odoms = both[:, n:]
            speeds = np.stack([v[:, :n], w[:, :n], v[:, n:], w[:, n:]], axis=1)  # (K, 4, N)
            v_true, w_true = v[:, :n], w[:, :n]
        return wheel_end, poses, odoms, speeds, v, w, v_true, w_true

    def _motion_one(self, radps: F64, dt: F64, dts: F64) -> tuple[F64, F64, F64, F64]:
        """:meth:`_motion` then :func:`integrate_substeps` for one env without wheel noise,
        slip or scaling, in Python floats: the same IEEE operations in the same order as the
        array code (sin and cos through the same numpy functions), so the result is
        bit-identical (tests/test_sim_env.py compares single and batched envs). Returns
        (wheels at the end (1, 2), v (K, 1), w (K, 1), poses (K + 1, 1, 3)).
        """
        k = self.config.substeps
        radius = float(self.true_radius[0])
        limit = float(self.true_max_wheel[0])
        accel = float(self.true_accel[0])
        h = float(dts[0])
        budget = accel * float(dt[0])
        times = [float(i) * h for i in range(k + 1)]
        rims = []  # per wheel: mean rim speed of every substep
        ends = []
        for w0, rate in zip(self.wheels[0].tolist(), radps[0].tolist(), strict=True):
            target = min(max(rate * radius, -limit), limit)
            delta = target - w0
            t_sat = abs(delta) / accel
            sign = 1.0 if delta > 0.0 else -1.0 if delta < 0.0 else 0.0
            area = [
                w0 * ti
                + (sign * accel * ti * ti / 2.0 if ti < t_sat else delta * (ti - t_sat / 2.0))
                for ti in times
            ]
            rims.append([(area[i + 1] - area[i]) / h for i in range(k)])
            ends.append(w0 + min(max(delta, -budget), budget))
        left, right = rims
        sep = float(self.true_sep[0])
        v = [0.5 * (left[i] + right[i]) for i in range(k)]
        w = [(right[i] - left[i]) / sep for i in range(k)]
        # integrate_substeps
        x, y, yaw = self.pose[0].tolist()
        dth = [wi * h for wi in w]
        turned = [0.0]
        for i, d in enumerate(dth):
            turned.append(d if i == 0 else turned[-1] + d)  # cumsum copies the first term
        theta = [yaw + tr for tr in turned]
        half = [0.5 * d for d in dth]
        mid = [theta[i] + half[i] for i in range(k)]
        safe = [hf if hf != 0.0 else 1.0 for hf in half]
        sin_safe = np.sin(np.array(safe)).tolist()
        chord = [v[i] * h * (sin_safe[i] / safe[i] if half[i] != 0.0 else 1.0) for i in range(k)]
        mids = np.array(mid)
        cos_mid = np.cos(mids).tolist()
        sin_mid = np.sin(mids).tolist()
        rows = [[x, y, yaw]]
        sx = sy = 0.0
        for i in range(k):
            px = cos_mid[i] * chord[i]
            py = sin_mid[i] * chord[i]
            sx = px if i == 0 else sx + px
            sy = py if i == 0 else sy + py
            rows.append([x + sx, y + sy, (theta[i + 1] + math.pi) % (2 * math.pi) - math.pi])
        poses = np.array(rows).reshape(k + 1, 1, 3)
        return np.array([ends]), np.array(v)[:, None], np.array(w)[:, None], poses

    def _collide_and_observe(
        self,
        cmd_action: F64,
        dt: F64,
        dts: F64,
        poses: F64,
        odoms: F64,
        speeds: F64 | None,
        v: F64,
        w: F64,
        sweep: F64,
        mov_before: F64 | None,
        mov_after: F64 | None,
    ) -> tuple[npt.NDArray[np.float32], F64, Bool, Bool, dict[str, Any]]:
        """Collisions (numpy broad phase, pymunk narrow phase), then sensing and the state."""
        n = self.n
        k_sub = self.config.substeps
        all_envs = self._all_envs
        circs = self.circ_pad
        if self.n_moving and mov_before is not None:
            # broad phase against the obstacles' positions at the start of the step
            circs = circs.copy()
            circs[:, self.n_static_circles :, 0:2] = mov_before
        near = self._broad_phase(circs, self.body_radius + sweep + 1e-6)
        collided = np.zeros(n, dtype=bool)
        final_pose = poses[-1].copy()
        final_odom = odoms[-1].copy()
        # per-substep clearance of the envs that may touch: pymunk only where it is needed
        may_touch = np.zeros((k_sub + 1, n), dtype=bool)
        if near.size:
            c_sub = _clearance_many(poses[:, near, :2], self.seg_pad[near], self.circ_pad[near])
            margin = self.config.moving_obstacle_speed_mps * dt[near] if self.n_moving else 0.0
            may_touch[:, near] = c_sub <= self.body_radius[near] + margin + 1e-6
        if near.size and speeds is None:
            speeds = np.stack([v, w, v, w], axis=1)
        for i in near.tolist():
            assert speeds is not None
            hit = self._narrow_phase(
                i, poses, odoms, speeds, dts, mov_before, mov_after, may_touch[:, i]
            )
            if hit is not None:
                collided[i] = True
                final_pose[i], final_odom[i] = hit
                self.wheels[i] = 0.0
        self.pose = final_pose
        self.odom = final_odom
        self.prev_action = cmd_action.copy()
        self.steps += 1
        self._maybe_recrop()
        if self.record_trajectories:
            for i in range(n):
                self.trajectories[i].append((float(self.pose[i, 0]), float(self.pose[i, 1])))
        # ---- sensing and state
        self._observe(all_envs, self.scan(all_envs), reset=False)
        prev_distance = self.distance.copy()
        distance = np.hypot(self.goal[:, 0] - self.odom[:, 0], self.goal[:, 1] - self.odom[:, 1])
        self.distance = distance
        reached = distance <= self.config.goal_tolerance_m
        collided &= ~reached
        timed_out = (self.steps >= self.max_steps) & ~reached & ~collided
        reward = self.reward_fn(
            RewardInputs(
                prev_distance=prev_distance,
                distance=distance,
                reached=reached,
                collided=collided,
                timed_out=timed_out,
                steps=self.steps,
                max_steps=self.max_steps,
                min_range=self.sectors.min(axis=1).astype(np.float64),
                step_length=self.step_length,
            )
        )
        self.ep_return += reward
        obs = self.observations(all_envs)
        outcome = np.zeros(n, dtype=np.int64)
        outcome[reached] = OUTCOME_GOAL
        outcome[collided] = OUTCOME_COLLISION
        outcome[timed_out] = OUTCOME_TIMEOUT
        info = {
            "episode_outcome": outcome,
            "episode_return": self.ep_return.copy(),
            "episode_length": self.steps.copy(),
            "goal_distance": distance.copy(),
            "is_success": reached.copy(),
            "collision": collided.copy(),
        }
        return obs, reward, reached | collided, timed_out, info

    def _broad_phase(self, circs: F64, reach: F64) -> I64:
        """Envs whose clearance (distance to the nearest surface) is <= reach.

        Without moving obstacles the geometry is fixed between resets and re-crops, so the
        clearance at the pose where it was last computed (the anchor) minus the distance
        moved since is a lower bound (triangle inequality); only envs where that bound is not
        above ``reach`` (with a 1e-9 m margin for round-off) get the exact computation, which
        decides exactly as computing it for every env would.
        """
        if self.n_moving:
            clear = _clearance_many(self.pose[None, :, :2], self.seg_pad, circs)[0]
            return np.flatnonzero(clear <= reach)
        xy = self.pose[:, :2]
        moved = xy - self._anchor_xy
        bound = self._anchor_clear - np.hypot(moved[:, 0], moved[:, 1])
        check = (bound - 1e-9 <= reach).nonzero()[0]
        if check.size == 0:
            return check
        if check.size == self.n:
            clear = _clearance_many(xy[None], self.seg_pad, circs)[0]
            self._anchor_xy[:] = xy
            self._anchor_clear[:] = clear
            return (clear <= reach).nonzero()[0]
        clear = _clearance_many(xy[None, check], self.seg_pad[check], circs[check])[0]
        self._anchor_xy[check] = xy[check]
        self._anchor_clear[check] = clear
        return check[clear <= reach[check]]

    def _narrow_phase(
        self,
        i: int,
        poses: F64,
        odoms: F64,
        speeds: F64,
        dts: F64,
        mov_before: F64 | None,
        mov_after: F64 | None,
        may_touch: Bool,
    ) -> tuple[F64, F64] | None:
        """pymunk contact detection along env i's substeps: (pose, odom) at contact, or None."""
        w = self.worlds[i]
        assert w is not None
        k_sub = len(speeds)

        def touches(pose: F64, tau: float) -> bool:
            w.body.position = (float(pose[0]), float(pose[1]))
            w.body.angle = float(pose[2])
            if w.moving_bodies and mov_before is not None and mov_after is not None:
                pos = mov_before[i] * (1 - tau) + mov_after[i] * tau
                for mb, p in zip(w.moving_bodies, pos, strict=True):
                    mb.position = (float(p[0]), float(p[1]))
            return bool(w.space.shape_query(w.shape))

        if may_touch[0] and touches(poses[0][i], 0.0):
            return poses[0][i].copy(), odoms[0][i].copy()
        for k in range(1, k_sub + 1):
            if not may_touch[k] or not touches(poses[k][i], k / k_sub):
                continue
            v, om, vo, wo = (float(x) for x in speeds[k - 1][:, i])
            lo, hi = 0.0, 1.0
            p0 = poses[k - 1][i]
            dti = float(dts[i])
            for _ in range(BISECTION_ITERATIONS):
                mid = 0.5 * (lo + hi)
                if touches(_arc(p0, v, om, dti * mid), (k - 1 + mid) / k_sub):
                    hi = mid
                else:
                    lo = mid
            return _arc(p0, v, om, dti * lo), _arc(odoms[k - 1][i], vo, wo, dti * lo)
        return None


def _arc(pose: F64, v: float, w: float, dt: float) -> F64:
    """:func:`integrate` for one pose with Python floats (the bisection's inner loop)."""
    half = 0.5 * w * dt
    chord = v * dt * (math.sin(half) / half if abs(half) > 1e-12 else 1.0)
    mid = float(pose[2]) + half
    yaw = (float(pose[2]) + w * dt + math.pi) % (2 * math.pi) - math.pi
    return np.array([pose[0] + chord * math.cos(mid), pose[1] + chord * math.sin(mid), yaw])


def _clearance_many(points: F64, segs: F64, circs: F64) -> F64:
    """(K, m) distances from points (K, m, 2) to env j's segments (m, S, 4) and circles."""
    px = points[..., 0:1]
    py = points[..., 1:2]
    ax, ay = segs[None, :, :, 0], segs[None, :, :, 1]
    ex, ey = segs[None, :, :, 2] - ax, segs[None, :, :, 3] - ay
    ll = np.maximum(ex * ex + ey * ey, 1e-18)
    u = np.minimum(np.maximum(((px - ax) * ex + (py - ay) * ey) / ll, 0.0), 1.0)
    d = np.hypot(px - ax - u * ex, py - ay - u * ey).min(axis=2, initial=np.inf)
    if circs.shape[1]:
        dc = np.hypot(px - circs[None, :, :, 0], py - circs[None, :, :, 1]) - circs[None, :, :, 2]
        dc = np.where(circs[None, :, :, 2] > 0, dc, np.inf)
        d = np.minimum(d, dc.min(axis=2))
    return np.asarray(d, dtype=np.float64)


def _point_seg_dist(p: F64, a: F64, b: F64) -> float:
    e = b - a
    ll = float(e @ e)
    u = 0.0 if ll == 0 else float(np.clip((p - a) @ e / ll, 0.0, 1.0))
    return float(np.hypot(*(p - a - u * e)))


def _edges_near(edges: F64, center: F64, radius: float) -> F64:
    ax, ay = edges[:, 0], edges[:, 1]
    ex, ey = edges[:, 2] - ax, edges[:, 3] - ay
    ll = np.maximum(ex * ex + ey * ey, 1e-18)
    u = np.clip(((center[0] - ax) * ex + (center[1] - ay) * ey) / ll, 0.0, 1.0)
    d = np.hypot(center[0] - ax - u * ex, center[1] - ay - u * ey)
    return edges[d <= radius]


def config_replace(config: SimConfig, **changes: Any) -> SimConfig:
    """A copy of a config with some options changed."""
    return dataclasses.replace(config, **changes)
