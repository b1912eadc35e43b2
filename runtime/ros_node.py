"""The ROS 2 node: ``mapless node --model POLICY.onnx [--ros-args -p name:=value ...]``.

It subscribes to a ``sensor_msgs/LaserScan`` (sensor-data QoS), ``nav_msgs/Odometry`` and a
``geometry_msgs/PoseStamped`` goal (RViz's "2D Goal Pose", in the odometry frame), runs one
policy step per new scan through :class:`mapless.runtime.controller.Controller`, and publishes
``geometry_msgs/Twist`` (or ``TwistStamped``) on ``/cmd_vel``, the wheel angular velocities as
``std_msgs/Float64MultiArray`` for a ros2_control ``JointGroupVelocityController``, and a JSON
``std_msgs/String`` status.

Everything that is not message translation (the contract, the policy, every safety rule) lives
in :mod:`mapless.runtime`; this module only turns messages into Controller calls and
:class:`~mapless.runtime.controller.StepResult` back into messages. It is the only module of
``mapless.runtime`` that imports rclpy. Deployment is described in ``docs/deploy.md``.

Status message (JSON object, one per published command):
    ``trigger`` ("scan", "watchdog", "startup", "shutdown"), ``state`` (no_goal, running,
    goal_reached, fault, shutdown), ``fault`` (machine-readable reason, "" if none), ``detail``
    (human-readable), ``goal`` ([x, y] or null), ``goal_distance_m``, ``inference_ms``,
    ``latency_ms`` (scan received → command published, inside the node), ``scan_stamp``
    (the scan's header stamp in seconds, so a command can be matched to its scan),
    ``scan_count``, ``linear_x``, ``angular_z``, ``wheel_radps`` ([left, right]), ``obs``
    (the 14 numbers the policy saw, or null), ``rate_warning`` and ``contract`` (the
    fingerprint).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from types import FrameType
from typing import Any

import rclpy
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import ok as rclpy_ok
from rclpy.utilities import try_shutdown as rclpy_try_shutdown
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Float64MultiArray, String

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
from mapless.runtime.errors import MaplessError, MaplessRuntimeError
from mapless.runtime.profiles import DEFAULT_PROFILE

logger = logging.getLogger(__name__)

NODE_NAME = "mapless"
#: Fault reason published when the model cannot be loaded or does not match the parameters.
MODEL_REJECTED = "model_rejected"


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


_PI = math.pi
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
        "mount_yaw",
        0.0,
        "yaw of the LiDAR frame in the robot base frame (rad, counter-clockwise positive)",
        (-_PI, _PI),
    ),
    ParamSpec("goal_tolerance", 0.2, "stop when the goal is this close (m)", (0.01, 10.0)),
    ParamSpec(
        "scan_timeout",
        0.5,
        "watchdog: stop when no scan arrived for this long (s)",
        (0.01, 10.0),
    ),
    ParamSpec(
        "odom_timeout",
        0.5,
        "do not act on a scan when the latest odometry is older than this (s)",
        (0.01, 10.0),
    ),
    ParamSpec("watchdog_rate", 10.0, "watchdog timer frequency (Hz)", (1.0, 1000.0)),
    ParamSpec("threads", 1, "onnxruntime intra-op threads for the policy", (1, 64)),
    ParamSpec("accel_limit", False, "limit wheel acceleration to the profile's max"),
    ParamSpec("scan_topic", "/scan", "sensor_msgs/LaserScan input (sensor-data QoS)"),
    ParamSpec("odom_topic", "/odom", "nav_msgs/Odometry input"),
    ParamSpec("goal_topic", "/goal_pose", "geometry_msgs/PoseStamped goal input (odom frame)"),
    ParamSpec("cmd_vel_topic", "/cmd_vel", "geometry_msgs/Twist (or TwistStamped) output"),
    ParamSpec(
        "cmd_vel_stamped",
        False,
        "publish geometry_msgs/TwistStamped (Jazzy diff_drive_controller) instead of Twist",
    ),
    ParamSpec(
        "wheel_topic",
        "/wheel_velocity_controller/commands",
        "std_msgs/Float64MultiArray [left, right] wheel angular velocity (rad/s) for a "
        "ros2_control JointGroupVelocityController; empty disables it",
    ),
    ParamSpec("status_topic", "/mapless/status", "std_msgs/String JSON status output"),
    ParamSpec(
        "scan_frame",
        "",
        "expected LaserScan header.frame_id; scans in another frame get zero commands (empty "
        "accepts any)",
    ),
    ParamSpec(
        "odom_frame",
        "odom",
        "frame of odometry and goals; messages in another frame are refused (empty accepts any)",
    ),
    ParamSpec("base_frame", "base_link", "frame_id written into TwistStamped commands"),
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


def stamp_to_s(stamp: Any) -> float:
    """builtin_interfaces/Time as float seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def status_json(
    result: StepResult,
    trigger: str,
    *,
    contract: Contract,
    goal: tuple[float, float] | None,
    scan_count: int,
    latency_s: float | None = None,
    scan_stamp: float | None = None,
    rate_warning: str | None = None,
    fault: str | None = None,
    detail: str | None = None,
) -> str:
    """The status topic's JSON for one published command (keys in the module docstring)."""
    command = result.command
    wheels = [float(v) for v in command.wheel_radps]
    return json.dumps(
        {
            "trigger": trigger,
            "state": result.state.value,
            "fault": str(result.fault) if fault is None else fault,
            "detail": result.detail if detail is None else detail,
            "goal": list(goal) if goal is not None else None,
            "goal_distance_m": _finite_or_none(result.goal_distance_m),
            "inference_ms": 1000.0 * result.inference_s,
            "latency_ms": None if latency_s is None else 1000.0 * latency_s,
            "scan_stamp": scan_stamp,
            "scan_count": scan_count,
            "linear_x": float(command.linear_x),
            "angular_z": float(command.angular_z),
            "wheel_radps": wheels,
            "obs": None if result.obs is None else [float(v) for v in result.obs],
            "rate_warning": rate_warning,
            "contract": contract.fingerprint,
        }
    )


