"""The ROS 2 node: :class:`MaplessNode` (plain) and :class:`ManagedMaplessNode` (lifecycle).

It subscribes to a ``sensor_msgs/LaserScan`` (sensor-data QoS), ``nav_msgs/Odometry``, a
``geometry_msgs/PoseStamped`` goal (RViz's "2D Goal Pose", in the odometry frame) and a
``nav_msgs/Path`` plan, runs one policy step per new scan through
:class:`mapless.runtime.controller.Controller`, and publishes ``geometry_msgs/Twist`` (or
``TwistStamped``) on ``cmd_vel``, the wheel angular velocities as ``std_msgs/Float64MultiArray``
for a ros2_control ``JointGroupVelocityController``, a JSON ``std_msgs/String`` status, a
``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` and, optionally, what the policy sees
as ``visualization_msgs/MarkerArray`` on ``~/sectors``.

Everything that is not message translation (the contract, the policy, every safety rule, path
following, health) lives in ROS-free :mod:`mapless.runtime` modules. Every callback is guarded:
an exception inside one stops the robot (zero command), is reported as fault ``node_error`` on
the status topic and ``/diagnostics``, is logged at most once per second, and the node keeps
serving. Deployment is described in ``docs/deploy.md``.

Status message (JSON object, one per published command):
    ``trigger`` ("scan", "watchdog", "startup", "shutdown", "deactivate", "error"), ``state``
    (no_goal, running, goal_reached, fault, shutdown, inactive), ``fault`` (machine-readable
    reason, "" if none), ``detail`` (human-readable), ``goal`` ([x, y] or null: with a path,
    the look-ahead waypoint), ``goal_distance_m``, ``inference_ms``, ``latency_ms`` (scan
    received → command published, inside the node), ``scan_stamp`` (the scan's header stamp
    in seconds, so a command can be matched to its scan), ``scan_count``, ``linear_x``,
    ``angular_z``, ``wheel_radps`` ([left, right]), ``obs`` (the 14 numbers the policy saw, or
    null), ``rate_warning``, ``contract`` (the fingerprint) and ``path`` (null, or
    ``length_m``, ``remaining_m``, ``end``).
"""

from __future__ import annotations

import gc
import logging
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Float64MultiArray, String
from visualization_msgs.msg import MarkerArray

from mapless.runtime.contract import Contract, WheelCommands, zero_command
from mapless.runtime.controller import (
    Controller,
    ControllerConfig,
    ControllerState,
    Fault,
    Policy,
    StepResult,
    yaw_from_quaternion,
)
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.health import HealthMonitor
from mapless.runtime.markers import goal_polar, policy_markers
from mapless.runtime.path_follow import PathFollower
from mapless.runtime.ros.messages import (
    diagnostic_array,
    marker_array,
    path_points,
    stamp_to_s,
    status_json,
)
from mapless.runtime.ros.params import GOAL_PARAMS, PARAMETERS, check_goal_value
from mapless.runtime.variants import contract_variant

logger = logging.getLogger(__name__)

NODE_NAME = "mapless"
#: Fault reason published when the model cannot be loaded or does not match the parameters.
MODEL_REJECTED = "model_rejected"
#: Fault reason published when a callback raised (the node stops the robot and keeps serving).
NODE_ERROR = "node_error"
#: Fault reason published when a path was refused (wrong frame, bad coordinates).
PLAN_REJECTED = "plan_rejected"
#: Least time between two log lines about callback exceptions.
ERROR_LOG_PERIOD_S = 1.0


