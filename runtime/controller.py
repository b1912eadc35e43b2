"""The per-scan controller: scan + odometry + goal → wheel command, with the safety logic.

One :class:`Controller` is what the ROS 2 node, bag replay and the latency benchmarks all run,
so the robot, the offline validation and the benchmark execute the same code. It knows nothing
about ROS: the node translates messages into calls of :meth:`Controller.set_goal`,
:meth:`Controller.update_odom`, :meth:`Controller.on_scan` and :meth:`Controller.watchdog`, and
translates the :class:`StepResult` back into messages. Bag replay, which knows every scan and
odometry message in advance, calls :meth:`Controller.on_scan_batch`: the same results as one
``on_scan`` per scan (tested value for value), computed batch-wise where the steps do not
depend on each other.

Every result carries a command that is finite and within the robot profile's limits. Whenever
the controller cannot drive safely it commands zero and says why in ``StepResult.fault``.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, Protocol, cast

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import (
    ACTION_DIM,
    N_SECTORS,
    STATE_DIM,
    Contract,
    Scan,
    Sectors,
    SectorSpec,
    WheelCommands,
    actions_to_commands,
    build_state,
    build_states,
    check_scan_geometry,
    compute_sectors,
    compute_sectors_batch,
    finite_float,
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


@dataclass(frozen=True)
class BatchResult:
    """The outcomes of :meth:`Controller.on_scan_batch`, column-wise: row i is scan i.

    Attributes:
        states, faults, details, stamps_s: as in :class:`StepResult`, one per scan.
        has_sectors: False where the scan could not be read (then sectors are NaN).
        sectors: (N, 9) float32 metres; blind (N, 9); scan_fault (N,): as in :class:`Sectors`.
        command: the commands, fields of shape (N, 2) and (N,).
        obs: (N, 14) float32, NaN where the policy was not run.
        raw_action: (N, 2) float32, NaN where the policy did not return an action.
        goal_distance_m: (N,), NaN where not computed; inference_s: (N,), 0 where not run.
    """

    states: list[ControllerState]
    faults: list[Fault]
    details: list[str]
    stamps_s: npt.NDArray[np.float64]
    has_sectors: npt.NDArray[np.bool_]
    sectors: npt.NDArray[np.float32]
    blind: npt.NDArray[np.bool_]
    scan_fault: npt.NDArray[np.bool_]
    command: WheelCommands
    obs: npt.NDArray[np.float32]
    raw_action: npt.NDArray[np.float32]
    goal_distance_m: npt.NDArray[np.float64]
    inference_s: npt.NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.states)

    @classmethod
    def from_steps(cls, steps: list[StepResult]) -> BatchResult:
        """Column-wise view of single-step results."""
        n = len(steps)
        has = np.array([s.sectors is not None for s in steps], dtype=np.bool_)
        sectors = np.full((n, N_SECTORS), np.nan, dtype=np.float32)
        blind = np.zeros((n, N_SECTORS), dtype=np.bool_)
        scan_fault = np.zeros(n, dtype=np.bool_)
        obs = np.full((n, STATE_DIM), np.nan, dtype=np.float32)
        raw = np.full((n, ACTION_DIM), np.nan, dtype=np.float32)
        for i, s in enumerate(steps):
            if s.sectors is not None:
                sectors[i] = s.sectors.distances
                blind[i] = s.sectors.blind
                scan_fault[i] = bool(s.sectors.fault)
            if s.obs is not None:
                obs[i] = s.obs
            if s.raw_action is not None:
                raw[i] = s.raw_action
        command = WheelCommands(
            action=np.array([s.command.action for s in steps], dtype=np.float64).reshape(n, 2),
            wheel_mps=np.array([s.command.wheel_mps for s in steps], dtype=np.float64).reshape(
                n, 2
            ),
            wheel_radps=np.array([s.command.wheel_radps for s in steps], dtype=np.float64).reshape(
                n, 2
            ),
            linear_x=np.array([s.command.linear_x for s in steps], dtype=np.float64),
            angular_z=np.array([s.command.angular_z for s in steps], dtype=np.float64),
        )
        return cls(
            states=[s.state for s in steps],
            faults=[s.fault for s in steps],
            details=[s.detail for s in steps],
            stamps_s=np.array([s.stamp_s for s in steps], dtype=np.float64),
            has_sectors=has,
            sectors=sectors,
            blind=blind,
            scan_fault=scan_fault,
            command=command,
            obs=obs,
            raw_action=raw,
            goal_distance_m=np.array([s.goal_distance_m for s in steps], dtype=np.float64),
            inference_s=np.array([s.inference_s for s in steps], dtype=np.float64),
        )

    def step(self, i: int) -> StepResult:
        """Row ``i`` as a :class:`StepResult`."""
        c = self.command
        command = WheelCommands(
            action=c.action[i].copy(),
            wheel_mps=c.wheel_mps[i].copy(),
            wheel_radps=c.wheel_radps[i].copy(),
            linear_x=np.asarray(c.linear_x[i]),
            angular_z=np.asarray(c.angular_z[i]),
        )
        sectors = (
            Sectors(self.sectors[i].copy(), self.blind[i].copy(), bool(self.scan_fault[i]))
            if self.has_sectors[i]
            else None
        )
        obs = self.obs[i].copy() if not np.isnan(self.obs[i]).all() else None
        raw = self.raw_action[i].copy() if not np.isnan(self.raw_action[i]).all() else None
        return StepResult(
            command,
            self.states[i],
            self.faults[i],
            self.details[i],
            float(self.stamps_s[i]),
            sectors=sectors,
            obs=obs,
            raw_action=raw,
            goal_distance_m=float(self.goal_distance_m[i]),
            inference_s=float(self.inference_s[i]),
        )


def _float_column(values: Any, size: int | None = None) -> npt.NDArray[np.float64]:
    """``values`` flattened to float64; entries that are no float (None, huge ints) are NaN."""
    try:
        column = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError, OverflowError):
        flat = np.asarray(values, dtype=object).reshape(-1)
        column = np.array([_result_stamp(v) for v in flat.tolist()], dtype=np.float64)
    if size is not None and column.size != size:
        raise MaplessRuntimeError(f"expected {size} numbers, got {column.size}")
    return column


def _zero_commands(n: int) -> WheelCommands:
    """n stop commands (what zero_command gives, as (n, 2) and (n,) arrays)."""
    return WheelCommands(
        action=np.zeros((n, 2)),
        wheel_mps=np.zeros((n, 2)),
        wheel_radps=np.zeros((n, 2)),
        linear_x=np.zeros(n),
        angular_z=np.zeros(n),
    )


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


Verdict = tuple[ControllerState, Fault, str]
_RUN: Verdict = (ControllerState.RUNNING, Fault.NONE, "")
_SCAN_FAULT: Verdict = (
    ControllerState.FAULT,
    Fault.SCAN_FAULT,
    "no valid beam in the frontal 180°",
)
_NO_GOAL: Verdict = (ControllerState.NO_GOAL, Fault.NONE, "waiting for a goal")
_NO_ODOM: Verdict = (ControllerState.FAULT, Fault.NO_ODOM, "no odometry received yet")


def fault_ladder(
    config: ControllerConfig,
    *,
    geometry_error: str | None,
    scan_fault: bool,
    goal_set: bool,
    goal_error: str | None,
    pose_known: bool,
    odom_error: str | None,
    odom_age_s: float,
    goal_distance_m: float,
) -> Verdict:
    """The checks between a readable scan and the policy, in order; the first that fails wins.

    The one definition that :meth:`Controller.on_scan` and :meth:`Controller.on_scan_batch`
    (row by row) both apply, so the two paths cannot disagree. Returns (state, fault, detail);
    ``state`` is RUNNING when the policy may run. The checks before it (shutdown, the stamp,
    the frame, an unreadable scan) need no sectors and are made by the callers.
    """
    if geometry_error is not None:
        return ControllerState.FAULT, Fault.SCAN_GEOMETRY, geometry_error
    if scan_fault:
        return _SCAN_FAULT
    if goal_error is not None:
        return ControllerState.FAULT, Fault.GOAL_INVALID, goal_error
    if not goal_set:
        return _NO_GOAL
    if odom_error is not None:
        return ControllerState.FAULT, Fault.ODOM_INVALID, odom_error
    if not pose_known:
        return _NO_ODOM
    timeout = config.odom_timeout_s
    if odom_age_s > timeout:
        detail = f"latest odometry is {odom_age_s:.2f} s old (limit {timeout} s)"
        return ControllerState.FAULT, Fault.ODOM_STALE, detail
    if odom_age_s < -timeout:
        detail = (
            f"latest odometry is stamped {-odom_age_s:.3g} s after the scan (limit {timeout} s):"
            " the odometry and scan clocks disagree"
        )
        return ControllerState.FAULT, Fault.ODOM_STALE, detail
    if goal_distance_m <= config.goal_tolerance_m:
        return ControllerState.GOAL_REACHED, Fault.NONE, f"goal reached ({goal_distance_m:.3f} m)"
    return _RUN


def _finite_or_none(value: Any) -> float | None:
    """``value`` as a finite float, or None (NaN, ±inf, huge ints, non-numbers)."""
    if type(value) is float:
        number: float = value
        return number if math.isfinite(number) else None
    try:
        checked: float = finite_float(value, "value")
    except MaplessRuntimeError:
        return None
    return checked


def _stamp_detail(what: str, value: Any) -> str:
    try:
        finite_float(value, what)
    except MaplessRuntimeError as exc:
        return str(exc)
    return f"{what} is invalid"  # pragma: no cover - only called for invalid values


def _result_stamp(value: Any) -> float:
    number = _finite_or_none(value)
    return math.nan if number is None else number


class Controller:
    """Event-driven controller: one policy step per scan, using the latest odometry.

    No input makes it raise or drive when it should stop: every method that takes input
    (``set_goal``, ``update_odom``, ``on_scan``, ``on_scan_batch``, ``watchdog``) checks each
    number it is given and turns anything non-finite, out of range or unreadable into a zero
    command with a named :class:`Fault` (docs/reliability.md); valid input afterwards
    resumes normal operation.
    """

    def __init__(self, policy: Policy, config: ControllerConfig | None = None) -> None:
        self.policy = policy
        self.config = config or ControllerConfig()
        self.contract = self.config.contract
        self.robot = self.contract.robot
        self.spec: SectorSpec = self.contract.sector_spec(self.config.mount_yaw_rad)
        self._zero = zero_command(self.robot)
        self.goal: tuple[float, float] | None = None
        self.goal_error: str | None = None
        self.pose: tuple[float, float, float] | None = None
        self.odom_error: str | None = None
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
        """Set the goal, in the odometry frame.

        Never raises: a goal that is not two finite numbers replaces the goal with a fault
        (``goal_invalid``, zero commands) until a valid goal is set or the goal is cleared.
        """
        gx, gy = _finite_or_none(x), _finite_or_none(y)
        if gx is None or gy is None:
            bad, value = ("x", x) if gx is None else ("y", y)
            self.goal = None
            self.goal_error = _stamp_detail(f"goal {bad}", value)
            logger.error("refusing goal: %s; commanding zero until a valid goal", self.goal_error)
            return
        self.goal = (gx, gy)
        self.goal_error = None
        logger.info("goal set to (%.3f, %.3f)", gx, gy)

    def clear_goal(self) -> None:
        """Forget the goal: the robot stops at the next step."""
        self.goal = None
        self.goal_error = None

    def update_odom(self, x: float, y: float, yaw: float, stamp_s: float) -> None:
        """Record the latest robot pose (odometry frame) and when it was received.

        Never raises: odometry with a non-finite or non-numeric x, y, yaw or stamp makes the
        pose unknown with a fault (``odometry_invalid``, zero commands) until valid odometry
        arrives.
        """
        values = (x, y, yaw, stamp_s)
        checked = [_finite_or_none(v) for v in values]
        for name, value, number in zip(("x", "y", "yaw", "stamp_s"), values, checked, strict=True):
            if number is None:
                self.pose = None
                self.odom_stamp_s = -math.inf
                self.odom_error = _stamp_detail(f"odometry {name}", value)
                logger.warning("%s; commanding zero until valid odometry", self.odom_error)
                return
        px, py, pyaw, stamp = cast("list[float]", checked)
        self.pose = (px, py, pyaw)
        self.odom_stamp_s = stamp
        self.odom_error = None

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
        """Run one control step for a new scan received at ``stamp_s`` (caller's clock).

        Never raises: any failure inside is a zero command with a fault.
        """
        try:
            return self._on_scan(scan, stamp_s)
        except Exception as exc:  # a bug must stop the robot, not the node
            logger.exception("controller step failed")
            return self._stop(Fault.INTERNAL_ERROR, f"{type(exc).__name__}: {exc}", math.nan)

    def _on_scan(self, scan: Any, stamp_in: Any) -> StepResult:
        if self._shutdown:
            stamp = _result_stamp(stamp_in)
            return self._result(ControllerState.SHUTDOWN, Fault.SHUTDOWN, "shut down", stamp)
        stamp_s = stamp_in if type(stamp_in) is float else _finite_or_none(stamp_in)
        if stamp_s is None or not math.isfinite(stamp_s):
            detail = _stamp_detail("scan stamp", stamp_in)
            return self._stop(Fault.STAMP_INVALID, detail, _result_stamp(stamp_in))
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
        pose, goal = self.pose, self.goal
        # The distance of goal_in_robot_frame (same np.hypot), without its array overhead.
        goal_distance = (
            float(np.hypot(goal[0] - pose[0], goal[1] - pose[1]))
            if pose is not None and goal is not None
            else math.nan
        )
        state, fault, detail = fault_ladder(
            self.config,
            geometry_error=geometry_error,
            scan_fault=bool(sectors.fault),
            goal_set=goal is not None,
            goal_error=self.goal_error,
            pose_known=pose is not None,
            odom_error=self.odom_error,
            odom_age_s=stamp_s - self.odom_stamp_s,
            goal_distance_m=goal_distance,
        )
        if state is not ControllerState.RUNNING:
            extra: dict[str, Any] = {"sectors": sectors}
            if state is ControllerState.GOAL_REACHED:
                extra["goal_distance_m"] = goal_distance
            return self._result(state, fault, detail, stamp_s, **extra)
        assert pose is not None and goal is not None
        obs = build_state(sectors.distances, pose, goal, self.prev_action, self.contract)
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

    # ------------------------------------------------------------------ batches (replay)

    def on_scan_batch(
        self,
        ranges: npt.ArrayLike,
        angle_min: float,
        angle_increment: float,
        range_min: float,
        range_max: float,
        stamps_s: npt.ArrayLike,
        poses: npt.ArrayLike | None = None,
        odom_stamps_s: npt.ArrayLike | None = None,
        frame_id: str = "",
    ) -> BatchResult:
        """Many scans of one geometry at once, with the same results as one call per scan.

        Equivalent to, for each row i: ``update_odom(*poses[i], odom_stamps_s[i])`` when
        ``poses[i]`` is finite (NaN rows mean "no new odometry before this scan"), then
        ``on_scan(Scan(angle_min, angle_increment, range_min, range_max, ranges[i]),
        stamps_s[i])``. Bag replay uses it; ``tests/test_controller.py`` checks it against
        the per-scan path value for value.

        What does not depend on the previous step (sectors, faults, goal distances, the
        state vectors) is computed for the whole batch; only the policy runs scan by scan,
        because each state holds the previous action. That previous action is predicted as
        the clipped raw action (exact whenever the twist limits do not bind) and then checked
        against the contract's command conversion of the whole batch; after a wrong
        prediction the rest of the batch is redone step by step. The policy must therefore be
        deterministic, as ONNX policies are. Shutdown, ``expected_frame``, the acceleration
        limiter and scans the contract refuses go through :meth:`on_scan` one by one.

        Args:
            ranges: (N, beams) ranges of N scans sharing the angle and range fields.
            stamps_s: (N,) scan times (the caller's clock, ascending).
            poses: (N, 3) latest odometry x, y, yaw at each scan (None: no new odometry).
            odom_stamps_s: (N,) when each of those odometry poses was received.
            frame_id: the scans' frame (checked only with ``expected_frame``).
        """
        stamps = _float_column(stamps_s)
        n = int(stamps.size)
        r = np.asarray(ranges)
        if poses is not None:
            p = _float_column(poses, n * 3).reshape(n, 3)
            o = _float_column(odom_stamps_s, n)
            new_odom: npt.NDArray[np.bool_] = np.asarray(np.isfinite(p).all(axis=1))
        else:
            p = np.zeros((n, 3))
            o = np.zeros(n)
            new_odom = np.zeros(n, dtype=np.bool_)

        def scan(i: int) -> Scan:
            return Scan(angle_min, angle_increment, range_min, range_max, r[i], frame_id=frame_id)

        def one_by_one() -> BatchResult:
            results = []
            for i in range(n):
                if new_odom[i]:
                    self.update_odom(p[i, 0], p[i, 1], p[i, 2], o[i])
                results.append(self.on_scan(scan(i), float(stamps[i])))
            return BatchResult.from_steps(results)

        if (
            n == 0
            or self._shutdown
            or self.config.expected_frame
            or self.config.accel_limit
            or r.ndim != 2
            or r.shape[0] != n
            or r.dtype.kind not in "iuf"
            or not np.isfinite(stamps).all()
            or not np.isfinite(o[new_odom]).all()
        ):
            return one_by_one()
        try:
            compute_sectors(scan(0), self.spec)  # the per-scan checks of the scan's fields
            sectors = compute_sectors_batch(
                r, angle_min, angle_increment, range_min, range_max, self.spec
            )
        except MaplessRuntimeError:
            return one_by_one()
        geometry_error = self._check_geometry(scan(0), int(r.shape[1]))
        for stamp in stamps.tolist():
            self._track_rate(stamp)
            self.last_scan_s = stamp

        # The pose in effect at each scan: the latest finite odometry row, else the current.
        latest = np.maximum.accumulate(np.where(new_odom, np.arange(n), -1))
        has_pose = latest >= 0
        px = np.where(has_pose, p[np.maximum(latest, 0), 0], np.nan)
        py = np.where(has_pose, p[np.maximum(latest, 0), 1], np.nan)
        pyaw = np.where(has_pose, p[np.maximum(latest, 0), 2], np.nan)
        ostamp = np.where(has_pose, o[np.maximum(latest, 0)], self.odom_stamp_s)
        odom_errors = [None if k >= 0 else self.odom_error for k in latest.tolist()]
        if new_odom.any():
            self.odom_error = None
        if self.pose is not None:
            px = np.where(has_pose, px, self.pose[0])
            py = np.where(has_pose, py, self.pose[1])
            pyaw = np.where(has_pose, pyaw, self.pose[2])
            has_pose = np.ones(n, dtype=np.bool_)
        if has_pose[-1]:
            self.pose = (float(px[-1]), float(py[-1]), float(pyaw[-1]))
            self.odom_stamp_s = float(ostamp[-1])

        goal_distance = np.full(n, np.nan)
        distance = np.full(n, np.nan)
        if self.goal is not None:
            distance = np.hypot(self.goal[0] - px, self.goal[1] - py)
        verdicts = [
            fault_ladder(
                self.config,
                geometry_error=geometry_error,
                scan_fault=fault_i,
                goal_set=self.goal is not None,
                goal_error=self.goal_error,
                pose_known=known_i,
                odom_error=odom_error_i,
                odom_age_s=age_i,
                goal_distance_m=distance_i,
            )
            for fault_i, known_i, odom_error_i, age_i, distance_i in zip(
                np.asarray(sectors.fault, dtype=np.bool_).reshape(n).tolist(),
                has_pose.tolist(),
                odom_errors,
                (stamps - ostamp).tolist(),
                distance.tolist(),
                strict=True,
            )
        ]
        states = [v[0] for v in verdicts]
        faults = [v[1] for v in verdicts]
        details = [v[2] for v in verdicts]
        candidate = np.array([v is _RUN for v in verdicts], dtype=np.bool_)
        shown = candidate | np.array(
            [v[0] is ControllerState.GOAL_REACHED for v in verdicts], dtype=np.bool_
        )
        goal_distance[shown] = distance[shown]

        obs = np.full((n, STATE_DIM), np.nan, dtype=np.float32)
        raw_actions = np.full((n, ACTION_DIM), np.nan, dtype=np.float32)
        inference = np.zeros(n)
        running = np.zeros(n, dtype=np.bool_)
        if candidate.any():
            assert self.goal is not None
            idx = np.flatnonzero(candidate)
            obs[idx] = build_states(
                sectors.distances[idx],
                np.stack([px[idx], py[idx], pyaw[idx]], axis=1),
                np.broadcast_to(np.asarray(self.goal, dtype=np.float64), (idx.size, 2)),
                np.zeros((idx.size, ACTION_DIM)),
                self.contract,
            )
            prev = self.prev_action.copy()
            start, exact = 0, False
            while True:
                wrong = self._run_policy_steps(
                    start,
                    exact,
                    prev,
                    candidate,
                    obs,
                    raw_actions,
                    inference,
                    running,
                    states,
                    faults,
                    details,
                )
                if wrong is None:
                    break
                # The prediction of step `wrong`'s commanded action was off: redo the rest.
                prev = actions_to_commands(
                    raw_actions[wrong].astype(np.float64), self.robot
                ).action.astype(np.float64)
                start, exact = wrong + 1, True

        command = _zero_commands(n)
        if running.any():
            converted = actions_to_commands(raw_actions[running].astype(np.float64), self.robot)
            for name in ("action", "wheel_mps", "wheel_radps", "linear_x", "angular_z"):
                getattr(command, name)[running] = getattr(converted, name)
        if states[-1] is ControllerState.RUNNING:
            self.prev_action = np.array(command.action[-1], dtype=np.float64)
        else:
            self.prev_action = np.zeros(2, dtype=np.float64)
        if running.any():
            self._prev_command_s = float(stamps[np.flatnonzero(running)[-1]])
        result = BatchResult(
            states=states,
            faults=faults,
            details=details,
            stamps_s=stamps,
            has_sectors=np.ones(n, dtype=np.bool_),
            sectors=np.asarray(sectors.distances, dtype=np.float32),
            blind=np.asarray(sectors.blind, dtype=np.bool_),
            scan_fault=np.asarray(sectors.fault, dtype=np.bool_).reshape(n),
            command=command,
            obs=obs,
            raw_action=raw_actions,
            goal_distance_m=goal_distance,
            inference_s=inference,
        )
        self.last_result = result.step(n - 1)
        return result

    def _run_policy_steps(
        self,
        start: int,
        exact: bool,
        prev: npt.NDArray[np.float64],
        candidate: npt.NDArray[np.bool_],
        obs: npt.NDArray[np.float32],
        raw_actions: npt.NDArray[np.float32],
        inference: npt.NDArray[np.float64],
        running: npt.NDArray[np.bool_],
        states: list[ControllerState],
        faults: list[Fault],
        details: list[str],
    ) -> int | None:
        """The sequential part of :meth:`on_scan_batch`, from row ``start``.

        Returns the first row whose predicted commanded action turned out wrong (the rows
        after it must be redone with ``exact``), or None.
        """
        act = self.policy.act
        clock = time.perf_counter
        # The previous action as build_states writes it: float32 of a value in [-1, 1]. Kept
        # as Python floats (exactly float32 values) because this loop runs once per scan.
        p0, p1 = prev.astype(np.float32).tolist()
        used: dict[int, tuple[float, float]] = {}  # row -> predicted action fed to the next
        last_running = -1
        n = candidate.size
        running_state, no_fault = ControllerState.RUNNING, Fault.NONE
        for i in range(start, n):
            if not candidate[i]:
                p0 = p1 = 0.0
                last_running = -1
                continue
            row = obs[i]
            row[STATE_DIM - 2] = p0
            row[STATE_DIM - 1] = p1
            if last_running >= 0:
                used[last_running] = (p0, p1)
            if exact:
                running[i] = False
                raw_actions[i] = np.nan
                inference[i] = 0.0
                states[i], faults[i], details[i] = running_state, no_fault, ""
            t0 = clock()
            try:
                raw = np.asarray(act(row), dtype=np.float32).reshape(-1)
            except Exception as exc:  # any policy failure must stop the robot
                states[i], faults[i] = ControllerState.FAULT, Fault.POLICY_ERROR
                details[i] = f"{type(exc).__name__}: {exc}"
                p0 = p1 = 0.0
                last_running = -1
                continue
            inference[i] = clock() - t0
            if raw.shape != (2,) or not (math.isfinite(raw[0]) and math.isfinite(raw[1])):
                states[i], faults[i] = ControllerState.FAULT, Fault.POLICY_ERROR
                details[i] = f"policy returned {raw!r}; expected 2 finite numbers"
                p0 = p1 = 0.0
                last_running = -1
                continue
            raw_actions[i] = raw
            running[i] = True
            if exact:
                exact_action = actions_to_commands(raw.astype(np.float64), self.robot).action
                p0, p1 = exact_action.astype(np.float32).tolist()
            else:
                r0, r1 = raw.tolist()  # float32 values: clipping to [-1, 1] stays exact
                p0 = -1.0 if r0 < -1.0 else 1.0 if r0 > 1.0 else r0
                p1 = -1.0 if r1 < -1.0 else 1.0 if r1 > 1.0 else r1
            last_running = i
        if exact or not used:
            return None
        rows = np.array(sorted(used))
        exact32 = actions_to_commands(
            raw_actions[rows].astype(np.float64), self.robot
        ).action.astype(np.float32)
        predicted = np.array([used[k] for k in rows.tolist()], dtype=np.float32)
        bad = np.flatnonzero((exact32 != predicted).any(axis=1))
        return int(rows[bad[0]]) if bad.size else None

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
        now = _finite_or_none(now_s)
        if now is None:
            return self._stop(Fault.STAMP_INVALID, _stamp_detail("watchdog time", now_s), math.nan)
        if self.last_scan_s is None:
            return self._stop(Fault.SCAN_TIMEOUT, "no scan received yet", now)
        age = now - self.last_scan_s
        limit = self.config.scan_timeout_s
        if age > limit:
            return self._stop(Fault.SCAN_TIMEOUT, f"no scan for {age:.2f} s (limit {limit} s)", now)
        if age < -limit:  # a scan stamped in the future must not silence the watchdog
            detail = (
                f"the latest scan is stamped {-age:.3g} s after the watchdog's clock (limit "
                f"{limit} s): the scan and watchdog clocks disagree"
            )
            return self._stop(Fault.SCAN_TIMEOUT, detail, now)
        return None

    def shutdown(self, now_s: float = 0.0) -> StepResult:
        """Stop for good: returns the zero command to publish before exiting."""
        self._shutdown = True
        return self._result(ControllerState.SHUTDOWN, Fault.SHUTDOWN, "shutting down", now_s)


__all__ = [
    "BatchResult",
    "Controller",
    "ControllerConfig",
    "ControllerState",
    "Fault",
    "Policy",
    "StepResult",
    "yaw_from_quaternion",
]
