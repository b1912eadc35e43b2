"""The node's ROS parameters: one table, each with a description and (for numbers) a range."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from mapless.runtime.controller import CONTROLLER_DEFAULTS as _CONTROLLER
from mapless.runtime.path_follow import MAX_COORDINATE_M
from mapless.runtime.profiles import DEFAULT_PROFILE


@dataclass(frozen=True)
class ParamSpec:
    """One declared ROS parameter: name, default (its type is the parameter's type), text."""

    name: str
    default: str | float | int | bool
    description: str
    bounds: tuple[float, float] | None = None
    read_only: bool = True

    def descriptor(self) -> ParameterDescriptor:
        """The rcl_interfaces descriptor: description, read-only flag and the allowed range."""
        d = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.bounds is not None:
            low, high = self.bounds
            if isinstance(self.default, int) and not isinstance(self.default, bool):
                d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
            else:
                d.floating_point_range = [
                    FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)
                ]
        return d

    def range_text(self) -> str:
        """The allowed range for error messages, e.g. ``0.1 … 100``."""
        if self.bounds is None:
            return "any"
        return f"{self.bounds[0]:g} … {self.bounds[1]:g}"


_PI = math.pi
#: Executors ``mapless node`` can spin with (the ``executor`` parameter).
EXECUTORS = ("events", "single", "multi")
#: Goal parameters (may change at runtime).
GOAL_PARAMS = ("goal_x", "goal_y")

