"""The per-scan controller: scan + odometry + goal → wheel command, with the safety logic.

One :class:`Controller` is what the ROS 2 node, bag replay and the latency benchmarks all run,
so the robot, the offline validation and the benchmark execute the same code. It knows nothing
about ROS: the node translates messages into calls of :meth:`Controller.set_goal`,
:meth:`Controller.update_odom`, :meth:`Controller.on_scan` and :meth:`Controller.watchdog`, and
translates the :class:`StepResult` back into messages.

Every result carries a command that is finite and within the robot profile's limits. Whenever
the controller cannot drive safely it commands zero and says why in ``StepResult.fault``.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import (
    Contract,
    Sectors,
    SectorSpec,
    WheelCommands,
    actions_to_commands,
    build_state,
    check_scan_geometry,
    compute_sectors,
    zero_command,
)
from mapless.runtime.errors import MaplessRuntimeError

logger = logging.getLogger(__name__)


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
    NO_ODOM = "no_odometry"
    ODOM_STALE = "odometry_stale"
    SCAN_INVALID = "scan_invalid"
    SCAN_GEOMETRY = "scan_geometry"
    SCAN_FAULT = "no_valid_frontal_beam"
    WRONG_FRAME = "wrong_frame"
    POLICY_ERROR = "policy_error"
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
            if not math.isfinite(value) or value <= 0:
                raise MaplessRuntimeError(f"controller {name} must be finite and > 0, got {value}")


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


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z) of a unit quaternion, radians in (−π, π]."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _scan_frame(scan: Any) -> str | None:
    header = getattr(scan, "header", None)
    frame = getattr(header, "frame_id", None) if header is not None else None
    if frame is None:
        frame = getattr(scan, "frame_id", None)
    return str(frame) if frame is not None else None


def _n_beams(ranges: Any) -> int:
    """Number of beams of a scan's ranges (already validated as 1-D by compute_sectors)."""
    try:
        return len(ranges)
    except TypeError:
        return int(np.size(ranges))


