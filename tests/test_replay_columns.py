"""ROS 1 bags read column-wise (runtime/replay/ros1_columns.py) replay exactly as read message
by message through rosbags' reader.

Both ways are run on the same bags and must write the same steps.csv (all but the
policy-time column) and summary.json (all but timings): a real Hokuyo recording, and
synthetic ROS 1 bags with odometry (some non-finite, some stopping), recorded commands
(Twist and TwistStamped), scans without a valid beam, a change of geometry and of frame,
time gaps, several connections on one topic, and uncompressed, BZ2 and LZ4 chunks. A bag the
column-wise read does not take (a scan in another layout) falls back to the message-by-message
read and still replays.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import BAGS, require_shared
from replay_support import (
    Message,
    laser_scan,
    odometry,
    twist,
    twist_stamped,
    typestore,
    write_ros1_bag,
)

from mapless.runtime.assets import policy_onnx
from mapless.runtime.replay import LASER_SCAN, ReplayOptions, open_bag, replay_bag
from mapless.runtime.replay import loop as loop_module
from mapless.runtime.replay.ros1_columns import read_ros1_columns

#: summary.json entries that are timings (they differ run to run)
TIMINGS = {"wall_s", "inference_us", "out_dir"}


def scenario(cmd: str = "twist", n: int = 300) -> list[Message]:
    """Scans with gaps, all-NaN scans, a geometry and a frame change, odometry that stops
    and once is NaN, and recorded commands."""
    store = typestore()
    rng = np.random.default_rng(5)
    t0 = 1_700_000_000 * 10**9
    out: list[Message] = []
    t = t0
    for k in range(n):
        t += 200_000_000 if k not in (90, 200) else 2_000_000_000
        beams, a_min, inc = (
            (360, 0.0, 2 * math.pi / 360) if k < 180 else (181, -math.pi / 2, math.pi / 180)
        )
        ranges = rng.uniform(0.3, 3.0, beams).astype(np.float32)
        ranges[rng.random(beams) < 0.2] = np.inf
        if k in (40, 41, 150):
            ranges[:] = np.nan
        frame = "base_scan" if k < 250 else "laser"
        scan = laser_scan(store, t, ranges, angle_min=a_min, angle_increment=inc, frame=frame)
        out.append(Message("/scan", "sensor_msgs/msg/LaserScan", t + 5_000_000, scan))
        if not 120 <= k < 130:
            x = 0.01 * k if k != 70 else float("nan")
            odom = odometry(store, t, x, 0.004 * k, 0.01 * k)
            out.append(Message("/odom", "nav_msgs/msg/Odometry", t, odom))
        if k % 3 == 0:
            msg = twist(store, 0.1, 0.2) if cmd == "twist" else twist_stamped(store, t, 0.1, 0.2)
            msgtype = "geometry_msgs/msg/" + ("Twist" if cmd == "twist" else "TwistStamped")
            out.append(Message("/cmd_vel", msgtype, t + 1_000_000, msg))
    return out


def read_outputs(out: Path) -> tuple[list[str], dict[str, Any]]:
    lines = (out / "steps.csv").read_text().splitlines()
    col = lines[0].split(",").index("inference_us")
    steps = [",".join(c for k, c in enumerate(line.split(",")) if k != col) for line in lines]
    summary = json.loads((out / "summary.json").read_text())
    return steps, {k: v for k, v in summary.items() if k not in TIMINGS}


def both_ways(
    bag: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, **options: Any
) -> list[bool]:
    """Replay ``bag`` column-wise and message by message; assert the same outputs."""
    opts = ReplayOptions(write_bag=False, plots=False, **options)
    used: list[bool] = []
    real = loop_module.read_ros1_columns

    def spy(*args: Any) -> Any:
        columns = real(*args)
        used.append(columns is not None)
        return columns

    with monkeypatch.context() as m:
        m.setattr(loop_module, "read_ros1_columns", spy)
        replay_bag(bag, policy_onnx(), tmp_path / "columns", opts)
    with monkeypatch.context() as m:
        m.setattr(loop_module, "read_ros1_columns", lambda *args: None)
        replay_bag(bag, policy_onnx(), tmp_path / "messages", opts)
    steps_c, summary_c = read_outputs(tmp_path / "columns")
    steps_m, summary_m = read_outputs(tmp_path / "messages")
    assert len(steps_c) == len(steps_m) > 1
    for k, (a, b) in enumerate(zip(steps_c, steps_m, strict=True)):
        assert a == b, f"steps.csv line {k} differs:\n{a}\n{b}"
    assert summary_c == summary_m
    return used


@pytest.mark.parametrize("compression", ["", "BZ2", "LZ4"])
def test_synthetic_ros1_bag_replays_the_same_both_ways(
    compression: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    bag = write_ros1_bag(tmp_path / "scenario.bag", scenario(), compression)
    used = both_ways(bag, tmp_path, monkeypatch, goal=(3.0, 1.0))
    assert used == [True], "the column-wise read was not used"
    steps = (tmp_path / "columns" / "steps.csv").read_text().splitlines()
    faults = {line.rsplit(",", 1)[1] for line in steps[1:]}
    assert {"", "odometry_stale", "no_valid_frontal_beam"} <= faults
    summary = json.loads((tmp_path / "columns" / "summary.json").read_text())
    assert summary["recorded_commands"]["messages"] == 100
    assert any("non-finite pose" in w for w in summary["warnings"])


def test_twist_stamped_and_goal_from_the_end(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    bag = write_ros1_bag(tmp_path / "stamped.bag", scenario("stamped", n=120))
    assert both_ways(bag, tmp_path, monkeypatch) == [True]


def test_two_connections_on_the_scan_topic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two publishers of /scan: two ROS 1 connections, merged by recording time."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store1 = get_typestore(Stores.ROS1_NOETIC)
    store = typestore()
    bag = tmp_path / "two.bag"
    rng = np.random.default_rng(1)
    with Writer(bag) as writer:
        conns = [
            writer.add_connection(
                "/scan", "sensor_msgs/msg/LaserScan", typestore=store1, callerid=c
            )
            for c in ("/a", "/b")
        ]
        t0 = 1_700_000_000 * 10**9
        for k in range(60):
            t = t0 + k * 100_000_000
            ranges = rng.uniform(0.3, 3.0, 360).astype(np.float32)
            msg = laser_scan(store, t, ranges)
            raw = store1.serialize_ros1(_ros1(msg, store1), LASER_SCAN)
            writer.write(conns[k % 2], t if k != 30 else t - 100_000_000, raw)  # a time tie
    with open_bag(bag) as reader:
        assert len([c for c in reader.connections if c.topic == "/scan"]) == 2
    assert both_ways(bag, tmp_path, monkeypatch) == [True]


def _ros1(msg: Any, store1: Any) -> Any:
    """A ROS 2 LaserScan as the ROS 1 Noetic type (header with seq)."""
    t = store1.types
    h = msg.header
    header = t["std_msgs/msg/Header"](seq=0, stamp=h.stamp, frame_id=h.frame_id)
    fields = {k: getattr(msg, k) for k in msg.__dataclass_fields__ if k != "header"}
    return t["sensor_msgs/msg/LaserScan"](header=header, **fields)


def test_the_real_hokuyo_recording_replays_the_same_both_ways(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    bag = require_shared(BAGS["hokuyo"])
    assert both_ways(bag, tmp_path, monkeypatch) == [True]


def test_a_damaged_scan_falls_back_to_reading_message_by_message(tmp_path: Path) -> None:
    """A LaserScan whose intensities run past its end: the column-wise read declines the
    bag, and the message-by-message read counts the scan as undecodable (data_loss)."""
    bag = write_ros1_bag(tmp_path / "ok.bag", scenario(n=20))
    with open_bag(bag) as reader:
        scans = [c for c in reader.connections if c.topic == "/scan"]
        assert read_ros1_columns(reader, scans, "/scan", None) is not None
        first = bytes(next(iter(reader.messages(connections=scans)))[2])
    data = bytearray(bag.read_bytes())
    at = data.find(first)
    assert at > 0 and data.find(first, at + 1) < 0
    end = at + len(first)
    assert data[end - 4 : end] == b"\0\0\0\0"  # no intensities
    data[end - 4 : end] = (1).to_bytes(4, "little")  # one, past the end of the message
    broken = tmp_path / "broken.bag"
    broken.write_bytes(bytes(data))
    with open_bag(broken) as reader:
        scans = [c for c in reader.connections if c.topic == "/scan"]
        assert read_ros1_columns(reader, scans, "/scan", None) is None
    opts = ReplayOptions(write_bag=False, plots=False, allow_partial=True, goal=(1.0, 0.0))
    summary = replay_bag(broken, policy_onnx(), tmp_path / "out", opts)
    assert summary["n_scans"] == 19
    assert summary["data_loss"]["lost"] == 1


def test_compressed_chunks_beyond_the_memory_cap_are_read_message_by_message(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mapless.runtime.replay import ros1_columns

    bag = write_ros1_bag(tmp_path / "lz4.bag", scenario(n=40), "LZ4")
    with open_bag(bag) as reader:
        scans = [c for c in reader.connections if c.topic == "/scan"]
        assert read_ros1_columns(reader, scans, "/scan", None) is not None
        monkeypatch.setattr(ros1_columns, "MAX_COLUMN_BYTES", 1000)
        assert read_ros1_columns(reader, scans, "/scan", None) is None
