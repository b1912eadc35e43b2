"""Tiny Gymnasium environments for testing PPO without the simulator (fast, exact).

* :class:`PointGoalEnv`: a 1-D point moves by ``0.15·action`` towards a goal drawn in
  [−1, 1]; reaching it (within 0.1) terminates with reward +1, each step costs 0.01, the
  episode is truncated after ``max_steps``. Observation: (goal − position, position).
* :class:`CounterEnv`: observation is the step index within the episode; reward 1 per step;
  truncated after ``length`` steps, or terminated at ``terminate_at``. Used to check that
  truncations bootstrap V(final obs) and terminations do not.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class PointGoalEnv(gym.Env[np.ndarray, np.ndarray]):
    """1-D point-to-goal with a time limit (terminated = goal reached, truncated = time)."""

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(self, max_steps: int = 40) -> None:
        self.max_steps = max_steps
        self.observation_space = gym.spaces.Box(-2.0, 2.0, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self._pos = 0.0
        self._goal = 0.0
        self._t = 0

    def _obs(self) -> np.ndarray:
        return np.array([self._goal - self._pos, self._pos], dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._pos = 0.0
        sign = 1.0 if self.np_random.random() < 0.5 else -1.0
        self._goal = sign * float(self.np_random.uniform(0.4, 1.0))
        self._t = 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
        self._pos = float(np.clip(self._pos + 0.15 * a, -1.5, 1.5))
        self._t += 1
        reached = abs(self._goal - self._pos) < 0.1
        reward = 1.0 if reached else -0.01
        truncated = (not reached) and self._t >= self.max_steps
        return self._obs(), reward, reached, truncated, {"is_success": reached}


class CounterEnv(gym.Env[np.ndarray, np.ndarray]):
    """Observation = step index; reward 1; truncation at ``length`` or termination."""

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(self, length: int = 3, terminate_at: int | None = None) -> None:
        self.length = length
        self.terminate_at = terminate_at
        self.observation_space = gym.spaces.Box(0.0, 1e6, shape=(1,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self._t = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._t = 0
        return np.array([0.0], dtype=np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self._t += 1
        terminated = self.terminate_at is not None and self._t >= self.terminate_at
        truncated = not terminated and self._t >= self.length
        return np.array([float(self._t)], dtype=np.float32), 1.0, terminated, truncated, {}
