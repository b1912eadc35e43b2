"""The simulator over ROS 2: the other end of ``mapless node``, for tests and the demo.

:class:`RosEndpoint` is a robot seen from the node's side: it publishes ``LaserScan`` (sensor-
data QoS), ``Odometry`` and ``PoseStamped`` goals, and records what the node publishes (the
command on ``/cmd_vel``, the wheel velocities, the JSON status). :class:`NodeProcess` starts the
node as a separate process (``mapless node ...``), as it runs on a robot.
:func:`run_closed_loop` joins them with the simulator: each simulated scan and pose goes out
over localhost DDS, the node answers with wheel velocities, and those drive the simulated robot
until it reaches the goal, collides or runs out of time.

The loop is lock-step and runs faster than real time by default: the bridge publishes a scan,
waits for the node's answer to *that* scan (matched by the scan's stamp, which the node echoes
in its status) and only then advances the simulation by one control period.

This module imports rclpy (the ``ros`` extra); the simulator is imported only by
:func:`run_closed_loop`.
"""

from __future__ import annotations

import json
import logging
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Float64MultiArray, String

from mapless.sim.errors import SimError

logger = logging.getLogger(__name__)

#: Environment every DDS participant of ours runs with: discovery stays on this machine.
LOCALHOST_ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def random_domain_id() -> int:
    """A ROS domain id in 1..100, so concurrent test runs on one machine do not hear each other."""
    return random.SystemRandom().randint(1, 100)


def _stamp(seconds: float) -> tuple[int, int]:
    sec = math.floor(seconds)
    return int(sec), round((seconds - sec) * 1e9) % 1_000_000_000


def make_scan(
    ranges: Sequence[float] | np.ndarray,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    frame_id: str = "base_scan",
    stamp_s: float = 0.0,
    scan_time: float = 0.0,
) -> LaserScan:
    """A sensor_msgs/LaserScan from plain fields (ranges become float32)."""
    msg = LaserScan()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = _stamp(stamp_s)
    r = np.asarray(ranges, dtype=np.float32)
    msg.angle_min = float(angle_min)
    msg.angle_increment = float(angle_increment)
    msg.angle_max = float(angle_min) + max(r.size - 1, 0) * float(angle_increment)
    msg.range_min = float(range_min)
    msg.range_max = float(range_max)
    msg.scan_time = float(scan_time)
    msg.ranges = r.tolist()
    return msg


