"""The simulator over ROS 2: the robot's end of ``mapless node``, for the demo and tests.

:class:`SimRobotEndpoint` is the simulated robot as the node sees it: it publishes
``LaserScan`` (sensor-data QoS), ``Odometry``, ``PoseStamped`` goals and ``nav_msgs/Path``
plans, and records what the node publishes (the command on ``cmd_vel``, the wheel velocities,
the JSON status). :func:`closed_loop` joins it with the simulator and a node started in its own
process (:class:`mapless.runtime.ros.launch.NodeProcess`): each simulated scan and pose goes out
over localhost DDS, the node answers with wheel velocities, and those drive the simulated robot
until it reaches the goal, collides or runs out of time.

The loop is lock-step and runs faster than real time by default: the bridge publishes a scan,
waits for the node's answer to *that* scan (matched by the scan's stamp, which the node echoes
in its status) and only then advances the simulation by one control period.

The test harness built on it lives in ``tests/ros_support.py``; the node benchmark in
:mod:`mapless.bench.node_latency`. This module imports rclpy (the ``ros`` extra); the simulator
is imported only by :func:`closed_loop`.
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry, Path
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import try_shutdown as rclpy_try_shutdown
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Float64MultiArray, String

from mapless.runtime.contract import wheel_radps_to_actions
from mapless.runtime.ros.launch import LOCALHOST_ENV, NodeProcess, random_domain_id
from mapless.runtime.stats import percentiles
from mapless.sim.errors import SimError
from mapless.sim.outcomes import Outcome

logger = logging.getLogger(__name__)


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


class SimRobotEndpoint:
    """Publishes scans, odometry and goals; records the node's commands and status.

    Args:
        domain_id: the ROS domain (the node must use the same one).
        cmd_vel_stamped: subscribe to TwistStamped instead of Twist on the command topic.
        topics: overrides of the default topic names (keys: scan, odom, goal, plan, cmd_vel,
            wheel, status).
        namespace: the node's namespace (``-r __ns:=/robot1``): prefixes every default topic.

    Attributes:
        commands: (receive time, linear_x, angular_z) per /cmd_vel message, in arrival order.
        command_frames: header.frame_id of each command (TwistStamped only).
        wheels: (receive time, [left, right] rad/s) per wheel message.
        statuses: (receive time, parsed JSON dict) per status message.
    """

    TOPICS: Mapping[str, str] = {
        "scan": "/scan",
        "odom": "/odom",
        "goal": "/goal_pose",
        "plan": "/mapless/plan",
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
        namespace: str = "",
    ) -> None:
        for key, value in LOCALHOST_ENV.items():
            os.environ.setdefault(key, value)
        prefix = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self.topics = {**{k: prefix + v for k, v in self.TOPICS.items()}, **(topics or {})}
        self.context = Context()
        rclpy.init(
            context=self.context,
            domain_id=domain_id,
            signal_handler_options=SignalHandlerOptions.NO,
        )
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        reliable = QoSProfile(  # type: ignore[no-untyped-call]  # rclpy leaves it unannotated
            depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
        )
        t = self.topics
        self.scan_pub = self.node.create_publisher(LaserScan, t["scan"], qos_profile_sensor_data)
        self.odom_pub = self.node.create_publisher(Odometry, t["odom"], reliable)
        self.goal_pub = self.node.create_publisher(PoseStamped, t["goal"], reliable)
        self.plan_pub = self.node.create_publisher(Path, t["plan"], reliable)
        self.commands: list[tuple[float, float, float]] = []
        self.command_frames: list[str] = []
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
        twist = msg
        if isinstance(msg, TwistStamped):
            twist = msg.twist
            self.command_frames.append(msg.header.frame_id)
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
        pubs = (self.scan_pub, self.odom_pub, self.goal_pub, self.plan_pub)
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
        return self.probe_until(lambda status: True, timeout_s) is not None

    def probe_until(
        self, predicate: Callable[[dict[str, Any]], bool], timeout_s: float
    ) -> dict[str, Any] | None:
        """Send probe scans (all NaN, stamp 0) every 50 ms until an answer satisfies
        ``predicate``; return that status, or None after ``timeout_s``.

        A probe is a scan fault for the node: it commands zero and keeps no state from it,
        so probing is safe at any time (e.g. to learn that a published goal has arrived).
        """
        probe = make_scan(np.full(360, np.nan), 0.0, 2 * math.pi / 360, 0.12, 3.5)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            start = len(self.statuses)
            self.publish_scan(probe)

            def answered(start: int = start) -> bool:
                return any(
                    s["trigger"] == "scan" and s["scan_stamp"] == 0.0 and predicate(s)
                    for _, s in self.statuses[start:]
                )

            if self.spin_until(answered, 0.05):
                status: dict[str, Any] = next(
                    s
                    for _, s in reversed(self.statuses[start:])
                    if s["trigger"] == "scan" and s["scan_stamp"] == 0.0 and predicate(s)
                )
                return status
        return None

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

    def publish_path(
        self, points: Sequence[Sequence[float]] | np.ndarray, frame_id: str = "odom"
    ) -> None:
        """Publish a nav_msgs/Path through ``points`` (x, y), as a global planner does."""
        msg = Path()
        msg.header.frame_id = frame_id
        msg.header.stamp = self.node.get_clock().now().to_msg()
        for x, y in np.asarray(points, dtype=np.float64).reshape(-1, 2):
            pose = PoseStamped()
            pose.header = msg.header
            pose.pose.position.x, pose.pose.position.y = float(x), float(y)
            pose.pose.orientation.w = 1.0
            msg.poses.append(pose)
        self.plan_pub.publish(msg)

    # -- queries

    def scan_statuses(self) -> list[dict[str, Any]]:
        """Status messages the node published in answer to a scan, in arrival order."""
        return [s for _, s in self.statuses if s["trigger"] == "scan"]

    def wait_for_scan_answer(self, stamp_s: float, timeout_s: float = 2.0) -> dict[str, Any]:
        """Spin until the node's status for the scan stamped ``stamp_s`` arrives, and return it.

        Stamps travel as integer nanoseconds, so they are compared to within 1 µs.

        Raises:
            SimError: no answer within ``timeout_s``.
        """
        start = len(self.statuses)

        def match(s: dict[str, Any]) -> bool:
            stamp = s["scan_stamp"]
            return s["trigger"] == "scan" and stamp is not None and abs(stamp - stamp_s) < 1e-6

        if not self.spin_until(lambda: any(match(s) for _, s in self.statuses[start:]), timeout_s):
            raise SimError(f"the node did not answer the scan stamped {stamp_s} in {timeout_s} s")
        return next(s for _, s in self.statuses[start:] if match(s))

    def close(self) -> None:
        """Destroy the node and shut down this endpoint's ROS context."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()  # type: ignore[no-untyped-call]  # unannotated in rclpy
        rclpy_try_shutdown(context=self.context)

    def __enter__(self) -> SimRobotEndpoint:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class ClosedLoopResult:
    """Outcome of :func:`run_closed_loop` (the dict of :meth:`as_dict` is what it returns).

    Attributes:
        outcome: "goal", "collision", "timeout" (the episode's step limit) or "wall_timeout".
        steps: control steps taken.
        final_distance_m: goal distance at the end.
        start_distance_m: goal distance at the start.
        sim_time_s: simulated time (steps × control period).
        wall_time_s: wall time of the loop (after the node connected).
        domain_id: the ROS domain used.
        obs_max_abs_diff: largest difference between the state the node built from the ROS
            messages and the simulator's own observation (0 when the two paths agree).
        latency_ms: the node's scan-received → command-published latency (p50, p99, max).
        inference_ms: the policy call's time inside the node (p50, p99, max).
        stopped_with_zero: the last command on /cmd_vel, after the node was stopped, was zero.
    """

    outcome: str
    steps: int
    final_distance_m: float
    start_distance_m: float
    sim_time_s: float
    wall_time_s: float
    domain_id: int
    obs_max_abs_diff: float
    latency_ms: dict[str, float] = field(default_factory=dict)
    inference_ms: dict[str, float] = field(default_factory=dict)
    stopped_with_zero: bool = False
    node_exit_code: int | None = None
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
            "obs_max_abs_diff": self.obs_max_abs_diff,
            "latency_ms": self.latency_ms,
            "inference_ms": self.inference_ms,
            "stopped_with_zero": self.stopped_with_zero,
            "node_exit_code": self.node_exit_code,
        }


