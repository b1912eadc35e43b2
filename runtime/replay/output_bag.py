"""The output bag: a ROS 2 bag in MCAP storage with the recording's scan, odometry and
transform messages plus the policy's commands on :data:`POLICY_TOPICS` and, optionally, what
the policy sees as ``visualization_msgs/MarkerArray`` on ``/mapless/sectors`` (the node's
``~/sectors`` markers, from :mod:`mapless.runtime.markers`)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

from mapless.runtime.controller import BatchResult, ControllerState, Fault
from mapless.runtime.markers import goal_polar, policy_markers
from mapless.runtime.replay.bag import BagTopics, rosbags_modules, typestore
from mapless.runtime.replay.cdr import cdr_float64_array, cdr_string, cdr_twist
from mapless.runtime.replay.marker_cdr import cdr_marker_array
from mapless.runtime.replay.mcap_crc import mcap_files, write_chunk_crcs
from mapless.runtime.replay.messages import (
    FLOAT64_ARRAY,
    LASER_SCAN,
    MARKER_ARRAY,
    ODOMETRY,
    POLICY_TOPICS,
    STRING,
    TF_MESSAGE,
    TF_TOPICS,
    TWIST,
)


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


#: The frame the markers are drawn in (the node's ``base_frame`` default, REP 105).
MARKER_FRAME = "base_link"


class OutputBag:
    """The MCAP bag: the original scan, odometry and /tf, /tf_static messages plus the
    policy's commands.

    Args:
        path: the bag folder to create.
        reader: the open input bag.
        topics: the input topics being replayed.
        markers_range_m: write one MarkerArray per scan on ``POLICY_TOPICS["sectors"]``,
            sector wedges coloured over 0..this range (the contract's ``max_range_m``);
            None: no markers.
    """

    def __init__(
        self, path: Path, reader: Any, topics: BagTopics, markers_range_m: float | None = None
    ) -> None:
        _, rosbag2, _ = rosbags_modules()
        self.store = typestore()
        self.is_ros1 = not reader.is2
        self.reader = reader
        self.path = path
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
        self.markers_range_m = markers_range_m
        self.sectors = (
            add(POLICY_TOPICS["sectors"], MARKER_ARRAY, typestore=self.store)
            if markers_range_m is not None
            else None
        )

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

    def markers(
        self,
        t_ns: int,
        stamp_s: float,
        batch: BatchResult,
        i: int,
        pose: tuple[float, float, float],
        goal: tuple[float, float] | None,
    ) -> None:
        """Write what the policy saw for scan ``i`` of a batch (no-op without markers).

        Args:
            t_ns: the scan's bag time (the message's log time).
            stamp_s: the scan's header stamp (the markers' header stamp; ``t_ns`` when not
                finite).
            batch: the controller's results; i: the row.
            pose: the odometry pose the controller used for the scan (NaN: none yet).
            goal: the controller's goal (odometry frame), None without one.
        """
        if self.sectors is None or self.markers_range_m is None:
            return
        has = bool(batch.has_sectors[i])
        distance, bearing = goal_polar(pose, goal)
        cmd = batch.command
        markers = policy_markers(
            batch.sectors[i] if has else None,
            batch.blind[i] if has else None,
            distance,
            bearing,
            float(cmd.linear_x[i]),
            float(cmd.angular_z[i]),
            self.markers_range_m,
            frame_id=MARKER_FRAME,
        )
        stamp_ns = round(stamp_s * 1e9) if math.isfinite(stamp_s) and stamp_s >= 0 else t_ns
        self.writer.write(self.sectors, t_ns, cdr_marker_array(markers, stamp_ns))

    def close(self) -> None:
        self.writer.close()
        for mcap in mcap_files([self.path]):  # a checksum on every chunk, like ros2 bag record
            write_chunk_crcs(mcap)