class RosEndpoint:
    """Publishes scans, odometry and goals; records the node's commands and status.

    Args:
        domain_id: the ROS domain (the node must use the same one).
        cmd_vel_stamped: subscribe to TwistStamped instead of Twist on the command topic.
        topics: overrides of the default topic names (keys: scan, odom, goal, cmd_vel, wheel,
            status).

    Attributes:
        commands: (receive time, linear_x, angular_z) per /cmd_vel message, in arrival order.
        wheels: (receive time, [left, right] rad/s) per wheel message.
        statuses: (receive time, parsed JSON dict) per status message.
    """

    TOPICS: Mapping[str, str] = {
        "scan": "/scan",
        "odom": "/odom",
        "goal": "/goal_pose",
        "cmd_vel": "/cmd_vel",
        "wheel": "/wheel_velocity_controller/commands",
        "status": "/mapless/status",
    }

    def __init__(
        self,
        domain_id: int,
        *,
        cmd_vel_stamped: bool = False,
        topics: Mapping[str, str] | None = None,
        name: str = "mapless_bridge",
    ) -> None:
        for key, value in LOCALHOST_ENV.items():
            os.environ.setdefault(key, value)
        self.topics = {**self.TOPICS, **(topics or {})}
        self.context = Context()
        rclpy.init(
            context=self.context,
            domain_id=domain_id,
            signal_handler_options=SignalHandlerOptions.NO,
        )
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        reliable = QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
        )
        t = self.topics
        self.scan_pub = self.node.create_publisher(LaserScan, t["scan"], qos_profile_sensor_data)
        self.odom_pub = self.node.create_publisher(Odometry, t["odom"], reliable)
        self.goal_pub = self.node.create_publisher(PoseStamped, t["goal"], reliable)
        self.commands: list[tuple[float, float, float]] = []
        self.wheels: list[tuple[float, list[float]]] = []
        self.statuses: list[tuple[float, dict[str, Any]]] = []
        cmd_type = TwistStamped if cmd_vel_stamped else Twist
        self._subs = [
            self.node.create_subscription(cmd_type, t["cmd_vel"], self._on_cmd, reliable),
            self.node.create_subscription(Float64MultiArray, t["wheel"], self._on_wheel, reliable),
            self.node.create_subscription(String, t["status"], self._on_status, reliable),
        ]

    # -- recording

    def _on_cmd(self, msg: Any) -> None:
        twist = msg.twist if isinstance(msg, TwistStamped) else msg
        self.commands.append((time.monotonic(), float(twist.linear.x), float(twist.angular.z)))

    def _on_wheel(self, msg: Float64MultiArray) -> None:
        self.wheels.append((time.monotonic(), [float(v) for v in msg.data]))

    def _on_status(self, msg: String) -> None:
        self.statuses.append((time.monotonic(), json.loads(msg.data)))

    # -- spinning

    def spin_for(self, seconds: float) -> None:
        """Process incoming messages for ``seconds``."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(left, 0.01))

    def spin_until(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Process messages until ``predicate()`` holds (True) or ``timeout_s`` passes (False)."""
        end = time.monotonic() + timeout_s
        while not predicate():
            left = end - time.monotonic()
            if left <= 0:
                return False
            self.executor.spin_once(timeout_sec=min(left, 0.01))
        return True

    def connected(self) -> bool:
        """True once the node subscribes to our topics and publishes to our subscriptions."""
        pubs = (self.scan_pub, self.odom_pub, self.goal_pub)
        return all(p.get_subscription_count() > 0 for p in pubs) and all(
            s.get_publisher_count() > 0 for s in self._subs
        )

    def wait_for_node(
        self,
        timeout_s: float = 15.0,
        process: NodeProcess | None = None,
        handshake: bool = True,
    ) -> None:
        """Wait for discovery in both directions, then (``handshake``) for a first answer.

        Matched publisher counts are not enough: a best-effort sample published right after
        the match can still be lost while the other side finishes discovery. The handshake
        sends an all-NaN scan stamped 0 (a fault: zero command, no state carried over) every
        50 ms until the node answers one.

        Raises:
            SimError: the node exited or did not connect in time (with the end of its log).
        """

        def ready() -> bool:
            if process is not None and process.poll() is not None:
                return True
            return self.connected()

        ok = self.spin_until(ready, timeout_s)
        if process is not None and process.poll() is not None:
            raise SimError(
                f"mapless node exited with code {process.poll()} before connecting:\n"
                + process.log_tail()
            )
        if not ok:
            tail = process.log_tail() if process is not None else ""
            raise SimError(
                f"mapless node did not connect within {timeout_s} s over ROS domain "
                f"{self.context.get_domain_id()} (topics {dict(self.topics)})\n{tail}"
            )
        if handshake and not self._handshake(timeout_s):
            tail = process.log_tail() if process is not None else ""
            raise SimError(
                f"mapless node connected but did not answer a scan in {timeout_s} s\n{tail}"
            )

    def _handshake(self, timeout_s: float) -> bool:
        probe = make_scan(np.full(360, np.nan), 0.0, 2 * math.pi / 360, 0.12, 3.5)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.publish_scan(probe)
            if self.spin_until(lambda: bool(self.scan_statuses()), 0.05):
                return True
        return False

    # -- publishing

    def publish_scan(self, scan: LaserScan) -> None:
        """Publish one LaserScan."""
        self.scan_pub.publish(scan)

    def publish_odom(self, x: float, y: float, yaw: float, frame_id: str = "odom") -> None:
        """Publish odometry at pose (x, y, yaw) in ``frame_id``."""
        msg = Odometry()
        msg.header.frame_id = frame_id
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.child_frame_id = "base_footprint"
        msg.pose.pose.position.x = float(x)
        msg.pose.pose.position.y = float(y)
        msg.pose.pose.orientation.z = math.sin(0.5 * yaw)
        msg.pose.pose.orientation.w = math.cos(0.5 * yaw)
        self.odom_pub.publish(msg)

    def publish_goal(self, x: float, y: float, frame_id: str = "odom") -> None:
        """Publish a PoseStamped goal, as RViz's "2D Goal Pose" tool does."""
        msg = PoseStamped()
        msg.header.frame_id = frame_id
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.pose.position.x = float(x)
        msg.pose.position.y = float(y)
        msg.pose.orientation.w = 1.0
        self.goal_pub.publish(msg)

    # -- queries

    def scan_statuses(self) -> list[dict[str, Any]]:
        """Status messages the node published in answer to a scan, in arrival order."""
        return [s for _, s in self.statuses if s["trigger"] == "scan"]

    def wait_for_scan_answer(self, stamp_s: float, timeout_s: float = 2.0) -> dict[str, Any]:
        """Spin until the node's status for the scan stamped ``stamp_s`` arrives, and return it.

        Raises:
            SimError: no answer within ``timeout_s``.
        """
        start = len(self.statuses)

        def answered() -> bool:
            return any(
                s["trigger"] == "scan" and s["scan_stamp"] == stamp_s
                for _, s in self.statuses[start:]
            )

        if not self.spin_until(answered, timeout_s):
            raise SimError(f"the node did not answer the scan stamped {stamp_s} in {timeout_s} s")
        return next(
            s
            for _, s in self.statuses[start:]
            if s["trigger"] == "scan" and s["scan_stamp"] == stamp_s
        )

    def close(self) -> None:
        """Destroy the node and shut down this endpoint's ROS context."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> RosEndpoint:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _param_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if not math.isfinite(value):
            raise SimError(f"ROS parameters given on the command line must be finite: {value}")
        return repr(value)
    if isinstance(value, int):
        return str(value)
    text = str(value)
    return text if text else "''"


def node_command(model_path: str | os.PathLike[str], params: Mapping[str, Any]) -> list[str]:
    """The command line that starts ``mapless node`` with ROS parameters ``params``.

    It is the console script next to this interpreter when it exists (what a user types), so
    ros-wheels-bootstrapper's re-exec at first start is exercised as on a robot.
    """
    script = Path(sys.executable).with_name("mapless")
    base = [str(script), "node"] if script.exists() else [sys.executable, "-m", _NODE_MODULE]
    args = [*base, "--model", str(model_path)]
    if params:
        args.append("--ros-args")
        for key, value in params.items():
            args += ["-p", f"{key}:={_param_value(value)}"]
    return args


_NODE_MODULE = "mapless.runtime.ros_node"


class NodeProcess:
    """``mapless node`` in its own process, with its output captured to a log file.

    The child starts with a clean ROS library environment (no ``LD_LIBRARY_PATH`` or bootstrap
    guard inherited from this process), as it would from a shell on the robot.
    """

    def __init__(
        self,
        model_path: str | os.PathLike[str],
        domain_id: int,
        params: Mapping[str, Any] | None = None,
    ) -> None:
        self.args = node_command(model_path, dict(params or {}))
        env = {**os.environ, **LOCALHOST_ENV, "ROS_DOMAIN_ID": str(domain_id)}
        for key in ("_ROS_WHEELS_BOOTSTRAP_COMPLETE", "LD_LIBRARY_PATH"):
            env.pop(key, None)
        env.setdefault("PYTHONUNBUFFERED", "1")
        env["RCUTILS_COLORIZED_OUTPUT"] = "0"
        self._log = tempfile.NamedTemporaryFile(prefix="mapless-node-", suffix=".log", delete=False)
        self.log_path = Path(self._log.name)
        self._final_log: str | None = None
        self.process = subprocess.Popen(
            self.args, env=env, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )

    def poll(self) -> int | None:
        """The exit code, or None while running."""
        return self.process.poll()

    def log(self) -> str:
        """Everything the node printed so far (kept after :meth:`stop`)."""
        if self._final_log is not None:
            return self._final_log
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def log_tail(self, lines: int = 40) -> str:
        """The last lines the node printed (for error messages)."""
        return "\n".join(self.log().splitlines()[-lines:])

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
        """Send ``sig``, wait for the exit (kill after ``timeout_s``), return the exit code."""
        if self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self._final_log is None:
            self._final_log = self.log()
            self._log.close()
            self.log_path.unlink(missing_ok=True)
        return int(self.process.returncode)

    def __enter__(self) -> NodeProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


@dataclass
class ClosedLoopResult:
    """Outcome of :func:`run_closed_loop` (also available as a dict via :meth:`as_dict`)."""

    outcome: str
    steps: int
    final_distance_m: float
    start_distance_m: float
    sim_time_s: float
    wall_time_s: float
    domain_id: int
    latency_ms: dict[str, float] = field(default_factory=dict)
    statuses: list[dict[str, Any]] = field(default_factory=list, repr=False)

    def as_dict(self) -> dict[str, Any]:
        """The summary (without the per-step statuses)."""
        return {
            "outcome": self.outcome,
            "steps": self.steps,
            "final_distance": self.final_distance_m,
            "start_distance": self.start_distance_m,
            "sim_time_s": self.sim_time_s,
            "wall_time_s": self.wall_time_s,
            "domain_id": self.domain_id,
            "latency_ms": self.latency_ms,
        }


__all__ = [
    "LOCALHOST_ENV",
    "ClosedLoopResult",
    "NodeProcess",
    "RosEndpoint",
    "make_scan",
    "node_command",
    "random_domain_id",
]
