"""``mapless bench node``: scan published -> /cmd_vel received, node vs a bare rclpy relay.

The ratio benchmark (issue 13): this process publishes LaserScans at 20 Hz and times each
until its command arrives, over localhost DDS, for

* ``mapless node`` in its own process, once per executor asked for (``--executors``), with a
  far goal so that the policy runs on every scan;
* a bare rclpy relay (:mod:`mapless.bench.relay`, own process: subscribe scan -> publish
  Twist), the floor any rclpy node pays: once with rclpy's default SingleThreadedExecutor
  (``relay``) and once with every other executor the node is measured with
  (``relay_events``, ...).

Every process is namespaced, so all run side by side on one domain and idle between their
blocks; the blocks are interleaved (relay, node, relay, node, ...) and each target's p50/p99 is
the median over its blocks. The node and the relay are pinned to one core, this process to the
other (``taskset``). The ratio node p99 / relay p99, with the relay spinning the node's
executor class (``ratios``; ``ratios_to_single_relay`` against the default relay), is the
target (<= 1.5). It also times, in this process, the message conversion the node does
(``ranges`` through the buffer protocol) against a per-beam loop.

``python -m mapless.bench.node_latency --model POLICY.onnx [--scans 2000] [--rate 50]`` is the
older end-to-end measurement that ``mapless bench latency`` runs (one JSON line).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shutil
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mapless.bench.latency import make_scans, stats_us
from mapless.bench.machine import cpu_model
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.ros.launch import NodeProcess, random_domain_id
from mapless.runtime.stats import percentiles
from mapless.sim.ros_bridge import SimRobotEndpoint, latency_stats, make_scan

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
        # a first pose before the first scan, as measure_node does: odometry and scan travel
        # on separate topics, so a scan right behind the very first odometry can overtake it
        # on a loaded machine (then the node rightly answers no_odometry)
        ep.publish_odom(0.0, 0.0, 0.0)
        ep.spin_for(0.2)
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
        "latency_ms": latency_stats([float(s["latency_ms"]) for s in answers]),
        "inference_ms": latency_stats([float(s["inference_ms"]) for s in running]),
        "round_trip_ms": latency_stats(round_trip),
        "running": len(running),
        "n_scans": n_scans,
        "rate_hz": rate_hz,
    }


# --------------------------------------------------------------------------- mapless bench node


@dataclass
class _Target:
    """One process under test: its namespace, process, and this side's pub/sub."""

    name: str
    namespace: str
    process: NodeProcess
    scan_pub: Any = None
    odom_pub: Any = None
    cmd_sub: Any = None
    arrivals: list[float] = field(default_factory=list)
    blocks: list[dict[str, float]] = field(default_factory=list)
    lost: int = 0

    def on_command(self, msg: Any) -> None:
        self.arrivals.append(time.monotonic())


def _pinned(command: list[str], core: int | None) -> list[str]:
    return (
        ["taskset", "-c", str(core), *command]
        if core is not None and shutil.which("taskset")
        else command
    )


def conversion_timings(beams: int = 360, repeats: int = 2_000) -> dict[str, float]:
    """Per-message cost (µs) of reading ``ranges`` as float32 numpy: what the node does (the
    array.array rclpy gives, through the buffer protocol), ``np.frombuffer``, and a per-beam
    Python loop."""
    scan = make_scans(beams, count=1)[0]
    msg = make_scan(
        scan.ranges, scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max
    )

    def per_call(fn: Any) -> float:
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn()
        return 1e6 * (time.perf_counter() - t0) / repeats

    return {
        "buffer_protocol_us": per_call(lambda: np.asarray(msg.ranges, dtype=np.float32)),
        "frombuffer_us": per_call(lambda: np.frombuffer(msg.ranges, dtype=np.float32)),
        "python_list_us": per_call(lambda: np.array([float(r) for r in msg.ranges], np.float32)),
    }


