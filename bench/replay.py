"""``mapless bench replay``: end-to-end replay speed as a ratio to rosbags' own read + decode.

The bag (default): the real Hokuyo recording in ../shared/data/bags (1,265 scans of 512
beams, ROS 1) repeated to ``--scans`` scans (40,000 by default) in one ROS 1 bag, the raw
message bytes copied with recording times shifted. Without the shared data (or with
``--synthetic``) a generated ROS 2 sqlite3 bag of a robot in a room (360-beam scans with
odometry and recorded commands at 5 Hz) is used instead.

In the same run, each repeat measures, in fresh processes pinned to one core with ``taskset``
(when available), in alternating order:

* ``floor``: rosbags alone, reading every LaserScan of the bag and deserializing it with
  rosbags' own deserializer; the rate counts only that loop (its interpreter start-up and
  imports are left out, which favours the floor);
* ``mapless``: ``mapless replay BAG --model M --out DIR --no-plots --no-bag`` as a user runs
  it, timed from process start to exit: interpreter start-up, imports, policy load, every
  scan through the controller, steps.csv and summary.json.

Both run with Python's bytecode cache (as an installed package has it), in the work folder
(``PYTHONPYCACHEPREFIX``), after one untimed warm-up run of each.

It prints and writes to JSON the medians and the ratio ``mapless / floor`` (scans per second);
the target is at least 0.5.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from mapless.bench.machine import cpu_model
from mapless.runtime.assets import policy_onnx
from mapless.runtime.data import SHARED_BAGS, find_shared_data
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.replay import (
    LASER_SCAN,
    ODOMETRY,
    TWIST,
    open_bag,
)
from mapless.runtime.version import __version__, git_commit

logger = logging.getLogger(__name__)

DEFAULT_MODEL = policy_onnx()  # the shipped policy (a copy of train/pretrained/policy.onnx)
#: The real recording the default bench bag repeats (ROS 1, 1,265 Hokuyo scans).
_SHARED = find_shared_data() or Path("shared-data-missing")
HOKUYO_BAG = _SHARED / SHARED_BAGS["hokuyo"]
#: The ratio the issue asks for: mapless end to end >= half of rosbags' read + decode rate.
TARGET_RATIO = 0.5

#: The floor, run as ``python -c FLOOR_SCRIPT BAG``: prints the number of scans and the
#: seconds the read + deserialize loop took (imports and opening excluded).
FLOOR_SCRIPT = """
import sys, time
from pathlib import Path
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
with AnyReader([Path(sys.argv[1])], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
    conns = [c for c in r.connections if c.msgtype == "sensor_msgs/msg/LaserScan"]
    deserialize = r.deserialize
    n = 0
    t0 = time.perf_counter()
    for c, _, raw in r.messages(connections=conns):
        deserialize(raw, c.msgtype)
        n += 1
    dt = time.perf_counter() - t0
print(n, dt)
"""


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


def write_repeated_bag(src: Path, dst: Path, n_scans: int) -> Path:
    """A ROS 1 bag with the LaserScan messages of the ROS 1 bag ``src`` repeated until there
    are ``n_scans``: the raw bytes copied, recording times shifted by the source's duration
    (plus one scan period) each round, so the copy is a longer recording of the same sensor."""
    from rosbags.rosbag1 import Reader, Writer

    with Reader(src) as reader:
        conns = [c for c in reader.connections if c.msgtype == LASER_SCAN]
        if not conns:
            raise MaplessRuntimeError(f"{src} has no LaserScan messages to repeat")
        messages = [(t, bytes(raw)) for _, t, raw in reader.messages(connections=conns)]
        conn = conns[0]
    times = np.array([t for t, _ in messages], dtype=np.int64)
    period = int(np.median(np.diff(times))) if times.size > 1 else 100_000_000
    span = int(times[-1] - times[0]) + period
    with Writer(dst) as writer:
        out = writer.add_connection(
            conn.topic, conn.msgtype, msgdef=conn.msgdef.data, md5sum=conn.digest
        )
        for k in range(n_scans):
            rnd, i = divmod(k, len(messages))
            t, raw = messages[i]
            writer.write(out, t + rnd * span, raw)
    return dst


def _pin() -> list[str]:
    """``taskset -c CPU`` for the last CPU this process may use, when taskset exists."""
    if shutil.which("taskset") is None or not hasattr(os, "sched_getaffinity"):
        return []
    return ["taskset", "-c", str(max(os.sched_getaffinity(0)))]


def _mapless_command() -> list[str]:
    """How a user starts mapless: the console script next to this interpreter."""
    script = Path(sys.executable).with_name("mapless")
    if script.exists():
        return [str(script)]
    found = shutil.which("mapless")
    if found is None:
        raise MaplessRuntimeError("bench replay needs the `mapless` console script on PATH")
    return [found]


def _run(cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, str]:
    """Run a command; (wall seconds from start to exit, stdout)."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
        raise MaplessRuntimeError(f"{' '.join(cmd[:4])} ... failed: {tail[0]}")
    return wall, proc.stdout


def _loadavg() -> float | None:
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def _cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 0


def run_bench(
    n_scans: int = 40_000,
    model: Path | None = None,
    repeats: int = 3,
    synthetic: bool = False,
    work_dir: Path | None = None,
) -> dict[str, Any]:
    """Measure the floor and mapless end to end on the same bag; returns the result record."""
    model_path = model if model is not None else DEFAULT_MODEL
    if not model_path.exists():
        raise MaplessRuntimeError(
            f"no ONNX policy at {str(model_path)!r}; pass --model (e.g. one from `mapless export`)"
        )
    work = Path(tempfile.mkdtemp(prefix="mapless-bench-replay-", dir=work_dir))
    try:
        if not synthetic and HOKUYO_BAG.exists():
            bag = write_repeated_bag(HOKUYO_BAG, work / "hokuyo_repeated.bag", n_scans)
            source = f"{HOKUYO_BAG.name} (real Hokuyo, 512 beams, ROS 1) repeated"
        else:
            if not synthetic:
                logger.warning("%s is missing: using a synthetic bag", HOKUYO_BAG)
            bag = write_bench_bag(work / "synthetic_bag", n_scans)
            source = "synthetic ROS 2 sqlite3 bag (360 beams, odometry and cmd_vel at 5 Hz)"
        with open_bag(bag) as reader:
            messages = sum(int(c.msgcount) for c in reader.connections)
        pin = _pin()
        floor_cmd = [*pin, sys.executable, "-c", FLOOR_SCRIPT, str(bag)]
        out = work / "out"
        replay_cmd = [
            *pin,
            *_mapless_command(),
            "replay",
            str(bag),
            "--model",
            str(model_path),
            "--out",
            str(out),
            "--no-plots",
            "--no-bag",
            "--force",
        ]
        # Both run with Python's bytecode cache, as an installed package does (pip compiles
        # it): in the work folder (PYTHONPYCACHEPREFIX), filled by one untimed run of each.
        # Without it (PYTHONDONTWRITEBYTECODE=1, set in some CI and agent environments) every
        # start of `mapless replay` compiles its ~40 modules from source.
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env["PYTHONPYCACHEPREFIX"] = str(work / "pycache")
        _run(floor_cmd, env)
        _run(replay_cmd, env)
        load_start = _loadavg()
        floor_rates: list[float] = []
        floor_startup_rates: list[float] = []
        mapless_rates: list[float] = []
        for r in range(repeats):
            order = ("floor", "mapless") if r % 2 == 0 else ("mapless", "floor")
            for which in order:
                if which == "floor":
                    wall, stdout = _run(floor_cmd, env)
                    n, loop_s = stdout.split()
                    if int(n) != n_scans:
                        raise MaplessRuntimeError(f"floor read {n} scans, expected {n_scans}")
                    floor_rates.append(n_scans / float(loop_s))
                    floor_startup_rates.append(n_scans / wall)
                else:
                    wall, _ = _run(replay_cmd, env)
                    summary = json.loads((out / "summary.json").read_text())
                    if summary["n_scans"] != n_scans or summary["data_loss"] is not None:
                        raise MaplessRuntimeError("the replay did not read every scan")
                    mapless_rates.append(n_scans / wall)
            logger.info(
                "repeat %d: floor %.0f scans/s, mapless %.0f scans/s",
                r + 1,
                floor_rates[-1],
                mapless_rates[-1],
            )
        floor = statistics.median(floor_rates)
        mapless = statistics.median(mapless_rates)
        return {
            "benchmark": "replay",
            "command": f"mapless bench replay --scans {n_scans} --repeats {repeats}"
            + (f" --model {model}" if model is not None else "")
            + (" --synthetic" if synthetic else ""),
            "bag": source,
            "scans": n_scans,
            "messages_in_bag": messages,
            "model": str(model_path),
            "repeats": repeats,
            "pinned": " ".join(pin) or "no (taskset not found)",
            "bytecode": "cached (PYTHONPYCACHEPREFIX in the work folder; one untimed warm-up "
            "run of each command)",
            "floor_scans_per_s_median": floor,
            "floor_with_startup_scans_per_s_median": statistics.median(floor_startup_rates),
            "mapless_end_to_end_scans_per_s_median": mapless,
            "ratio": mapless / floor,
            "ratio_per_repeat": [m / f for f, m in zip(floor_rates, mapless_rates, strict=True)],
            "target_ratio": TARGET_RATIO,
            "target_met": mapless / floor >= TARGET_RATIO,
            "floor_scans_per_s_all": floor_rates,
            "floor_with_startup_scans_per_s_all": floor_startup_rates,
            "mapless_end_to_end_scans_per_s_all": mapless_rates,
            "policy_steps": summary["n_policy_steps"],
            "load_average_1min": {"start": load_start, "end": _loadavg()},
            "machine": {
                "cpu": cpu_model(),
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


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the benchmark's options."""
    parser.add_argument("--scans", type=int, default=40_000, help="scans in the bench bag")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats (median)")
    parser.add_argument("--model", type=Path, help="ONNX policy (default: the shipped one)")
    parser.add_argument(
        "--synthetic",
        action="store_true",
        help="a generated ROS 2 bag instead of the repeated real Hokuyo recording",
    )
    parser.add_argument("--out", type=Path, help="write the result as JSON here")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print both rates and the ratio."""
    if args.scans < 10 or args.repeats < 1:
        raise MaplessRuntimeError("--scans must be >= 10 and --repeats >= 1")
    result = run_bench(args.scans, args.model, args.repeats, args.synthetic)
    print(
        f"replay benchmark: {result['scans']:,} scans, {result['bag']}, median of "
        f"{result['repeats']} interleaved repeats, pinned: {result['pinned']}"
    )
    print(f"  CPU {result['machine']['cpu']}, load average {result['load_average_1min']}")
    print(
        f"  floor: rosbags read + deserialize   {result['floor_scans_per_s_median']:>10,.0f} "
        f"scans/s (with its start-up: {result['floor_with_startup_scans_per_s_median']:,.0f})"
    )
    mapless = result["mapless_end_to_end_scans_per_s_median"]
    print(
        f"  mapless replay, end to end         {mapless:>10,.0f} scans/s "
        "(start-up, steps.csv, summary.json included)"
    )
    per_repeat = ", ".join(f"{r:.2f}" for r in result["ratio_per_repeat"])
    print(
        f"  ratio {result['ratio']:.2f} (per repeat: {per_repeat}; target >= {TARGET_RATIO}): "
        + ("met" if result["target_met"] else "NOT met")
    )
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
        print(f"  written to {args.out}")
    return 0
