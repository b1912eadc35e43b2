"""The per-scan controller: scan + odometry + goal → wheel command, with the safety logic.

One :class:`Controller` is what the ROS 2 node, bag replay and the latency benchmarks all run,
so the robot, the offline validation and the benchmark execute the same code. It knows nothing
about ROS: the node translates messages into calls of :meth:`Controller.set_goal`,
:meth:`Controller.update_odom`, :meth:`Controller.on_scan` and :meth:`Controller.watchdog`, and
translates the :class:`StepResult` back into messages. Bag replay calls
:meth:`Controller.on_scan_batch` (module :mod:`~mapless.runtime.controller.batch`).

Every result carries a command that is finite and within the robot profile's limits. Whenever
the controller cannot drive safely it commands zero and says why in ``StepResult.fault``.
"""

from __future__ import annotations

import array
import functools
import logging
import math
import time
from collections.abc import Callable
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import (
    STATE_DIM,
    OneScanSectors,
    Scan,
    SectorLayout,
    Sectors,
    SectorSpec,
    WheelCommands,
    actions_to_commands,
    check_scan_geometry,
    command_from_pair,
    compute_sectors,
    padded_sector_index,
    reading_limits,
    sanitize_pair,
    sector_layout,
    sectors_one_scan,
    zero_command,
)
from mapless.runtime.controller import batch
from mapless.runtime.controller.ladder import (
    fault_ladder,
    finite_or_none,
    invalid_detail,
    result_stamp,
)
from mapless.runtime.controller.types import (
    ControllerConfig,
    ControllerState,
    Fault,
    Policy,
    StepResult,
    new_step_result,
)
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.history import OneHistory
from mapless.runtime.memory import recurrent_reset
from mapless.runtime.state import OneStateWriter

logger = logging.getLogger(__name__)

#: What the per-scan path caches for one scan geometry: (angle_min, angle_increment,
#: range_min, range_max, beams), the float32 ranges -> sectors reduction of that geometry
#: (a :class:`OneScanSectors` with its index matrix and buffers) and the geometry check's
#: error (None when it covers the frontal 180°).
_FastGeometry = tuple[
    tuple[float, float, float, float, int],
    Callable[[npt.NDArray[np.float32]], Sectors],
    str | None,
]


def _scan_frame(scan: Any) -> str | None:
    header = getattr(scan, "header", None)
    frame = getattr(header, "frame_id", None) if header is not None else None
    if frame is None:
        frame = getattr(scan, "frame_id", None)
    return str(frame) if frame is not None else None


def _sectors_of(
    r: npt.NDArray[np.float32],
    layout: SectorLayout,
    lo: np.float32,
    hi: np.float32,
    max_r: np.float32,
) -> Sectors:
    return sectors_one_scan(r, layout, lo, hi, max_r)


