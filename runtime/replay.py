"""Bag replay: run a policy on a robot's own recordings, offline, without ROS.

:func:`replay_bag` reads a ROS 1 ``.bag`` or a ROS 2 bag (sqlite3 or MCAP storage) with the
pure-Python ``rosbags`` library, feeds its messages in recording-time order to the same
:class:`~mapless.runtime.controller.Controller` the ROS 2 node runs, with the latest odometry
at each scan (through ``Controller.on_scan_batch``, which gives exactly what one ``on_scan``
call per scan gives, faster), and writes into one output folder:

``steps.csv``
    one row per scan: recording time, the 9 sectors (m) and their blind flags, the state
    vector, the policy's raw and commanded action, wheel and twist commands, controller state
    and fault, the pose used, the recorded command in effect, and the inference time.
``summary.json``
    counts, faults, blind-sector rate, command statistics, inference latency percentiles and,
    where the bag has recorded commands, their agreement with the policy's.
``sectors.png``, ``commands.png`` (and ``trajectory.png`` with odometry)
    the sectors over time as a heat map; policy vs recorded velocities.
``replay_bag/``
    a ROS 2 bag in MCAP storage with the original scan and odometry topics plus the policy's
    commands on :data:`POLICY_TOPICS`, for Foxglove or RViz.

Everything is written into a hidden temporary folder next to the output and renamed at the
end, so a failed or interrupted replay never leaves a folder that looks complete.

Times: all alignment uses the bag's recording time (when the message reached the recorder),
not header stamps, which may be simulation time or another machine's clock.

``rosbags`` and ``matplotlib`` are the ``replay`` extra; they are imported only here.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import gc
import json
import logging
import math
import os
import shutil
import sqlite3
import struct
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from mapless.runtime.assets import example_bag
from mapless.runtime.contract import N_SECTORS, STATE_LAYOUT, Contract, contract_summary
from mapless.runtime.controller import (
    BatchResult,
    Controller,
    ControllerConfig,
    ControllerState,
    Fault,
    Policy,
    yaw_from_quaternion,
)
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.version import REPO_ROOT, __version__

logger = logging.getLogger(__name__)

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"
STRING = "std_msgs/msg/String"

#: Where the policy's commands go in the output bag.
POLICY_TOPICS = {
    "cmd_vel": "/mapless/cmd_vel",  # geometry_msgs/Twist
    "wheels": "/mapless/wheel_velocities",  # std_msgs/Float64MultiArray [left, right] rad/s
    "status": "/mapless/status",  # std_msgs/String, JSON {state, fault, detail}
}

#: Without odometry the robot is taken to stand still at the origin of its own frame, and
#: (unless ``--goal`` is given) the goal is this point: 2 m straight ahead. The policy then
#: sees a constant goal, so its commands show how it reacts to the scans alone.
FIXED_GOAL_NO_ODOM = (2.0, 0.0)

#: A recorded command counts as "in effect" at a scan for this long after it was recorded
#: (cmd_vel is published irregularly; robot bases typically stop after ~0.5-1 s without one).
CMD_HOLD_S = 1.0
#: Below these magnitudes a velocity counts as zero when comparing signs.
ANGULAR_DEADBAND_RADPS = 0.05
LINEAR_DEADBAND_MPS = 0.01

#: Consecutive scans of one geometry go to the controller in batches of at most this many.
REPLAY_BATCH = 1024
#: Long replays log their progress this often (seconds).
PROGRESS_EVERY_S = 10.0

_STATES = list(ControllerState)
_FAULTS = list(Fault)
_STATE_VALUES = [x.value for x in _STATES]
_FAULT_VALUES = [x.value for x in _FAULTS]
_STATE_INDEX = {x: k for k, x in enumerate(_STATES)}
_FAULT_INDEX = {x: k for k, x in enumerate(_FAULTS)}


# --------------------------------------------------------------------------- rosbags access


def _rosbags() -> Any:
    """The rosbags modules, or a one-line error naming the extra to install."""
    try:
        from rosbags import highlevel, rosbag2, typesys
    except ImportError:
        raise MaplessRuntimeError(
            "bag replay needs the 'replay' extra (rosbags, matplotlib): "
            "pip install 'mapless[replay]'"
        ) from None
    return highlevel, rosbag2, typesys


@functools.lru_cache(maxsize=1)
def _typestore() -> Any:
    _, _, typesys = _rosbags()
    return typesys.get_typestore(typesys.Stores.ROS2_HUMBLE)


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: name, message type, message count."""

    name: str
    msgtype: str
    count: int

    def __str__(self) -> str:
        return f"{self.name} ({self.msgtype}, {self.count} msgs)"


@dataclass(frozen=True)
class BagTopics:
    """The topics a replay uses, chosen from a bag's topics.

    Attributes:
        scan: the LaserScan topic.
        odom: the nav_msgs/Odometry topic, or None.
        cmd: the recorded command topic (Twist or TwistStamped), or None.
        unknown: topics whose message type rosbags cannot decode (skipped), "topic (type)".
        topics: every topic in the bag.
    """

    scan: TopicInfo
    odom: TopicInfo | None
    cmd: TopicInfo | None
    unknown: tuple[str, ...]
    topics: tuple[TopicInfo, ...]


def resolve_bag_path(path: str | os.PathLike[str]) -> Path:
    """The path rosbags opens for ``path``: a ROS 1 ``.bag`` file or a ROS 2 bag folder.

    A ``.db3`` or ``.mcap`` file inside a ROS 2 bag folder resolves to the folder.

    Raises:
        MaplessRuntimeError: the path does not exist or is not a bag.
    """
    p = Path(path)
    if not p.exists():
        raise MaplessRuntimeError(
            f"bag {str(p)!r} does not exist (expected a ROS 1 .bag file or a ROS 2 bag folder "
            "with metadata.yaml)"
        )
    if p.is_file():
        if p.suffix == ".bag":
            return p
        if p.suffix in (".db3", ".mcap"):
            if (p.parent / "metadata.yaml").exists():
                return p.parent
            raise MaplessRuntimeError(
                f"{str(p)!r} is a ROS 2 storage file without the metadata.yaml of its bag "
                f"folder; pass the bag folder, or recreate metadata.yaml with "
                f"`ros2 bag reindex {p.parent}`"
            )
        raise MaplessRuntimeError(
            f"{str(p)!r} is not a bag: expected a ROS 1 .bag file or a ROS 2 bag folder "
            "(metadata.yaml plus .db3 or .mcap files)"
        )
    if not (p / "metadata.yaml").exists():
        found = sorted(x.name for x in p.iterdir())[:10]
        raise MaplessRuntimeError(
            f"{str(p)!r} is a folder but not a ROS 2 bag: it has no metadata.yaml "
            f"(found {found or 'nothing'})"
        )
    return p


def bag_storage(path: Path) -> str:
    """``rosbag1``, ``rosbag2-sqlite3`` or ``rosbag2-mcap`` (from metadata.yaml)."""
    if path.suffix == ".bag":
        return "rosbag1"
    try:
        text = (path / "metadata.yaml").read_text(errors="replace")
    except OSError:
        return "rosbag2"
    for line in text.splitlines():
        if "storage_identifier" in line:
            return "rosbag2-" + line.split(":", 1)[1].strip().strip("'\"")
    return "rosbag2"


def _corrupt(path: Path, exc: BaseException) -> MaplessRuntimeError:
    detail = str(exc).strip().splitlines()
    text = detail[-1] if detail else ""
    text = text if len(text) <= 300 else text[:297] + "..."
    return MaplessRuntimeError(
        f"cannot read bag {str(path)!r}: it looks corrupt or truncated "
        f"({type(exc).__name__}: {text or 'no detail'})"
    )


#: What rosbags (and the storage libraries under it) raise for a damaged file.
_READ_ERRORS: tuple[type[BaseException], ...] = (
    OSError,
    EOFError,
    sqlite3.Error,
    struct.error,
    ValueError,
    KeyError,
    IndexError,
    AssertionError,
    UnicodeDecodeError,
)


