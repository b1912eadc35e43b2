"""Reading and writing the few message fields replay needs, straight from serialized bytes.

rosbags decodes any message (~15 µs for a LaserScan or an Odometry here). Replay needs only a
few fields of four standard types, so these read them straight from the serialized bytes:
little-endian CDR (ROS 2) and ROS 1 serialization, fields at the offsets their definitions
fix; the LaserScan ranges become a numpy view of the buffer (``np.frombuffer`` at the
computed offset, no copy). Anything unexpected (big-endian CDR, lengths that do not add up)
returns None and the caller falls back to rosbags. tests/test_replay_decode.py checks them
field by field against rosbags on every real recording.

The writers (:func:`cdr_twist`, :func:`cdr_float64_array`, :func:`cdr_string`) serialize the
policy's outputs for the output bag.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.runtime.controller import yaw_from_quaternion
from mapless.runtime.replay.messages import TWIST_STAMPED

# --------------------------------------------------------------------------- rosbags messages


def odom_pose(msg: Any) -> tuple[float, float, float]:
    """x, y, yaw of a nav_msgs/Odometry message (odometry frame)."""
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    return float(p.x), float(p.y), yaw_from_quaternion(q.x, q.y, q.z, q.w)


def twist_of(msg: Any, msgtype: str) -> tuple[float, float]:
    """linear.x, angular.z of a Twist or TwistStamped."""
    twist = msg.twist if msgtype == TWIST_STAMPED else msg
    return float(twist.linear.x), float(twist.angular.z)


def header_stamp_s(msg: Any) -> float:
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return math.nan
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


# --------------------------------------------------------------------------- fast decoding

_U32 = struct.Struct("<I")
_HEADER = struct.Struct("<iII")  # stamp sec, nanosec, frame_id size
_SCAN_FIELDS = struct.Struct("<7fI")  # angle_min ... range_max, ranges count
_POSE = struct.Struct("<7d")
_TWIST = struct.Struct("<6d")


@dataclass(slots=True)
class DecodedScan:
    """The LaserScan fields the contract reads, plus the header (a LaserScanLike)."""

    angle_min: float
    angle_max: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: npt.NDArray[np.float32]
    frame_id: str
    stamp_s: float


def _start(raw: bytes | memoryview, ros1: bool) -> int:
    """Offset of the first field: 0 for ROS 1, 4 after the CDR header for ROS 2 (alignment
    is relative to it); -1 for anything but little-endian plain CDR."""
    if ros1:
        return 0
    if len(raw) < 4 or raw[0] != 0 or raw[1] != 1:
        return -1
    return 4


def _header_end(raw: bytes | memoryview, base: int, ros1: bool) -> tuple[float, int, int]:
    """std_msgs/Header at ``base``: (stamp seconds, start of the frame_id text, offset after
    the header). The string's size field counts a trailing NUL in ROS 2, none in ROS 1."""
    pos = base + 4 if ros1 else base  # ROS 1 headers start with a uint32 seq
    sec, nsec, n = _HEADER.unpack_from(raw, pos)
    text = pos + 12
    end = text + n
    if end > len(raw):
        raise struct.error("frame_id runs past the end")
    return sec + 1e-9 * nsec, text, end


def _aligned(pos: int, base: int, size: int, ros1: bool) -> int:
    return pos if ros1 else base + ((pos - base + size - 1) & -size)


def _trailing_ok(raw: bytes | memoryview, end: int, pad: int) -> bool:
    """The message ends at ``end`` (CDR may pad the last field up to ``pad`` bytes)."""
    return end <= len(raw) <= end + pad


#: What :func:`scan_fields` returns: (angle_min, angle_max, angle_increment, range_min,
#: range_max, offset of the ranges in the buffer, number of ranges, frame_id, stamp seconds).
ScanFields = tuple[float, float, float, float, float, int, int, str, float]


def scan_fields(raw: bytes | memoryview, ros1: bool) -> ScanFields | None:
    """A serialized sensor_msgs/LaserScan's fields, with where its ranges are (little-endian
    float32 at ``offset``), or None when it is not in the expected layout.

    Written out for each format because it runs once per scan; the ranges are not copied
    (replay joins the ranges of a batch of scans and makes one array of them)."""
    size = len(raw)
    try:
        if ros1:  # Header: seq, stamp, frame_id (no NUL); then the fields, unaligned
            sec, nsec, n = _HEADER.unpack_from(raw, 4)
            pos = 16 + n
            if pos > size:
                return None
            frame = str(raw[16:pos], "utf-8", "replace")
        else:  # after the 4-byte CDR header: stamp, frame_id (NUL counted), aligned fields
            if size < 16 or raw[0] != 0 or raw[1] != 1:
                return None
            sec, nsec, n = _HEADER.unpack_from(raw, 4)
            end = 16 + n
            if end > size:
                return None
            frame = str(raw[16 : end - 1], "utf-8", "replace") if n else ""
            pos = 4 + ((end - 1) & -4)  # align to 4 after the CDR header: 4 + ceil4(end - 4)
        a_min, a_max, a_inc, _, _, r_min, r_max, count = _SCAN_FIELDS.unpack_from(raw, pos)
        pos += 32
        stop = pos + 4 * count
        if stop + 4 > size:
            return None
        (n_int,) = _U32.unpack_from(raw, stop)
        end = stop + 4 + 4 * n_int
        if not end <= size <= end + 3:
            return None
    except struct.error:
        return None
    return a_min, a_max, a_inc, r_min, r_max, pos, count, frame, sec + 1e-9 * nsec


