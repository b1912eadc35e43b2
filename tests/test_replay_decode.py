"""The replay's fast readers of LaserScan, Odometry and Twist bytes agree with rosbags, field
by field, on every real recording and on ROS 1 / ROS 2 bags written here."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import BAGS, require_shared
from hypothesis import given, settings
from hypothesis import strategies as st
from replay_support import (
    laser_scan,
    simple_bag_messages,
    typestore,
    write_ros1_bag,
    write_ros2_bag,
)

from mapless.runtime.controller import yaw_from_quaternion
from mapless.runtime.replay import (
    LASER_SCAN,
    ODOMETRY,
    TWIST,
    TWIST_STAMPED,
    decode_odom_pose,
    decode_scan,
    decode_twist,
    open_bag,
)


def check_bag(path: Path) -> dict[str, int]:
    """Decode every scan/odom/twist both ways; return how many of each were compared."""
    counts = {LASER_SCAN: 0, ODOMETRY: 0, TWIST: 0, TWIST_STAMPED: 0}
    with open_bag(path) as reader:
        ros1 = not reader.is2
        conns = [c for c in reader.connections if c.msgtype in counts]
        for conn, _, raw in reader.messages(connections=conns):
            ref: Any = reader.deserialize(raw, conn.msgtype)
            counts[conn.msgtype] += 1
            if conn.msgtype == LASER_SCAN:
                fast = decode_scan(raw, ros1)
                assert fast is not None
                for name in ("angle_min", "angle_max", "angle_increment", "range_min", "range_max"):
                    assert getattr(fast, name) == getattr(ref, name), name
                assert fast.frame_id == ref.header.frame_id
                assert fast.stamp_s == ref.header.stamp.sec + 1e-9 * ref.header.stamp.nanosec
                assert fast.ranges.dtype == np.float32
                np.testing.assert_array_equal(fast.ranges, ref.ranges)
            elif conn.msgtype == ODOMETRY:
                p, q = ref.pose.pose.position, ref.pose.pose.orientation
                assert decode_odom_pose(raw, ros1) == (
                    p.x,
                    p.y,
                    yaw_from_quaternion(q.x, q.y, q.z, q.w),
                )
            else:
                twist = ref.twist if conn.msgtype == TWIST_STAMPED else ref
                assert decode_twist(raw, conn.msgtype, ros1) == (twist.linear.x, twist.angular.z)
    return counts


@pytest.mark.parametrize("name", sorted(BAGS))
def test_fast_decoding_matches_rosbags_on_real_bags(name: str) -> None:
    counts = check_bag(require_shared(BAGS[name]))
    assert counts[LASER_SCAN] > 0
    if name != "hokuyo":
        assert counts[ODOMETRY] > 0 and counts[TWIST] > 0


@pytest.mark.parametrize("storage", ["sqlite3", "mcap", "ros1"])
def test_fast_decoding_matches_rosbags_on_written_bags(storage: str, tmp_path: Path) -> None:
    store = typestore()
    messages = simple_bag_messages(store, n_scans=6, beams=361) + simple_bag_messages(
        store, n_scans=4, beams=7, t0_ns=1_800_000_000_000_000_000, cmd="stamped"
    )
    for k, m in enumerate(messages):  # frame ids of every length exercise the alignment
        if m.msgtype in (LASER_SCAN, TWIST_STAMPED, ODOMETRY):
            m.msg.header.frame_id = "x" * (k % 9)
        if m.msgtype == ODOMETRY:
            m.msg.child_frame_id = "y" * (k // 3 % 11)
    if storage == "ros1":
        messages = [m for m in messages if m.msgtype != TWIST_STAMPED]  # one type per topic
        bag = write_ros1_bag(tmp_path / "b.bag", messages)
    else:
        for m in messages:
            if m.msgtype == TWIST_STAMPED:
                m.topic = "/cmd_vel_stamped"
        bag = write_ros2_bag(tmp_path / "b", messages, storage=storage)
    counts = check_bag(bag)
    assert counts[LASER_SCAN] == 10 and counts[ODOMETRY] == 10
    if storage != "ros1":
        assert counts[TWIST_STAMPED] == 2


def test_unexpected_bytes_give_none() -> None:
    assert decode_scan(b"", False) is None
    assert decode_scan(b"\x01\x00\x00\x00" + bytes(40), False) is None  # big-endian CDR
    assert decode_scan(b"\x00\x01\x00\x00" + bytes(10), False) is None  # truncated
    assert decode_odom_pose(b"\x00\x01\x00\x00" + bytes(30), False) is None
    assert decode_twist(b"\x00\x01\x00\x00" + bytes(20), TWIST, False) is None
    assert decode_twist(b"\x00\x01\x00\x00" + bytes(48), TWIST, False) == (0.0, 0.0)
    assert not math.isnan(decode_twist(bytes(48), TWIST, True)[0])  # type: ignore[index]


def test_command_serializers_match_rosbags() -> None:
    from mapless.runtime.replay import cdr_float64_array, cdr_string, cdr_twist

    store = typestore()
    twist = store.deserialize_cdr(cdr_twist(0.125, -1.5), TWIST)
    assert (twist.linear.x, twist.linear.y, twist.angular.z) == (0.125, 0.0, -1.5)
    assert cdr_twist(0.125, -1.5) == bytes(store.serialize_cdr(twist, TWIST))
    array = store.deserialize_cdr(cdr_float64_array((2.5, -7.0)), "std_msgs/msg/Float64MultiArray")
    assert array.data.tolist() == [2.5, -7.0] and array.layout.dim == []
    assert array.layout.data_offset == 0
    assert cdr_float64_array((2.5, -7.0)) == bytes(
        store.serialize_cdr(array, "std_msgs/msg/Float64MultiArray")
    )
    for text in ("", "a", '{"state": "fault", "detail": "größer"}'):
        msg = store.deserialize_cdr(cdr_string(text), "std_msgs/msg/String")
        assert msg.data == text
        assert cdr_string(text) == bytes(store.serialize_cdr(msg, "std_msgs/msg/String"))


@settings(max_examples=60, deadline=None)
@given(
    frame=st.text(max_size=12),
    beams=st.integers(min_value=0, max_value=40),
    n_intensities=st.integers(min_value=0, max_value=5),
    seed=st.integers(min_value=0, max_value=2**31),
    ros1=st.booleans(),
)
def test_fast_scan_reader_matches_rosbags_on_any_scan(
    frame: str, beams: int, n_intensities: int, seed: int, ros1: bool
) -> None:
    """Any LaserScan (frame id of any length and characters, any beam count, NaN/±inf/0
    readings, intensities or none), serialized by rosbags, reads back the same."""
    from rosbags.typesys import Stores, get_typestore

    rng = np.random.default_rng(seed)
    store = typestore()
    ranges = rng.choice(
        np.array([0.0, np.nan, np.inf, -np.inf, 0.5, 3.2, 1e-3, 1e30], dtype=np.float32), beams
    )
    msg = laser_scan(
        store,
        int(rng.integers(0, 2**31 - 1)) * 10**9 + int(rng.integers(0, 10**9)),
        ranges,
        angle_min=float(rng.uniform(-4, 4)),
        angle_increment=float(rng.uniform(-0.1, 0.1)),
        frame=frame,
    )
    msg.intensities = rng.random(n_intensities).astype(np.float32)
    if ros1:
        from replay_support import _rebuild

        store1 = get_typestore(Stores.ROS1_NOETIC)
        raw = bytes(store1.serialize_ros1(_rebuild(msg, store1), LASER_SCAN))
        ref = store1.deserialize_ros1(raw, LASER_SCAN)
    else:
        raw = bytes(store.serialize_cdr(msg, LASER_SCAN))
        ref = store.deserialize_cdr(raw, LASER_SCAN)
    fast = decode_scan(raw, ros1)
    assert fast is not None
    assert fast.frame_id == ref.header.frame_id
    assert (fast.angle_min, fast.angle_increment, fast.range_min, fast.range_max) == (
        ref.angle_min,
        ref.angle_increment,
        ref.range_min,
        ref.range_max,
    )
    np.testing.assert_array_equal(fast.ranges, ref.ranges)
    assert fast.stamp_s == ref.header.stamp.sec + 1e-9 * ref.header.stamp.nanosec