def bench_node(
    model: str | os.PathLike[str],
    *,
    executors: tuple[str, ...] = ("single", "events"),
    scans_per_block: int = 100,
    blocks: int = 5,
    rate_hz: float = 20.0,
    beams: int = 360,
    cores: tuple[int, int] | None = (0, 1),
) -> dict[str, Any]:
    """Interleaved blocks of scans to the node (per executor) and to the relay; see module doc.

    Returns the medians over blocks per target (``p50_ms``, ``p99_ms``), the ratios to the
    relay, the block values, the conversion timings, the CPU and the load.
    """
    import rclpy
    import rclpy.utilities
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import LaserScan

    from mapless.runtime.ros.launch import LOCALHOST_ENV, node_command

    for key, value in LOCALHOST_ENV.items():
        os.environ.setdefault(key, value)
    domain = random_domain_id()
    load_start = os.getloadavg()[0]
    bench_core, target_core = cores if cores is not None else (None, None)
    params = {"goal_x": 30.0, "goal_y": 10.0, "odom_timeout": 10.0, "scan_timeout": 10.0}
    targets: list[_Target] = []
    try:
        # The relay spins rclpy's default SingleThreadedExecutor ("relay", what a bare
        # rclpy.spin node gets) and, for every other executor the node is measured with, that
        # executor too ("relay_events", ...): each node is judged against the relay that
        # spins the same executor class.
        for kind in relay_kinds(executors):
            name = same_executor_relay(kind)
            relay_cmd = [
                sys.executable,
                "-m",
                "mapless.bench.relay",
                "--executor",
                kind,
                "--ros-args",
                "-r",
                f"__ns:=/bench_{name}",
            ]
            targets.append(
                _Target(
                    name,
                    f"bench_{name}",
                    NodeProcess(None, domain, command=_pinned(relay_cmd, target_core)),
                )
            )
        for kind in executors:
            cmd = node_command(
                model, {**params, "executor": kind}, ros_args=("-r", f"__ns:=/bench_{kind}")
            )
            targets.append(
                _Target(
                    f"node_{kind}",
                    f"bench_{kind}",
                    NodeProcess(None, domain, command=_pinned(cmd, target_core)),
                )
            )
        context = Context()
        rclpy.init(
            context=context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO
        )
        node = Node("bench_node", context=context)
        spinner = SingleThreadedExecutor(context=context)
        spinner.add_node(node)
        reliable = QoSProfile(  # type: ignore[no-untyped-call]
            depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
        )
        for t in targets:
            t.scan_pub = node.create_publisher(
                LaserScan, f"/{t.namespace}/scan", qos_profile_sensor_data
            )
            t.odom_pub = node.create_publisher(Odometry, f"/{t.namespace}/odom", reliable)
            t.cmd_sub = node.create_subscription(
                Twist,
                f"/{t.namespace}/cmd_vel",
                t.on_command,
                reliable,
            )

        def spin_until(predicate: Any, timeout_s: float) -> bool:
            end = time.monotonic() + timeout_s
            while not predicate():
                if time.monotonic() > end:
                    return False
                spinner.spin_once(timeout_sec=0.005)
            return True

        def matched(t: _Target) -> bool:
            if t.process.poll() is not None:
                raise MaplessRuntimeError(f"{t.name} exited:\n{t.process.log_tail()}")
            subscribed = int(t.scan_pub.get_subscription_count()) > 0
            return subscribed and int(t.cmd_sub.get_publisher_count()) > 0

        if not spin_until(lambda: all(matched(t) for t in targets), 60.0):
            raise MaplessRuntimeError("the node or the relay did not connect within 60 s")
        if bench_core is not None and hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, {bench_core})
        messages = [
            make_scan(s.ranges, s.angle_min, s.angle_increment, s.range_min, s.range_max)
            for s in make_scans(beams, count=64)
        ]
        odom = Odometry()
        odom.header.frame_id = "odom"
        odom.pose.pose.orientation.w = 1.0
        period = 1.0 / rate_hz

        def block(t: _Target, n: int, record: bool) -> None:
            samples: list[float] = []
            next_time = time.monotonic()
            for i in range(n):
                if i % 20 == 0:
                    t.odom_pub.publish(odom)
                    spinner.spin_once(timeout_sec=0.002)
                msg = messages[i % len(messages)]
                count = len(t.arrivals)
                t0 = time.monotonic()
                t.scan_pub.publish(msg)
                if spin_until(lambda count=count: len(t.arrivals) > count, 1.0):
                    samples.append(t.arrivals[count] - t0)
                elif record:  # a best-effort scan lost in warm-up is discovery, not the target
                    t.lost += 1
                next_time += period
                spin_until(lambda due=next_time: time.monotonic() >= due, period)
            if record and samples:
                ms = percentiles(samples, (50, 99), scale=1000.0)
                t.blocks.append({"p50_ms": ms["p50"], "p99_ms": ms["p99"], "n": len(samples)})

        for t in targets:  # warm-up: connections, first-call costs, the node's first pose
            block(t, 20, record=False)
        for b in range(blocks):
            order = targets if b % 2 == 0 else targets[::-1]
            for t in order:
                block(t, scans_per_block, record=True)
        spinner.shutdown(timeout_sec=1.0)
        node.destroy_node()  # type: ignore[no-untyped-call]
        rclpy.utilities.try_shutdown(context=context)  # type: ignore[no-untyped-call]
    finally:
        for t in targets:
            t.process.stop()
    result: dict[str, Any] = {
        "what": "scan published in the benchmark process -> Twist on cmd_vel received there; "
        "localhost DDS; node and relay in their own processes",
        "rate_hz": rate_hz,
        "beams": beams,
        "scans_per_block": scans_per_block,
        "blocks": blocks,
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "pinned": cores is not None and shutil.which("taskset") is not None,
        "load_average_1min": {"start": load_start, "end": os.getloadavg()[0]},
        "targets": {},
        "conversion": conversion_timings(beams),
    }
    for t in targets:
        result["targets"][t.name] = {
            "p50_ms": float(np.median([b["p50_ms"] for b in t.blocks])) if t.blocks else math.nan,
            "p99_ms": float(np.median([b["p99_ms"] for b in t.blocks])) if t.blocks else math.nan,
            "lost": t.lost,
            "blocks": t.blocks,
        }

    def ratio(name: str, relay_name: str) -> dict[str, float]:
        r, relay = result["targets"][name], result["targets"][relay_name]
        return {"p50": r["p50_ms"] / relay["p50_ms"], "p99": r["p99_ms"] / relay["p99_ms"]}

    nodes = [name for name in result["targets"] if name.startswith("node_")]
    # the target: each node against the relay with the same executor class
    result["ratios"] = {name: ratio(name, same_executor_relay(name[5:])) for name in nodes}
    result["ratios_to_single_relay"] = {name: ratio(name, "relay") for name in nodes}
    result["target_p99_ratio"] = 1.5
    return result


