"""The batched simulator: N independent worlds stepped together with numpy.

Both the single :class:`~mapless.sim.env.NavEnv` (N = 1) and the vector
:class:`~mapless.sim.env.NavVecEnv` are thin wrappers around :class:`BatchSim`, which is why
their trajectories agree exactly for the same seeds. :class:`BatchSim` composes four parts,
each in its own module:

* :mod:`~mapless.sim.world` (:class:`WorldGeometry`): layouts → pymunk spaces, padded
  geometry arrays, cropping of big maps, moving obstacles;
* :mod:`~mapless.sim.motion` (:class:`Motion`): motor model and arcs;
* :mod:`~mapless.sim.collisions` (:class:`Collisions`): broad phase, pymunk narrow phase,
  bisection of the contact time;
* :mod:`~mapless.sim.sensing` (:class:`Sensing`): raycasting, sensor model, latency, sectors
  and the state.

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
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import (
    STATE_DIM,
    Contract,
    contract_actions_to_commands,
    state_from_floats,
)
from mapless.runtime.history import StateHistory
from mapless.runtime.profiles import load_profile
from mapless.sim.collisions import Collisions
from mapless.sim.config import SimConfig
from mapless.sim.errors import SimError
from mapless.sim.geodesic import GoalField, distances_at, goal_field
from mapless.sim.hardgoals import sample_hard
from mapless.sim.kernels import flags_kernel, use_numba
from mapless.sim.layout import Layout
from mapless.sim.motion import Motion, integrate, integrate_substeps
from mapless.sim.noise import StepNoise, normal, uniform
from mapless.sim.outcomes import Outcome
from mapless.sim.rewards import GEODESIC_REWARDS, RewardInputs, get_reward
from mapless.sim.sampling import GoalSpec, StartGoalSampler
from mapless.sim.scenarios import (
    PAPER_FIXED_GOAL,
    PAPER_FIXED_START,
    easy_layout,
    map_scenario_layout,
    paper_layout,
    procedural_layout,
    seed_range,
)
from mapless.sim.sensing import Sensing
from mapless.sim.world import (
    CROP_EDGE_COUNT,
    FAR,
    RECROP_DISTANCE_M,
    World,
    WorldGeometry,
    circumscribed_radius,
)

log = logging.getLogger(__name__)

__all__ = [
    "CROP_EDGE_COUNT",
    "FAR",
    "RECROP_DISTANCE_M",
    "BatchSim",
    "World",
    "circumscribed_radius",
    "config_replace",
    "integrate",
    "integrate_substeps",
]

F64 = npt.NDArray[np.float64]
AnyFloat = npt.NDArray[np.floating[Any]]
I64 = npt.NDArray[np.int64]
Bool = npt.NDArray[np.bool_]

# indices into the per-reset seed vector
_S_LAYOUT, _S_STARTGOAL, _S_MOVING, _S_EPISODE, _S_HARD = 0, 1, 2, 3, 4
_EPISODE_OPTIONS = (
    "range_bias_max_m",
    "max_range_clip_min_m",
    "mount_yaw_error_max_rad",
    "sensor_latency_max_steps",
    "actuation_latency_max_steps",
    "profile_scale_max",
)
#: the draws when no per-episode option is on
_NO_EPISODE_DRAWS = dict.fromkeys(_EPISODE_OPTIONS, 0.0)
#: read-only (1,) flag arrays for the one-env reward inputs: _FLAG1[False], _FLAG1[True]
_FLAG1 = (np.zeros(1, dtype=bool), np.ones(1, dtype=bool))
for _flag in _FLAG1:
    _flag.setflags(write=False)


class BatchSim:
    """N worlds stepped together. See the module docstring for one step's pipeline.

    The parts are :attr:`world` (:class:`WorldGeometry`), :attr:`motion` (:class:`Motion`),
    :attr:`collisions` (:class:`Collisions`) and :attr:`sensing` (:class:`Sensing`); the
    robots' state (pose, odometry, wheels, goal, previous action, step counters) is here.
    """

    def __init__(self, config: SimConfig, n_envs: int) -> None:
        if n_envs < 1:
            raise SimError(f"num_envs must be >= 1, got {n_envs}")
        self.config = config
        self.n = n_envs
        self.robot = load_profile(config.robot)
        self.contract = Contract.for_profile(self.robot, **config.contract_options())
        self.sensor = config.sensor_config
        self.spec = self.contract.sector_spec(self.sensor.mount_yaw_rad)
        self.rand = config.rand
        self.reward_fn = get_reward(config.reward)
        #: per-env geodesic goal fields (only for the rewards that use them)
        self.geodesic = config.reward in GEODESIC_REWARDS
        self.goal_fields: list[GoalField | None] = [None] * n_envs
        self.geo_distance = np.full(n_envs, np.nan)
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
        self.pose = np.zeros((n, 3))  # true pose
        self.odom = np.zeros((n, 3))  # what the robot's odometry says
        self.wheels = np.zeros((n, 2))  # true rim speeds (m/s)
        self.prev_action = np.zeros((n, 2))
        self.goal = np.zeros((n, 2))
        self.steps = np.zeros(n, dtype=np.int64)
        self.ep_return = np.zeros(n)
        self.distance = np.zeros(n)
        self.trajectories: list[list[tuple[float, float]]] = [[] for _ in range(n)]
        self.record_trajectories = False
        # actuation latency queue
        r = self.rand
        self.act_queue = np.zeros((n, r.actuation_latency_max_steps + 1, 2))
        self.act_delay = np.zeros(n, dtype=np.int64)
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
        self.n_moving = config.moving_obstacles
        self.world = WorldGeometry(
            n,
            config.moving_obstacles,
            config.moving_obstacle_radius_m,
            config.moving_obstacle_speed_mps,
            self.sensor.range_max_m + 2 * RECROP_DISTANCE_M,
        )
        self.motion = Motion(
            self.robot,
            n,
            odom_is_truth=r.slip_max == 0 and r.profile_scale_max == 0,
            wheel_noise="wheel_noise" in self.noise,
        )
        self.collisions = Collisions(n, moving=self.n_moving > 0)
        self.sensing = Sensing(self.contract, self.sensor, self.spec, r, self.noise, n)
        self.layout_uses = np.zeros(n, dtype=np.int64)
        self._dt_nominal = np.full(n, self.dt)
        self._ones2 = np.ones((n, 2))
        self._zeros2 = np.zeros((n, 2))
        self.max_clearance_radius = circumscribed_radius(
            self.robot.scaled(1.0 + r.profile_scale_max)
        )
        self._all_envs = np.arange(n)
        self._dts_nominal = self._dt_nominal / config.substeps
        self._t_nominal = (
            np.arange(config.substeps + 1, dtype=np.float64)[:, None] * self._dts_nominal[None, :]
        )[..., None]
        self._all_envs.setflags(write=False)
        #: outcome flags of a step in one compiled kernel (numba present)
        self._compiled_flags = use_numba()
        self._flags_kernel: Any = flags_kernel() if self._compiled_flags else None
        self._episode_randomized = any(getattr(r, name) for name in _EPISODE_OPTIONS)
        #: the history variant's stacked states (None on the default contract)
        self.history = (
            StateHistory(n, self.contract.history, STATE_DIM) if self.contract.history > 1 else None
        )

    # ------------------------------------------------------------------ the parts' state
    # (read access under the names BatchSim had before it was split)

    @property
    def worlds(self) -> list[World | None]:
        """Each env's :class:`World` (None before its first reset)."""
        return self.world.worlds

    @property
    def ranges(self) -> npt.NDArray[np.float32]:
        """(N, beams) the latest observed scans."""
        return self.sensing.ranges

    @property
    def sectors(self) -> npt.NDArray[np.float32]:
        """(N, 9) the latest sector distances."""
        return self.sensing.sectors

    @property
    def mount_error(self) -> F64:
        """(N,) this episode's LiDAR mount yaw error (rad)."""
        return self.sensing.mount_error

    @property
    def scan_delay(self) -> I64:
        """(N,) this episode's sensor latency (steps)."""
        return self.sensing.scan_delay

    @property
    def body_radius(self) -> F64:
        """(N,) circumscribed radius of each env's true footprint."""
        return self.motion.body_radius

    @property
    def mov_pos(self) -> F64:
        """(N, K, 2) moving obstacles' positions."""
        return self.world.mov_pos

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
        previous = self.world.worlds[i]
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
        if self._episode_randomized:
            draws = np.random.default_rng(int(seeds[_S_EPISODE])).random(len(_EPISODE_OPTIONS))
            ep = dict(zip(_EPISODE_OPTIONS, draws.tolist(), strict=True))
        else:
            ep = _NO_EPISODE_DRAWS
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
        rng_pair = np.random.default_rng(int(seeds[_S_STARTGOAL]))
        pair = None
        if (
            c.hard_goal_fraction > 0.0
            and start is None
            and goal is None
            and np.random.default_rng(int(seeds[_S_HARD])).random() < c.hard_goal_fraction
        ):
            pair = sample_hard(sampler, rng_pair, c.hard_min_path_ratio)
        if pair is None:
            pair = sampler.sample(rng_pair, start=start, goal=goal)
        start_pose, goal_xy = pair
        world = self.world.build(
            layout, sampler, true_robot, scale, start_pose, self.world.worlds[i]
        )
        world.range_bias = r.range_bias_max_m * (2.0 * ep["range_bias_max_m"] - 1.0)
        if r.max_range_clip_min_m > 0:
            lo = min(r.max_range_clip_min_m, self.sensor.range_max_m)
            world.range_clip = lo + (self.sensor.range_max_m - lo) * ep["max_range_clip_min_m"]
        world.mount_error = r.mount_yaw_error_max_rad * (2.0 * ep["mount_yaw_error_max_rad"] - 1)
        n_sensor = r.sensor_latency_max_steps + 1
        n_act = r.actuation_latency_max_steps + 1
        world.sensor_delay = math.floor(ep["sensor_latency_max_steps"] * n_sensor)
        world.actuation_delay = math.floor(ep["actuation_latency_max_steps"] * n_act)
        self.pose[i] = start_pose
        self.odom[i] = start_pose
        self.goal[i] = goal_xy
        self.wheels[i] = 0.0
        self.prev_action[i] = 0.0
        self.steps[i] = 0
        self.ep_return[i] = 0.0
        self.act_queue[i] = 0.0
        self.act_delay[i] = world.actuation_delay
        sensing = self.sensing
        sensing.scan_delay[i] = world.sensor_delay
        sensing.mount_error[i] = world.mount_error
        sensing.range_bias[i] = world.range_bias
        sensing.range_clip[i] = world.range_clip
        self.motion.set_robot(i, true_robot, world.radius)
        if self.n_moving:
            rng_moving = np.random.default_rng(int(seeds[_S_MOVING]))
            self.world.reset_moving(
                i, rng_moving, sampler, start_pose, goal_xy, float(self.motion.body_radius[i])
            )
        self.trajectories[i] = [(float(start_pose[0]), float(start_pose[1]))]
        if self.geodesic:
            # the sampler's clearance radius: its clear grid is cached on the layout
            self.goal_fields[i] = goal_field(layout, goal_xy, sampler.radius)
        self.world.place(i, world)
        self.collisions.forget(i)

    # ------------------------------------------------------------------ sensing

    def scan(self, envs: I64 | None = None) -> npt.NDArray[np.float32]:
        """Simulated LaserScan ranges of the listed envs (after sensor randomization)."""
        if envs is None:
            envs = np.arange(self.n)
        geo = self.world
        geo.write_moving()
        full = envs.size == self.n
        segs = geo.seg_pad if full else geo.seg_pad[envs]
        circs = geo.circ_pad if full else geo.circ_pad[envs]
        pose = self.pose if full else self.pose[envs]
        return self.sensing.scan(pose, segs, circs, envs)

    def observations(self, envs: I64 | None = None) -> npt.NDArray[np.float32]:
        """The contract state (N, 14) from the latest sectors, odometry, goal, action."""
        if envs is None:
            envs = self._all_envs
        return self.sensing.states(envs, self.odom, self.goal, self.prev_action)

    def reset_envs(self, envs: I64) -> npt.NDArray[np.float32]:
        """Reset the listed envs; returns their observations."""
        for i in envs.tolist():
            self.reset_env(i)
        self.sensing.observe(envs, self.scan(envs), reset=True)
        dist = np.hypot(*(self.goal[envs] - self.odom[envs, :2]).T)
        self.distance[envs] = dist
        if self.geodesic:
            self.geo_distance[envs] = self._geodesic_distance(envs)
        obs = self.observations(envs)
        if self.history is not None:  # a new episode restarts its history
            return self.history.restart(envs, obs)
        return obs

    def _geodesic_distance(self, envs: I64) -> F64:
        """Shortest-path goal distance (m) of the listed envs from their odometry (NaN where
        unknown)."""
        fields = self.goal_fields
        xy: list[list[float]] = self.odom[envs, :2].tolist()
        return distances_at([fields[i] for i in envs.tolist()], xy)

    # ------------------------------------------------------------------ stepping

    def step(
        self, actions: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.float32], F64, Bool, Bool, dict[str, Any]]:
        """Advance every env one control period. Returns obs, reward, terminated, truncated, info.

        Envs that finish are NOT reset here (the vector env does that).
        """
        collided = self._advance(np.asarray(actions, dtype=np.float64).reshape(self.n, 2))
        return self._observe_and_reward(collided)

    def step_one(
        self, action: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """:meth:`step` of a one-env simulator (N = 1) with Python scalars: (obs (14,),
        reward, terminated, truncated, info with scalars), the values of ``step``'s row 0
        (bit-identical; what :class:`~mapless.sim.env.NavEnv` returns), with less numpy
        bookkeeping on one-element arrays."""
        if self.n != 1:
            raise SimError(f"step_one needs a one-env simulator, this one has {self.n} envs")
        collided = self._advance(np.asarray(action, dtype=np.float64).reshape(1, 2))
        return self._observe_and_reward_one(bool(collided[0]))

    def _advance(self, a: F64) -> Bool:
        """Commands, motion and collisions of one step for actions (N, 2); the robots' new
        state. Returns which envs collided."""
        n = self.n
        all_envs = self._all_envs
        # With the clearance-cap variant the contract caps each action using the sectors of
        # the observation it was chosen from (sensing.sectors), as the robot's controller does.
        if n == 1:
            # the contract's one-action path (equals the batch row exactly)
            one = contract_actions_to_commands(a[0], self.sensing.sectors[0], self.contract)
            cmd_action = one.action[None]
            radps = one.wheel_radps[None]
        else:
            cmd = contract_actions_to_commands(a, self.sensing.sectors, self.contract)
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
        noise_f: npt.NDArray[np.floating[Any]] = self._ones2
        if "wheel_noise" in self.noise:
            noise_f = 1.0 + self.rand.wheel_noise_std * self.noise["wheel_noise"].take(all_envs)
        slip: npt.NDArray[np.floating[Any]] = self._zeros2
        if "slip" in self.noise:
            slip = self.rand.slip_max * self.noise["slip"].take(all_envs)
        k_sub = self.config.substeps
        if dt is self._dt_nominal:
            dts, t = self._dts_nominal, self._t_nominal
        else:
            dts = dt / k_sub
            t = (np.arange(k_sub + 1, dtype=np.float64)[:, None] * dts[None, :])[..., None]
        motion = self.motion
        if motion.kernel_path:
            wheel_end, v, w, poses = motion.substeps_compiled(
                self.wheels, self.pose, radps, dt, dts, k_sub
            )
            odoms = poses
            speeds = None
            v_true, w_true = v, w
        elif motion.scalar_path:
            wheel_end, v, w, poses = motion.substeps_one(
                self.wheels, self.pose, radps, dt, dts, k_sub
            )
            odoms = poses
            speeds = None
            v_true, w_true = v, w
        else:
            wheel_end, poses, odoms, speeds, v, w, v_true, w_true = motion.substeps(
                self.wheels, self.pose, self.odom, radps, dt, dts, t, noise_f, slip
            )
        self.wheels = wheel_end
        geo = self.world
        mov_before = mov_after = extra_sweep = None
        if self.n_moving:
            mov_before, mov_after = geo.advance_moving(dt)
            extra_sweep = self.config.moving_obstacle_speed_mps * dt
            geo.write_moving()  # the obstacles' new positions into circ_pad
        # ---- collisions: numpy broad phase, pymunk narrow phase
        circs = geo.circ_pad
        circs_broad = circs
        if self.n_moving and mov_before is not None:
            # broad phase against the obstacles' positions at the start of the step
            circs_broad = circs.copy()
            circs_broad[:, geo.n_static_circles :, 0:2] = mov_before
        collided, final_pose, final_odom = self.collisions.resolve(
            geo.worlds,
            self.pose,
            poses,
            odoms,
            speeds,
            v,
            w,
            dt,
            dts,
            v_true,
            w_true,
            extra_sweep,
            motion.body_radius,
            self.config.moving_obstacle_speed_mps,
            geo.seg_pad,
            circs,
            circs_broad,
            mov_before,
            mov_after,
            geo.col_pad,
            geo.footprints,
            geo.footprint_radius,
        )
        if np.count_nonzero(collided):  # (cheaper than .any() on a few envs)
            self.wheels[collided] = 0.0
        self.pose = final_pose
        self.odom = final_odom
        self.prev_action = cmd_action.copy()
        self.steps += 1
        for i in geo.recrop(self.pose):
            self.collisions.forget(i)
        if self.record_trajectories:
            for i in range(n):
                self.trajectories[i].append((float(self.pose[i, 0]), float(self.pose[i, 1])))
        return collided

    def _observe_and_reward_one(
        self, collided: bool
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """:meth:`_observe_and_reward` for N = 1 in Python scalars: the flags kernel's
        arithmetic (the C library's ``hypot`` through ``np.hypot``), the same reward call on
        (1,) arrays, and the contract's ``state_from_floats`` (what ``build_state`` calls)
        given that distance."""
        envs = self._all_envs
        self.sensing.observe(envs, self.scan(envs), reset=False)
        prev_distance = self.distance
        gx, gy = self.goal[0].tolist()
        x, y, yaw = self.odom[0].tolist()
        d = float(np.hypot(gx - x, gy - y))
        steps = int(self.steps[0])
        reached = d <= float(self.config.goal_tolerance_m)
        collided = collided and not reached
        timed_out = steps >= self.max_steps and not reached and not collided
        outcome = (
            Outcome.GOAL if reached else Outcome.COLLISION if collided else
            Outcome.TIMEOUT if timed_out else Outcome.RUNNING
        )  # fmt: skip
        distance = np.array([d])
        self.distance = distance
        prev_geo = geo = None
        if self.geodesic:
            prev_geo = self.geo_distance
            geo = self._geodesic_distance(envs)
            self.geo_distance = geo
        sectors = self.sensing.sectors
        reward = self.reward_fn(
            RewardInputs(
                prev_distance=prev_distance,
                distance=distance,
                reached=_FLAG1[reached],
                collided=_FLAG1[collided],
                timed_out=_FLAG1[timed_out],
                steps=self.steps,
                max_steps=self.max_steps,
                min_range=np.minimum.reduce(sectors, axis=1, dtype=np.float64),
                step_length=self.step_length,
                prev_geodesic=prev_geo,
                geodesic=geo,
            )
        )
        self.ep_return += reward
        pl, pr = self.prev_action[0].tolist()
        obs = state_from_floats(sectors[0].tolist(), x, y, yaw, gx, gy, pl, pr, self.contract, d)
        if self.history is not None:
            obs = self.history.push(obs[None])[0]
        info = {
            "episode_outcome": int(outcome),
            "episode_return": self.ep_return.item(0),
            "episode_length": steps,
            "goal_distance": d,
            "is_success": reached,
            "collision": collided,
        }
        return obs, reward.item(0), reached or collided, timed_out, info

    def _observe_and_reward(
        self, collided: Bool
    ) -> tuple[npt.NDArray[np.float32], F64, Bool, Bool, dict[str, Any]]:
        """Sensing and the state after a step, then outcomes, rewards and the info dict."""
        n = self.n
        all_envs = self._all_envs
        self.sensing.observe(all_envs, self.scan(all_envs), reset=False)
        prev_distance = self.distance.copy()
        if self._flags_kernel is not None:
            distance = np.empty(n)
            reached = np.empty(n, dtype=bool)
            timed_out = np.empty(n, dtype=bool)
            done = np.empty(n, dtype=bool)
            outcome = np.empty(n, dtype=np.int64)
            self._flags_kernel(
                self.goal, self.odom, self.steps, self.max_steps,
                float(self.config.goal_tolerance_m), collided, distance, reached, timed_out,
                done, outcome,
            )  # fmt: skip
        else:
            distance = np.hypot(
                self.goal[:, 0] - self.odom[:, 0], self.goal[:, 1] - self.odom[:, 1]
            )
            reached = distance <= self.config.goal_tolerance_m
            collided &= ~reached
            timed_out = (self.steps >= self.max_steps) & ~reached & ~collided
            done = reached | collided
            outcome = np.zeros(n, dtype=np.int64)
            outcome[reached] = Outcome.GOAL
            outcome[collided] = Outcome.COLLISION
            outcome[timed_out] = Outcome.TIMEOUT
        self.distance = distance
        prev_geo = geo = None
        if self.geodesic:
            prev_geo = self.geo_distance
            geo = self._geodesic_distance(all_envs)
            self.geo_distance = geo
        reward = self.reward_fn(
            RewardInputs(
                prev_distance=prev_distance,
                distance=distance,
                reached=reached,
                collided=collided,
                timed_out=timed_out,
                steps=self.steps,
                max_steps=self.max_steps,
                min_range=np.minimum.reduce(self.sensing.sectors, axis=1, dtype=np.float64),
                step_length=self.step_length,
                prev_geodesic=prev_geo,
                geodesic=geo,
            )
        )
        self.ep_return += reward
        obs = self.observations(all_envs)
        if self.history is not None:
            obs = self.history.push(obs)
        info = {
            "episode_outcome": outcome,
            "episode_return": self.ep_return.copy(),
            "episode_length": self.steps.copy(),
            "goal_distance": distance.copy(),
            "is_success": reached.copy(),
            "collision": collided.copy(),
        }
        return obs, reward, done, timed_out, info


def config_replace(config: SimConfig, **changes: Any) -> SimConfig:
    """A copy of a config with some options changed."""
    return dataclasses.replace(config, **changes)