class MaplessCore:
    """The node's behaviour, shared by the plain and the lifecycle node.

    A subclass must also derive from rclpy's ``Node`` (or ``LifecycleNode``); it calls
    :meth:`_declare_parameters` in its constructor, :meth:`_configure` to build the interfaces,
    sets :attr:`active` while it may command, and :meth:`_release` to tear them down.
    """

    #: rclpy ``Node`` methods this mixin uses (provided by the node class it is mixed into).
    get_logger: Callable[[], Any]
    get_clock: Callable[[], Any]
    get_name: Callable[[], str]
    get_fully_qualified_name: Callable[[], str]
    declare_parameter: Callable[..., Any]
    get_parameter: Callable[[str], Any]
    add_on_set_parameters_callback: Callable[..., Any]
    add_pre_set_parameters_callback: Callable[..., Any]
    create_publisher: Callable[..., Any]
    create_subscription: Callable[..., Any]
    create_timer: Callable[..., Any]
    destroy_publisher: Callable[[Any], Any]
    destroy_subscription: Callable[[Any], Any]
    destroy_timer: Callable[[Any], Any]

    controller: Controller | None
    contract: Contract
    #: Publish a zero command (and a status) when the model is refused at startup.
    zero_on_refused_model = True

    def _declare_parameters(self) -> None:
        self._log = self.get_logger()
        self._params: dict[str, Any] = {}
        for spec in PARAMETERS:
            self.declare_parameter(spec.name, spec.default, spec.descriptor())
            self._params[spec.name] = self.get_parameter(spec.name).value
        self.add_pre_set_parameters_callback(self._guard_pre_set)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.active = False
        self.finalized = False
        self.controller = None
        self._entities: list[tuple[Callable[[Any], Any], Any]] = []
        self.cmd_pub: Any = None
        self._cmd_msg: Any = None  # the Twist/TwistStamped refilled per command
        self.status_pub: Any = None
        self.wheel_pub: Any = None
        self.marker_pub: Any = None
        self.diag_pub: Any = None
        self._diag_period = 1.0
        self._diag_last = -math.inf
        self._last_scan_s = -math.inf
        self._last_error_log = -math.inf
        self._suppressed_errors = 0
        self.health = HealthMonitor(0.2)
        self.follower = PathFollower()
        self._stopped = False

    # ------------------------------------------------------------------ setup

    @property
    def use_sim_time(self) -> bool:
        return bool(self.get_parameter("use_sim_time").value)

    def _now(self) -> float:
        """The controller's clock (s): monotonic, or the ROS clock (/clock) with sim time."""
        if self.use_sim_time:
            return float(self.get_clock().now().nanoseconds) * 1e-9
        return time.monotonic()

    def _configure(self, model_path: str | None, policy: Policy | None) -> None:
        """Build the contract, load and verify the policy, create every interface.

        Raises:
            MaplessRuntimeError: the model is missing, corrupt or for another contract (after
                publishing a zero command and a status that says so).
        """
        p = self._params
        for spec in PARAMETERS:  # the lifecycle node may have been reconfigured
            p[spec.name] = self.get_parameter(spec.name).value
        if model_path:
            p["model_path"] = model_path
        self.contract = Contract.for_profile(
            str(p["robot_profile"]),
            max_range_m=float(p["max_range"]),
            goal_distance_scale_m=float(p["goal_distance_scale"]),
            control_period_s=float(p["control_period"]),
            **contract_variant(
                float(p["clearance_stop"]),
                float(p["clearance_slow"]),
                int(p["history"]),
                int(p["recurrent"]),
            ),
        )
        reliable = QoSProfile(  # type: ignore[no-untyped-call]
            depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
        )
        self.scan_count = 0
        self._odom_error: str | None = None
        self._plan_error: str | None = None
        self._last_fault: str | None = None
        self._rate_warned = False
        self._stopped = False
        self.follower = PathFollower(float(p["lookahead"]))
        self.health = HealthMonitor(
            float(p["control_period"]), fingerprint=self.contract.fingerprint
        )
        cmd_type = TwistStamped if p["cmd_vel_stamped"] else Twist
        self._cmd_msg = None
        self.cmd_pub = self._add(self.create_publisher(cmd_type, str(p["cmd_vel_topic"]), reliable))
        self.wheel_pub = (
            self._add(self.create_publisher(Float64MultiArray, str(p["wheel_topic"]), reliable))
            if p["wheel_topic"]
            else None
        )
        self.status_pub = self._add(self.create_publisher(String, str(p["status_topic"]), reliable))
        self.diag_pub = self._add(self.create_publisher(DiagnosticArray, "/diagnostics", reliable))
        self.marker_pub = (
            self._add(self.create_publisher(MarkerArray, "~/sectors", reliable))
            if p["markers"]
            else None
        )
        if policy is None:
            policy = self._load_policy(str(p["model_path"]), int(p["threads"]))
        self.health.policy_file = str(p["model_path"]) or type(policy).__name__
        self.health.integrity = _integrity(policy)
        config = ControllerConfig(
            contract=self.contract,
            mount_yaw_rad=float(p["mount_yaw"]),
            goal_tolerance_m=float(p["goal_tolerance"]),
            scan_timeout_s=float(p["scan_timeout"]),
            odom_timeout_s=float(p["odom_timeout"]),
            expected_frame=str(p["scan_frame"]) or None,
            accel_limit=bool(p["accel_limit"]),
        )
        self.controller = Controller(policy, config)
        if math.isfinite(p["goal_x"]) and math.isfinite(p["goal_y"]):
            self.controller.set_goal(float(p["goal_x"]), float(p["goal_y"]))
        # Odometry, goal and plan subscriptions come first: when a scan and a pose are ready
        # together the executor serves them in creation order, so the step uses the freshest
        # pose. Best effort matches both reliable and best-effort odometry publishers.
        sub = self.create_subscription
        self._add(
            sub(
                Odometry,
                str(p["odom_topic"]),
                self._guard("odom", self._on_odom),
                qos_profile_sensor_data,
            )
        )
        self._add(
            sub(PoseStamped, str(p["goal_topic"]), self._guard("goal", self._on_goal), reliable)
        )
        self._add(sub(Path, str(p["plan_topic"]), self._guard("plan", self._on_plan), reliable))
        self._add(
            sub(
                LaserScan,
                str(p["scan_topic"]),
                self._guard("scan", self._on_scan),
                qos_profile_sensor_data,
            )
        )
        self._add(
            self.create_timer(
                1.0 / float(p["watchdog_rate"]), self._guard("watchdog", self._on_watchdog)
            )
        )
        # Diagnostics are published right after a scan's command once they are due, so their
        # report never delays a command; the timer publishes them only while no scan has
        # arrived for a whole period (no scans, or scans slower than diagnostics_rate).
        self._diag_period = 1.0 / float(p["diagnostics_rate"])
        self._diag_last = -math.inf
        self._last_scan_s = -math.inf
        self._add(
            self.create_timer(
                self._diag_period, self._guard("diagnostics", self._on_diagnostics_timer)
            )
        )
        self.health.set_state("inactive", "", "configured")
        self._log.info(
            f"mapless node configured: policy {self.health.policy_file}, contract "
            f"{self.contract.fingerprint} ({self.contract.robot.name}), scans on "
            f"{p['scan_topic']}, commands on {p['cmd_vel_topic']}"
            + (f" and {p['wheel_topic']}" if p["wheel_topic"] else "")
            + (", sim time" if self.use_sim_time else "")
        )

    def _add(self, entity: Any) -> Any:
        kind = type(entity).__name__
        destroy = {
            "Publisher": self.destroy_publisher,
            "Subscription": self.destroy_subscription,
            "Timer": self.destroy_timer,
        }[kind]
        self._entities.append((destroy, entity))
        return entity

    def _release(self) -> None:
        """Destroy every publisher, subscription and timer, and drop the policy."""
        for destroy, entity in reversed(self._entities):
            destroy(entity)
        self._entities.clear()
        self.cmd_pub = self.status_pub = self.wheel_pub = self.marker_pub = self.diag_pub = None
        self.controller = None
        self.active = False

    def _load_policy(self, path: str, threads: int) -> Policy:
        from mapless.runtime.onnx_policy import OnnxPolicy

        try:
            if not path:
                raise MaplessRuntimeError(
                    "no policy given: pass --model POLICY.onnx or -p model_path:=POLICY.onnx"
                )
            if self.contract.recurrent:  # carries its hidden state (docs/contract.md)
                from mapless.runtime.recurrent_policy import RecurrentOnnxPolicy

                return RecurrentOnnxPolicy(path, self.contract, intra_op_threads=threads)
            return OnnxPolicy(path, contract=self.contract, intra_op_threads=threads)
        except MaplessRuntimeError as exc:
            if self.zero_on_refused_model:  # a managed node never commands while inactive
                self._publish_zero("startup", "fault", MODEL_REJECTED, str(exc))
            self.health.set_state("fault", MODEL_REJECTED, str(exc))
            self._publish_diagnostics()
            self._log.error(f"refusing to start: {exc}")
            raise

    # ------------------------------------------------------------------ the guard

    def _guard(self, name: str, fn: Callable[..., None]) -> Callable[..., None]:
        """``fn`` that never raises: an exception stops the robot and is reported."""

        def guarded(*args: Any) -> None:
            try:
                fn(*args)
            except Exception as exc:  # the node must survive any message
                self._callback_failed(name, exc)

        return guarded

    def _callback_failed(self, name: str, exc: Exception) -> None:
        detail = f"{name} callback raised {type(exc).__name__}: {exc}"
        try:
            self.health.node_errors += 1
            if self.cmd_pub is not None:
                self._publish_zero("error", "fault", NODE_ERROR, detail)
            if self.diag_pub is not None:
                self._publish_diagnostics()
        except Exception as inner:  # even reporting failed: still keep serving
            detail += f" (and reporting it raised {type(inner).__name__}: {inner})"
        now = time.monotonic()
        if now - self._last_error_log >= ERROR_LOG_PERIOD_S:
            more = f" ({self._suppressed_errors} more since the last report)"
            self._log.error(f"stopping: {detail}" + (more if self._suppressed_errors else ""))
            self._last_error_log = now
            self._suppressed_errors = 0
        else:
            self._suppressed_errors += 1

    def _guard_pre_set(self, params: list[Parameter]) -> list[Parameter]:
        try:
            return self._pre_set_parameters(params)
        except Exception as exc:
            self._callback_failed("parameter", exc)
            return params

    def _pre_set_parameters(self, params: list[Parameter]) -> list[Parameter]:
        """Goals may be given as integers (``goal_x:=2``): they become doubles."""
        out = []
        for param in params:
            if param.name in GOAL_PARAMS and param.type_ == Parameter.Type.INTEGER:
                reason = check_goal_value(param.name, param.value)
                value = math.inf if reason else float(param.value)
                param = Parameter(param.name, Parameter.Type.DOUBLE, value)  # type: ignore[no-untyped-call]
            out.append(param)
        return out

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        try:
            return self._set_goal_parameters(params)
        except Exception as exc:
            self._callback_failed("parameter", exc)
            return SetParametersResult(successful=False, reason=f"{type(exc).__name__}: {exc}")

    def _set_goal_parameters(self, params: list[Parameter]) -> SetParametersResult:
        goal = {name: self._params[name] for name in GOAL_PARAMS}
        for param in params:
            if param.name in GOAL_PARAMS:
                reason = check_goal_value(param.name, param.value)
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
                goal[param.name] = float(param.value)
        gx, gy = float(goal["goal_x"]), float(goal["goal_y"])
        if (gx, gy) != (self._params["goal_x"], self._params["goal_y"]):
            self._params["goal_x"], self._params["goal_y"] = gx, gy
            if self.controller is not None:
                self._new_goal(gx, gy)
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ inputs

    def _new_goal(self, x: float, y: float) -> None:
        """A single goal (topic or parameters) replaces any path; NaN clears the goal."""
        assert self.controller is not None
        self.follower.clear()
        self._plan_error = None
        if math.isfinite(x) and math.isfinite(y):
            self.controller.set_goal(x, y)
        else:
            self.controller.clear_goal()

    def _on_scan(self, msg: LaserScan) -> None:
        if not self.active or self.controller is None:
            return
        t0 = time.perf_counter()
        now = self._now()
        controller = self.controller
        if self.follower.active and controller.pose is not None:
            # The waypoints come from a validated path (finite, bounded): set directly, as
            # Controller.set_goal would, without logging every step.
            controller.goal = self.follower.waypoint(controller.pose[0], controller.pose[1])
        # The message goes to the controller as it is: rclpy's ``ranges`` is an array.array,
        # which the contract reads through the buffer protocol (no per-beam Python loop;
        # measured by ``mapless bench node``).
        result = controller.on_scan(msg, now)
        # The command leaves before any bookkeeping (docs/benchmarks.md, "ROS 2 node").
        self.cmd_pub.publish(self._cmd_message(result.command))
        latency = time.perf_counter() - t0
        self.health.scans.tick(now)
        self.scan_count += 1
        stamp = stamp_to_s(msg.header.stamp)
        if self._plan_error is not None:
            self._publish(
                result,
                "scan",
                latency_s=latency,
                scan_stamp=stamp,
                state="fault",
                fault=PLAN_REJECTED,
                detail=self._plan_error,
                command_sent=True,
            )
        else:
            self._publish(result, "scan", latency_s=latency, scan_stamp=stamp, command_sent=True)
        if result.state is ControllerState.RUNNING:
            self.health.inference.add(result.inference_s)
        self.health.callback.add(time.perf_counter() - t0)
        if self.marker_pub is not None:
            self._publish_markers(result)
        self._last_scan_s = now
        if self._since(self._diag_last, now) >= self._diag_period:
            self._publish_diagnostics()

    @staticmethod
    def _since(then: float, now: float) -> float:
        """Seconds from ``then`` to ``now``; infinite when the clock went back (sim time)."""
        return now - then if now >= then else math.inf

    def _on_diagnostics_timer(self) -> None:
        if self._since(self._last_scan_s, self._now()) >= self._diag_period:
            self._publish_diagnostics()

    def _frame_error(self, what: str, frame: str) -> str | None:
        expected = str(self._params["odom_frame"])
        if expected and frame and frame != expected:
            return (
                f"{what} frame_id is {frame!r}, expected {expected!r} (no tf2 here; publish "
                f"{what}s in the odometry frame)"
            )
        return None

    def _on_odom(self, msg: Odometry) -> None:
        if self.controller is None:
            return
        error = self._frame_error("odometry", msg.header.frame_id)
        if error:
            self._odom_error = error
            self._log.error(self._odom_error, throttle_duration_sec=5.0)
            return
        self._odom_error = None
        pose = msg.pose.pose
        q = pose.orientation
        yaw = yaw_from_quaternion(q.x, q.y, q.z, q.w)
        now = self._now()
        self.health.odoms.tick(now)
        self.controller.update_odom(pose.position.x, pose.position.y, yaw, now)

    def _on_goal(self, msg: PoseStamped) -> None:
        if self.controller is None:
            return
        error = self._frame_error("goal", msg.header.frame_id)
        if error:
            self._log.error(f"refusing goal in frame {msg.header.frame_id!r}: {error}")
            return
        x, y = msg.pose.position.x, msg.pose.position.y
        reason = check_goal_value("goal x", x) or check_goal_value("goal y", y)
        if reason is None and not (math.isfinite(x) and math.isfinite(y)):
            reason = f"goal ({x}, {y}) must be finite"
        if reason is not None:
            self._log.error(f"refusing goal: {reason}")
            return
        self._new_goal(x, y)

    def _on_plan(self, msg: Path) -> None:
        if self.controller is None:
            return
        error = self._frame_error("path", msg.header.frame_id)
        points: list[tuple[float, float]] = []
        if error is None:
            try:
                points = path_points(msg)
                self.follower.set_path(points)
            except MaplessRuntimeError as exc:
                error = f"refusing path: {exc}"
        if error is not None:
            # Never follow a stale plan when the planner's new one cannot be used: stop.
            self.follower.clear()
            self.controller.clear_goal()
            self._plan_error = error
            self._log.error(error)
            return
        self._plan_error = None
        if not self.follower.active:
            self.controller.clear_goal()  # an empty path cancels
            self._log.info("empty path: stopping")
            return
        pose = self.controller.pose
        end = self.follower.end
        assert end is not None
        waypoint = self.follower.waypoint(pose[0], pose[1]) if pose is not None else end
        assert waypoint is not None
        self.controller.set_goal(*waypoint)
        self._log.info(
            f"following a path of {len(points)} poses, {self.follower.length_m:.2f} m, to "
            f"({end[0]:.2f}, {end[1]:.2f})"
        )

    def _on_watchdog(self) -> None:
        if self._stopped or not self.active or self.controller is None:
            return
        result = self.controller.watchdog(self._now())
        if result is not None:
            self._publish(result, "watchdog")

    # ------------------------------------------------------------------ outputs

    def _cmd_message(self, command: WheelCommands) -> Any:
        """The command as the configured message: one Twist (or TwistStamped) object of the
        node's, refilled for every command (``publish`` serializes it at once, so reusing it
        is safe and saves building three message objects per scan)."""
        cmd = self._cmd_msg
        if cmd is None:
            stamped = bool(self._params["cmd_vel_stamped"])
            cmd = self._cmd_msg = TwistStamped() if stamped else Twist()
            if stamped:
                cmd.header.frame_id = str(self._params["base_frame"])
        twist = cmd.twist if type(cmd) is TwistStamped else cmd
        twist.linear.x = float(command.linear_x)
        twist.angular.z = float(command.angular_z)
        if twist is not cmd:
            cmd.header.stamp = self.get_clock().now().to_msg()
        return cmd

    @staticmethod
    def _wheel_message(command: WheelCommands) -> Float64MultiArray:
        wheels = Float64MultiArray()
        wheels.data = command.wheel_radps.tolist()
        return wheels

    def _publish_zero(self, trigger: str, state: str, fault: str, detail: str) -> None:
        zero = StepResult(
            zero_command(self.contract.robot), ControllerState.FAULT, Fault.NONE, "", 0.0
        )
        if self.controller is not None:  # the next step starts from rest, as after a fault
            # a new array: the old one is also the last result's command.action
            self.controller.prev_action = np.zeros(2, dtype=np.float64)
        self._publish(zero, trigger, fault=fault, detail=detail, state=state)

    def _publish(
        self,
        result: StepResult,
        trigger: str,
        *,
        latency_s: float | None = None,
        scan_stamp: float | None = None,
        fault: str | None = None,
        detail: str | None = None,
        state: str | None = None,
        command_sent: bool = False,
    ) -> None:
        # The command first (unless the scan callback sent it already): everything after it
        # (the wheel message, the status, markers, diagnostics) no longer delays it
        # (docs/benchmarks.md, "ROS 2 node").
        if not command_sent:
            self.cmd_pub.publish(self._cmd_message(result.command))
        if self.wheel_pub is not None:
            self.wheel_pub.publish(self._wheel_message(result.command))
        latency = latency_s
        if self._odom_error and result.fault in (Fault.NO_ODOM, Fault.ODOM_STALE):
            detail = f"{result.detail}; {self._odom_error}"
        controller = self.controller
        rate_warning = controller.rate_warning if controller is not None else None
        path = None
        if self.follower.active:
            path = {
                "length_m": self.follower.length_m,
                "remaining_m": self.follower.remaining_m(),
                "end": list(self.follower.end or ()),
            }
        state = result.state.value if state is None else state
        fault = str(result.fault) if fault is None else fault
        detail = result.detail if detail is None else detail
        status = String()
        status.data = status_json(
            result,
            trigger,
            contract=self.contract,
            goal=controller.goal if controller is not None else None,
            scan_count=self.scan_count,
            latency_s=latency,
            scan_stamp=scan_stamp,
            rate_warning=rate_warning,
            fault=fault,
            detail=detail,
            state=state,
            path=path,
        )
        self.status_pub.publish(status)
        self.health.set_state(state, fault, detail)
        self._log_transition(state, fault, detail)
        if rate_warning and not self._rate_warned:
            self._rate_warned = True
            self._log.warning(rate_warning)

    def _publish_markers(self, result: StepResult) -> None:
        controller = self.controller
        assert controller is not None
        distance, bearing = goal_polar(controller.pose, controller.goal)
        sectors = result.sectors
        markers = policy_markers(
            None if sectors is None else sectors.distances,
            None if sectors is None else sectors.blind,
            distance,
            bearing,
            float(result.command.linear_x),
            float(result.command.angular_z),
            self.contract.max_range_m,
            frame_id=str(self._params["base_frame"]),
        )
        self.marker_pub.publish(marker_array(markers, self.get_clock().now().to_msg()))

    def _publish_diagnostics(self) -> None:
        if self.diag_pub is None:
            return
        self._diag_last = self._now()
        name = f"{self.get_fully_qualified_name().lstrip('/')}: controller"
        self.diag_pub.publish(
            diagnostic_array(
                self.health,
                name,
                self.contract.robot.name,
                self._now(),
                self.get_clock().now().to_msg(),
            )
        )

    def _log_transition(self, state: str, fault: str, detail: str) -> None:
        if fault == self._last_fault:
            return
        if fault in (str(Fault.SHUTDOWN), NODE_ERROR):
            pass  # shutdown is logged by stop(); node errors by the guard, throttled
        elif fault:
            self._log.warning(f"stopping ({fault}): {detail}", throttle_duration_sec=1.0)
        elif self._last_fault:
            self._log.info(f"fault cleared; controller {state}")
        self._last_fault = fault

    def stop(self, reason: str = "shutdown", ack_timeout_s: float = 0.5) -> None:
        """Publish the zero command (and a status) and give it time to reach the robot.

        Publication is reliable, so the samples are on the wire at once; waiting for the
        subscribers' acknowledgement (up to ``ack_timeout_s``) covers a retransmission. Fast
        DDS acknowledges on its heartbeat period, so the wait often runs to the timeout.
        """
        if self._stopped or self.controller is None or self.cmd_pub is None:
            return
        self._stopped = True
        result = self.controller.shutdown(self._now())
        self._publish(result, "shutdown", detail=f"shutting down ({reason})")
        self._publish_diagnostics()
        self._log.info(f"published zero command before exiting ({reason})")
        if self.cmd_pub.get_subscription_count() > 0:
            self.cmd_pub.wait_for_all_acked(Duration(seconds=ack_timeout_s))


