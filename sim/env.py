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

from mapless.runtime.contract import ACTION_DIM, STATE_DIM
from mapless.sim.config import SimConfig
from mapless.sim.core import BatchSim
from mapless.sim.errors import SimError

RENDER_FPS = 5


def _spaces(sim: BatchSim) -> tuple[spaces.Box, spaces.Box]:
    low, high = sim.contract.state_bounds()
    obs = spaces.Box(low=low, high=high, shape=(STATE_DIM,), dtype=np.float32)
    act = spaces.Box(low=-1.0, high=1.0, shape=(ACTION_DIM,), dtype=np.float32)
    return obs, act


def _scalar_info(info: dict[str, Any], i: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in info.items():
        item = v[i]
        out[k] = item.item() if isinstance(item, np.generic) else item
    return out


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
        obs, reward, terminated, truncated, info = self.sim.step(np.asarray(action).reshape(1, 2))
        return (
            obs[0],
            float(reward[0]),
            bool(terminated[0]),
            bool(truncated[0]),
            _scalar_info(info, 0),
        )

    def render(self) -> npt.NDArray[np.uint8] | None:
        if self.render_mode != "rgb_array":
            return None
        from mapless.sim.render import render_world

        return render_world(self.sim, 0)


class NavVecEnv(
    VectorEnv[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float32]]
):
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
        **kw: Any,
    ) -> None:
        self.config = config if config is not None else SimConfig.from_kwargs(**kw)
        self.num_envs = int(num_envs)
        self.sim = BatchSim(self.config, self.num_envs)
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
        if seed is None:
            seeds: list[int | None] = [None] * n if not self._started else []
        elif isinstance(seed, int | np.integer):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise SimError(f"reset(seed=list) needs {n} seeds, got {len(seeds)}")
        if seeds:
            for i, s in enumerate(seeds):
                rng, _ = seeding.np_random(s)
                self.sim.seed_env(i, rng)
        if seed is not None or not self._started:
            self._np_random, _ = seeding.np_random(seeds[0] if seeds else None)
        obs = self.sim.reset_envs(np.arange(n))
        self._started = True
        info = {
            "episode_outcome": np.zeros(n, dtype=np.int64),
            "episode_return": np.zeros(n),
            "episode_length": np.zeros(n, dtype=np.int64),
            "goal_distance": self.sim.distance.copy(),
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
        obs, reward, terminated, truncated, info = self.sim.step(actions)
        done = np.flatnonzero(terminated | truncated)
        info["_final_obs"] = np.zeros(self.num_envs, dtype=bool)
        if done.size:
            final_obs = np.empty(self.num_envs, dtype=object)
            for i in done.tolist():
                final_obs[i] = obs[i].copy()
            info["final_obs"] = final_obs
            info["_final_obs"][done] = True
            obs = obs.copy()
            obs[done] = self.sim.reset_envs(done)
        return obs, reward, terminated, truncated, info

    def render(self) -> npt.NDArray[np.uint8] | None:
        if self.render_mode != "rgb_array":
            return None
        from mapless.sim.render import render_world

        return render_world(self.sim, 0)

    def close_extras(self, **kwargs: Any) -> None:
        return None


def make_env(scenario: str = "paper", render_mode: str | None = None, **config: Any) -> NavEnv:
    """A single navigation env. Options: the fields of :class:`~mapless.sim.config.SimConfig`."""
    return NavEnv(SimConfig.from_kwargs(scenario, **config), render_mode=render_mode)


def make_vec_env(
    scenario: str = "paper", num_envs: int = 16, render_mode: str | None = None, **config: Any
) -> NavVecEnv:
    """A natively batched vector env of ``num_envs`` worlds (SAME_STEP autoreset)."""
    return NavVecEnv(num_envs, SimConfig.from_kwargs(scenario, **config), render_mode=render_mode)