def latency_stats(values: Sequence[float]) -> dict[str, float]:
    """n, mean, p50, p99 and max of ``values`` (empty dict for none)."""
    return percentiles(values, (50, 99)) if len(values) else {}


def closed_loop(
    model_path: str | os.PathLike[str],
    scenario: str = "easy",
    seed: int = 0,
    timeout_s: float = 60.0,
    *,
    domain_id: int | None = None,
    realtime: bool = False,
    node_params: Mapping[str, Any] | None = None,
    follow_path: bool = False,
    **sim_config: Any,
) -> ClosedLoopResult:
    """Drive the simulated robot with ``mapless node`` over localhost DDS, to the goal.

    The node runs as a subprocess (``mapless node --model MODEL``); this process runs the
    simulator and a :class:`RosEndpoint`. Each control step publishes the simulator's odometry
    and scan, waits for the node's wheel velocities for that scan, converts them back to the
    simulator's action (wheel rim speed / max wheel speed) and steps the world. Ends at the
    episode's end (goal, collision, step limit) or after ``timeout_s`` of wall time; then the
    node is stopped with SIGTERM and must publish a zero command.

    Args:
        model_path: the ONNX policy.
        scenario, seed, sim_config: passed to :func:`mapless.sim.make_env` and ``reset(seed)``.
        timeout_s: wall-clock limit for the loop.
        domain_id: ROS domain (default: random in 1..100).
        realtime: pace the loop at the control period (default: as fast as the node answers).
        node_params: extra ROS parameters for the node.
        follow_path: instead of the goal, publish an A* path from the start to the goal on
            the episode's map (:func:`mapless.sim.follow.episode_path`) on ``~/plan``; the
            node follows it with its look-ahead waypoint. ``obs_max_abs_diff`` is then not
            measured (the node's goal input is the waypoint, the simulator's the goal).

    Raises:
        SimError: the node failed to start or stopped answering.
    """
    from mapless.sim import make_env

    env = make_env(scenario, **sim_config)
    try:
        obs, info = env.reset(seed=seed)
        sim = env.sim
        sensor = sim.sensor
        robot = sim.robot
        dt = float(sim.dt)
        domain = random_domain_id() if domain_id is None else domain_id
        params: dict[str, Any] = {
            "robot_profile": str(env.config.robot),
            "mount_yaw": float(sensor.mount_yaw_rad),
            "goal_tolerance": float(env.config.goal_tolerance_m),
            "scan_frame": "base_scan",
            # the loop runs faster than real time: time-outs are in wall time
            "scan_timeout": 2.0,
            "odom_timeout": 2.0,
        }
        params.update(node_params or {})
        goal = (float(sim.goal[0, 0]), float(sim.goal[0, 1]))
        start_distance = float(info["goal_distance"])
        with SimRobotEndpoint(domain) as ep, NodeProcess(model_path, domain, params) as node:
            ep.wait_for_node(process=node)
            if follow_path:
                from mapless.sim.follow import episode_path

                path = episode_path(env)
                ep.publish_path(path)
                if ep.probe_until(lambda s: s["path"] is not None, 10.0) is None:
                    raise SimError(f"the node did not take the path\n{node.log_tail()}")
            else:
                ep.publish_goal(*goal)
                if ep.probe_until(lambda s: s["goal"] == list(goal), 10.0) is None:
                    raise SimError(f"the node did not take the goal {goal}\n{node.log_tail()}")
            outcome, steps, diff = "wall_timeout", 0, 0.0
            distance = start_distance
            answers: list[dict[str, Any]] = []
            t0 = time.monotonic()
            while time.monotonic() - t0 < timeout_s:
                if realtime:
                    time.sleep(max(0.0, t0 + steps * dt - time.monotonic()))
                x, y, yaw = (float(v) for v in sim.odom[0])
                ep.publish_odom(x, y, yaw)
                ep.spin_for(0.001)  # let odometry go first: the node acts on the latest pose
                stamp = 1.0 + steps * dt
                ep.publish_scan(
                    make_scan(
                        sim.ranges[0],
                        sensor.angle_min_rad,
                        sensor.angle_increment_rad,
                        sensor.range_min_m,
                        sensor.range_max_m,
                        frame_id="base_scan",
                        stamp_s=stamp,
                        scan_time=dt,
                    )
                )
                status = ep.wait_for_scan_answer(stamp, timeout_s=5.0)
                index = next(
                    i for i, (_, s) in enumerate(ep.statuses) if s is status
                )  # wheel messages are published 1:1 with statuses, in the same order

                def wheel_arrived(index: int = index) -> bool:
                    return len(ep.wheels) > index

                if not ep.spin_until(wheel_arrived, 5.0):
                    raise SimError(f"no wheel command for the scan stamped {stamp}")
                wheels = np.asarray(ep.wheels[index][1], dtype=np.float64)
                answers.append(status)
                if status["obs"] is not None and not follow_path:
                    diff = max(diff, float(np.max(np.abs(np.asarray(status["obs"]) - obs))))
                action = wheel_radps_to_actions(wheels, robot)
                obs, _, terminated, truncated, info = env.step(action)
                steps += 1
                distance = float(info["goal_distance"])
                if terminated or truncated:
                    outcome = Outcome.label_of(info["episode_outcome"])
                    break
            wall = time.monotonic() - t0
            n_before = len(ep.commands)
            code = node.stop(signal.SIGTERM)
            ep.spin_until(lambda: len(ep.commands) > n_before, 2.0)
            stopped = len(ep.commands) > n_before and ep.commands[-1][1:] == (0.0, 0.0)
        latencies = [float(s["latency_ms"]) for s in answers if s["latency_ms"] is not None]
        inference = [float(s["inference_ms"]) for s in answers if s["state"] == "running"]
        return ClosedLoopResult(
            outcome=outcome,
            steps=steps,
            final_distance_m=distance,
            start_distance_m=start_distance,
            sim_time_s=steps * dt,
            wall_time_s=wall,
            domain_id=domain,
            obs_max_abs_diff=diff,
            latency_ms=latency_stats(latencies),
            inference_ms=latency_stats(inference),
            stopped_with_zero=stopped,
            node_exit_code=code,
            statuses=answers,
        )
    finally:
        env.close()