#: Every parameter of the node (``docs/deploy.md`` has the same table for people).
PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("model_path", "", "ONNX policy written by `mapless export` (or --model PATH)"),
    ParamSpec(
        "robot_profile",
        DEFAULT_PROFILE,
        "robot profile name (turtlebot3_burger, turtlebot3_waffle_pi) or TOML path; part of "
        "the contract, must match the policy",
    ),
    ParamSpec(
        "max_range",
        3.5,
        "contract: sector distances are capped and normalized at this range (m); must match "
        "the policy",
        (0.1, 100.0),
    ),
    ParamSpec(
        "goal_distance_scale",
        5.0,
        "contract: goal distance normalization (m); must match the policy",
        (0.1, 1000.0),
    ),
    ParamSpec(
        "control_period",
        0.2,
        "contract: control period the policy was trained for (s); a live scan period far "
        "from it logs a warning",
        (0.005, 10.0),
    ),
    ParamSpec(
        "clearance_stop",
        0.0,
        "contract variant: clearance safety cap, no forward motion at or below this frontal "
        "clearance (m); 0 with clearance_slow 0: no cap; must match the policy",
        (0.0, 10.0),
    ),
    ParamSpec(
        "clearance_slow",
        0.0,
        "contract variant: clearance safety cap, full forward speed at or above this frontal "
        "clearance (m); must match the policy",
        (0.0, 10.0),
    ),
    ParamSpec(
        "history",
        1,
        "contract variant: the policy observes the last this many states stacked (1: the "
        "paper's 14-value state); must match the policy",
        (1, 64),
    ),
    ParamSpec(
        "recurrent",
        0,
        "contract variant: the policy is a recurrent actor with a hidden state of this many "
        "values, carried by the node and zeroed on a new goal or any zero command (0: a "
        "feed-forward policy); must match the policy",
        (0, 1024),
    ),
    ParamSpec(
        "mount_yaw",
        _CONTROLLER.mount_yaw_rad,
        "yaw of the LiDAR frame in the robot base frame (rad, counter-clockwise positive)",
        (-_PI, _PI),
    ),
    ParamSpec(
        "goal_tolerance",
        _CONTROLLER.goal_tolerance_m,
        "stop when the goal is this close (m)",
        (0.01, 10.0),
    ),
    ParamSpec(
        "scan_timeout",
        _CONTROLLER.scan_timeout_s,
        "watchdog: stop when no scan arrived for this long (s)",
        (0.01, 10.0),
    ),
    ParamSpec(
        "odom_timeout",
        _CONTROLLER.odom_timeout_s,
        "do not act on a scan when the latest odometry is older than this (s)",
        (0.01, 10.0),
    ),
    ParamSpec("watchdog_rate", 10.0, "watchdog timer frequency (Hz)", (1.0, 1000.0)),
    ParamSpec("threads", 1, "onnxruntime intra-op threads for the policy", (1, 64)),
    ParamSpec(
        "accel_limit", _CONTROLLER.accel_limit, "limit wheel acceleration to the profile's max"
    ),
    ParamSpec("scan_topic", "scan", "sensor_msgs/LaserScan input (sensor-data QoS)"),
    ParamSpec("odom_topic", "odom", "nav_msgs/Odometry input"),
    ParamSpec("goal_topic", "goal_pose", "geometry_msgs/PoseStamped goal input (odom frame)"),
    ParamSpec(
        "plan_topic",
        "~/plan",
        "nav_msgs/Path input (odom frame): follow it with a look-ahead waypoint",
    ),
    ParamSpec(
        "lookahead",
        1.0,
        "path following: the waypoint is this far along the path ahead of the robot (m)",
        (0.1, 5.0),
    ),
    ParamSpec("cmd_vel_topic", "cmd_vel", "geometry_msgs/Twist (or TwistStamped) output"),
    ParamSpec(
        "cmd_vel_stamped",
        False,
        "publish geometry_msgs/TwistStamped (Jazzy diff_drive_controller) instead of Twist",
    ),
    ParamSpec(
        "wheel_topic",
        "wheel_velocity_controller/commands",
        "std_msgs/Float64MultiArray [left, right] wheel angular velocity (rad/s) for a "
        "ros2_control JointGroupVelocityController; empty disables it",
    ),
    ParamSpec("status_topic", "~/status", "std_msgs/String JSON status output"),
    ParamSpec(
        "markers",
        False,
        "publish visualization_msgs/MarkerArray on ~/sectors: sectors, goal, commanded arc",
    ),
    ParamSpec(
        "diagnostics_rate",
        1.0,
        "diagnostic_msgs/DiagnosticArray on /diagnostics, per second",
        (0.1, 100.0),
    ),
    ParamSpec(
        "executor",
        "events",
        "rclpy executor: events (rclpy.experimental EventsExecutor, the default: lowest "
        "scan-to-command latency in docs/benchmarks.md), single or multi",
    ),
    ParamSpec(
        "scan_frame",
        "",
        "expected LaserScan header.frame_id; scans in another frame get zero commands (empty "
        "accepts any)",
    ),
    ParamSpec(
        "odom_frame",
        "odom",
        "frame of odometry, goals and paths; messages in another frame are refused (empty "
        "accepts any)",
    ),
    ParamSpec("base_frame", "base_link", "frame_id of TwistStamped commands and of the markers"),
    ParamSpec(
        "goal_x",
        math.nan,
        "goal x in the odometry frame (m); NaN means none; may be set at runtime",
        read_only=False,
    ),
    ParamSpec(
        "goal_y",
        math.nan,
        "goal y in the odometry frame (m); NaN means none; may be set at runtime",
        read_only=False,
    ),
)

SPECS = {spec.name: spec for spec in PARAMETERS}


def check_goal_value(name: str, value: Any) -> str | None:
    """Why a goal parameter value is refused (None when it is fine: NaN or a bounded number)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"{name} must be a number (NaN for none), got {type(value).__name__}"
    try:
        x = float(value)
    except OverflowError:
        return f"{name} = {value} is out of range ±{MAX_COORDINATE_M:g} m"
    if math.isnan(x):
        return None
    if not math.isfinite(x) or abs(x) > MAX_COORDINATE_M:
        return f"{name} = {value} is out of range ±{MAX_COORDINATE_M:g} m (NaN for none)"
    return None


__all__ = [
    "EXECUTORS",
    "GOAL_PARAMS",
    "PARAMETERS",
    "SPECS",
    "ParamSpec",
    "check_goal_value",
]