def _reader_errors() -> tuple[type[BaseException], ...]:
    highlevel, rosbag2, typesys = _rosbags()
    from rosbags import rosbag1
    from rosbags.serde import SerdeError

    return (
        highlevel.AnyReaderError,
        rosbag1.ReaderError,
        rosbag2.ReaderError,
        SerdeError,
        typesys.TypesysError,
        *_READ_ERRORS,
    )


def _writer_errors() -> tuple[type[BaseException], ...]:
    _, rosbag2, _ = _rosbags()
    return (rosbag2.WriterError,)


def _write_error(where: Path, exc: BaseException) -> MaplessRuntimeError:
    text = getattr(exc, "strerror", None) or str(exc)
    return MaplessRuntimeError(
        f"cannot write the output bag in {str(where)!r}: {type(exc).__name__}: {text}"
    )


@contextlib.contextmanager
def open_bag(path: str | os.PathLike[str]) -> Iterator[Any]:
    """Open a bag with rosbags' AnyReader (ROS 2 Humble types for bags without definitions).

    Errors while opening or reading inside the ``with`` block become one
    :class:`MaplessRuntimeError` saying the file looks corrupt or truncated.
    """
    highlevel, _, _ = _rosbags()
    bag = resolve_bag_path(path)
    errors = _reader_errors()
    try:
        reader = highlevel.AnyReader([bag], default_typestore=_typestore())
        reader.open()
    except MaplessRuntimeError:
        raise
    except errors as exc:
        raise _corrupt(bag, exc) from None
    try:
        yield reader
    except MaplessRuntimeError:
        raise
    except errors as exc:
        raise _corrupt(bag, exc) from None
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def bag_topics(reader: Any) -> list[TopicInfo]:
    """Every topic of an open reader, with type and message count, sorted by name."""
    counts: dict[tuple[str, str], int] = {}
    for c in reader.connections:
        key = (c.topic, c.msgtype)
        counts[key] = counts.get(key, 0) + int(c.msgcount)
    return [TopicInfo(t, m, n) for (t, m), n in sorted(counts.items())]


def _pick(
    candidates: list[TopicInfo], preferred_names: Sequence[str], what: str
) -> TopicInfo | None:
    """The candidate named like ``preferred_names`` (last path element), else the busiest."""
    if not candidates:
        return None
    ranked = sorted(
        candidates,
        key=lambda t: (
            t.name.startswith("/mapless/"),  # our own outputs, when replaying a replay
            t.name.rsplit("/", 1)[-1] not in preferred_names,
            -t.count,
            t.name,
        ),
    )
    if len(ranked) > 1:
        logger.info(
            "several %s topics (%s); using %s (choose with the topic option)",
            what,
            ", ".join(t.name for t in ranked),
            ranked[0].name,
        )
    return ranked[0]


def select_topics(
    reader: Any,
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    cmd_topic: str | None = None,
) -> BagTopics:
    """Choose the scan, odometry and command topics of an open bag.

    Without an explicit topic the LaserScan topic named ``scan`` (else the one with the most
    messages) is used; likewise ``odom`` for odometry and ``cmd_vel`` for commands. An explicit
    topic that is missing or has the wrong type is an error that lists the bag's topics.
    """
    topics = bag_topics(reader)
    path = getattr(reader, "paths", ["bag"])[0]
    listing = "; ".join(str(t) for t in topics) or "none"
    if not topics:
        raise MaplessRuntimeError(f"bag {str(path)!r} is empty: it has no topics and no messages")

    def explicit(name: str, types: Sequence[str], what: str) -> TopicInfo:
        found = [t for t in topics if t.name == name]
        if not found:
            raise MaplessRuntimeError(
                f"topic {name!r} is not in bag {str(path)!r}; topics found: {listing}"
            )
        typed = [t for t in found if t.msgtype in types]
        if not typed:
            raise MaplessRuntimeError(
                f"topic {name!r} in bag {str(path)!r} is {found[0].msgtype}, expected {what} "
                f"({' or '.join(types)})"
            )
        return typed[0]

    if scan_topic:
        scan: TopicInfo | None = explicit(scan_topic, [LASER_SCAN], "a LaserScan")
    else:
        scan = _pick([t for t in topics if t.msgtype == LASER_SCAN], ["scan"], "LaserScan")
    if scan is None:
        raise MaplessRuntimeError(
            f"bag {str(path)!r} has no sensor_msgs/LaserScan topic; topics found: {listing}"
        )
    odom: TopicInfo | None
    cmd: TopicInfo | None
    if odom_topic:
        odom = explicit(odom_topic, [ODOMETRY], "odometry")
    else:
        odom = _pick([t for t in topics if t.msgtype == ODOMETRY], ["odom"], "odometry")
    if cmd_topic:
        cmd = explicit(cmd_topic, [TWIST, TWIST_STAMPED], "a velocity command")
    else:
        cmd = _pick(
            [t for t in topics if t.msgtype in (TWIST, TWIST_STAMPED)], ["cmd_vel"], "command"
        )
    known = set(reader.typestore.fielddefs)
    unknown = tuple(f"{t.name} ({t.msgtype})" for t in topics if t.msgtype not in known)
    return BagTopics(scan, odom, cmd, unknown, tuple(topics))


TF_MESSAGE = "tf2_msgs/msg/TFMessage"
#: Transform topics copied into the output bag when the recording has them.
TF_TOPICS = ("/tf", "/tf_static")
#: Frames a LiDAR's mount yaw is measured from, in order of preference (REP 105).
BASE_FRAMES = ("base_link", "base_footprint")


def mount_yaw_from_tf(reader: Any, scan: TopicInfo) -> tuple[float, str] | None:
    """The LiDAR's yaw in the robot's base frame, from the bag's /tf_static, if it says.

    Follows the static transforms from the first scan's frame_id up to ``base_link`` (or
    ``base_footprint``) and adds up their yaws. Returns (yaw in (−π, π], description) or
    None when the bag has no such chain.
    """
    tf_conns = [
        c for c in reader.connections if c.topic == "/tf_static" and c.msgtype == TF_MESSAGE
    ]
    scan_conns = [c for c in reader.connections if c.topic == scan.name and c.msgtype == LASER_SCAN]
    if not tf_conns or not scan_conns:
        return None
    try:
        first = next(iter(reader.messages(connections=scan_conns)))
        frame = str(reader.deserialize(first[2], LASER_SCAN).header.frame_id).lstrip("/")
        parents: dict[str, tuple[str, float]] = {}
        for conn, _, raw in reader.messages(connections=tf_conns):
            for tf in reader.deserialize(raw, conn.msgtype).transforms:
                q = tf.transform.rotation
                yaw = yaw_from_quaternion(q.x, q.y, q.z, q.w)
                parents[str(tf.child_frame_id).lstrip("/")] = (
                    str(tf.header.frame_id).lstrip("/"),
                    yaw,
                )
    except Exception as exc:  # an unreadable /tf_static only loses the automatic mount yaw
        logger.warning("cannot read /tf_static for the LiDAR mount yaw: %s", exc)
        return None
    chain = [frame]
    total = 0.0
    while chain[-1] not in BASE_FRAMES and chain[-1] in parents and len(chain) < 32:
        parent, yaw = parents[chain[-1]]
        total += yaw
        chain.append(parent)
    if chain[-1] not in BASE_FRAMES or len(chain) == 1:
        return None
    yaw = math.atan2(math.sin(total), math.cos(total))
    return yaw, "/tf_static " + " <- ".join(reversed(chain))


# --------------------------------------------------------------------------- message decoding


def odom_pose(msg: Any) -> tuple[float, float, float]:
    """x, y, yaw of a nav_msgs/Odometry message (odometry frame)."""
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    return float(p.x), float(p.y), yaw_from_quaternion(q.x, q.y, q.z, q.w)


def twist_of(msg: Any, msgtype: str) -> tuple[float, float]:
    """linear.x, angular.z of a Twist or TwistStamped."""
    twist = msg.twist if msgtype == TWIST_STAMPED else msg
    return float(twist.linear.x), float(twist.angular.z)


def _header_stamp_s(msg: Any) -> float:
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return math.nan
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


