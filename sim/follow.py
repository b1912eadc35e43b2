"""Long missions in the simulator: single far goal vs following an A* path (no ROS).

The mapless policy was trained for goals a few metres away. :func:`run_mission` runs one
episode toward a far goal either straight (the policy sees the far goal, as ``mapless node``
with one goal does) or along a path planned by :func:`mapless.sim.planning.plan_path` on the
episode's map, with the node's own look-ahead logic
(:class:`mapless.runtime.path_follow.PathFollower`): each step the policy sees the look-ahead
waypoint instead of the goal, built by the same :func:`mapless.runtime.contract.build_state`.
The episode's goal, reward and termination stay the far goal's. ``mapless eval --follow-path``
and the closed-loop test over ROS use it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import build_state
from mapless.runtime.path_follow import PathFollower
from mapless.sim.outcomes import Outcome
from mapless.sim.planning import path_length, plan_path

Policy = Callable[[npt.NDArray[np.float32]], Any]

#: Long-mission episodes: goals 15-30 m away through the map, up to 3x the straight line.
MISSION_ENV = {
    "min_goal_distance_m": 15.0,
    "max_goal_distance_m": 30.0,
    "max_path_ratio": 3.0,
    "max_steps": 1500,
}


@dataclass(frozen=True)
class MissionResult:
    """One episode: outcome ("goal", "collision", "timeout"), steps, distances (m)."""

    outcome: str
    steps: int
    start_distance_m: float
    path_length_m: float
    final_distance_m: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def episode_path(env: Any) -> npt.NDArray[np.float64]:
    """A* from the episode's start to its goal on the episode's layout (after ``reset``)."""
    sim = env.sim
    layout = sim.worlds[0].layout
    return plan_path(layout, sim.odom[0, :2], sim.goal[0], float(sim.robot.footprint_radius_m))


def run_mission(
    env: Any, policy: Policy, seed: int, follow_path: bool, lookahead_m: float = 1.0
) -> MissionResult:
    """One episode of ``env`` (a single NavEnv) with seed ``seed``."""
    obs, info = env.reset(seed=seed)
    sim = env.sim
    start_distance = float(info["goal_distance"])
    follower = PathFollower(lookahead_m)
    path = episode_path(env)
    if follow_path:
        follower.set_path(path)
    steps, outcome = 0, "timeout"
    while True:
        if follow_path:
            x, y = float(sim.odom[0, 0]), float(sim.odom[0, 1])
            waypoint = follower.waypoint(x, y)
            assert waypoint is not None  # the path is set
            obs = build_state(
                sim.sectors[0], sim.odom[0], waypoint, sim.prev_action[0], env.contract
            )
        action = np.clip(np.asarray(policy(obs[None, :]), np.float32).reshape(-1), -1.0, 1.0)
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        if terminated or truncated:
            outcome = Outcome.label_of(info["episode_outcome"])  # terminated/truncated: 1-3
            break
    return MissionResult(
        outcome, steps, start_distance, path_length(path), float(info["goal_distance"])
    )


def compare_missions(
    env: Any, policy: Policy, episodes: int, seed: int, lookahead_m: float = 1.0
) -> dict[str, Any]:
    """Single goal vs path following on the same ``episodes`` seeds: success rates and runs."""
    report: dict[str, Any] = {"episodes": episodes, "seed": seed, "lookahead_m": lookahead_m}
    for mode, follow in (("single_goal", False), ("follow_path", True)):
        runs = [run_mission(env, policy, seed + k, follow, lookahead_m) for k in range(episodes)]
        report[mode] = {
            "success_rate": float(np.mean([r.outcome == "goal" for r in runs])),
            "collision_rate": float(np.mean([r.outcome == "collision" for r in runs])),
            "timeout_rate": float(np.mean([r.outcome == "timeout" for r in runs])),
            "mean_start_distance_m": float(np.mean([r.start_distance_m for r in runs])),
            "mean_path_length_m": float(np.mean([r.path_length_m for r in runs])),
            "runs": [r.to_dict() for r in runs],
        }
    return report


__all__ = ["MISSION_ENV", "MissionResult", "compare_missions", "episode_path", "run_mission"]