def run_closed_loop(
    model_path: str | os.PathLike[str],
    scenario: str = "easy",
    seed: int = 0,
    timeout_s: float = 60.0,
    **kwargs: Any,
) -> dict[str, Any]:
    """:func:`closed_loop` for ``make demo``: returns the summary dict (outcome, steps,
    final_distance, start_distance, sim_time_s, wall_time_s, latency_ms, ...)."""
    return closed_loop(model_path, scenario, seed, timeout_s, **kwargs).as_dict()


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mapless.sim.ros_bridge --model POLICY.onnx [--scenario paper] ...``:
    one closed-loop episode (simulator ↔ ``mapless node`` over DDS), summary as JSON."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m mapless.sim.ros_bridge", description=main.__doc__
    )
    parser.add_argument("--model", required=True, help="ONNX policy for the node")
    parser.add_argument("--scenario", default="easy", help="simulator scenario (default: easy)")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")
    parser.add_argument("--timeout", type=float, default=60.0, help="wall-clock limit, s")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS domain (default: random)")
    parser.add_argument(
        "--realtime", action="store_true", help="pace the loop at the control period"
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        result = run_closed_loop(
            args.model,
            args.scenario,
            args.seed,
            args.timeout,
            domain_id=args.domain_id,
            realtime=args.realtime,
        )
    except SimError as exc:
        sys.stderr.write(f"ros_bridge: error: {exc}\n")
        return 2
    print(json.dumps(result, indent=2))
    return 0 if result["outcome"] == "goal" else 1


__all__ = [
    "LOCALHOST_ENV",
    "ClosedLoopResult",
    "NodeProcess",
    "SimRobotEndpoint",
    "closed_loop",
    "latency_stats",
    "main",
    "make_scan",
    "random_domain_id",
    "run_closed_loop",
]

if __name__ == "__main__":
    raise SystemExit(main())
