"""The controller's vocabulary: its states, faults, settings and per-step result.

:class:`ControllerConfig` is the one home of the controller's defaults (goal tolerance, scan
and odometry timeouts, ...): the ROS node's parameters and bag replay's options take their
defaults from it (``CONTROLLER_DEFAULTS``).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import (
    Contract,
    Sectors,
    WheelCommands,
    finite_float,
)
from mapless.runtime.errors import MaplessRuntimeError


class Policy(Protocol):
    """Anything that maps a state (14,) to an action (2,) in [−1, 1]: OnnxPolicy, a test stub."""

    def act(self, state: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]: ...


class ControllerState(enum.Enum):
    """What the controller is doing; published on the node's status topic."""

    NO_GOAL = "no_goal"
    RUNNING = "running"
    GOAL_REACHED = "goal_reached"
    FAULT = "fault"
    SHUTDOWN = "shutdown"


class Fault(enum.StrEnum):
    """Why the controller commanded zero. The value is the stable, machine-readable reason."""

    NONE = ""
    SCAN_TIMEOUT = "scan_timeout"
    STAMP_INVALID = "stamp_invalid"
    NO_ODOM = "no_odometry"
    ODOM_INVALID = "odometry_invalid"
    ODOM_STALE = "odometry_stale"
    GOAL_INVALID = "goal_invalid"
    SCAN_INVALID = "scan_invalid"
    SCAN_GEOMETRY = "scan_geometry"
    SCAN_FAULT = "no_valid_frontal_beam"
    WRONG_FRAME = "wrong_frame"
    POLICY_ERROR = "policy_error"
    INTERNAL_ERROR = "internal_error"
    SHUTDOWN = "shutdown"


@dataclass(frozen=True)
class ControllerConfig:
    """Runtime settings of the controller (the node exposes each as a ROS parameter).

    Attributes:
        contract: the contract the policy was trained under.
        mount_yaw_rad: LiDAR yaw in the base frame (REP 103, counter-clockwise positive).
        goal_tolerance_m: stop when the goal is this close (the paper's d_g = 0.2 m).
        scan_timeout_s: the watchdog stops the robot when no scan arrived for this long.
        odom_timeout_s: a scan is not acted on if the latest odometry is older than this.
        expected_frame: if set, scans whose frame_id differs are refused.
        accel_limit: limit each wheel's acceleration to the profile's max_wheel_accel_mps2.
        rate_tolerance: warn when the measured scan period differs from the contract's
            control period by more than this fraction.
    """

    contract: Contract = field(default_factory=Contract)
    mount_yaw_rad: float = 0.0
    goal_tolerance_m: float = 0.2
    scan_timeout_s: float = 0.5
    odom_timeout_s: float = 0.5
    expected_frame: str | None = None
    accel_limit: bool = False
    rate_tolerance: float = 0.5

    def __post_init__(self) -> None:
        for name in ("goal_tolerance_m", "scan_timeout_s", "odom_timeout_s", "rate_tolerance"):
            value = getattr(self, name)
            if finite_float(value, f"controller {name}") <= 0:
                raise MaplessRuntimeError(f"controller {name} must be finite and > 0, got {value}")
        finite_float(self.mount_yaw_rad, "controller mount_yaw_rad")
        if not isinstance(self.contract, Contract):
            raise MaplessRuntimeError(
                f"controller contract must be a Contract, got {type(self.contract).__name__}"
            )
        if self.expected_frame is not None and not isinstance(self.expected_frame, str):
            raise MaplessRuntimeError(
                "controller expected_frame must be a string or None, got "
                f"{type(self.expected_frame).__name__} {self.expected_frame!r}"
            )
        if not isinstance(self.accel_limit, bool):
            raise MaplessRuntimeError(
                "controller accel_limit must be True or False, got "
                f"{type(self.accel_limit).__name__} {self.accel_limit!r}"
            )


@dataclass(frozen=True)
class StepResult:
    """The outcome of one controller step.

    Attributes:
        command: what to send to the wheels (zero unless ``state`` is RUNNING).
        state: the controller state after this step.
        fault: why the command is zero (``Fault.NONE`` when it is not a fault).
        detail: human-readable detail of the fault, for logs and the status topic.
        stamp_s: the time of the step, in the caller's clock.
        sectors: the scan's sectors (None when the scan could not be read).
        obs: the policy input (None when the policy was not run).
        raw_action: the policy output before sanitizing (None when not run).
        goal_distance_m: distance to the goal (NaN without goal or odometry).
        inference_s: wall time of the policy call (0 when not run).
    """

    command: WheelCommands
    state: ControllerState
    fault: Fault
    detail: str
    stamp_s: float
    sectors: Sectors | None = None
    obs: npt.NDArray[np.float32] | None = None
    raw_action: npt.NDArray[np.float32] | None = None
    goal_distance_m: float = math.nan
    inference_s: float = 0.0


_new = object.__new__


def new_step_result(
    command: WheelCommands,
    state: ControllerState,
    fault: Fault,
    detail: str,
    stamp_s: float,
    sectors: Sectors | None = None,
    obs: npt.NDArray[np.float32] | None = None,
    raw_action: npt.NDArray[np.float32] | None = None,
    goal_distance_m: float = math.nan,
    inference_s: float = 0.0,
) -> StepResult:
    """``StepResult(...)``, built the way the controller needs it every scan: in one dict
    update instead of a frozen dataclass's ``object.__setattr__`` per field (2.8 vs 5.5 µs
    on a slow core). The result is an ordinary, still frozen :class:`StepResult`;
    ``tests/test_controller.py`` checks that both constructions agree field by field."""
    result: StepResult = _new(StepResult)
    result.__dict__.update(
        command=command,
        state=state,
        fault=fault,
        detail=detail,
        stamp_s=stamp_s,
        sectors=sectors,
        obs=obs,
        raw_action=raw_action,
        goal_distance_m=goal_distance_m,
        inference_s=inference_s,
    )
    return result


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z) of a unit quaternion, radians in (−π, π]."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


#: The default settings, for callers that expose them (node parameters, replay options).
CONTROLLER_DEFAULTS = ControllerConfig()