# --------------------------------------------------------------------------- fast decoding
#
# rosbags decodes any message (~15 µs for a LaserScan or an Odometry here). Replay needs only a
# few fields of four standard types, so these read them straight from the serialized bytes:
# little-endian CDR (ROS 2) and ROS 1 serialization, fields at the offsets their definitions
# fix. Anything unexpected (big-endian CDR, lengths that do not add up) returns None and the
# caller falls back to rosbags. tests/test_replay_decode.py checks them field by field against
# rosbags on every real recording.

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


def decode_scan(raw: bytes | memoryview, ros1: bool) -> DecodedScan | None:
    """A serialized sensor_msgs/LaserScan, or None when it is not in the expected layout."""
    if not ros1:
        return _decode_scan_cdr(raw)
    base = _start(raw, ros1)
    if base < 0:
        return None
    try:
        stamp, text, pos = _header_end(raw, base, ros1)
        frame = bytes(raw[text : pos if ros1 else max(pos - 1, text)]).decode("utf-8", "replace")
        pos = _aligned(pos, base, 4, ros1)
        a_min, a_max, a_inc, _, _, r_min, r_max, count = _SCAN_FIELDS.unpack_from(raw, pos)
        pos += _SCAN_FIELDS.size
        if 4 * count > len(raw) - pos:
            return None
        ranges = np.frombuffer(raw, dtype="<f4", count=count, offset=pos)
        pos += 4 * count
        (n_int,) = _U32.unpack_from(raw, pos)
        if not _trailing_ok(raw, pos + 4 + 4 * n_int, 3):
            return None
    except struct.error:
        return None
    return DecodedScan(a_min, a_max, a_inc, r_min, r_max, ranges, frame, stamp)


def _decode_scan_cdr(raw: bytes | memoryview) -> DecodedScan | None:
    """:func:`decode_scan` for ROS 2 CDR, written out because it runs for every scan."""
    size = len(raw)
    if size < 16 or raw[0] != 0 or raw[1] != 1:
        return None
    try:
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
        ranges = np.frombuffer(raw, dtype="<f4", count=count, offset=pos)
    except struct.error:
        return None
    return DecodedScan(a_min, a_max, a_inc, r_min, r_max, ranges, frame, sec + 1e-9 * nsec)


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


# --------------------------------------------------------------------------- step table


@dataclass
class StepTable:
    """Per-scan results, column-wise (numpy arrays, grown as scans arrive)."""

    capacity: int = 1024
    n: int = 0
    cols: dict[str, npt.NDArray[Any]] = field(default_factory=dict)
    goal: tuple[float, float] | None = None

    #: column -> (dtype, width, fill)
    SCHEMA: ClassVar[tuple[tuple[str, Any, int, Any], ...]] = (
        ("bag_time_ns", np.int64, 1, 0),
        ("header_stamp_s", np.float64, 1, np.nan),
        ("n_beams", np.int64, 1, 0),
        ("sectors", np.float32, N_SECTORS, np.nan),
        ("blind", np.bool_, N_SECTORS, False),
        ("scan_fault", np.bool_, 1, False),
        ("obs", np.float32, len(STATE_LAYOUT), np.nan),
        ("raw_action", np.float32, 2, np.nan),
        ("action", np.float64, 2, 0.0),
        ("wheel_mps", np.float64, 2, 0.0),
        ("wheel_radps", np.float64, 2, 0.0),
        ("linear_x", np.float64, 1, 0.0),
        ("angular_z", np.float64, 1, 0.0),
        ("state", np.int8, 1, 0),
        ("fault", np.int8, 1, 0),
        ("pose", np.float64, 3, np.nan),
        ("goal_distance_m", np.float64, 1, np.nan),
        ("recorded", np.float64, 2, np.nan),
        ("inference_s", np.float64, 1, 0.0),
    )

    def __post_init__(self) -> None:
        self.details: list[str] = []
        for name, dtype, width, fill in self.SCHEMA:
            shape = (self.capacity,) if width == 1 else (self.capacity, width)
            self.cols[name] = np.full(shape, fill, dtype=dtype)

    def _grow(self) -> None:
        new = self.capacity * 2
        for name, dtype, width, fill in self.SCHEMA:
            shape = (new,) if width == 1 else (new, width)
            grown = np.full(shape, fill, dtype=dtype)
            grown[: self.n] = self.cols[name][: self.n]
            self.cols[name] = grown
        self.capacity = new

    def append_batch(
        self,
        bag_time_ns: Sequence[int],
        header_stamp_s: Sequence[float],
        n_beams: int,
        batch: BatchResult,
        poses: npt.NDArray[np.float64],
    ) -> None:
        """Add the controller's results for consecutive scans (``poses``: (N, 3), NaN: none)."""
        k = len(batch)
        while self.n + k > self.capacity:
            self._grow()
        rows = slice(self.n, self.n + k)
        c = self.cols
        c["bag_time_ns"][rows] = bag_time_ns
        c["header_stamp_s"][rows] = header_stamp_s
        c["n_beams"][rows] = n_beams
        c["sectors"][rows] = batch.sectors
        c["blind"][rows] = batch.blind
        c["scan_fault"][rows] = batch.scan_fault
        c["obs"][rows] = batch.obs
        c["raw_action"][rows] = batch.raw_action
        cmd = batch.command
        c["action"][rows] = cmd.action
        c["wheel_mps"][rows] = cmd.wheel_mps
        c["wheel_radps"][rows] = cmd.wheel_radps
        c["linear_x"][rows] = cmd.linear_x
        c["angular_z"][rows] = cmd.angular_z
        c["state"][rows] = [_STATE_INDEX[x] for x in batch.states]
        c["fault"][rows] = [_FAULT_INDEX[x] for x in batch.faults]
        c["pose"][rows] = poses
        c["goal_distance_m"][rows] = batch.goal_distance_m
        c["inference_s"][rows] = batch.inference_s
        self.details.extend(batch.details)
        self.n += k

    def column(self, name: str) -> npt.NDArray[Any]:
        """The first ``n`` rows of a column."""
        return self.cols[name][: self.n]

    def states(self) -> list[str]:
        """Controller state per step, as its string value."""
        return [_STATE_VALUES[k] for k in self.column("state").tolist()]

    def faults(self) -> list[str]:
        """Fault reason per step ("" when none)."""
        return [_FAULT_VALUES[k] for k in self.column("fault").tolist()]


def csv_columns() -> list[str]:
    """The header of ``steps.csv``, in order (documented in docs/replay.md): the numbers
    first, then the flags and the controller state and fault."""
    return [
        "step",
        "bag_time_ns",
        "t_s",
        "header_stamp_s",
        "n_beams",
        *(f"sector_{k}" for k in range(N_SECTORS)),
        *(f"obs_{name}" for name in STATE_LAYOUT),
        "raw_action_left",
        "raw_action_right",
        "action_left",
        "action_right",
        "wheel_left_mps",
        "wheel_right_mps",
        "wheel_left_radps",
        "wheel_right_radps",
        "linear_x",
        "angular_z",
        "pose_x",
        "pose_y",
        "pose_yaw",
        "goal_distance_m",
        "recorded_linear_x",
        "recorded_angular_z",
        "inference_us",
        *(f"blind_{k}" for k in range(N_SECTORS)),
        "scan_fault",
        "state",
        "fault",
    ]


#: steps.csv is formatted this many rows at a time (bounded memory for long bags).
CSV_CHUNK = 8192