def freeze_startup_objects() -> None:
    """Collect once, then move every object alive now (rclpy, numpy, onnxruntime, the
    policy, the node) into the garbage collector's permanent generation (``gc.freeze``).

    A full collection then walks only what was allocated since, instead of the ~10^5
    start-up objects; the per-scan objects are freed by reference counting anyway. Called
    by ``mapless node`` when the node is built and again when a managed node is configured.
    """
    gc.collect()
    gc.freeze()


def _integrity(policy: Policy) -> str:
    """What the policy loader verified (the integrity hash where the loader records one)."""
    integrity = getattr(policy, "integrity", None)
    if isinstance(integrity, str) and integrity:
        return integrity
    if type(policy).__name__ == "OnnxPolicy":
        return "contract fingerprint verified"
    return "not checked (in-process policy)"


class MaplessNode(MaplessCore, Node):  # type: ignore[misc]
    """The plain node: configured and commanding from construction (build after rclpy.init).

    Args:
        model_path: overrides the ``model_path`` parameter (the CLI's ``--model``).
        policy: run this policy instead of loading the ONNX file (embedding, experiments).

    Raises:
        MaplessRuntimeError: the model is missing, corrupt or made for another contract than
            the parameters describe (after publishing a zero command and a status saying so).
    """

    def __init__(self, model_path: str | None = None, policy: Policy | None = None) -> None:
        Node.__init__(self, NODE_NAME)
        self._declare_parameters()
        self._configure(model_path, policy)
        self.active = True
        self.health.set_state("no_goal", "", "active")


