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
import os
import sys
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from mapless.bench.latency import make_scans, stats_us
from mapless.runtime.ros.launch import NodeProcess, random_domain_id
from mapless.sim.ros_bridge import SimRobotEndpoint, make_scan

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
    with NodeProcess(model, domain, params) as node, SimRobotEndpoint(domain) as endpoint:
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


def _stats(values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    a = np.asarray(values, dtype=np.float64)
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "n": float(a.size),
    }


def measure_node_latency(
    model_path: str | os.PathLike[str],
    n_scans: int = 300,
    rate_hz: float = 5.0,
    *,
    domain_id: int | None = None,
    seed: int = 0,
    node_params: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The node's latency at a LiDAR's rate, over localhost DDS.

    Publishes odometry and a random 360-beam LDS-01-shaped scan ``n_scans`` times at
    ``rate_hz`` (the node idles in between, as on a robot), with a goal far away so that the
    policy runs on every scan.

    Returns:
        ``latency_ms`` (inside the node: scan received → command published), ``inference_ms``
        (the policy call) and ``round_trip_ms`` (this process publishes the scan → receives
        the node's status, i.e. including DDS both ways), each as p50/p99/max/n; plus
        ``running`` (how many answers ran the policy), ``n_scans``, ``rate_hz``.
    """
    rng = np.random.default_rng(seed)
    domain = random_domain_id() if domain_id is None else domain_id
    params: dict[str, Any] = {"goal_x": 30.0, "goal_y": 10.0, **(node_params or {})}
    increment = 2 * math.pi / 360
    answers: list[dict[str, Any]] = []
    round_trip: list[float] = []
    with SimRobotEndpoint(domain) as ep, NodeProcess(model_path, domain, params) as node:
        ep.wait_for_node(process=node)
        period = 1.0 / rate_hz
        t_next = time.monotonic() + period
        for k in range(n_scans):
            ep.spin_for(max(0.0, t_next - time.monotonic()))
            t_next += period
            ranges = rng.uniform(0.15, 3.5, 360)
            ranges[rng.random(360) < 0.1] = np.inf
            ep.publish_odom(0.0, 0.0, 0.0)
            stamp = 1.0 + k
            scan = make_scan(ranges, 0.0, increment, 0.12, 3.5, stamp_s=stamp)
            start = len(ep.statuses)
            t_pub = time.monotonic()
            ep.publish_scan(scan)
            status = ep.wait_for_scan_answer(stamp, timeout_s=2.0)
            t_recv = next(t for t, s in ep.statuses[start:] if s is status)
            round_trip.append(1000.0 * (t_recv - t_pub))
            answers.append(status)
    running = [s for s in answers if s["state"] == "running"]
    return {
        "latency_ms": _stats([float(s["latency_ms"]) for s in answers]),
        "inference_ms": _stats([float(s["inference_ms"]) for s in running]),
        "round_trip_ms": _stats(round_trip),
        "running": len(running),
        "n_scans": n_scans,
        "rate_hz": rate_hz,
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