class MaplessNode(Node):  # type: ignore[misc]
    """The node. Build it after ``rclpy.init``; see :func:`spin` for the process around it.

    Args:
        model_path: overrides the ``model_path`` parameter (the CLI's ``--model``).
        policy: run this policy instead of loading the ONNX file (embedding, experiments).

    Raises:
        MaplessRuntimeError: the model is missing, corrupt or made for another contract than
            the parameters describe (after publishing a zero command and a status saying so).
    """

    def __init__(self, model_path: str | None = None, policy: Policy | None = None) -> None:
        super().__init__(NODE_NAME)
        self._log = self.get_logger()  # type: ignore[no-untyped-call]
        self._params: dict[str, Any] = {}
        for spec in PARAMETERS:
            self.declare_parameter(spec.name, spec.default, spec.descriptor())
            self._params[spec.name] = self.get_parameter(spec.name).value
        p = self._params
        if model_path:
            p["model_path"] = model_path
        self.contract = Contract.for_profile(
            str(p["robot_profile"]),
            max_range_m=float(p["max_range"]),
            goal_distance_scale_m=float(p["goal_distance_scale"]),
            control_period_s=float(p["control_period"]),
        )
        reliable = QoSProfile(  # type: ignore[no-untyped-call]
            depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
        )
        cmd_type = TwistStamped if p["cmd_vel_stamped"] else Twist
        self.cmd_pub = self.create_publisher(cmd_type, str(p["cmd_vel_topic"]), reliable)
        self.wheel_pub = (
            self.create_publisher(Float64MultiArray, str(p["wheel_topic"]), reliable)
            if p["wheel_topic"]
            else None
        )
        self.status_pub = self.create_publisher(String, str(p["status_topic"]), reliable)
        self.scan_count = 0
        self._odom_error: str | None = None
        self._last_fault: Fault | None = None
        self._rate_warned = False
        self._stopped = False
        if policy is None:
            policy = self._load_policy(str(p["model_path"]), int(p["threads"]))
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
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # Odometry and goal subscriptions come first: when a scan and a pose are ready together
        # the executor serves them in creation order, so the step uses the freshest pose.
        # Best effort matches both reliable and best-effort odometry publishers.
        self.create_subscription(
            Odometry, str(p["odom_topic"]), self._on_odom, qos_profile_sensor_data
        )
        self.create_subscription(PoseStamped, str(p["goal_topic"]), self._on_goal, reliable)
        self.create_subscription(
            LaserScan, str(p["scan_topic"]), self._on_scan, qos_profile_sensor_data
        )
        self.create_timer(1.0 / float(p["watchdog_rate"]), self._on_watchdog)
        self._log.info(
            f"mapless node ready: policy {p['model_path'] or type(policy).__name__}, contract "
            f"{self.contract.fingerprint} ({self.contract.robot.name}), scans on "
            f"{p['scan_topic']}, commands on {p['cmd_vel_topic']}"
            + (f" and {p['wheel_topic']}" if p["wheel_topic"] else "")
        )

    # ------------------------------------------------------------------ setup

    def _load_policy(self, path: str, threads: int) -> Policy:
        from mapless.runtime.onnx_policy import OnnxPolicy

        try:
            if not path:
                raise MaplessRuntimeError(
                    "no policy given: pass --model POLICY.onnx or -p model_path:=POLICY.onnx"
                )
            return OnnxPolicy(path, contract=self.contract, intra_op_threads=threads)
        except MaplessRuntimeError as exc:
            zero = StepResult(
                zero_command(self.contract.robot), ControllerState.FAULT, Fault.NONE, "", 0.0
            )
            self._publish(zero, "startup", fault=MODEL_REJECTED, detail=str(exc))
            self._log.error(f"refusing to start: {exc}")
            raise

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        goal = dict(self._params)
        for param in params:
            if param.name in ("goal_x", "goal_y"):
                goal[param.name] = float(param.value)
        gx, gy = float(goal["goal_x"]), float(goal["goal_y"])
        if (gx, gy) != (self._params["goal_x"], self._params["goal_y"]):
            self._params["goal_x"], self._params["goal_y"] = gx, gy
            if math.isfinite(gx) and math.isfinite(gy):
                self.controller.set_goal(gx, gy)
            else:
                self.controller.clear_goal()
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ inputs

    def _on_scan(self, msg: LaserScan) -> None:
        t0 = time.perf_counter()
        result = self.controller.on_scan(msg, time.monotonic())
        self.scan_count += 1
        self._publish(result, "scan", t0=t0, scan_stamp=stamp_to_s(msg.header.stamp))

    def _on_odom(self, msg: Odometry) -> None:
        expected = str(self._params["odom_frame"])
        frame = msg.header.frame_id
        if expected and frame and frame != expected:
            self._odom_error = f"odometry frame_id is {frame!r}, expected {expected!r}"
            self._log.error(self._odom_error, throttle_duration_sec=5.0)
            return
        self._odom_error = None
        pose = msg.pose.pose
        q = pose.orientation
        yaw = yaw_from_quaternion(q.x, q.y, q.z, q.w)
        self.controller.update_odom(pose.position.x, pose.position.y, yaw, time.monotonic())

    def _on_goal(self, msg: PoseStamped) -> None:
        expected = str(self._params["odom_frame"])
        frame = msg.header.frame_id
        if expected and frame and frame != expected:
            self._log.error(
                f"refusing goal in frame {frame!r}: goals must be in the odometry frame "
                f"{expected!r} (no tf2 here; set RViz's fixed frame to {expected!r})"
            )
            return
        try:
            self.controller.set_goal(msg.pose.position.x, msg.pose.position.y)
        except MaplessRuntimeError as exc:
            self._log.error(f"refusing goal: {exc}")

    def _on_watchdog(self) -> None:
        if self._stopped:
            return
        result = self.controller.watchdog(time.monotonic())
        if result is not None:
            self._publish(result, "watchdog")

    # ------------------------------------------------------------------ outputs

    def _command_messages(self, command: WheelCommands) -> tuple[Any, Float64MultiArray]:
        twist = Twist()
        twist.linear.x = float(command.linear_x)
        twist.angular.z = float(command.angular_z)
        cmd: Any = twist
        if self._params["cmd_vel_stamped"]:
            cmd = TwistStamped()
            cmd.header.stamp = self.get_clock().now().to_msg()
            cmd.header.frame_id = str(self._params["base_frame"])
            cmd.twist = twist
        wheels = Float64MultiArray()
        wheels.data = [float(v) for v in command.wheel_radps]
        return cmd, wheels

    def _publish(
        self,
        result: StepResult,
        trigger: str,
        *,
        t0: float | None = None,
        scan_stamp: float | None = None,
        fault: str | None = None,
        detail: str | None = None,
    ) -> None:
        cmd, wheels = self._command_messages(result.command)
        self.cmd_pub.publish(cmd)
        if self.wheel_pub is not None:
            self.wheel_pub.publish(wheels)
        latency = None if t0 is None else time.perf_counter() - t0
        if self._odom_error and result.fault in (Fault.NO_ODOM, Fault.ODOM_STALE):
            detail = f"{result.detail}; {self._odom_error}"
        controller = getattr(self, "controller", None)
        rate_warning = controller.rate_warning if controller is not None else None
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
        )
        self.status_pub.publish(status)
        self._log_transition(result, detail)
        if rate_warning and not self._rate_warned:
            self._rate_warned = True
            self._log.warning(rate_warning)

    def _log_transition(self, result: StepResult, detail: str | None) -> None:
        if result.fault == self._last_fault:
            return
        if result.fault is Fault.SHUTDOWN:
            pass
        elif result.fault is not Fault.NONE:
            self._log.warning(
                f"stopping ({result.fault}): {detail or result.detail}", throttle_duration_sec=1.0
            )
        elif self._last_fault not in (None, Fault.NONE):
            self._log.info(f"fault cleared; controller {result.state.value}")
        self._last_fault = result.fault

    def stop(self, reason: str = "shutdown", ack_timeout_s: float = 0.5) -> None:
        """Publish the zero command (and a status) and give it time to reach the robot.

        Publication is reliable, so the samples are on the wire at once; waiting for the
        subscribers' acknowledgement (up to ``ack_timeout_s``) covers a retransmission. Fast
        DDS acknowledges on its heartbeat period, so the wait often runs to the timeout.
        """
        if self._stopped:
            return
        self._stopped = True
        result = self.controller.shutdown(time.monotonic())
        self._publish(result, "shutdown", detail=f"shutting down ({reason})")
        self._log.info(f"published zero command before exiting ({reason})")
        if self.cmd_pub.get_subscription_count() > 0:
            self.cmd_pub.wait_for_all_acked(Duration(seconds=ack_timeout_s))