class ManagedMaplessNode(MaplessCore, LifecycleNode):  # type: ignore[misc]
    """The lifecycle node (``mapless node --managed``), brought up as Nav2 nodes are.

    Starts unconfigured. ``configure`` loads and verifies the policy and creates the
    interfaces; ``activate`` starts commanding; ``deactivate`` publishes zero and stops;
    ``cleanup`` and ``shutdown`` release everything (shutdown publishes zero first when active).
    """

    zero_on_refused_model = False

    def __init__(self, model_path: str | None = None, policy: Policy | None = None) -> None:
        LifecycleNode.__init__(self, NODE_NAME)
        self._model_path = model_path
        self._policy = policy
        self._declare_parameters()

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._configure(self._model_path, self._policy)
        except MaplessRuntimeError as exc:
            self._log.error(f"configure failed: {exc}")
            self._release()
            return TransitionCallbackReturn.FAILURE
        self._publish_diagnostics()
        freeze_startup_objects()  # the policy and the interfaces exist only from here on
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        assert self.controller is not None
        self._stopped = False
        self.active = True
        self.health.set_state("no_goal", "", "activated")
        self._log.info("activated: commanding")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self._publish_zero("deactivate", "inactive", "", "deactivated")
        self.health.set_state("inactive", "", "deactivated")
        self._publish_diagnostics()
        self._log.info("deactivated: published zero, no more commands")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        self._log.info("cleaned up: policy and interfaces released")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.active:
            self.stop("lifecycle shutdown")
        self._release()
        self.finalized = True  # the process exits (code 0)
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.cmd_pub is not None:
            self._publish_zero("error", "fault", NODE_ERROR, "lifecycle error")
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def stop(self, reason: str = "shutdown", ack_timeout_s: float = 0.5) -> None:
        """Zero before exiting, but only when this node may command (active)."""
        if self.active:
            super().stop(reason, ack_timeout_s)


__all__ = [
    "MODEL_REJECTED",
    "NODE_ERROR",
    "NODE_NAME",
    "PLAN_REJECTED",
    "ManagedMaplessNode",
    "MaplessCore",
    "MaplessNode",
    "freeze_startup_objects",
]