def _n_beams(ranges: Any) -> int:
    """Number of beams of a scan's ranges (already validated as 1-D by compute_sectors)."""
    try:
        return len(ranges)
    except TypeError:
        return int(np.size(ranges))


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
        self._fast: _FastGeometry | None = None
        self._periods: list[float] = []
        self.rate_warning: str | None = None
        self._shutdown = False
        self.last_result: StepResult | None = None
        # contract variants (docs/contract.md): None on the default contract
        self._cap = self.contract.clearance
        self._history = (
            OneHistory(self.contract.history, STATE_DIM) if self.contract.history > 1 else None
        )
        #: the recurrent variant: the policy's reset_hidden, called on the history's restart
        #: events (start-up, new goal, zero command); None on the default contract
        self._reset_hidden = recurrent_reset(policy, self.contract)
        self._rate_open = True  # the scan rate is judged on the first 20 periods only
        # The per-scan state row and, for a policy that offers it (OnnxPolicy), its bound
        # onnxruntime input and output: see _single_step_io.
        self._io_policy: Policy | None = None
        self._writer = OneStateWriter(self.contract, np.zeros(STATE_DIM, dtype=np.float32))
        self._bound_out: npt.NDArray[np.float32] | None = None
        self._bound_run: Callable[[], None] | None = None

    # ------------------------------------------------------------------ inputs

    def set_goal(self, x: float, y: float) -> None:
        """Set the goal, in the odometry frame.

        Never raises: a goal that is not two finite numbers replaces the goal with a fault
        (``goal_invalid``, zero commands) until a valid goal is set or the goal is cleared.
        """
        gx, gy = finite_or_none(x), finite_or_none(y)
        if gx is None or gy is None:
            bad, value = ("x", x) if gx is None else ("y", y)
            self.goal = None
            self.goal_error = invalid_detail(f"goal {bad}", value)
            logger.error("refusing goal: %s; commanding zero until a valid goal", self.goal_error)
            return
        if self._history is not None and self.goal != (gx, gy):
            self._history.restart()
        if self._reset_hidden is not None and self.goal != (gx, gy):
            self._reset_hidden()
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
        if (
            type(x) is float
            and type(y) is float
            and type(yaw) is float
            and type(stamp_s) is float
            and math.isfinite(x)
            and math.isfinite(y)
            and math.isfinite(yaw)
            and math.isfinite(stamp_s)
        ):
            self.pose = (x, y, yaw)
            self.odom_stamp_s = stamp_s
            self.odom_error = None
            return
        values = (x, y, yaw, stamp_s)
        checked = [finite_or_none(v) for v in values]
        for name, value, number in zip(("x", "y", "yaw", "stamp_s"), values, checked, strict=True):
            if number is None:
                self.pose = None
                self.odom_stamp_s = -math.inf
                self.odom_error = invalid_detail(f"odometry {name}", value)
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
            if self._history is not None:
                self._history.restart()
            if self._reset_hidden is not None:
                self._reset_hidden()
        result = new_step_result(command, state, fault, detail, stamp_s, **extra)
        self.last_result = result
        return result

    def _stop(self, fault: Fault, detail: str, stamp_s: float, **extra: Any) -> StepResult:
        return self._result(ControllerState.FAULT, fault, detail, stamp_s, **extra)

    def _fast_sectors(self, scan: Any) -> tuple[Sectors, str | None] | None:
        """Sectors of a scan in the common form (float fields, float32 ranges as a numpy
        array or rclpy's ``array.array('f')``), with everything that depends only on the scan
        geometry (beam -> sector index maps, reading limits, the geometry check) cached;
        None for any other scan, which then takes :func:`compute_sectors`'s general path.
        The result is the same (the same :func:`sectors_one_scan` it ends in)."""
        try:
            angle_min = scan.angle_min
            increment = scan.angle_increment
            range_min = scan.range_min
            range_max = scan.range_max
            ranges = scan.ranges
        except AttributeError:
            return None
        if not (
            type(angle_min) is float
            and type(increment) is float
            and type(range_min) is float
            and type(range_max) is float
        ):
            return None
        if type(ranges) is np.ndarray:
            if ranges.dtype != np.float32 or ranges.ndim != 1:
                return None
            r = ranges
        elif type(ranges) is array.array and ranges.typecode == "f":
            r = np.frombuffer(ranges, dtype=np.float32)
        else:
            return None
        key = (angle_min, increment, range_min, range_max, r.size)
        cached = self._fast
        if cached is None or cached[0] != key:
            cached = self._prepare_fast(key)
            if cached is None:
                return None
        return cached[1](r), cached[2]

    def _prepare_fast(self, key: tuple[float, float, float, float, int]) -> _FastGeometry | None:
        angle_min, increment, range_min, range_max, n_beams = key
        numbers = (angle_min, increment, range_min, range_max)
        if not all(math.isfinite(v) for v in numbers) or increment == 0.0 or n_beams == 0:
            return None  # the general path names the problem
        layout = sector_layout(angle_min, increment, n_beams, self.spec.mount_yaw_rad)
        if not layout.order.size:
            return None
        geometry_error = self._check_geometry(Scan(*numbers, ranges=()), n_beams)
        lo, hi, max_r = reading_limits(range_min, range_max, self.spec.max_range_m)
        index = padded_sector_index(layout)
        reduce: Callable[[npt.NDArray[np.float32]], Sectors]
        if index is not None:
            reduce = OneScanSectors(index, lo, hi, max_r)
        else:  # a sector without beams: a geometry fault; the result still names the sectors
            reduce = functools.partial(_sectors_of, layout=layout, lo=lo, hi=hi, max_r=max_r)
        self._fast = (key, reduce, geometry_error)
        return self._fast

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
            self._rate_open = False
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

    def _single_step_io(self) -> OneStateWriter:
        """Where this scan's state goes, for the current policy: straight into the bound
        onnxruntime input of a policy with ``single_step_io()`` (:class:`OnnxPolicy`), which
        the controller then runs itself; else into a row of its own, copied and handed to
        ``policy.act``. With stacked history the policy's input is the stack, so it is
        always ``act``. Rebuilt whenever ``self.policy`` is another object."""
        policy = self.policy
        self._io_policy = policy
        io = getattr(policy, "single_step_io", None)
        bound = io() if callable(io) and self._history is None else None
        if bound is not None and bound[0].shape == (STATE_DIM,) and bound[1].shape == (2,):
            row, self._bound_out, self._bound_run = bound
        else:
            row, self._bound_out, self._bound_run = np.zeros(STATE_DIM, np.float32), None, None
        self._writer = OneStateWriter(self.contract, row)
        return self._writer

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
            stamp = result_stamp(stamp_in)
            return self._result(ControllerState.SHUTDOWN, Fault.SHUTDOWN, "shut down", stamp)
        stamp_s = stamp_in if type(stamp_in) is float else finite_or_none(stamp_in)
        if stamp_s is None or not math.isfinite(stamp_s):
            detail = invalid_detail("scan stamp", stamp_in)
            return self._stop(Fault.STAMP_INVALID, detail, result_stamp(stamp_in))
        if self._rate_open:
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
        fast = self._fast_sectors(scan)
        if fast is not None:
            sectors, geometry_error = fast
        else:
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
        prev_left, prev_right = self.prev_action.tolist()
        writer = self._writer if self._io_policy is self.policy else self._single_step_io()
        writer.write(sectors.distances, *pose, *goal, prev_left, prev_right, goal_distance)
        obs = writer.row.copy()
        if self._history is not None:
            obs = self._history.observe(obs)
        run = self._bound_run
        t0 = time.perf_counter()
        try:
            if run is not None:  # OnnxPolicy: the state is already in its bound input
                run()
                raw = self._bound_out.copy()  # type: ignore[union-attr]
            else:
                out = self.policy.act(obs)
                if type(out) is np.ndarray and out.dtype == np.float32 and out.ndim == 1:
                    raw = out  # no conversion needed
                else:
                    raw = np.asarray(out, dtype=np.float32).reshape(-1)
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
        pair = raw.tolist() if raw.shape == (2,) else None  # float32 values, exact as floats
        if pair is None or not (math.isfinite(pair[0]) and math.isfinite(pair[1])):
            return self._stop(
                Fault.POLICY_ERROR,
                f"policy returned {raw!r}; expected 2 finite numbers",
                stamp_s,
                sectors=sectors,
                obs=obs,
                goal_distance_m=goal_distance,
                inference_s=inference_s,
            )
        if self._cap is not None:  # the contract's clearance cap, on this scan's sectors
            pair = list(self._cap.apply_pair(*sanitize_pair(pair), sectors.distances))
        if self.config.accel_limit:
            action = self._limit_acceleration(np.array(pair, dtype=np.float64), stamp_s)
            command = actions_to_commands(action, self.robot)
        else:  # = actions_to_commands(raw.astype(np.float64)), without the array round trip
            command = command_from_pair(pair[0], pair[1], self.robot)
        self.prev_action = command.action  # a fresh (2,) float64 array, never written to
        self._prev_command_s = stamp_s
        result = new_step_result(
            command,
            ControllerState.RUNNING,
            Fault.NONE,
            "",
            stamp_s,
            sectors,
            obs,
            raw,
            goal_distance,
            inference_s,
        )
        self.last_result = result
        return result

    # ------------------------------------------------------------------ batches (replay)

    #: Many scans of one geometry at once, with the results of one :meth:`on_scan` per scan:
    #: bag replay's path, kept in :mod:`mapless.runtime.controller.batch`.
    on_scan_batch = batch.on_scan_batch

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
        now = finite_or_none(now_s)
        if now is None:
            return self._stop(Fault.STAMP_INVALID, invalid_detail("watchdog time", now_s), math.nan)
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
