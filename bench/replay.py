"""``mapless bench replay``: bag-replay throughput, scans per second, end to end.

Writes a synthetic ROS 2 bag (sqlite3, written with rosbags) of a robot in a room: 360-beam
LaserScans at 5 Hz with odometry and recorded cmd_vel at the same rate, then measures

* ``read_raw``: rosbags alone iterating the bag's messages (the floor, for scale);
* ``read_decode``: reading and decoding the scans;
* ``replay_core``: :func:`~mapless.runtime.replay.replay_bag` writing steps.csv and
  summary.json (no plots, no output bag);
* ``replay_bag``: the same plus the MCAP output bag;
* ``replay_full``: every output (MCAP bag and PNG plots).

Each is reported as scans/s (bag scans divided by wall time). The policy is the shipped
``train/pretrained/policy.onnx`` unless ``--model`` names another; without either, a numpy
stand-in with the same interface is used and the result says so.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import platform
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.runtime.assets import policy_onnx
from mapless.runtime.contract import Contract
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.replay import LASER_SCAN, ODOMETRY, TWIST, ReplayOptions, open_bag, replay_bag
from mapless.runtime.version import __version__, git_commit

logger = logging.getLogger(__name__)

DEFAULT_MODEL = policy_onnx()  # the shipped policy (a copy of train/pretrained/policy.onnx)


class NumpyStandIn:
    """A fixed linear+tanh policy in numpy: used only when no ONNX policy exists."""

    def __init__(self) -> None:
        rng = np.random.default_rng(0)
        self.w = rng.normal(0.0, 0.3, size=(14, 2)).astype(np.float32)

    def act(self, state: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        out: npt.NDArray[np.float32] = np.tanh(state @ self.w)
        return out


def write_bench_bag(path: Path, n_scans: int, beams: int = 360, seed: int = 0) -> Path:
    """A synthetic sqlite3 bag: ``n_scans`` scans (5 Hz), odometry and cmd_vel at 5 Hz."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    t = store.types
    rng = np.random.default_rng(seed)
    angles = np.arange(beams) * (2 * math.pi / beams)
    t0 = 1_700_000_000_000_000_000
    period = 200_000_000

    def header(t_ns: int, frame: str) -> Any:
        stamp = t["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    vec = t["geometry_msgs/msg/Vector3"]
    with Writer(path, version=9) as writer:
        scan_c = writer.add_connection("/scan", LASER_SCAN, typestore=store)
        odom_c = writer.add_connection("/odom", ODOMETRY, typestore=store)
        cmd_c = writer.add_connection("/cmd_vel", TWIST, typestore=store)
        x = y = yaw = 0.0
        for k in range(n_scans):
            ts = t0 + k * period
            # A 4 m x 3 m room seen from a pose that wanders; ~10% dropouts (+inf).
            cx, cy = 2.0 + 0.5 * math.sin(k / 50), 1.5 + 0.4 * math.cos(k / 70)
            c, s = np.cos(angles + yaw), np.sin(angles + yaw)
            with np.errstate(divide="ignore"):
                dx = np.where(c > 0, (4.0 - cx) / c, -cx / c)
                dy = np.where(s > 0, (3.0 - cy) / s, -cy / s)
            ranges = np.minimum(np.abs(dx), np.abs(dy)).astype(np.float32)
            ranges += rng.normal(0, 0.01, beams).astype(np.float32)
            ranges[rng.random(beams) < 0.1] = np.inf
            ranges[ranges > 3.5] = np.inf
            scan = t[LASER_SCAN](
                header=header(ts, "base_scan"),
                angle_min=0.0,
                angle_max=float(angles[-1]),
                angle_increment=2 * math.pi / beams,
                time_increment=0.0,
                scan_time=0.2,
                range_min=0.12,
                range_max=3.5,
                ranges=ranges,
                intensities=np.zeros(0, dtype=np.float32),
            )
            writer.write(scan_c, ts + 3_000_000, store.serialize_cdr(scan, LASER_SCAN))
            yaw = 0.3 * math.sin(k / 40)
            x, y = x + 0.01 * math.cos(yaw), y + 0.01 * math.sin(yaw)
            pose = t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](
                    x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
                ),
            )
            zero = t["geometry_msgs/msg/Twist"](
                linear=vec(x=0.0, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)
            )
            odom = t[ODOMETRY](
                header=header(ts, "odom"),
                child_frame_id="base_footprint",
                pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                twist=t["geometry_msgs/msg/TwistWithCovariance"](
                    twist=zero, covariance=np.zeros(36)
                ),
            )
            writer.write(odom_c, ts, store.serialize_cdr(odom, ODOMETRY))
            cmd = t[TWIST](
                linear=vec(x=0.1, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.3 * math.cos(k / 40))
            )
            writer.write(cmd_c, ts + 10_000_000, store.serialize_cdr(cmd, TWIST))
    return path


def _time_read(bag: Path, decode: bool) -> tuple[float, int, int]:
    t0 = time.perf_counter()
    n_msgs = n_scans = 0
    with open_bag(bag) as reader:
        scans = [c for c in reader.connections if c.msgtype == LASER_SCAN]
        conns = scans if decode else reader.connections
        for conn, _, raw in reader.messages(connections=conns):
            n_msgs += 1
            if conn.msgtype == LASER_SCAN:
                n_scans += 1
                if decode:
                    reader.deserialize(raw, conn.msgtype)
    return time.perf_counter() - t0, n_msgs, n_scans


