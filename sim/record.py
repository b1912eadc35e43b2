"""Roll out a policy and keep everything a ROS bag would hold: scans, poses, twists, commands.

The replay tooling uses this to write example bags from the simulator, so the product works
with nothing but the repository.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import Scan
from mapless.sim.env import make_env
from mapless.sim.policies import Policy, policy_from_spec


def rollout(
    scenario: str = "paper",
    policy: str | Policy | Callable[[Any], Any] = "heuristic",
    steps: int = 200,
    seed: int = 0,
    stop_at_end: bool = True,
    **config: Any,
) -> list[dict[str, Any]]:
    """Run one env for up to ``steps`` control steps; one dict per scan.

    Each dict: ``t`` (s since start), ``scan`` (:class:`~mapless.runtime.contract.Scan`
    exactly as the simulated LiDAR produced it, frame ``base_scan``), ``pose`` (true x, y,
    yaw), ``odom`` (odometry x, y, yaw: differs from pose only under randomization),
    ``twist`` (v, w of the robot over the last period, m/s and rad/s; (0, 0) at t = 0),
    ``cmd`` (the contract's commands for the action chosen at this scan: linear_x,
    angular_z, wheel_mps, wheel_radps), ``action`` (left, right), ``goal`` (x, y), ``state``
    (the 14-dim observation), ``outcome`` (0 running, 1 goal, 2 collision, 3 timeout).

    With ``stop_at_end`` the rollout stops at the end of the first episode; otherwise it
    continues through resets (new episodes) until ``steps``.
    """
    from mapless.runtime.contract import action_to_command

    env = make_env(scenario, **config)
    act = policy_from_spec(policy, seed, env.sim.contract) if isinstance(policy, str) else policy
    obs, _ = env.reset(seed=seed)
    sim = env.sim
    s = sim.sensor
    dt = sim.contract.control_period_s
    out: list[dict[str, Any]] = []
    prev_pose = sim.pose[0].copy()
    twist = (0.0, 0.0)
    outcome = 0
    for k in range(steps + 1):
        action = np.asarray(act(obs), dtype=np.float64).reshape(2)
        cmd = action_to_command(action, sim.robot)
        scan = Scan(
            angle_min=s.angle_min_rad,
            angle_increment=s.angle_increment_rad,
            range_min=s.range_min_m,
            range_max=s.range_max_m,
            ranges=np.asarray(sim.ranges[0], dtype=np.float32).copy(),
            angle_max=s.angle_max_rad,
            frame_id="base_scan",
        )
        pose = sim.pose[0].copy()
        out.append(
            {
                "t": k * dt,
                "scan": scan,
                "pose": tuple(float(v) for v in pose),
                "odom": tuple(float(v) for v in sim.odom[0]),
                "twist": twist,
                "cmd": {
                    "linear_x": float(cmd.linear_x),
                    "angular_z": float(cmd.angular_z),
                    "wheel_mps": tuple(float(v) for v in cmd.wheel_mps),
                    "wheel_radps": tuple(float(v) for v in cmd.wheel_radps),
                },
                "action": tuple(float(v) for v in cmd.action),
                "goal": tuple(float(v) for v in sim.goal[0]),
                "state": np.asarray(obs, dtype=np.float32).copy(),
                "outcome": outcome,
            }
        )
        if k == steps or (outcome and stop_at_end):
            break
        if outcome:
            obs, _ = env.reset()
            outcome = 0
            prev_pose = sim.pose[0].copy()
            continue
        obs, _r, _term, _trunc, info = env.step(action.astype(np.float32))
        new_pose = sim.pose[0]
        dyaw = float(np.mod(new_pose[2] - prev_pose[2] + np.pi, 2 * np.pi) - np.pi)
        twist = (float(np.hypot(*(new_pose[:2] - prev_pose[:2])) / dt), dyaw / dt)
        prev_pose = new_pose.copy()
        outcome = int(info["episode_outcome"])
    return out


def ranges_array(records: list[dict[str, Any]]) -> npt.NDArray[np.float32]:
    """(T, beams) ranges of a rollout, for quick plotting or checks."""
    return np.stack([np.asarray(r["scan"].ranges, dtype=np.float32) for r in records])
