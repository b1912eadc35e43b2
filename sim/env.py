"""Gymnasium environments: the single :class:`NavEnv` and the natively batched :class:`NavVecEnv`.

Both wrap :class:`~mapless.sim.core.BatchSim`. Seeding: ``NavVecEnv.reset(seed=s)`` seeds
env i with ``s + i``; env i then produces exactly the trajectory of
``NavEnv.reset(seed=s + i)`` followed by the same actions (autoresets continue env i's
generator, like calling ``NavEnv.reset()`` without a seed).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv

from mapless.runtime.contract import ACTION_DIM
from mapless.sim.config import SimConfig
from mapless.sim.core import BatchSim
from mapless.sim.errors import SimError
from mapless.sim.parallel import LocalPart, RemotePart

RENDER_FPS = 5


def _spaces(sim: BatchSim) -> tuple[spaces.Box[np.float32], spaces.Box[np.float32]]:
    low, high = sim.contract.state_bounds()
    obs = spaces.Box(low=low, high=high, shape=(sim.contract.obs_dim,), dtype=np.float32)
    act = spaces.Box(low=-1.0, high=1.0, shape=(ACTION_DIM,), dtype=np.float32)
    return obs, act


class NavEnv(gym.Env[npt.NDArray[np.float32], npt.NDArray[np.float32]]):
    """Mapless navigation, one world. Observation: the contract's 14-dim state.

    Action: (left, right) wheel speed fractions in [−1, 1], converted by the contract's
    ``actions_to_commands``. ``terminated``: goal reached or collision; ``truncated``: time
    limit. ``info``: episode_outcome (0 running, 1 goal, 2 collision, 3 timeout),
    episode_return, episode_length, goal_distance, is_success, collision.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": RENDER_FPS}  # noqa: RUF012

    def __init__(self, config: SimConfig | None = None, render_mode: str | None = None, **kw: Any):
        super().__init__()
        self.config = config if config is not None else SimConfig.from_kwargs(**kw)
        if config is not None and kw:
            raise SimError(f"pass either a SimConfig or keyword options, not both: {sorted(kw)}")
        if render_mode not in (None, "rgb_array"):
            raise SimError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.sim = BatchSim(self.config, 1)
        self.sim.record_trajectories = render_mode is not None
        self.observation_space, self.action_space = _spaces(self.sim)
        self.contract = self.sim.contract
        self._seeded_rng: np.random.Generator | None = None
        self._started = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[npt.NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        if self.np_random is not self._seeded_rng:
            self._seeded_rng = self.np_random
            self.sim.seed_env(0, self.np_random)
        obs = self.sim.reset_envs(np.array([0]))
        self._started = True
        info = {
            "episode_outcome": 0,
            "episode_return": 0.0,
            "episode_length": 0,
            "goal_distance": float(self.sim.distance[0]),
            "is_success": False,
            "collision": False,
        }
        return obs[0], info

    def step(
        self, action: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if not self._started:
            raise SimError("call reset() before step()")
        # BatchSim.step's row 0 as Python scalars, without its one-element array bookkeeping
        return self.sim.step_one(action)

    def render(self) -> npt.NDArray[np.uint8] | None:
        if self.render_mode != "rgb_array":
            return None
        from mapless.sim.render import render_world

        return render_world(self.sim, 0)


class NavVecEnv(VectorEnv[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[Any]]):
    """N navigation worlds stepped in one numpy call (not N envs behind SyncVectorEnv).

    Autoreset is SAME_STEP: a finished env is reset inside the same ``step``; its returned
    observation is the new episode's first, and the last observation of the finished
    episode is in ``infos["final_obs"]`` (mask ``infos["_final_obs"]``). The info arrays
    episode_outcome, episode_return, episode_length, goal_distance, is_success and collision
    describe the step just completed, before any reset.
    """

    metadata = {  # noqa: RUF012
        "render_modes": ["rgb_array"],
        "render_fps": RENDER_FPS,
        "autoreset_mode": AutoresetMode.SAME_STEP,
    }

    def __init__(
        self,
        num_envs: int = 16,
        config: SimConfig | None = None,
        render_mode: str | None = None,
        num_workers: int = 1,
        **kw: Any,
    ) -> None:
        self.config = config if config is not None else SimConfig.from_kwargs(**kw)
        self.num_envs = int(num_envs)
        if num_workers < 1 or num_workers > self.num_envs:
            raise SimError(f"num_workers must be in 1..num_envs, got {num_workers}")
        # env slices: this process steps the first, worker processes the others
        sizes = [len(a) for a in np.array_split(np.arange(self.num_envs), num_workers)]
        self._local = LocalPart(self.config, sizes[0])
        self.parts: list[LocalPart | RemotePart] = [self._local]
        self.parts += [RemotePart(self.config, k) for k in sizes[1:]]
        self.offsets = np.cumsum([0, *sizes])
        self.sim = self._local.sim
        self.render_mode = render_mode
        self.sim.record_trajectories = render_mode is not None
        self.single_observation_space, self.single_action_space = _spaces(self.sim)
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, self.num_envs
        )
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.contract = self.sim.contract
        self._started = False

    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[npt.NDArray[np.float32], dict[str, Any]]:
        n = self.num_envs
        seeds: list[int | None] | None
        if seed is None:
            seeds = [None] * n if not self._started else None
        elif isinstance(seed, int | np.integer):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise SimError(f"reset(seed=list) needs {n} seeds, got {len(seeds)}")
        if seed is not None or not self._started:
            self._np_random, _ = seeding.np_random(seeds[0] if seeds else None)
        results = [
            part.reset(None if seeds is None else seeds[lo:hi])
            for part, lo, hi in zip(self.parts, self.offsets[:-1], self.offsets[1:], strict=True)
        ]
        self._started = True
        obs = np.concatenate([r[0] for r in results])
        info = {
            "episode_outcome": np.zeros(n, dtype=np.int64),
            "episode_return": np.zeros(n),
            "episode_length": np.zeros(n, dtype=np.int64),
            "goal_distance": np.concatenate([r[1] for r in results]),
        }
        return obs, info

    def step(
        self, actions: npt.ArrayLike
    ) -> tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.float64],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
        dict[str, Any],
    ]:
        if not self._started:
            raise SimError("call reset() before step()")
        a = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, 2)
        bounds = list(zip(self.offsets[:-1], self.offsets[1:], strict=True))
        for part, (lo, hi) in list(zip(self.parts, bounds, strict=True))[1:]:
            part.step_async(a[lo:hi])  # workers start first ...
        outs = [self._local.step(a[bounds[0][0] : bounds[0][1]])]  # ... while we step ours
        outs += [part.step_wait() for part in self.parts[1:]]
        if len(outs) == 1:
            obs, reward, terminated, truncated, info, done, final_rows = outs[0]
        else:
            obs = np.concatenate([o[0] for o in outs])
            reward = np.concatenate([o[1] for o in outs])
            terminated = np.concatenate([o[2] for o in outs])
            truncated = np.concatenate([o[3] for o in outs])
            info = {k: np.concatenate([o[4][k] for o in outs]) for k in outs[0][4]}
            done = np.concatenate([o[5] for o in outs])
            final_rows = np.concatenate([o[6] for o in outs])
        info["_final_obs"] = done.copy()
        if done.any():
            final_obs = np.empty(self.num_envs, dtype=object)
            for row, i in zip(final_rows, np.flatnonzero(done).tolist(), strict=True):
                final_obs[i] = row
            info["final_obs"] = final_obs
        return obs, reward, terminated, truncated, info

    def render(self) -> tuple[npt.NDArray[np.uint8], ...] | None:
        """One RGB frame per env, as Gymnasium's vector API returns (needs num_workers=1)."""
        if self.render_mode != "rgb_array":
            return None
        if len(self.parts) > 1:
            raise SimError("render() draws the envs of this process only: use num_workers=1")
        from mapless.sim.render import render_world

        return tuple(render_world(self.sim, i) for i in range(self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:
        for part in self.parts:
            part.close()


def make_env(scenario: str = "paper", render_mode: str | None = None, **config: Any) -> NavEnv:
    """A single navigation env. Options: the fields of :class:`~mapless.sim.config.SimConfig`."""
    return NavEnv(SimConfig.from_kwargs(scenario, **config), render_mode=render_mode)


def make_vec_env(
    scenario: str = "paper",
    num_envs: int = 16,
    render_mode: str | None = None,
    num_workers: int = 1,
    **config: Any,
) -> NavVecEnv:
    """A natively batched vector env of ``num_envs`` worlds (SAME_STEP autoreset).

    ``num_workers=2`` steps the second half of the worlds in a worker process (the second
    core); results are identical to ``num_workers=1``. Call ``close()`` when done.
    """
    return NavVecEnv(
        num_envs,
        SimConfig.from_kwargs(scenario, **config),
        render_mode=render_mode,
        num_workers=num_workers,
    )
