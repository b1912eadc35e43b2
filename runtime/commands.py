"""Action -> command: the policy's (left, right) action turned into wheel and body commands.

Sanitizing (NaN -> stop, clip to [−1, 1]), the differential-drive conversion with the robot
profile's limits (one action on the per-scan path, or a batch), its inverse from wheel rad/s,
the stop command, and the contract's command path with the optional clearance cap
(``docs/contract.md``). :mod:`mapless.runtime.contract` re-exports every public name.

Numpy only: importing this module never imports torch, pymunk, gymnasium or rclpy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.profiles import RobotProfile
from mapless.runtime.sectors import N_SECTORS

if TYPE_CHECKING:
    from mapless.runtime.contract import Contract

ACTION_DIM = 2


@dataclass(frozen=True)
class WheelCommands:
    """Commands for N robots (or one, with shape-() arrays), all finite and within limits.

    Attributes:
        action: the sanitized action actually commanded, (..., 2) in [−1, 1].
        wheel_mps: left, right wheel rim speeds (m/s), (..., 2).
        wheel_radps: left, right wheel angular velocities (rad/s), (..., 2), for ros2_control.
        linear_x: body forward speed (m/s), geometry_msgs/Twist linear.x.
        angular_z: body yaw rate (rad/s), geometry_msgs/Twist angular.z.
    """

    action: npt.NDArray[np.float64]
    wheel_mps: npt.NDArray[np.float64]
    wheel_radps: npt.NDArray[np.float64]
    linear_x: npt.NDArray[np.float64]
    angular_z: npt.NDArray[np.float64]


def sanitize_actions(actions: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """NaN becomes 0 (stop), ±inf and everything else is clipped to [−1, 1]."""
    a = _actions_array(actions)
    return np.clip(np.nan_to_num(a, nan=0.0, posinf=1.0, neginf=-1.0), -1.0, 1.0)


def _actions_array(actions: npt.ArrayLike) -> npt.NDArray[np.float64]:
    try:
        a = np.asarray(actions, dtype=np.float64)
    except (TypeError, ValueError):
        raise MaplessRuntimeError(
            f"actions must be numbers (..., {ACTION_DIM}), got {type(actions).__name__} "
            "that does not convert to float"
        ) from None
    if a.shape[-1:] != (ACTION_DIM,):
        raise MaplessRuntimeError(
            f"actions must have last dimension {ACTION_DIM} (left, right), got shape {a.shape}"
        )
    return a


def _sanitize_one(value: float) -> float:
    """:func:`sanitize_actions` for one Python float (NaN -> 0, clip to [−1, 1])."""
    return 0.0 if value != value else -1.0 if value < -1.0 else 1.0 if value > 1.0 else value


def sanitize_pair(pair: Sequence[float]) -> tuple[float, float]:
    """:func:`sanitize_actions` for one (left, right) pair of Python floats."""
    return _sanitize_one(pair[0]), _sanitize_one(pair[1])


_new = object.__new__


def command_from_pair(left: float, right: float, robot: RobotProfile) -> WheelCommands:
    """``actions_to_commands((left, right), robot)`` for two Python floats (bit-identical)."""
    return _command_one(_sanitize_one(left), _sanitize_one(right), robot)


def _command_one(left: float, right: float, robot: RobotProfile) -> WheelCommands:
    """:func:`actions_to_commands` for one sanitized action, in Python floats.

    The same IEEE float64 operations in the same order as the array code, so the result is
    bit-identical; it exists because it runs every scan (see docs/benchmarks.md, "Latency").
    """
    max_wheel = robot.max_wheel_speed_mps
    separation = robot.wheel_separation_m
    max_linear = robot.max_linear_mps
    max_angular = robot.max_angular_radps
    wheel_left = left * max_wheel
    wheel_right = right * max_wheel
    v = 0.5 * (wheel_left + wheel_right)
    w = (wheel_right - wheel_left) / separation
    # np.clip(x, -limit, limit) of each (x is never NaN here), written out: no call per clip
    v = -max_linear if v < -max_linear else max_linear if v > max_linear else v
    w = -max_angular if w < -max_angular else max_angular if w > max_angular else w
    half = 0.5 * w * separation
    wl = v - half
    wr = v + half
    wl = -max_wheel if wl < -max_wheel else max_wheel if wl > max_wheel else wl
    wr = -max_wheel if wr < -max_wheel else max_wheel if wr > max_wheel else wr
    radius = robot.wheel_radius_m
    rows = np.array([wl / max_wheel, wr / max_wheel, wl, wr, wl / radius, wr / radius])
    # One array and three (2,) views of it instead of three arrays, and the frozen dataclass
    # filled in one dict update: this runs every scan (docs/benchmarks.md, "The per-scan step").
    command: WheelCommands = _new(WheelCommands)
    command.__dict__.update(
        action=rows[0:2],
        wheel_mps=rows[2:4],
        wheel_radps=rows[4:6],
        # numpy scalars, exactly what the array code gives for one action
        linear_x=np.float64(0.5 * (wl + wr)),
        angular_z=np.float64((wr - wl) / separation),
    )
    return command


def actions_to_commands(actions: npt.ArrayLike, robot: RobotProfile) -> WheelCommands:
    """Convert policy actions (..., 2) to wheel and body commands by differential drive.

    left/right rim speed = action · max_wheel_speed; v = (vl + vr)/2; ω = (vr − vl)/separation.
    The twist is then limited to the profile's published max_linear/max_angular (scaling the
    common and differential parts separately) and the wheels recomputed from it, so wheels and
    twist always describe the same motion.
    """
    raw = _actions_array(actions)
    if raw.shape == (ACTION_DIM,):
        left, right = raw.tolist()
        return _command_one(_sanitize_one(left), _sanitize_one(right), robot)
    a = np.clip(np.nan_to_num(raw, nan=0.0, posinf=1.0, neginf=-1.0), -1.0, 1.0)
    wheels = a * robot.max_wheel_speed_mps
    v = 0.5 * (wheels[..., 0] + wheels[..., 1])
    w = (wheels[..., 1] - wheels[..., 0]) / robot.wheel_separation_m
    v = np.clip(v, -robot.max_linear_mps, robot.max_linear_mps)
    w = np.clip(w, -robot.max_angular_radps, robot.max_angular_radps)
    half = 0.5 * w * robot.wheel_separation_m
    wheel_mps = np.stack([v - half, v + half], axis=-1)
    wheel_mps = np.clip(wheel_mps, -robot.max_wheel_speed_mps, robot.max_wheel_speed_mps)
    return WheelCommands(
        action=wheel_mps / robot.max_wheel_speed_mps,
        wheel_mps=wheel_mps,
        wheel_radps=wheel_mps / robot.wheel_radius_m,
        linear_x=0.5 * (wheel_mps[..., 0] + wheel_mps[..., 1]),
        angular_z=(wheel_mps[..., 1] - wheel_mps[..., 0]) / robot.wheel_separation_m,
    )


def action_to_command(
    action: Sequence[float] | npt.ArrayLike, robot: RobotProfile
) -> WheelCommands:
    """:func:`actions_to_commands` for one action; fields are 0-d / (2,) arrays."""
    a = np.asarray(action, dtype=np.float64).reshape(ACTION_DIM)
    return actions_to_commands(a, robot)


def wheel_radps_to_actions(
    wheel_radps: npt.ArrayLike, robot: RobotProfile
) -> npt.NDArray[np.float64]:
    """The inverse of the command's wheel conversion: wheel rad/s (..., 2) → actions in [−1, 1].

    What a simulator or a test needs to apply commands received as wheel angular velocities
    (e.g. from a ros2_control topic) with the same kinematics the commands were made with.
    """
    w = np.asarray(wheel_radps, dtype=np.float64)
    if w.shape[-1:] != (ACTION_DIM,):
        raise MaplessRuntimeError(
            f"wheel velocities must have last dimension {ACTION_DIM} (left, right), got {w.shape}"
        )
    return sanitize_actions(w * robot.wheel_radius_m / robot.max_wheel_speed_mps)


def zero_command(robot: RobotProfile) -> WheelCommands:
    """The stop command."""
    return action_to_command((0.0, 0.0), robot)


def contract_actions_to_commands(
    actions: npt.ArrayLike, sectors_m: npt.ArrayLike, contract: Contract
) -> WheelCommands:
    """The contract's command path: sanitize, the clearance cap (when the contract has one,
    using the sectors (..., 9) in metres of the scan the policy saw), then
    :func:`actions_to_commands`. Without a cap it is :func:`actions_to_commands`."""
    cap = contract.clearance
    if cap is None:
        return actions_to_commands(actions, contract.robot)
    raw = _actions_array(actions)
    if raw.shape == (ACTION_DIM,):
        left, right = raw.tolist()
        sectors = np.asarray(sectors_m).reshape(N_SECTORS)
        pair = cap.apply_pair(_sanitize_one(left), _sanitize_one(right), sectors)
        return _command_one(*pair, contract.robot)
    capped = cap.apply(sanitize_actions(raw), sectors_m)
    return actions_to_commands(capped, contract.robot)