def relay_kinds(executors: tuple[str, ...]) -> list[str]:
    """The relay's executors: always ``single`` (rclpy's default), then each other one the
    node is measured with."""
    return ["single", *(kind for kind in dict.fromkeys(executors) if kind != "single")]


def same_executor_relay(kind: str) -> str:
    """The target name of the relay spinning executor ``kind``."""
    return "relay" if kind == "single" else f"relay_{kind}"


def configure(parser: argparse.ArgumentParser) -> None:
    """Options of ``mapless bench node``."""
    parser.add_argument("--model", type=Path, help="ONNX policy (default: the shipped one)")
    parser.add_argument(
        "--executors", default="single,events", help="node executors to measure (comma list)"
    )
    parser.add_argument("--scans", type=int, default=100, help="scans per block (default 100)")
    parser.add_argument("--blocks", type=int, default=5, help="blocks per target (default 5)")
    parser.add_argument("--rate", type=float, default=20.0, help="scan rate, Hz (default 20)")
    parser.add_argument("--no-pin", action="store_true", help="do not pin with taskset")
    parser.add_argument("--out", type=Path, help="write the result as JSON here")


def run(args: argparse.Namespace) -> int:
    """``mapless bench node``: print both latencies and the ratios, write JSON."""
    from mapless.runtime.assets import policy_onnx

    model = args.model or policy_onnx()
    if not Path(model).is_file():
        raise MaplessRuntimeError(f"{model}: no such policy file (pass --model POLICY.onnx)")
    if args.scans < 10 or args.blocks < 1:
        raise MaplessRuntimeError("--scans must be >= 10 and --blocks >= 1")
    executors = tuple(e.strip() for e in args.executors.split(",") if e.strip())
    result = bench_node(
        model,
        executors=executors,
        scans_per_block=args.scans,
        blocks=args.blocks,
        rate_hz=args.rate,
        cores=None if args.no_pin else (0, 1),
    )
    print(
        f"node benchmark: {args.blocks} interleaved blocks x {args.scans} scans at "
        f"{args.rate:g} Hz, {result['cpu']}, load {result['load_average_1min']}"
    )
    for name, r in result["targets"].items():
        ratio = result["ratios"].get(name)
        tail = (
            f"  vs {same_executor_relay(name[5:])}: p50 {ratio['p50']:.2f}x  "
            f"p99 {ratio['p99']:.2f}x"
            if ratio
            else ""
        )
        print(
            f"  {name:<12} p50 {r['p50_ms']:7.3f} ms  p99 {r['p99_ms']:7.3f} ms  "
            f"lost {r['lost']}{tail}"
        )
    for name, ratio in result["ratios_to_single_relay"].items():
        print(f"  {name} vs relay (single): p50 {ratio['p50']:.2f}x  p99 {ratio['p99']:.2f}x")
    conv = result["conversion"]
    print(
        f"  ranges -> numpy: buffer protocol (the node) {conv['buffer_protocol_us']:.1f} us, "
        f"np.frombuffer {conv['frombuffer_us']:.1f} us, per-beam loop "
        f"{conv['python_list_us']:.1f} us"
    )
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
        print(f"  written to {args.out}")
    return 0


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
