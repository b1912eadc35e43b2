"""ROS 2 side of ``mapless bench latency``: the node's end-to-end latency over localhost DDS.

``python -m mapless.bench.node_latency --model POLICY.onnx [--scans 2000] [--rate 50]``
starts ``mapless node`` in its own process (:class:`mapless.sim.ros_bridge.NodeProcess`) and,
in this process, a publisher/subscriber (:class:`mapless.sim.ros_bridge.RosEndpoint`). For each
scan it publishes fresh odometry, 3 ms later the LaserScan, and waits for the node's command on
``/cmd_vel``: the end-to-end latency is the time from just before ``publish(scan)`` to the
command's subscription callback here (both ``time.monotonic``), so it includes DDS both ways,
the node's executor and the whole :class:`~mapless.runtime.controller.Controller` step. The
node's own ``latency_ms`` (scan callback → command published) comes from its status topic.

Scans are paced at ``--rate`` Hz (one outstanding scan at a time). Prints one JSON object.
It lives outside ``mapless.runtime`` because only ``runtime/ros_node.py`` may import rclpy there.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from typing import Any

import numpy as np

from mapless.bench.latency import make_scans, stats_us
from mapless.sim.ros_bridge import NodeProcess, RosEndpoint, make_scan, random_domain_id

logger = logging.getLogger(__name__)


def measure_node(
    model: str, scans: int = 2_000, rate_hz: float = 50.0, warmup: int = 50, beams: int = 360
) -> dict[str, Any]:
    """End-to-end latency of ``mapless node --model model`` over ``scans`` scans."""
    domain = random_domain_id()
    params = {"goal_x": 3.0, "goal_y": 2.0, "odom_timeout": 5.0, "scan_timeout": 5.0}
    messages = [
        make_scan(s.ranges, s.angle_min, s.angle_increment, s.range_min, s.range_max)
        for s in make_scans(beams, count=64)
    ]
    period = 1.0 / rate_hz
    e2e = np.empty(scans)
    inside = np.empty(scans)
    not_running = 0
    lost = 0
    with NodeProcess(model, domain, params) as node, RosEndpoint(domain) as endpoint:
        endpoint.wait_for_node(60.0, node)
        endpoint.publish_odom(0.0, 0.0, 0.0)
        endpoint.spin_for(0.2)
        next_time = time.monotonic()
        i = 0
        done = 0
        while done < scans:
            next_time += period
            msg = messages[i % len(messages)]
            stamp = 1.0 + 0.001 * i
            msg.header.stamp.sec = math.floor(stamp)
            msg.header.stamp.nanosec = round((stamp - math.floor(stamp)) * 1e9)
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            endpoint.publish_odom(0.01 * (i % 7), -0.01 * (i % 5), 0.05 * (i % 11))
            # let the node take the odometry first: on a robot it arrives on its own, so its
            # callback is not part of the scan's latency
            endpoint.spin_for(min(0.003, 0.2 * period))
            n_commands = len(endpoint.commands)
            t0 = time.monotonic()
            endpoint.publish_scan(msg)

            def answered(n: int = n_commands) -> bool:
                return len(endpoint.commands) > n

            got = endpoint.spin_until(answered, 2.0)
            if not got:
                lost += 1
                if lost > 20:
                    raise RuntimeError(f"the node stopped answering scans:\n{node.log_tail()}")
                i += 1
                continue
            t_cmd = endpoint.commands[n_commands][0]
            status = endpoint.wait_for_scan_answer(stamp, 2.0)
            if i >= warmup:
                e2e[done] = t_cmd - t0
                inside[done] = float(status.get("latency_ms") or math.nan) / 1000.0
                if status["state"] != "running":
                    not_running += 1
                done += 1
            i += 1
            remaining = next_time - time.monotonic()
            if remaining > 0:
                time.sleep(remaining)
            else:
                next_time = time.monotonic()
    e2e_stats = stats_us(e2e * 1e9)
    inside_stats = stats_us(inside[np.isfinite(inside)] * 1e9)
    return {
        "scans": scans,
        "warmup": warmup,
        "rate_hz": rate_hz,
        "beams": beams,
        "lost": lost,
        "not_running": not_running,
        "e2e_ms": {k: (v / 1000.0 if k != "n" else v) for k, v in e2e_stats.items()},
        "node_internal_ms": {k: (v / 1000.0 if k != "n" else v) for k, v in inside_stats.items()},
        "what": "publish(LaserScan) in the benchmark process -> mapless node process (own "
        "process, onnxruntime 1 thread) -> /cmd_vel subscription callback in the benchmark "
        "process; localhost DDS, sensor-data QoS for scans, reliable for commands",
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mapless.bench.node_latency")
    parser.add_argument("--model", required=True)
    parser.add_argument("--scans", type=int, default=2_000)
    parser.add_argument("--rate", type=float, default=50.0)
    parser.add_argument("--beams", type=int, default=360)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    print(json.dumps(measure_node(args.model, args.scans, args.rate, beams=args.beams)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
