"""The replay loop: one pass over a bag's messages, in recording order, through the controller.

Scans of one geometry are collected and go to
:meth:`~mapless.runtime.controller.Controller.on_scan_batch` together, each with the latest
odometry recorded before it (which gives exactly what one ``on_scan`` per scan gives, faster).
Odometry updates the pose, recorded commands are kept for the comparison with the policy's,
and with an output bag every message read plus the policy's commands (and markers) are
written to it, in recording order.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from mapless.runtime.controller import BatchResult, Controller
from mapless.runtime.replay.accounting import MessageAccount
from mapless.runtime.replay.bag import BagTopics, write_error, writer_errors
from mapless.runtime.replay.cdr import (
    decode_odom_pose,
    decode_twist,
    header_stamp_s,
    odom_pose,
    scan_fields,
    twist_of,
)
from mapless.runtime.replay.messages import LASER_SCAN, ODOMETRY, TF_MESSAGE, TF_TOPICS, TWIST
from mapless.runtime.replay.ros1_columns import Ros1Columns, read_ros1_columns
from mapless.runtime.replay.table import StepTable

if TYPE_CHECKING:
    from mapless.runtime.replay.output_bag import OutputBag

logger = logging.getLogger(__name__)

#: Consecutive scans of one geometry go to the controller in batches of at most this many.
REPLAY_BATCH = 8192
#: Long replays log their progress this often (seconds).
PROGRESS_EVERY_S = 10.0

Pose = tuple[float, float, float]
_NO_POSE: Pose = (math.nan, math.nan, math.nan)


class ReplayLoop:
    """Feeds one open bag's scan, odometry and command messages to a controller.

    After :meth:`run`, ``table`` holds one row per decoded scan, ``cmd_ns``/``cmd_values`` the
    recorded commands, ``account`` what was read of what the bag's index promises (lost
    messages included), and the odometry counters.

    Args:
        reader: an open rosbags AnyReader.
        topics: the topics chosen with :func:`~mapless.runtime.replay.bag.select_topics`.
        controller: the controller, with its goal set.
        out_bag: the output bag to write, or None.
        have_odom: whether the bag's odometry is used; without it the robot stands still at
            the origin with always-fresh odometry.
        out_dir: where outputs are written (named in write errors).
        bag_path: the bag (named in progress messages and the loss report).
    """

    def __init__(
        self,
        reader: Any,
        topics: BagTopics,
        controller: Controller,
        out_bag: OutputBag | None,
        have_odom: bool,
        out_dir: Path,
        bag_path: Path,
    ) -> None:
        self.reader = reader
        self.topics = topics
        self.controller = controller
        self.out_bag = out_bag
        self.have_odom = have_odom
        self.out_dir = out_dir
        self.label = bag_path.name
        self.total = topics.scan.count
        self.table = StepTable(capacity=max(16, self.total))
        self.odom_count = 0
        self.bad_odom = 0
        self.cmd_ns: list[int] = []
        self.cmd_values: list[tuple[float, float]] = []
        self._ros1 = not reader.is2
        self._cmd_type = topics.cmd.msgtype if topics.cmd is not None else TWIST
        self._write_errors: tuple[type[BaseException], ...] = (OSError, *writer_errors())
        # The latest finite odometry, as the controller keeps it.
        self._pose: Pose = _NO_POSE
        self._pose_s = math.nan
        # Scans of one geometry wait here and go to the controller as one batch:
        # (t_ns, header stamp, ranges as little-endian float32 bytes, pose, pose time).
        self._pending: list[tuple[int, float, Any, Pose, float]] = []
        self._pending_key: tuple[Any, ...] | None = None
        # Messages for the output bag since the last flush: (connection, t_ns, raw, row in
        # the pending batch or -1 for a message that is not a scan).
        self._outbox: list[tuple[Any, int, Any, int]] = []
        self._next_log = time.perf_counter() + PROGRESS_EVERY_S
        self.account = MessageAccount(reader, self.connections(), bag_path)

    def connections(self) -> list[Any]:
        """The reader's connections that the loop reads."""
        topics = self.topics
        wanted = {topics.scan.name: LASER_SCAN}
        if topics.odom is not None:
            wanted[topics.odom.name] = ODOMETRY
        if topics.cmd is not None:
            wanted[topics.cmd.name] = topics.cmd.msgtype
        if self.out_bag is not None:
            for name in TF_TOPICS:
                wanted.setdefault(name, TF_MESSAGE)
        return [c for c in self.reader.connections if wanted.get(c.topic) == c.msgtype]

    def run(self) -> None:
        """Read every message of the chosen topics, in recording order."""
        scan_name = self.topics.scan.name
        odom_name = self.topics.odom.name if self.topics.odom is not None else None
        if self._ros1 and self.out_bag is None:
            columns = read_ros1_columns(self.reader, self.account.connections, scan_name, odom_name)
            if columns is not None:
                self.account.record(columns.times, columns.last_t_ns)
                self._run_columns(columns)
                return
        for conn, t_ns, raw in self.account.messages():
            topic = conn.topic
            if topic == scan_name:
                self._on_scan(conn, t_ns, raw)
            elif topic == odom_name:
                self._on_odom(conn, t_ns, raw)
            elif conn.msgtype == TF_MESSAGE and topic in TF_TOPICS:
                if self.out_bag is not None:
                    self._outbox.append((conn, t_ns, raw, -1))
            else:
                self._on_command(conn, t_ns, raw)
        self._flush()
        if self.out_bag is not None:
            try:
                self.out_bag.close()
            except self._write_errors as exc:
                raise write_error(self.out_dir, exc) from None

    # ----------------------------------------------------------------------- messages

    def _deserialize(self, conn: Any, t_ns: int, raw: Any) -> Any:
        """rosbags' decoding (for what the fast decoders do not take), or None when the
        message is damaged: then it is counted as lost and skipped."""
        try:
            return self.reader.deserialize(raw, conn.msgtype)
        except Exception as exc:  # one damaged message: skip it, count it, go on
            self.account.undecodable(conn.topic, t_ns)
            logger.debug("cannot decode a %s on %s: %s", conn.msgtype, conn.topic, exc)
            return None

    def _on_scan(self, conn: Any, t_ns: int, raw: Any) -> None:
        fields = scan_fields(raw, self._ros1)
        if fields is not None:
            a_min, _, a_inc, r_min, r_max, offset, count, frame, stamp_s = fields
            ranges = raw[offset : offset + 4 * count]  # little-endian float32 bytes
        else:
            scan = self._deserialize(conn, t_ns, raw)
            if scan is None:
                return
            stamp_s = header_stamp_s(scan)
            frame = str(getattr(getattr(scan, "header", None), "frame_id", ""))
            a_min, a_inc = scan.angle_min, scan.angle_increment
            r_min, r_max = scan.range_min, scan.range_max
            ranges = np.asarray(scan.ranges, dtype="<f4").tobytes()
            count = len(ranges) // 4
        key = (a_min, a_inc, r_min, r_max, count, frame)
        if key != self._pending_key or len(self._pending) >= REPLAY_BATCH:
            self._flush()
            self._pending_key = key
        if not self.have_odom:  # a robot standing still at the origin, always fresh
            self._pose, self._pose_s = (0.0, 0.0, 0.0), t_ns * 1e-9
        if self.out_bag is not None:
            self._outbox.append((conn, t_ns, raw, len(self._pending)))
        self._pending.append((t_ns, stamp_s, ranges, self._pose, self._pose_s))

    def _on_odom(self, conn: Any, t_ns: int, raw: Any) -> None:
        odom = decode_odom_pose(raw, self._ros1)
        if odom is None:
            msg = self._deserialize(conn, t_ns, raw)
            if msg is None:
                return
            odom = odom_pose(msg)
        self.odom_count += 1
        if math.isfinite(odom[0]) and math.isfinite(odom[1]) and math.isfinite(odom[2]):
            self._pose, self._pose_s = odom, t_ns * 1e-9
        else:
            self.bad_odom += 1
        if self.out_bag is not None:
            self._outbox.append((conn, t_ns, raw, -1))

    def _on_command(self, conn: Any, t_ns: int, raw: Any) -> None:
        cmd = decode_twist(raw, self._cmd_type, self._ros1)
        if cmd is None:
            msg = self._deserialize(conn, t_ns, raw)
            if msg is None:
                return
            cmd = twist_of(msg, self._cmd_type)
        self.cmd_ns.append(t_ns)
        self.cmd_values.append(cmd)

    # ----------------------------------------------------------------------- batches

    def _run_columns(self, c: Ros1Columns) -> None:
        """The scans, odometry and commands of a bag read column-wise, through the controller
        in the batches the message-by-message loop forms (same keys, same sizes)."""
        self.odom_count = len(c.odom_pose)
        self.cmd_ns, self.cmd_values = c.cmd_t_ns, c.cmd_values
        n = c.scan_t_ns.size
        if self.have_odom:  # the latest finite odometry before each scan, as _on_odom keeps it
            odom = np.array(c.odom_pose, dtype=np.float64).reshape(-1, 3)
            finite = np.isfinite(odom).all(axis=1)
            self.bad_odom = int(np.count_nonzero(~finite))
            latest = np.searchsorted(c.odom_pos[finite], c.scan_pos) - 1
            poses, pose_s = np.full((n, 3), np.nan), np.full(n, np.nan)
            known = np.flatnonzero(latest >= 0)
            poses[known] = odom[finite][latest[known]]
            pose_s[known] = np.asarray(c.odom_t_ns, dtype=np.int64)[finite][latest[known]] * 1e-9
        else:  # a robot standing still at the origin, always fresh
            poses = np.zeros((n, 3))
            pose_s = c.scan_t_ns * 1e-9
        # a batch ends where the key of _on_scan changes (float ==, so NaN fields end one at
        # every scan) or after REPLAY_BATCH scans
        new_key = np.ones(n, dtype=np.bool_)
        with np.errstate(invalid="ignore"):
            new_key[1:] = (c.scan_fields[1:] != c.scan_fields[:-1]).any(axis=1)
        new_key[1:] |= c.scan_count[1:] != c.scan_count[:-1]
        frames = c.scan_frame
        if frames.count(frames[0]) != n:
            new_key[1:] |= np.array([a != b for a, b in itertools.pairwise(frames)], dtype=np.bool_)
        starts = np.flatnonzero(new_key).tolist()
        t_ns = c.scan_t_ns.tolist()
        stamps = c.scan_stamp_s.tolist()
        fields = c.scan_fields.tolist()
        counts = c.scan_count.tolist()
        for a, end in zip(starts, [*starts[1:], n], strict=True):
            for b0 in range(a, end, REPLAY_BATCH):
                b = min(b0 + REPLAY_BATCH, end)
                a_min, a_inc, r_min, r_max = fields[b0]
                self._log_progress()
                beams = counts[b0]
                self._run_batch(
                    (a_min, a_inc, r_min, r_max, beams, frames[b0]),
                    t_ns[b0:b],
                    stamps[b0:b],
                    c.ranges(b0, b, beams),
                    poses[b0:b],
                    pose_s[b0:b],
                )

    def _log_progress(self) -> None:
        now = time.perf_counter()
        if now > self._next_log:
            self._next_log = now + PROGRESS_EVERY_S
            logger.info("%s: %d of %d scans replayed", self.label, self.table.n, self.total)

    def _run_batch(
        self,
        key: tuple[Any, ...],
        t_ns: list[int],
        stamps: list[float],
        ranges: npt.NDArray[np.float32],
        poses: npt.NDArray[np.float64],
        pose_s: npt.NDArray[np.float64],
    ) -> BatchResult:
        """Scans of one geometry (``key``, as _on_scan forms it) through the controller, and
        their rows into the table; ``ranges``: (N, beams)."""
        a_min, a_inc, r_min, r_max, beams, frame = key
        batch = self.controller.on_scan_batch(
            ranges,
            a_min,
            a_inc,
            r_min,
            r_max,
            np.array(t_ns, dtype=np.int64) * 1e-9,
            poses,
            pose_s,
            frame_id=frame,
        )
        self.table.append_batch(t_ns, stamps, beams, batch, poses)
        return batch

    def _flush(self) -> None:
        """Run the pending scans through the controller; write the output bag up to here."""
        self._log_progress()
        pending = self._pending
        batch: BatchResult | None = None
        if pending and self._pending_key is not None:
            batch = self._run_batch(
                self._pending_key,
                [row[0] for row in pending],
                [row[1] for row in pending],
                _join_ranges([row[2] for row in pending], self._pending_key[4]),
                np.array([row[3] for row in pending], dtype=np.float64),
                np.array([row[4] for row in pending], dtype=np.float64),
            )
        if self.out_bag is not None:  # everything recorded up to here, in recording order
            goal = self.controller.goal
            try:
                for conn, t_ns, raw, i in self._outbox:
                    self.out_bag.copy(conn.topic, conn.msgtype, t_ns, raw)
                    if i >= 0 and batch is not None:
                        self.out_bag.command(t_ns, batch, i)
                        row = pending[i]
                        self.out_bag.markers(t_ns, row[1], batch, i, row[3], goal)
            except self._write_errors as exc:
                raise write_error(self.out_dir, exc) from None
            self._outbox.clear()
        pending.clear()


def _join_ranges(ranges: list[Any], beams: int) -> npt.NDArray[np.float32]:
    """One (N, beams) array from N scans' little-endian float32 range bytes (one copy, no
    numpy call per scan)."""
    joined: npt.NDArray[np.float32] = np.frombuffer(b"".join(ranges), dtype="<f4")
    return joined.reshape(len(ranges), beams)