def write_steps_csv(table: StepTable, path: Path) -> None:
    """Write ``steps.csv``: one row per scan, columns :func:`csv_columns`.

    Floats derived from float32 values (sectors, state, raw action) keep 6-7 significant
    digits; commands and poses 9; missing values are ``nan``.
    """
    n = table.n
    c = table.column
    t0 = int(c("bag_time_ns")[0]) if n else 0
    # (format, column) in csv_columns() order between bag_time_ns and the flags.
    numbers: list[tuple[str, npt.NDArray[Any]]] = [
        ("%.6f", ((c("bag_time_ns") - t0) * 1e-9)[:, None]),
        ("%.6f", c("header_stamp_s")[:, None]),
        ("%d", c("n_beams")[:, None]),
        ("%.6g", c("sectors")),
        ("%.7g", c("obs")),
        ("%.7g", c("raw_action")),
        ("%.9g", c("action")),
        ("%.9g", c("wheel_mps")),
        ("%.9g", c("wheel_radps")),
        ("%.9g", c("linear_x")[:, None]),
        ("%.9g", c("angular_z")[:, None]),
        ("%.9g", c("pose")),
        ("%.6g", c("goal_distance_m")[:, None]),
        ("%.9g", c("recorded")),
        ("%.3f", (c("inference_s") * 1e6)[:, None]),
    ]
    number_fmt = ",".join(",".join([f] * a.shape[1]) for f, a in numbers)
    # step and bag time (ns, beyond float64's exact integers) are formatted from ints; the 9
    # blind flags and scan_fault as one of 1024 precomputed strings.
    flag_bits = c("blind").astype(np.int64) @ (1 << np.arange(N_SECTORS)) + (
        c("scan_fault").astype(np.int64) << N_SECTORS
    )
    states = table.states()
    faults = table.faults()
    with path.open("w", encoding="utf-8", newline="") as f:
        f.write(",".join(csv_columns()) + "\n")
        for a in range(0, n, CSV_CHUNK):
            b = min(a + CSV_CHUNK, n)
            rows = np.hstack([x[a:b].astype(np.float64) for _, x in numbers]).tolist()
            times = c("bag_time_ns")[a:b].tolist()
            flags = [_FLAG_TEXT[k] for k in flag_bits[a:b].tolist()]
            f.write(
                "".join(
                    f"{a + k},{times[k]},{number_fmt % tuple(rows[k])},{flags[k]},"
                    f"{states[a + k]},{faults[a + k]}\n"
                    for k in range(b - a)
                )
            )


#: "b0,...,b8,scan_fault" for each 10-bit pattern of the blind flags and scan_fault.
_FLAG_TEXT = [",".join(str((k >> j) & 1) for j in range(N_SECTORS + 1)) for k in range(1024)]


# --------------------------------------------------------------------------- summary


def align_recorded(
    scan_ns: npt.ArrayLike,
    cmd_ns: npt.ArrayLike,
    cmd_values: npt.ArrayLike,
    hold_s: float = CMD_HOLD_S,
) -> npt.NDArray[np.float64]:
    """The recorded command that was in effect while the policy's command for each scan would
    have been: the last one recorded before the next scan, if at most ``hold_s`` older.

    The policy's command for scan k is its reaction to that scan and holds until scan k+1. A
    recording robot's own controller also answers scan k shortly after it, so its command
    for the same interval is the last one recorded before scan k+1 (for the last scan: before
    t_k plus the median scan period). Commands older than ``hold_s`` at that moment count as
    none (the base would have stopped), giving NaN.

    Args:
        scan_ns: (N,) scan recording times, ascending.
        cmd_ns: (M,) command recording times, ascending.
        cmd_values: (M, 2) recorded linear.x, angular.z.

    Returns:
        (N, 2) float64, NaN where no recorded command was in effect.
    """
    scans = np.asarray(scan_ns, dtype=np.int64)
    times = np.asarray(cmd_ns, dtype=np.int64)
    values = np.asarray(cmd_values, dtype=np.float64).reshape(-1, 2)
    out = np.full((scans.size, 2), np.nan)
    if scans.size == 0 or times.size == 0:
        return out
    period = int(np.median(np.diff(scans))) if scans.size > 1 else 0
    ends = np.append(scans[1:], scans[-1] + max(period, 1))
    idx = np.searchsorted(times, ends, side="left") - 1
    ok = idx >= 0
    age_s = np.where(ok, (ends - times[np.maximum(idx, 0)]) * 1e-9, np.inf)
    ok &= age_s <= hold_s
    out[ok] = values[idx[ok]]
    return out


def _stats(values: npt.ArrayLike) -> dict[str, float | None]:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"mean": None, "std": None, "min": None, "max": None}
    return {
        "mean": float(v.mean()),
        "std": float(v.std()),
        "min": float(v.min()),
        "max": float(v.max()),
    }


def latency_percentiles(inference_s: npt.ArrayLike) -> dict[str, float | int | None]:
    """Count, mean, p50/p90/p99 and max of per-step inference times, in microseconds."""
    us = np.asarray(inference_s, dtype=np.float64) * 1e6
    if us.size == 0:
        return {"n": 0, "mean": None, "p50": None, "p90": None, "p99": None, "max": None}
    p50, p90, p99 = np.percentile(us, [50, 90, 99])
    return {
        "n": int(us.size),
        "mean": float(us.mean()),
        "p50": float(p50),
        "p90": float(p90),
        "p99": float(p99),
        "max": float(us.max()),
    }


def _sign(x: npt.NDArray[np.float64], deadband: float) -> npt.NDArray[np.int64]:
    return np.where(x > deadband, 1, np.where(x < -deadband, -1, 0)).astype(np.int64)