class Controller:
    """Event-driven controller: one policy step per scan, using the latest odometry."""

    def __init__(self, policy: Policy, config: ControllerConfig | None = None) -> None:
        self.policy = policy
        self.config = config or ControllerConfig()
        self.contract = self.config.contract
        self.robot = self.contract.robot
        self.spec: SectorSpec = self.contract.sector_spec(self.config.mount_yaw_rad)
        self._zero = zero_command(self.robot)
        self.goal: tuple[float, float] | None = None
        self.pose: tuple[float, float, float] | None = None
        self.odom_stamp_s = -math.inf
        self.last_scan_s: float | None = None
        self.prev_action = np.zeros(2, dtype=np.float64)
        self._prev_command_s: float | None = None
        self._geometry: tuple[float, float, int] | None = None
        self._geometry_error: str | None = None
        self._periods: list[float] = []
        self.rate_warning: str | None = None
        self._shutdown = False
        self.last_result: StepResult | None = None

    # ------------------------------------------------------------------ inputs

    def set_goal(self, x: float, y: float) -> None:
        """Set the goal, in the odometry frame."""
        if not (math.isfinite(x) and math.isfinite(y)):
            raise MaplessRuntimeError(f"goal must be finite, got ({x}, {y})")
        self.goal = (float(x), float(y))
        logger.info("goal set to (%.3f, %.3f)", x, y)

    def clear_goal(self) -> None:
        """Forget the goal: the robot stops at the next step."""
        self.goal = None

    def update_odom(self, x: float, y: float, yaw: float, stamp_s: float) -> None:
        """Record the latest robot pose (odometry frame) and when it was received."""
        if math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw):
            self.pose = (float(x), float(y), float(yaw))
            self.odom_stamp_s = float(stamp_s)
        else:
            logger.warning("ignoring non-finite odometry (%s, %s, %s)", x, y, yaw)

    # ------------------------------------------------------------------ steps

    def _result(
        self,
        state: ControllerState,
        fault: Fault,
        detail: str,
        stamp_s: float,
        command: WheelCommands | None = None,
        **extra: Any,
    ) -> StepResult:
        if command is None:
            command = self._zero
            self.prev_action = np.zeros(2, dtype=np.float64)
        result = StepResult(command, state, fault, detail, stamp_s, **extra)
        self.last_result = result
        return result

    def _stop(self, fault: Fault, detail: str, stamp_s: float, **extra: Any) -> StepResult:
        return self._result(ControllerState.FAULT, fault, detail, stamp_s, **extra)

    def _check_geometry(self, scan: Any, n_beams: int) -> str | None:
        geometry = (float(scan.angle_min), float(scan.angle_increment), n_beams)
        if geometry != self._geometry:
            self._geometry = geometry
            try:
                check_scan_geometry(*geometry, spec=self.spec)
                self._geometry_error = None
            except MaplessRuntimeError as exc:
                self._geometry_error = str(exc)
                logger.error("%s; publishing zero commands only", exc)
        return self._geometry_error

    def _track_rate(self, stamp_s: float) -> None:
        if len(self._periods) >= 20:
            return  # the rate was judged on the first 20 periods; don't grow the list forever
        if self.last_scan_s is not None and stamp_s > self.last_scan_s:
            self._periods.append(stamp_s - self.last_scan_s)
        if len(self._periods) == 20 and self.rate_warning is None:
            period = float(np.median(self._periods))
            expected = self.contract.control_period_s
            if abs(period - expected) > self.config.rate_tolerance * expected:
                self.rate_warning = (
                    f"scans arrive every {period * 1000:.0f} ms ({1 / period:.1f} Hz) but the "
                    f"policy was trained for a {expected * 1000:.0f} ms control period "
                    f"({1 / expected:.1f} Hz); its behaviour may differ from simulation"
                )
                logger.warning(self.rate_warning)

    def on_scan(self, scan: Any, stamp_s: float) -> StepResult:
        """Run one control step for a new scan received at ``stamp_s`` (caller's clock)."""
        if self._shutdown:
            return self._result(ControllerState.SHUTDOWN, Fault.SHUTDOWN, "shut down", stamp_s)
        self._track_rate(stamp_s)
        self.last_scan_s = stamp_s
        expected = self.config.expected_frame
        if expected:
            frame = _scan_frame(scan)
            if frame != expected:
                return self._stop(
                    Fault.WRONG_FRAME,
                    f"scan frame_id is {frame!r}, expected {expected!r}",
                    stamp_s,
                )
        try:
            sectors = compute_sectors(scan, self.spec)
            geometry_error = self._check_geometry(scan, _n_beams(scan.ranges))
        except MaplessRuntimeError as exc:
            return self._stop(Fault.SCAN_INVALID, str(exc), stamp_s)
        if geometry_error is not None:
            return self._stop(Fault.SCAN_GEOMETRY, geometry_error, stamp_s, sectors=sectors)
        if sectors.fault:
            return self._stop(
                Fault.SCAN_FAULT, "no valid beam in the frontal 180°", stamp_s, sectors=sectors
            )
        if self.goal is None:
            return self._result(
                ControllerState.NO_GOAL, Fault.NONE, "waiting for a goal", stamp_s, sectors=sectors
            )
        if self.pose is None:
            return self._stop(Fault.NO_ODOM, "no odometry received yet", stamp_s, sectors=sectors)
        age = stamp_s - self.odom_stamp_s
        if age > self.config.odom_timeout_s:
            return self._stop(
                Fault.ODOM_STALE,
                f"latest odometry is {age:.2f} s old (limit {self.config.odom_timeout_s} s)",
                stamp_s,
                sectors=sectors,
            )
        # The distance of goal_in_robot_frame (same np.hypot), without its array overhead.
        goal_distance = float(np.hypot(self.goal[0] - self.pose[0], self.goal[1] - self.pose[1]))
        if goal_distance <= self.config.goal_tolerance_m:
            return self._result(
                ControllerState.GOAL_REACHED,
                Fault.NONE,
                f"goal reached ({goal_distance:.3f} m)",
                stamp_s,
                sectors=sectors,
                goal_distance_m=goal_distance,
            )
        obs = build_state(sectors.distances, self.pose, self.goal, self.prev_action, self.contract)
        t0 = time.perf_counter()
        try:
            raw = np.asarray(self.policy.act(obs), dtype=np.float32).reshape(-1)
        except Exception as exc:  # any policy failure must stop the robot
            return self._stop(
                Fault.POLICY_ERROR,
                f"{type(exc).__name__}: {exc}",
                stamp_s,
                sectors=sectors,
                obs=obs,
                goal_distance_m=goal_distance,
            )
        inference_s = time.perf_counter() - t0
        if raw.shape != (2,) or not (math.isfinite(raw[0]) and math.isfinite(raw[1])):
            return self._stop(
                Fault.POLICY_ERROR,
                f"policy returned {raw!r}; expected 2 finite numbers",
                stamp_s,
                sectors=sectors,
                obs=obs,
                goal_distance_m=goal_distance,
                inference_s=inference_s,
            )
        action = raw.astype(np.float64)
        if self.config.accel_limit:
            action = self._limit_acceleration(action, stamp_s)
        command = actions_to_commands(action, self.robot)
        self.prev_action = np.array(command.action, dtype=np.float64)
        self._prev_command_s = stamp_s
        return self._result(
            ControllerState.RUNNING,
            Fault.NONE,
            "",
            stamp_s,
            command=command,
            sectors=sectors,
            obs=obs,
            raw_action=raw,
            goal_distance_m=goal_distance,
            inference_s=inference_s,
        )

    def _limit_acceleration(
        self, action: npt.NDArray[np.float64], stamp_s: float
    ) -> npt.NDArray[np.float64]:
        dt = self.contract.control_period_s
        if self._prev_command_s is not None and stamp_s > self._prev_command_s:
            dt = min(stamp_s - self._prev_command_s, 2.0 * dt)
        max_delta = self.robot.max_wheel_accel_mps2 * dt / self.robot.max_wheel_speed_mps
        clipped = np.clip(action, -1.0, 1.0)
        limited: npt.NDArray[np.float64] = self.prev_action + np.clip(
            clipped - self.prev_action, -max_delta, max_delta
        )
        return limited

    def watchdog(self, now_s: float) -> StepResult | None:
        """Call periodically: a zero-command result while scans are missing or stale, else None."""
        if self._shutdown:
            return None
        if self.last_scan_s is None:
            return self._stop(Fault.SCAN_TIMEOUT, "no scan received yet", now_s)
        age = now_s - self.last_scan_s
        if age > self.config.scan_timeout_s:
            return self._stop(
                Fault.SCAN_TIMEOUT,
                f"no scan for {age:.2f} s (limit {self.config.scan_timeout_s} s)",
                now_s,
            )
        return None

    def shutdown(self, now_s: float = 0.0) -> StepResult:
        """Stop for good: returns the zero command to publish before exiting."""
        self._shutdown = True
        return self._result(ControllerState.SHUTDOWN, Fault.SHUTDOWN, "shutting down", now_s)


__all__ = [
    "Controller",
    "ControllerConfig",
    "ControllerState",
    "Fault",
    "Policy",
    "StepResult",
    "yaw_from_quaternion",
]
