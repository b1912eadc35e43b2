"""The floor of ``mapless bench node``: a bare rclpy relay, scan in -> Twist out.

``python -m mapless.bench.relay [--executor single|events|multi]`` subscribes to ``scan``
(sensor-data QoS, as the node) and publishes a ``geometry_msgs/Twist`` on ``cmd_vel``
(reliable, depth 10, as the node) for every scan, doing nothing else. Run in its own process
under the same DDS as the node, it is what any rclpy node pays per scan for the middleware,
the executor and the Python callback.
"""

from __future__ import annotations

import argparse
import signal
from types import FrameType
from typing import Any

import rclpy
import rclpy.utilities
from geometry_msgs.msg import Twist
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import LaserScan


class Relay(Node):  # type: ignore[misc]
    """Answers every LaserScan with a Twist."""

    def __init__(self) -> None:
        super().__init__("relay")
        reliable = QoSProfile(  # type: ignore[no-untyped-call]
            depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
        )
        self.pub = self.create_publisher(Twist, "cmd_vel", reliable)
        self.create_subscription(LaserScan, "scan", self.on_scan, qos_profile_sensor_data)

    def on_scan(self, msg: LaserScan) -> None:
        twist = Twist()
        twist.linear.x = 0.1
        self.pub.publish(twist)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mapless.bench.relay")
    parser.add_argument("--executor", default="single", choices=("single", "events", "multi"))
    args, ros_args = parser.parse_known_args(argv)
    rclpy.init(args=["relay", *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    stop: list[int] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.append(signum)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    from mapless.runtime.ros.cli import make_executor

    node = Relay()
    executor: Any = make_executor(args.executor)
    executor.add_node(node)
    try:
        while not stop:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()  # type: ignore[no-untyped-call]
        rclpy.utilities.try_shutdown()  # type: ignore[no-untyped-call]
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