def run_bench(
    n_scans: int = 20_000, model: Path | None = None, repeats: int = 3, beams: int = 360
) -> dict[str, Any]:
    """Measure replay throughput on a synthetic bag; returns the result record."""
    model_path = model if model is not None else (DEFAULT_MODEL if DEFAULT_MODEL.exists() else None)
    policy: Any
    contract = Contract()
    if model_path is not None:
        from mapless.runtime.onnx_policy import OnnxPolicy

        policy = OnnxPolicy(model_path, contract=contract)
        model_desc = str(model_path)
    else:
        policy = NumpyStandIn()
        model_desc = "numpy stand-in (no ONNX policy found at train/pretrained/policy.onnx)"
        logger.warning("no ONNX policy: timing with a numpy stand-in policy")
    work = Path(tempfile.mkdtemp(prefix="mapless-bench-replay-"))
    try:
        bag = write_bench_bag(work / "bench_bag", n_scans, beams)
        results: dict[str, list[float]] = {
            "read_raw": [],
            "read_decode": [],
            "replay_core": [],
            "replay_bag": [],
            "replay_full": [],
        }
        cpu: dict[str, list[float]] = {k: [] for k in results}
        msgs_per_s: list[float] = []

        def timed(stage: str, fn: Any) -> Any:
            w0, c0 = time.perf_counter(), time.process_time()
            value = fn()
            results[stage].append(n_scans / (time.perf_counter() - w0))
            cpu[stage].append(n_scans / max(time.process_time() - c0, 1e-9))
            return value

        for r in range(repeats):
            n_msgs = timed("read_raw", lambda: _time_read(bag, decode=False))[1]
            msgs_per_s.append(n_msgs * results["read_raw"][-1] / n_scans)
            timed("read_decode", lambda: _time_read(bag, decode=True))
            for stage, options in (
                ("replay_core", ReplayOptions(plots=False, write_bag=False, goal=(5.0, 0.0))),
                ("replay_bag", ReplayOptions(plots=False, goal=(5.0, 0.0))),
                ("replay_full", ReplayOptions(goal=(5.0, 0.0))),
            ):
                out = work / f"{stage}{r}"
                summary = timed(
                    stage, lambda o=options, d=out: replay_bag(bag, policy, d, o, contract)
                )
                assert summary["n_scans"] == n_scans
                shutil.rmtree(out, ignore_errors=True)
        return {
            "benchmark": "replay",
            "command": f"mapless bench replay --scans {n_scans} --repeats {repeats}"
            + (f" --model {model}" if model is not None else ""),
            "scans": n_scans,
            "beams": beams,
            "messages_in_bag": n_scans * 3,
            "model": model_desc,
            "policy_steps": summary["n_policy_steps"],
            "inference_us_p50": summary["inference_us"]["p50"],
            "repeats": repeats,
            "scans_per_s_best": {k: max(v) for k, v in results.items()},
            "scans_per_s_all": results,
            "scans_per_cpu_s_best": {k: max(v) for k, v in cpu.items()},
            "scans_per_cpu_s_all": cpu,
            "load_average_1min_at_end": _loadavg(),
            "rosbags_raw_messages_per_s_best": max(msgs_per_s),
            "target_scans_per_s": 20_000,
            "machine": {
                "cpus": _cpus(),
                "platform": platform.platform(),
                "python": platform.python_version(),
            },
            "mapless_version": __version__,
            "git_commit": git_commit(),
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _loadavg() -> float | None:
    import os

    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 0


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the benchmark's options."""
    parser.add_argument("--scans", type=int, default=20_000, help="scans in the synthetic bag")
    parser.add_argument("--beams", type=int, default=360, help="beams per scan")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    parser.add_argument("--model", type=Path, help="ONNX policy (default: the shipped one)")
    parser.add_argument("--out", type=Path, help="write the result as JSON here")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print scans/s per stage."""
    if args.scans < 10 or args.repeats < 1 or args.beams < 10:
        raise MaplessRuntimeError("--scans and --beams must be >= 10, --repeats >= 1")
    result = run_bench(args.scans, args.model, args.repeats, args.beams)
    best = result["scans_per_s_best"]
    print(
        f"replay benchmark: {result['scans']} scans x {result['beams']} beams, "
        f"model {result['model']}, best of {result['repeats']}"
    )
    print(f"  rosbags raw read       {result['rosbags_raw_messages_per_s_best']:>10,.0f} msgs/s")
    for key, label in (
        ("read_raw", "rosbags raw read, all"),
        ("read_decode", "read + rosbags decode"),
        ("replay_core", "replay (csv+json)"),
        ("replay_bag", "replay (+MCAP bag)"),
        ("replay_full", "replay (all outputs)"),
    ):
        per_cpu = result["scans_per_cpu_s_best"][key]
        print(f"  {label:<22} {best[key]:>10,.0f} scans/s  ({per_cpu:>9,.0f} per CPU-second)")
    print(f"  target                 {result['target_scans_per_s']:>10,} scans/s (replay core)")
    print(f"  load average (1 min)   {result['load_average_1min_at_end']}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
        print(f"  written to {args.out}")
    return 0