# ---------------------------------------------------------------------- process


def spin(model_path: str | None, ros_args: Sequence[str] = ()) -> int:
    """Run the node until SIGINT/SIGTERM, then publish a zero command and exit.

    rclpy's own signal handlers would shut the context down before we could publish, so the
    node installs its own: a signal only sets a flag, the loop notices within 50 ms, and the
    zero command goes out while the context is still alive.
    """
    rclpy.init(args=[NODE_NAME, *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    received: list[int] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        received.append(signum)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    node: MaplessNode | None = None
    try:
        node = MaplessNode(model_path=model_path)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            while not received and rclpy_ok():
                executor.spin_once(timeout_sec=0.05)
        finally:
            reason = signal.Signals(received[0]).name if received else "error"
            node.stop(reason)
        return 0
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if node is not None:
            node.destroy_node()  # type: ignore[no-untyped-call]
        rclpy_try_shutdown()  # type: ignore[no-untyped-call]


def configure(parser: argparse.ArgumentParser) -> None:
    """Options of ``mapless node``; everything after ``--ros-args`` goes to rclpy."""
    parser.add_argument(
        "--model",
        metavar="POLICY.onnx",
        help="the ONNX policy (same as -p model_path:=...)",
    )
    parser.add_argument(
        "--ros-args",
        dest="ros_args",
        nargs=argparse.REMAINDER,
        default=[],
        help="ROS arguments, e.g. --ros-args -p robot_profile:=turtlebot3_waffle_pi "
        "-p goal_x:=1.0 -p goal_y:=0.5 -r /scan:=/base_scan",
    )


def run(args: argparse.Namespace) -> int:
    """``mapless node``: run until interrupted."""
    ros_args = ["--ros-args", *args.ros_args] if args.ros_args else []
    try:
        return spin(args.model, ros_args)
    except MaplessError:
        raise
    except Exception as exc:  # rclpy parameter errors: one line for the person at the robot
        name = type(exc).__name__
        if name.startswith(("InvalidParameter", "ParameterAlreadyDeclared", "ParameterNot")):
            raise MaplessRuntimeError(
                f"bad ROS parameter: {exc} (write floating-point values with a decimal point, "
                "e.g. -p max_range:=4.0)"
            ) from None
        raise


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mapless.runtime.ros_node [--model P] [--ros-args ...]``."""
    parser = argparse.ArgumentParser(prog="python -m mapless.runtime.ros_node")
    configure(parser)
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        return run(args)
    except MaplessError as exc:
        sys.stderr.write(f"mapless node: error: {exc}\n")
        return 2


__all__ = ["PARAMETERS", "MaplessNode", "ParamSpec", "configure", "main", "run", "spin"]

if __name__ == "__main__":
    raise SystemExit(main())