def decode_scan(raw: bytes | memoryview, ros1: bool) -> DecodedScan | None:
    """A serialized sensor_msgs/LaserScan, or None when it is not in the expected layout; the
    ranges are a numpy view of ``raw`` (np.frombuffer at their offset, no copy)."""
    fields = scan_fields(raw, ros1)
    if fields is None:
        return None
    a_min, a_max, a_inc, r_min, r_max, offset, count, frame, stamp = fields
    ranges = np.frombuffer(raw, dtype="<f4", count=count, offset=offset)
    return DecodedScan(a_min, a_max, a_inc, r_min, r_max, ranges, frame, stamp)


#: nav_msgs/Odometry after child_frame_id: pose 7 + 36 doubles, twist 6 + 36 doubles.
_ODOM_TAIL = 8 * (7 + 36 + 6 + 36)


def decode_odom_pose(raw: bytes | memoryview, ros1: bool) -> tuple[float, float, float] | None:
    """x, y, yaw of a serialized nav_msgs/Odometry, or None when not in the expected layout."""
    if not ros1:  # ROS 2 CDR written out, as it runs for every odometry message
        size = len(raw)
        if size < 16 or raw[0] != 0 or raw[1] != 1:
            return None
        try:
            n = _HEADER.unpack_from(raw, 4)[2]
            pos = 4 + ((16 + n - 1) & -4)
            (m,) = _U32.unpack_from(raw, pos)  # child_frame_id
            pos = 4 + ((pos + m + 7) & -8)  # after it, aligned to 8: 4 + ceil8(pos + 4 + m - 4)
            x, y, _, qx, qy, qz, qw = _POSE.unpack_from(raw, pos)
        except struct.error:
            return None
        if not pos + _ODOM_TAIL <= size <= pos + _ODOM_TAIL + 7:
            return None
        return x, y, yaw_from_quaternion(qx, qy, qz, qw)
    base = _start(raw, ros1)
    if base < 0:
        return None
    try:
        _, _, pos = _header_end(raw, base, ros1)
        pos = _aligned(pos, base, 4, ros1)
        (n,) = _U32.unpack_from(raw, pos)  # child_frame_id
        pos = _aligned(pos + 4 + n, base, 8, ros1)
        x, y, _, qx, qy, qz, qw = _POSE.unpack_from(raw, pos)
        if not _trailing_ok(raw, pos + _ODOM_TAIL, 7):
            return None
    except struct.error:
        return None
    return x, y, yaw_from_quaternion(qx, qy, qz, qw)


def decode_twist(raw: bytes | memoryview, msgtype: str, ros1: bool) -> tuple[float, float] | None:
    """linear.x, angular.z of a serialized Twist or TwistStamped, or None."""
    base = _start(raw, ros1)
    if base < 0:
        return None
    try:
        pos = base
        if msgtype == TWIST_STAMPED:
            _, _, pos = _header_end(raw, base, ros1)
            pos = _aligned(pos, base, 8, ros1)
        values = _TWIST.unpack_from(raw, pos)
        if not _trailing_ok(raw, pos + _TWIST.size, 7):
            return None
    except struct.error:
        return None
    return values[0], values[5]


# --------------------------------------------------------------------------- writing


_CDR_LE = b"\x00\x01\x00\x00"  # plain CDR, little endian


def cdr_twist(linear_x: float, angular_z: float) -> bytes:
    """A geometry_msgs/Twist serialized as ROS 2 CDR (what rosbags' serialize_cdr gives)."""
    return _CDR_LE + _TWIST.pack(linear_x, 0.0, 0.0, 0.0, 0.0, angular_z)


def cdr_float64_array(values: Sequence[float]) -> bytes:
    """A std_msgs/Float64MultiArray with an empty layout, serialized as ROS 2 CDR."""
    n = len(values)
    # dim: empty sequence, data_offset 0, data: count, pad to 8, doubles
    return _CDR_LE + struct.pack(f"<III4x{n}d", 0, 0, n, *values)


def cdr_string(text: str) -> bytes:
    """A std_msgs/String serialized as ROS 2 CDR."""
    data = text.encode("utf-8") + b"\x00"
    return _CDR_LE + _U32.pack(len(data)) + data
