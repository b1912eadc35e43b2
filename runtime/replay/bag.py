"""Bag access: open a ROS 1 or ROS 2 bag with rosbags, list and choose its topics.

``rosbags`` is the ``replay`` extra; it is imported on first use, so importing this module is
cheap. Read errors of any kind become one :class:`MaplessRuntimeError` naming the file.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import os
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mapless.runtime.assets import example_bag
from mapless.runtime.controller import yaw_from_quaternion
from mapless.runtime.data import SHARED_BAGS, existing_shared
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.replay.messages import (
    LASER_SCAN,
    ODOMETRY,
    TF_MESSAGE,
    TWIST,
    TWIST_STAMPED,
)

logger = logging.getLogger(__name__)

#: Frames a LiDAR's mount yaw is measured from, in order of preference (REP 105).
BASE_FRAMES = ("base_link", "base_footprint")


def rosbags_modules() -> Any:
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
def typestore() -> Any:
    _, _, typesys = rosbags_modules()
    return typesys.get_typestore(typesys.Stores.ROS2_HUMBLE)


class _DefaultTypes:
    """AnyReader's ``default_typestore``: ROS 2 Humble's types, built on first use.

    AnyReader reads only its ``fielddefs``, and only for a bag without any type definitions
    (ROS 1 bags, MCAP and recent sqlite3 bags carry their own), so most replays never pay
    for building the full store (it imports every ROS 2 distribution's type module)."""

    def __bool__(self) -> bool:
        return True

    @property
    def fielddefs(self) -> Any:
        return typestore().fielddefs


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


@functools.cache
def reader_errors() -> tuple[type[BaseException], ...]:
    """What rosbags (and the storage libraries under it) raise for a damaged file."""
    import sqlite3  # here, not at import: `mapless replay` starts faster

    highlevel, rosbag2, typesys = rosbags_modules()
    from rosbags import rosbag1
    from rosbags.serde import SerdeError

    return (
        highlevel.AnyReaderError,
        rosbag1.ReaderError,
        rosbag2.ReaderError,
        SerdeError,
        typesys.TypesysError,
        OSError,
        EOFError,
        RuntimeError,  # lz4 (compressed ROS 1 chunks)
        sqlite3.Error,
        struct.error,
        ValueError,
        KeyError,
        IndexError,
        AssertionError,
        UnicodeDecodeError,
    )


def writer_errors() -> tuple[type[BaseException], ...]:
    _, rosbag2, _ = rosbags_modules()
    return (rosbag2.WriterError,)


def write_error(where: Path, exc: BaseException) -> MaplessRuntimeError:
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
    highlevel, _, _ = rosbags_modules()
    bag = resolve_bag_path(path)
    errors = reader_errors()
    try:
        reader = highlevel.AnyReader([bag], default_typestore=_DefaultTypes())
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


#: The example recording shipped in the package (simulator, MCAP, 100 scans).
EXAMPLE_BAG = example_bag()


def demo_bags(include_shared: bool = True) -> list[Path]:
    """The example bag, plus the real recordings of the shared data
    (:data:`mapless.runtime.data.SHARED_BAGS`) that exist here."""
    bags = [EXAMPLE_BAG] if EXAMPLE_BAG.exists() else []
    if include_shared:
        bags += list(existing_shared(SHARED_BAGS).values())
    return bags


def bag_name(path: Path) -> str:
    return path.stem if path.suffix == ".bag" else path.name