def _correlation(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> float | None:
    if a.size < 3 or np.std(a) == 0.0 or np.std(b) == 0.0:
        return None
    return float(np.corrcoef(a, b)[0, 1])


def command_agreement(
    policy: npt.ArrayLike, recorded: npt.ArrayLike
) -> dict[str, float | int | None]:
    """How the policy's (linear_x, angular_z) compare with the recorded ones, step-aligned.

    Args:
        policy: (N, 2) policy linear_x, angular_z at the steps where the policy ran.
        recorded: (N, 2) the recorded command in effect at the same steps (NaN: none).

    Returns:
        ``n`` compared steps; ``angular_sign_agreement`` / ``linear_sign_agreement``: fraction
        of steps where the signs agree (|ω| < 0.05 rad/s and |v| < 0.01 m/s count as zero);
        ``angular_correlation`` / ``linear_correlation``: Pearson r (None if a side is
        constant or fewer than 3 steps); ``angular_mae`` / ``linear_mae``: mean |difference|.
    """
    p = np.asarray(policy, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(recorded, dtype=np.float64).reshape(-1, 2)
    ok = np.isfinite(r).all(axis=1) & np.isfinite(p).all(axis=1)
    p, r = p[ok], r[ok]
    out: dict[str, float | int | None] = {"n": int(p.shape[0])}
    if p.shape[0] == 0:
        out.update(
            angular_sign_agreement=None,
            linear_sign_agreement=None,
            angular_correlation=None,
            linear_correlation=None,
            angular_mae=None,
            linear_mae=None,
        )
        return out
    ang = _sign(p[:, 1], ANGULAR_DEADBAND_RADPS) == _sign(r[:, 1], ANGULAR_DEADBAND_RADPS)
    lin = _sign(p[:, 0], LINEAR_DEADBAND_MPS) == _sign(r[:, 0], LINEAR_DEADBAND_MPS)
    out.update(
        angular_sign_agreement=float(ang.mean()),
        linear_sign_agreement=float(lin.mean()),
        angular_correlation=_correlation(p[:, 1], r[:, 1]),
        linear_correlation=_correlation(p[:, 0], r[:, 0]),
        angular_mae=float(np.abs(p[:, 1] - r[:, 1]).mean()),
        linear_mae=float(np.abs(p[:, 0] - r[:, 0]).mean()),
    )
    return out


def summarize_steps(
    states: Sequence[str],
    faults: Sequence[str],
    sectors_valid: npt.ArrayLike,
    blind: npt.ArrayLike,
    scan_fault: npt.ArrayLike,
    linear_x: npt.ArrayLike,
    angular_z: npt.ArrayLike,
    wheel_mps: npt.ArrayLike,
    inference_s: npt.ArrayLike,
    recorded: npt.ArrayLike,
) -> dict[str, Any]:
    """The numeric part of ``summary.json``, from per-step columns.

    Tests recompute this from ``steps.csv`` and compare with the file.
    """
    st = np.asarray(states)
    running = st == ControllerState.RUNNING.value
    valid = np.asarray(sectors_valid, dtype=bool)
    b = np.asarray(blind, dtype=bool).reshape(-1, N_SECTORS)[valid]
    fault_counts: dict[str, int] = {}
    for f in faults:
        if f:
            fault_counts[f] = fault_counts.get(f, 0) + 1
    state_counts = {s.value: int((st == s.value).sum()) for s in ControllerState}
    v = np.asarray(linear_x, dtype=np.float64)
    w = np.asarray(angular_z, dtype=np.float64)
    wheels = np.asarray(wheel_mps, dtype=np.float64).reshape(-1, 2)
    rec = np.asarray(recorded, dtype=np.float64).reshape(-1, 2)
    return {
        "n_scans": len(st),
        "n_policy_steps": int(running.sum()),
        "states": state_counts,
        "n_faults": int(sum(fault_counts.values())),
        "faults": dict(sorted(fault_counts.items())),
        "n_scan_faults": int(np.asarray(scan_fault, dtype=bool).sum()),
        "blind_sector_rate": float(b.mean()) if b.size else None,
        "blind_sector_rate_per_sector": [float(x) for x in b.mean(axis=0)] if b.size else None,
        "commands": {
            "linear_x_mps": _stats(v),
            "angular_z_radps": _stats(w),
            "wheel_left_mps": _stats(wheels[:, 0]),
            "wheel_right_mps": _stats(wheels[:, 1]),
            "running_linear_x_mps": _stats(v[running]),
            "running_angular_z_radps": _stats(w[running]),
        },
        "inference_us": latency_percentiles(np.asarray(inference_s)[running]),
        "agreement": command_agreement(np.stack([v, w], axis=1)[running], rec[running])
        if np.isfinite(rec).any()
        else None,
    }


# --------------------------------------------------------------------------- plots


#: Plots of longer bags show every k-th scan, keeping at most this many.
PLOT_MAX_POINTS = 20_000


def write_plots(table: StepTable, out: Path, title: str, max_range_m: float = 3.5) -> list[str]:
    """Write sectors.png, commands.png (and trajectory.png with poses); return the names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stride = max(1, table.n // PLOT_MAX_POINTS)  # long bags: every stride-th scan

    def c(name: str) -> npt.NDArray[Any]:
        return table.column(name)[::stride]

    t = (c("bag_time_ns") - c("bag_time_ns")[0]) * 1e-9
    written = []

    fig, ax = plt.subplots(figsize=(10, 3.6), constrained_layout=True)
    # Blind sectors (no valid reading) in grey, not as the max-range value the contract gives
    # them, so "nothing seen" and "nothing there" look different.
    blind = c("blind")
    sectors = np.where(np.isfinite(c("sectors")) & ~blind, c("sectors"), np.nan).T
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="#b0b0b0")
    extent = (float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1.0, -0.5, 8.5)
    image = ax.imshow(
        np.ma.masked_invalid(sectors),
        aspect="auto",
        origin="lower",
        extent=extent,
        cmap=cmap,
        vmin=0.0,
        vmax=max_range_m,
        interpolation="nearest",
    )
    if blind.any():
        ax.plot([], [], "s", color="#b0b0b0", label="blind (no valid reading)")
    faulted = c("state") == _STATES.index(ControllerState.FAULT)
    if faulted.any():
        ax.plot(
            t[faulted],
            np.full(int(faulted.sum()), -0.7),
            "|",
            color="black",
            ms=4,
            label="controller fault",
        )
    ax.set_ylim(-1.0, 9.0)
    ax.set_yticks(range(N_SECTORS), [f"{-80 + 20 * k:+d}°" for k in range(N_SECTORS)])
    ax.set_xlabel("recording time (s)")
    ax.set_ylabel("sector (bearing)")
    ax.set_title(f"{title}: closest distance per sector (right −90° … left +90°)")
    fig.colorbar(image, ax=ax, label="distance (m)")
    if blind.any() or faulted.any():
        ax.legend(loc="upper right", fontsize=7)
    fig.savefig(out / "sectors.png", dpi=110)
    plt.close(fig)
    written.append("sectors.png")

    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True, constrained_layout=True)
    rec = c("recorded")
    for ax, k, name, unit in ((axes[0], 0, "linear_x", "m/s"), (axes[1], 1, "angular_z", "rad/s")):
        ax.step(t, c(name), where="post", label="policy (mapless)", color="C0")
        if np.isfinite(rec[:, k]).any():
            ax.step(t, rec[:, k], where="post", label="recorded", color="C1", alpha=0.8)
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[1].set_xlabel("recording time (s)")
    axes[0].set_title(f"{title}: commanded velocities, policy vs recorded")
    fig.savefig(out / "commands.png", dpi=110)
    plt.close(fig)
    written.append("commands.png")

    pose = c("pose")
    if np.isfinite(pose[:, 0]).sum() > 1 and np.ptp(pose[np.isfinite(pose[:, 0]), :2]) > 0:
        fig, ax = plt.subplots(figsize=(5, 5), constrained_layout=True)
        ax.plot(pose[:, 0], pose[:, 1], "-", color="C0", label="odometry")
        ax.plot(pose[0, 0], pose[0, 1], "o", color="C2", label="start")
        goal = table.goal
        if goal is not None:
            ax.plot(goal[0], goal[1], "*", color="C3", ms=12, label="goal")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m, odometry frame)")
        ax.set_ylabel("y (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f"{title}: path")
        fig.savefig(out / "trajectory.png", dpi=110)
        plt.close(fig)
        written.append("trajectory.png")
    return written


# --------------------------------------------------------------------------- output bag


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


def _to_store(msg: Any, store: Any) -> Any:
    """A decoded message rebuilt with ``store``'s classes (ROS 1 Header has ``seq``, ROS 2 not)."""
    msgtype = getattr(msg, "__msgtype__", None)
    if msgtype is None:
        if isinstance(msg, list):
            return [_to_store(m, store) for m in msg]
        return msg
    cls = store.types[msgtype]
    return cls(
        **{
            f.name: _to_store(getattr(msg, f.name), store)
            for f in dataclasses.fields(cls)
            if f.name != "__msgtype__"
        }
    )


class _OutputBag:
    """The MCAP bag: the original scan, odometry and /tf, /tf_static messages plus the
    policy's commands."""

    def __init__(self, path: Path, reader: Any, topics: BagTopics) -> None:
        _, rosbag2, _ = _rosbags()
        self.store = _typestore()
        self.is_ros1 = not reader.is2
        self.reader = reader
        self.writer = rosbag2.Writer(path, version=9, storage_plugin=rosbag2.StoragePlugin.MCAP)
        self.writer.open()
        add = self.writer.add_connection
        self.conns: dict[str, Any] = {}
        self.conns[topics.scan.name] = add(topics.scan.name, LASER_SCAN, typestore=self.store)
        if topics.odom is not None:
            self.conns[topics.odom.name] = add(topics.odom.name, ODOMETRY, typestore=self.store)
        for t in topics.topics:  # transforms, so viewers can place the scans
            if t.name in TF_TOPICS and t.msgtype == TF_MESSAGE and t.name not in self.conns:
                self.conns[t.name] = add(t.name, TF_MESSAGE, typestore=self.store)
        self.cmd = add(POLICY_TOPICS["cmd_vel"], TWIST, typestore=self.store)
        self.wheels = add(POLICY_TOPICS["wheels"], FLOAT64_ARRAY, typestore=self.store)
        self.status = add(POLICY_TOPICS["status"], STRING, typestore=self.store)
        self._status_cache: dict[tuple[ControllerState, Fault, str], bytes] = {}

    def copy(self, topic: str, msgtype: str, t_ns: int, raw: bytes | memoryview) -> None:
        """Write an original message; ROS 1 messages are re-serialized as ROS 2 CDR."""
        if self.is_ros1:
            msg = self.reader.deserialize(raw, msgtype)
            data = self.store.serialize_cdr(_to_store(msg, self.store), msgtype)
        else:
            data = raw
        self.writer.write(self.conns[topic], t_ns, data)

    def command(self, t_ns: int, batch: BatchResult, i: int) -> None:
        """Write the policy's commands for scan ``i`` of a batch, at the scan's time."""
        cmd = batch.command
        write = self.writer.write
        write(self.cmd, t_ns, cdr_twist(float(cmd.linear_x[i]), float(cmd.angular_z[i])))
        left, right = cmd.wheel_radps[i].tolist()
        write(self.wheels, t_ns, cdr_float64_array((left, right)))
        key = (batch.states[i], batch.faults[i], batch.details[i])
        status = self._status_cache.get(key)
        if status is None:
            text = json.dumps({"state": key[0].value, "fault": key[1].value, "detail": key[2]})
            status = cdr_string(text)
            if len(self._status_cache) < 4096:  # details with numbers rarely repeat
                self._status_cache[key] = status
        write(self.status, t_ns, status)

    def close(self) -> None:
        self.writer.close()


# --------------------------------------------------------------------------- replay


@dataclass(frozen=True)
class ReplayOptions:
    """How to replay a bag (the CLI's options).

    Attributes:
        scan_topic, odom_topic, cmd_topic: topics (None: found automatically).
        goal: goal (x, y) in the odometry frame; None: see ``goal_from_end``.
        goal_from_end: use the last odometry pose as the goal (the default when the bag has
            odometry and no goal is given).
        mount_yaw_rad: LiDAR yaw in the robot's base frame; None (default): read it from the
            bag's /tf_static (base_link or base_footprint → the scan's frame), else 0.
        goal_tolerance_m, odom_timeout_s, accel_limit: the controller's settings.
        write_bag: write the MCAP output bag.
        plots: write the PNG plots.
        overwrite: replace an existing output folder.
    """

    scan_topic: str | None = None
    odom_topic: str | None = None
    cmd_topic: str | None = None
    goal: tuple[float, float] | None = None
    goal_from_end: bool = False
    mount_yaw_rad: float | None = None
    goal_tolerance_m: float = 0.2
    odom_timeout_s: float = 0.5
    accel_limit: bool = False
    write_bag: bool = True
    plots: bool = True
    overwrite: bool = False


def model_contract(path: str | os.PathLike[str]) -> Contract | None:
    """The contract stored in an ONNX policy's metadata, or None if it cannot be read (then
    :class:`~mapless.runtime.onnx_policy.OnnxPolicy` reports what is wrong with the file)."""
    from mapless.runtime import onnx_policy

    try:
        data = Path(path).read_bytes()
        metadata = onnx_policy.read_metadata(onnx_policy.create_session(data, str(path)))
        return Contract.from_dict(json.loads(metadata[onnx_policy.KEY_CONTRACT]))
    except (OSError, MaplessRuntimeError, KeyError, ValueError, TypeError):
        return None


def resolve_contract(model: str | os.PathLike[str] | Policy, contract: Contract | None) -> Contract:
    """The contract to replay with: the given one, else the policy file's own, else the
    policy object's ``contract`` attribute, else ``Contract()``."""
    if contract is not None:
        return contract
    if isinstance(model, str | os.PathLike):
        return model_contract(model) or Contract()
    own = getattr(model, "contract", None)
    return own if isinstance(own, Contract) else Contract()


def load_policy(model: str | os.PathLike[str] | Policy, contract: Contract) -> Policy:
    """An :class:`~mapless.runtime.onnx_policy.OnnxPolicy` for a path (refused if it was made
    for another contract); objects with ``act`` pass through."""
    if isinstance(model, str | os.PathLike):
        from mapless.runtime.onnx_policy import OnnxPolicy

        return OnnxPolicy(model, contract=contract)
    if not callable(getattr(model, "act", None)):
        raise MaplessRuntimeError(
            f"model must be a path to an ONNX policy or an object with act(state); got "
            f"{type(model).__name__}"
        )
    return model


def _describe_model(model: Any, policy: Policy) -> dict[str, Any]:
    describe = getattr(policy, "describe", None)
    if callable(describe):
        info = describe()
        if isinstance(info, dict):
            return info
    if isinstance(model, str | os.PathLike):
        return {"path": str(model)}
    return {"object": type(policy).__name__}


def _last_odom_pose(reader: Any, odom: TopicInfo) -> tuple[float, float, float] | None:
    """The last finite pose on the odometry topic (recording order), or None."""
    conns = [c for c in reader.connections if c.topic == odom.name and c.msgtype == ODOMETRY]
    ros1 = not reader.is2
    last: tuple[float, float, float] | None = None
    for conn, _, raw in reader.messages(connections=conns):
        pose = decode_odom_pose(raw, ros1)
        if pose is None:
            try:
                pose = odom_pose(reader.deserialize(raw, conn.msgtype))
            except Exception:  # a damaged message; the main pass counts it
                continue
        if math.isfinite(pose[0]) and math.isfinite(pose[1]) and math.isfinite(pose[2]):
            last = pose
    return last


def _prepare_out_dir(out_dir: Path, overwrite: bool) -> Path:
    """Check ``out_dir`` may be written; return the temporary folder to write into."""
    if out_dir.exists():
        if not out_dir.is_dir():
            raise MaplessRuntimeError(f"output {str(out_dir)!r} exists and is not a folder")
        if any(out_dir.iterdir()) and not overwrite:
            raise MaplessRuntimeError(
                f"output folder {str(out_dir)!r} exists and is not empty; choose another --out "
                "or pass --force to replace it"
            )
    tmp = out_dir.parent / f".{out_dir.name}.partial-{uuid.uuid4().hex[:8]}"
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        tmp.mkdir()
    except OSError as exc:
        raise MaplessRuntimeError(
            f"cannot create the output folder next to {str(out_dir)!r}: {exc.strerror or exc}"
        ) from None
    return tmp


def _commit_out_dir(tmp: Path, out_dir: Path) -> None:
    """Atomically (one rename) move the finished output into place."""
    old: Path | None = None
    if out_dir.exists():
        old = out_dir.parent / f".{out_dir.name}.old-{uuid.uuid4().hex[:8]}"
        out_dir.rename(old)
    tmp.rename(out_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def _atomic_out_dir(out_dir: Path, overwrite: bool) -> Iterator[Path]:
    """Yield a temporary folder that replaces ``out_dir`` only when the block succeeds.

    On any failure the temporary folder is removed, so a partial output never looks complete;
    write errors become a one-line MaplessRuntimeError.
    """
    tmp = _prepare_out_dir(out_dir, overwrite)
    try:
        yield tmp
        _commit_out_dir(tmp, out_dir)
    except OSError as exc:  # reading errors became MaplessRuntimeError inside open_bag
        shutil.rmtree(tmp, ignore_errors=True)
        raise MaplessRuntimeError(
            f"cannot write the replay output to {str(out_dir)!r}: {exc.strerror or exc}"
        ) from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def replay_bag(
    bag: str | os.PathLike[str],
    model: str | os.PathLike[str] | Policy,
    out_dir: str | os.PathLike[str],
    options: ReplayOptions | None = None,
    contract: Contract | None = None,
) -> dict[str, Any]:
    """Replay one bag through the controller and write every output into ``out_dir``.

    Args:
        bag: a ROS 1 ``.bag`` file or a ROS 2 bag folder (sqlite3 or MCAP).
        model: path to an ONNX policy (loaded with OnnxPolicy), or any object with ``act``.
        out_dir: the output folder (created; must not exist or be empty unless overwrite).
        options: topics, goal and controller settings.
        contract: the runtime contract (robot profile included). Default: the one stored in
            the ONNX file, i.e. what the policy was trained for; a given contract that differs
            from the file's is refused, naming the differences.

    Returns:
        The summary (what ``summary.json`` holds).

    Raises:
        MaplessRuntimeError: missing, corrupt or empty bag, no LaserScan topic, bad options.
    """
    opts = options or ReplayOptions()
    contract = resolve_contract(model, contract)
    out = Path(out_dir)
    bag_path = resolve_bag_path(bag)
    policy = load_policy(model, contract)
    gc_was_enabled = gc.isenabled()
    gc.disable()  # ~8% faster; what a replay allocates per scan forms no reference cycles
    try:
        with _atomic_out_dir(out, opts.overwrite) as tmp:
            summary = _replay_into(bag_path, model, policy, tmp, opts, contract)
    finally:
        if gc_was_enabled:
            gc.enable()
    summary["out_dir"] = str(out)
    logger.info("replay of %s written to %s", bag_path, out)
    return summary


def _replay_into(
    bag_path: Path,
    model: Any,
    policy: Policy,
    tmp: Path,
    opts: ReplayOptions,
    contract: Contract,
) -> dict[str, Any]:
    wall0 = time.perf_counter()
    warnings: list[str] = []
    with open_bag(bag_path) as reader:
        topics = select_topics(reader, opts.scan_topic, opts.odom_topic, opts.cmd_topic)
        if topics.unknown:
            msg = (
                "skipping topics with message types rosbags does not know (the bag carries "
                f"no definitions for them): {', '.join(topics.unknown)}"
            )
            logger.warning(msg)
            warnings.append(msg)
        if topics.scan.count == 0:
            raise MaplessRuntimeError(
                f"bag {str(bag_path)!r} is empty: LaserScan topic {topics.scan.name!r} has no "
                "messages"
            )
        if opts.mount_yaw_rad is not None:
            mount_yaw, mount_source = opts.mount_yaw_rad, "--mount-yaw"
        else:
            found = mount_yaw_from_tf(reader, topics.scan)
            mount_yaw, mount_source = found if found else (0.0, "default (no /tf_static for it)")
        if mount_yaw != 0.0:
            logger.info("LiDAR mount yaw %.1f° (%s)", math.degrees(mount_yaw), mount_source)
        config = ControllerConfig(
            contract=contract,
            mount_yaw_rad=mount_yaw,
            goal_tolerance_m=opts.goal_tolerance_m,
            odom_timeout_s=opts.odom_timeout_s,
            accel_limit=opts.accel_limit,
        )
        controller = Controller(policy, config)
        # The goal.
        have_odom = topics.odom is not None and topics.odom.count > 0
        goal_info: dict[str, Any]
        if opts.goal is not None:
            goal = (float(opts.goal[0]), float(opts.goal[1]))
            goal_info = {"source": "--goal", "frame": "odometry" if have_odom else "robot"}
        elif opts.goal_from_end or have_odom:
            if not have_odom:
                raise MaplessRuntimeError(
                    f"--goal-from-end needs odometry, but bag {str(bag_path)!r} has no "
                    f"nav_msgs/Odometry messages; topics found: "
                    + "; ".join(str(t) for t in topics.topics)
                )
            assert topics.odom is not None
            end = _last_odom_pose(reader, topics.odom)
            if end is None:
                raise MaplessRuntimeError(
                    f"odometry topic {topics.odom.name!r} has no readable message"
                )
            goal = (end[0], end[1])
            goal_info = {"source": "end of recording (last odometry pose)", "frame": "odometry"}
        else:
            goal = FIXED_GOAL_NO_ODOM
            goal_info = {"source": "fixed (no odometry)", "frame": "robot"}
        goal_info["x"], goal_info["y"] = goal
        if not have_odom:
            note = (
                "the bag has no odometry: the robot is taken to stand still at (0, 0) facing +x "
                f"and the goal is ({goal[0]:g}, {goal[1]:g}) m in that frame"
            )
            goal_info["note"] = note
            logger.warning(note)
            warnings.append(note)
        controller.set_goal(*goal)

        total = topics.scan.count
        table = StepTable(capacity=max(16, total))
        write_errors: tuple[type[BaseException], ...] = (OSError, *_writer_errors())
        try:
            out_bag = _OutputBag(tmp / "replay_bag", reader, topics) if opts.write_bag else None
        except write_errors as exc:
            raise _write_error(tmp, exc) from None
        undecodable: dict[str, int] = {}
        wanted = {topics.scan.name: LASER_SCAN}
        if topics.odom is not None:
            wanted[topics.odom.name] = ODOMETRY
        if topics.cmd is not None:
            wanted[topics.cmd.name] = topics.cmd.msgtype
        if opts.write_bag:
            for name in TF_TOPICS:
                wanted.setdefault(name, TF_MESSAGE)
        conns = [c for c in reader.connections if wanted.get(c.topic) == c.msgtype]
        odom_count = 0
        bad_odom = 0
        cmd_ns: list[int] = []
        cmd_values: list[tuple[float, float]] = []
        scan_name = topics.scan.name
        odom_name = topics.odom.name if topics.odom is not None else None
        deserialize = reader.deserialize
        ros1 = not reader.is2
        cmd_type = topics.cmd.msgtype if topics.cmd is not None else TWIST
        nan3 = (math.nan, math.nan, math.nan)
        pose, pose_s = nan3, math.nan  # the latest finite odometry, as the controller keeps it
        # Scans of one geometry wait here and go to the controller as one batch.
        pending: list[tuple[int, float, Any, tuple[float, float, float], float]] = []
        pending_key: tuple[Any, ...] | None = None
        progress = {"next_log": time.perf_counter() + PROGRESS_EVERY_S}
        outbox: list[tuple[Any, int, Any, int]] = []  # (connection, t_ns, raw, scan row or -1)

        def slow(conn: Any, raw: Any) -> Any:
            try:
                return deserialize(raw, conn.msgtype)
            except Exception as exc:  # one damaged message: skip it, count it, go on
                undecodable[conn.topic] = undecodable.get(conn.topic, 0) + 1
                logger.debug("cannot decode a %s on %s: %s", conn.msgtype, conn.topic, exc)
                return None

        def flush() -> None:
            now = time.perf_counter()
            if now > progress["next_log"]:
                progress["next_log"] = now + PROGRESS_EVERY_S
                logger.info("%s: %d of %d scans replayed", bag_path.name, table.n, total)
            batch: BatchResult | None = None
            if pending and pending_key is not None:
                a_min, a_inc, r_min, r_max, beams, frame = pending_key
                ranges = np.stack([np.asarray(row[2].ranges) for row in pending])
                poses = np.array([row[3] for row in pending], dtype=np.float64)
                batch = controller.on_scan_batch(
                    ranges,
                    a_min,
                    a_inc,
                    r_min,
                    r_max,
                    np.array([row[0] for row in pending], dtype=np.int64) * 1e-9,
                    poses,
                    [row[4] for row in pending],
                    frame_id=frame,
                )
                table.append_batch(
                    [row[0] for row in pending], [row[1] for row in pending], beams, batch, poses
                )
            if out_bag is not None:  # everything recorded up to here, in recording order
                try:
                    for conn, t_ns, raw, i in outbox:
                        out_bag.copy(conn.topic, conn.msgtype, t_ns, raw)
                        if i >= 0 and batch is not None:
                            out_bag.command(t_ns, batch, i)
                except write_errors as exc:
                    raise _write_error(tmp, exc) from None
                outbox.clear()
            pending.clear()

        for conn, t_ns, raw in reader.messages(connections=conns):
            topic = conn.topic
            if topic == scan_name:
                scan: Any = decode_scan(raw, ros1)
                if scan is None:
                    scan = slow(conn, raw)
                    if scan is None:
                        continue
                    stamp_s = _header_stamp_s(scan)
                    frame = str(getattr(getattr(scan, "header", None), "frame_id", ""))
                else:
                    stamp_s, frame = scan.stamp_s, scan.frame_id
                key = (
                    scan.angle_min,
                    scan.angle_increment,
                    scan.range_min,
                    scan.range_max,
                    int(np.size(scan.ranges)),
                    frame,
                )
                if key != pending_key or len(pending) >= REPLAY_BATCH:
                    flush()
                    pending_key = key
                if not have_odom:  # a robot standing still at the origin, always fresh
                    pose, pose_s = (0.0, 0.0, 0.0), t_ns * 1e-9
                if out_bag is not None:
                    outbox.append((conn, t_ns, raw, len(pending)))
                pending.append((t_ns, stamp_s, scan, pose, pose_s))
            elif topic == odom_name:
                odom = decode_odom_pose(raw, ros1)
                if odom is None:
                    msg = slow(conn, raw)
                    if msg is None:
                        continue
                    odom = odom_pose(msg)
                odom_count += 1
                if math.isfinite(odom[0]) and math.isfinite(odom[1]) and math.isfinite(odom[2]):
                    pose, pose_s = odom, t_ns * 1e-9
                else:
                    bad_odom += 1
                if out_bag is not None:
                    outbox.append((conn, t_ns, raw, -1))
            elif conn.msgtype == TF_MESSAGE and topic in TF_TOPICS:
                if out_bag is not None:
                    outbox.append((conn, t_ns, raw, -1))
            else:
                cmd = decode_twist(raw, cmd_type, ros1)
                if cmd is None:
                    msg = slow(conn, raw)
                    if msg is None:
                        continue
                    cmd = twist_of(msg, cmd_type)
                cmd_ns.append(t_ns)
                cmd_values.append(cmd)
        flush()
        if out_bag is not None:
            try:
                out_bag.close()
            except write_errors as exc:
                raise _write_error(tmp, exc) from None
    if bad_odom:
        msg = f"ignored {bad_odom} odometry message(s) with a non-finite pose"
        logger.warning(msg)
        warnings.append(msg)
    for topic, count in undecodable.items():
        msg = f"skipped {count} message(s) on {topic} that could not be decoded (damaged data)"
        logger.warning(msg)
        warnings.append(msg)
    if table.n == 0:
        raise MaplessRuntimeError(
            f"no LaserScan message of {topics.scan.name!r} in {str(bag_path)!r} could be "
            "decoded; the bag is empty or damaged"
        )
    if controller.rate_warning:
        warnings.append(controller.rate_warning)
    cmd_count = len(cmd_ns)
    if cmd_ns:
        table.cols["recorded"][: table.n] = align_recorded(
            table.column("bag_time_ns"), np.asarray(cmd_ns), np.asarray(cmd_values), CMD_HOLD_S
        )
    table.goal = goal

    write_steps_csv(table, tmp / "steps.csv")
    c = table.column
    numbers = summarize_steps(
        table.states(),
        table.faults(),
        np.isfinite(c("sectors")[:, 0]),
        c("blind"),
        c("scan_fault"),
        c("linear_x"),
        c("angular_z"),
        c("wheel_mps"),
        c("inference_s"),
        c("recorded"),
    )
    if numbers["n_policy_steps"] == 0:
        counts = {k: v for k, v in numbers["states"].items() if v}
        msg = (
            f"the policy never ran: controller states {counts}, faults {numbers['faults']}; "
            "see the fault column of steps.csv"
        )
        logger.warning(msg)
        warnings.append(msg)
    times = c("bag_time_ns")
    periods = np.diff(times) * 1e-9
    plots = write_plots(table, tmp, bag_path.name, contract.max_range_m) if opts.plots else []
    fault_details: dict[str, str] = {}  # the first detail of each fault reason
    for reason, detail in zip(table.faults(), table.details, strict=True):
        if reason and reason not in fault_details:
            fault_details[reason] = detail
    summary: dict[str, Any] = {
        "mapless_version": __version__,
        "bag": {
            "path": str(bag_path),
            "storage": bag_storage(bag_path),
            "duration_s": float((times[-1] - times[0]) * 1e-9),
            "topics": [
                {"name": t.name, "type": t.msgtype, "messages": t.count} for t in topics.topics
            ],
            "skipped_unknown_types": list(topics.unknown),
        },
        "topics": {
            "scan": topics.scan.name,
            "odom": topics.odom.name if topics.odom else None,
            "cmd": topics.cmd.name if topics.cmd else None,
            "cmd_type": topics.cmd.msgtype if topics.cmd else None,
        },
        "scan": {
            "beams": sorted({int(x) for x in c("n_beams").tolist()}),
            "rate_hz": float(1.0 / np.median(periods))
            if periods.size and np.median(periods) > 0
            else None,
        },
        "odometry": {"messages": odom_count, "used": have_odom},
        "recorded_commands": {"messages": cmd_count, "hold_s": CMD_HOLD_S} if topics.cmd else None,
        "goal": goal_info,
        "model": _describe_model(model, policy),
        "contract": contract_summary(contract),
        "controller": {
            "mount_yaw_rad": mount_yaw,
            "mount_yaw_source": mount_source,
            "goal_tolerance_m": opts.goal_tolerance_m,
            "odom_timeout_s": opts.odom_timeout_s,
            "accel_limit": opts.accel_limit,
        },
        **numbers,
        "first_fault_detail": next(iter(fault_details.values()), ""),
        "fault_details": fault_details,
        "warnings": warnings,
        "outputs": ["steps.csv", "summary.json", *plots]
        + (["replay_bag"] if opts.write_bag else []),
        "wall_s": time.perf_counter() - wall0,
    }
    safe: dict[str, Any] = json_safe(summary)
    (tmp / "summary.json").write_text(json.dumps(safe, indent=2) + "\n")
    return safe


def json_safe(value: Any) -> Any:
    """``value`` with NaN and ±inf floats replaced by None (strict JSON), recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


#: The example recording shipped in the package (simulator, MCAP, 100 scans).
EXAMPLE_BAG = example_bag()
#: The real recordings next to the repository (../shared/data/bags), when present.
SHARED_BAGS = (
    REPO_ROOT.parent / "shared" / "data" / "bags" / "neato-real-comprobo24" / "obstacle-avoider",
    REPO_ROOT.parent / "shared" / "data" / "bags" / "tb3-gazebo-walker" / "walker_bag",
    REPO_ROOT.parent
    / "shared"
    / "data"
    / "bags"
    / "hokuyo-real-leg-tracker"
    / "demo_stationary_simple_environment.bag",
)


def demo_bags(include_shared: bool = True) -> list[Path]:
    """The example bag, plus the real recordings in ../shared/data/bags that exist."""
    bags = [EXAMPLE_BAG] if EXAMPLE_BAG.exists() else []
    if include_shared:
        bags += [p for p in SHARED_BAGS if p.exists()]
    return bags


def _bag_name(path: Path) -> str:
    return path.stem if path.suffix == ".bag" else path.name


def replay_bags(
    bags: Sequence[str | os.PathLike[str]],
    model: str | os.PathLike[str] | Policy,
    out_dir: str | os.PathLike[str],
    options: ReplayOptions | None = None,
    contract: Contract | None = None,
) -> dict[str, Any]:
    """Replay several bags; one bag writes into ``out_dir``, several into ``out_dir/NAME``.

    With several bags the whole set is written into one temporary folder that replaces
    ``out_dir`` when every bag is done, so a failure in any bag leaves no partial set.

    Returns:
        ``{"out_dir": ..., "bags": [summary, ...]}``; with several bags the same object is
        written to ``out_dir/index.json``.
    """
    if not bags:
        raise MaplessRuntimeError("no bag given")
    out = Path(out_dir)
    contract = resolve_contract(model, contract)
    policy = load_policy(model, contract)
    if len(bags) == 1:
        return {"out_dir": str(out), "bags": [replay_bag(bags[0], policy, out, options, contract)]}
    names = [_bag_name(resolve_bag_path(b)) for b in bags]
    if len(set(names)) != len(names):
        names = [f"{i:02d}_{n}" for i, n in enumerate(names)]
    opts = options or ReplayOptions()
    # All bags go into one temporary folder that replaces out_dir at the end, as one bag does.
    inner = dataclasses.replace(opts, overwrite=False)
    with _atomic_out_dir(out, opts.overwrite) as tmp:
        summaries = []
        for bag, name in zip(bags, names, strict=True):
            s = replay_bag(bag, policy, tmp / name, inner, contract)
            s["out_dir"] = str(out / name)
            s["model"] = _describe_model(model, policy)
            summaries.append(s)
        index = {"out_dir": str(out), "bags": summaries}
        (tmp / "index.json").write_text(json.dumps(json_safe(index), indent=2) + "\n")
    return index


__all__ = [
    "CMD_HOLD_S",
    "EXAMPLE_BAG",
    "FIXED_GOAL_NO_ODOM",
    "POLICY_TOPICS",
    "SHARED_BAGS",
    "BagTopics",
    "ReplayOptions",
    "StepTable",
    "TopicInfo",
    "align_recorded",
    "bag_storage",
    "bag_topics",
    "cdr_float64_array",
    "cdr_string",
    "cdr_twist",
    "command_agreement",
    "csv_columns",
    "decode_odom_pose",
    "decode_scan",
    "decode_twist",
    "demo_bags",
    "json_safe",
    "latency_percentiles",
    "model_contract",
    "mount_yaw_from_tf",
    "open_bag",
    "replay_bag",
    "replay_bags",
    "resolve_bag_path",
    "resolve_contract",
    "select_topics",
    "summarize_steps",
    "write_steps_csv",
]
