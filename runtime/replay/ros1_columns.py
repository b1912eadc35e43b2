"""ROS 1 bags read column-wise: every message of the replayed topics in one pass per chunk.

rosbags' ``Reader.messages`` yields one message at a time (about 8 µs each on the AMD EPYC
VM, index look-up, record header parsing and a ``BytesIO`` per message) and replay then
decodes each scan in Python. For a ROS 1 bag this module reads the same messages in the
same order from the same index (rosbags' own, parsed when the bag was opened), but a chunk
at a time: the record headers and the LaserScan fields of all messages of a chunk are
gathered with numpy at the offsets the index gives, checked against what rosbags checks
(message record, connection, recording time) and against the layout
:func:`~mapless.runtime.replay.cdr.scan_fields` accepts, and the ranges stay slices of the
chunk's bytes.

:func:`read_ros1_columns` returns None for anything it does not take (several files, a
record that is not where the index says, a scan in another layout, an odometry or command
message the fast decoders refuse, a chunk that cannot be read): the caller then replays the
bag message by message, which reports or decodes such messages exactly as before. Nothing is
given to the controller before the whole bag has been read, so falling back changes nothing.
tests/test_replay_columns.py checks that both ways give the same steps.csv and summary.json.
"""

from __future__ import annotations

import itertools
import logging
import mmap
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.runtime.replay.cdr import decode_odom_pose, decode_twist

logger = logging.getLogger(__name__)

#: Above this many bytes of decompressed chunks (BZ2, LZ4) the bag is read message by
#: message instead: the column-wise read holds them until the scans are replayed
#: (uncompressed chunks are used where they lie in the memory-mapped file).
MAX_COLUMN_BYTES = 1 << 30

_U8 = np.uint8
_LE_U32 = np.dtype("<u4")
_LE_I32 = np.dtype("<i4")
_LE_F32 = np.dtype("<f4")


@dataclass
class Ros1Columns:
    """The replayed topics of a ROS 1 bag, in the order rosbags' reader yields them.

    Attributes:
        times: per topic, the recording times (ns) of its messages, in read order.
        last_t_ns: the recording time of the last message read (None: none).
        scan_t_ns, scan_stamp_s: per scan, recording time and header stamp (seconds).
        scan_fields: per scan (angle_min, angle_increment, range_min, range_max) as float32
            values, (N, 4); scan_count: beams per scan; scan_frame: frame_id per scan.
        pieces: per chunk, (rows of its scans, the chunk's bytes, offsets of their ranges):
            :meth:`ranges` copies them out batch by batch.
        scan_pos, odom_pos: positions of the scans and odometry messages in read order.
        odom_t_ns, odom_pose: recording time and (x, y, yaw) of each odometry message.
        cmd_t_ns, cmd_values: recording time and (linear.x, angular.z) of each command.
    """

    times: dict[str, list[int]]
    last_t_ns: int | None
    scan_t_ns: npt.NDArray[np.int64]
    scan_stamp_s: npt.NDArray[np.float64]
    scan_fields: npt.NDArray[np.float32]
    scan_count: npt.NDArray[np.int64]
    scan_frame: list[str]
    pieces: list[tuple[npt.NDArray[np.int64], Any, npt.NDArray[np.int64]]]
    scan_pos: npt.NDArray[np.int64]
    odom_pos: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    odom_t_ns: list[int] = field(default_factory=list)
    odom_pose: list[tuple[float, float, float]] = field(default_factory=list)
    cmd_t_ns: list[int] = field(default_factory=list)
    cmd_values: list[tuple[float, float]] = field(default_factory=list)
    _buffer: npt.NDArray[np.float32] = field(
        default_factory=lambda: np.zeros((0, 0), dtype=np.float32)
    )

    def ranges(self, a: int, b: int, beams: int) -> npt.NDArray[np.float32]:
        """The ranges of scans ``a:b``, which have ``beams`` beams each, as (b - a, beams)
        float32, in a buffer that the next call overwrites (one buffer for every batch: a
        new 16 MB array per batch costs more in page faults than the copy itself)."""
        buf = self._buffer
        if buf.shape[0] < b - a or buf.shape[1] != beams:
            buf = self._buffer = np.empty((b - a, beams), dtype=np.float32)
        out = buf[: b - a]
        for rows, raw, first in self.pieces:
            if rows[-1] < a or rows[0] >= b:
                continue
            lo, hi = np.searchsorted(rows, [a, b]).tolist()
            _fill_ranges(out, rows[lo:hi] - a, raw, first[lo:hi], beams)
        return out


class _Unsupported(Exception):
    """Something the column-wise read does not take: read the bag message by message."""


def _u32(buf: npt.NDArray[np.uint8], at: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Little-endian uint32 at each offset of ``at`` (every offset + 4 within ``buf``)."""
    values: npt.NDArray[np.int64] = (
        buf[at[:, None] + np.arange(4)].view(_LE_U32).reshape(-1).astype(np.int64)
    )
    return values


def _header_template(header: bytes) -> tuple[npt.NDArray[np.bool_], int, int]:
    """A message data record header: (mask of the bytes every such header of the chunk must
    share, offset of the conn value, offset of the time value); raises _Unsupported unless it
    holds op=0x02, a 4-byte conn and an 8-byte time."""
    fixed = np.ones(len(header), dtype=np.bool_)
    pos, conn_at, time_at, op = 0, -1, -1, None
    while pos < len(header):
        if pos + 4 > len(header):
            raise _Unsupported("record header field size")
        size = int.from_bytes(header[pos : pos + 4], "little")
        pos += 4
        name, sep, value = header[pos : pos + size].partition(b"=")
        if not sep or pos + size > len(header):
            raise _Unsupported("record header field")
        start = pos + len(name) + 1
        if name == b"op":
            op = value
        elif name == b"conn" and len(value) == 4:
            conn_at = start
            fixed[start : start + 4] = False
        elif name == b"time" and len(value) == 8:
            time_at = start
            fixed[start : start + 8] = False
        pos += size
    if op != b"\x02" or conn_at < 0 or time_at < 0:
        raise _Unsupported("not a message data record")
    return fixed, conn_at, time_at


def _chunk_records(
    raw: Any, offsets: npt.NDArray[np.int64], conn_ids: npt.NDArray[np.int64], times: Any
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """The message data records of one chunk at ``offsets``: (the chunk as uint8, offset and
    length of each message's data). Checks what rosbags' reader checks for each (a message
    data record of that connection at that recording time, data inside the chunk)."""
    buf = np.frombuffer(raw, dtype=_U8)
    size = buf.size
    if offsets.min() < 0 or offsets.max() + 4 > size:
        raise _Unsupported("record offset outside the chunk")
    hlen = _u32(buf, offsets)
    h = int(hlen[0])
    if (hlen != h).any() or offsets.max() + 8 + h > size:
        raise _Unsupported("record headers of different sizes")
    o0 = int(offsets[0])
    fixed, conn_at, time_at = _header_template(bytes(raw[o0 + 4 : o0 + 4 + h]))
    headers = buf[offsets[:, None] + 4 + np.arange(h)]
    if (headers[:, fixed] != headers[0, fixed]).any():
        raise _Unsupported("record headers of different layouts")
    conn = headers[:, conn_at : conn_at + 4].copy().view(_LE_U32).reshape(-1)
    sec_nsec = headers[:, time_at : time_at + 8].copy().view(_LE_U32).reshape(-1, 2)
    stamp = sec_nsec[:, 0].astype(np.int64) * 10**9 + sec_nsec[:, 1].astype(np.int64)
    if (conn != conn_ids).any() or (stamp != times).any():
        raise _Unsupported("record of another connection or time than the index says")
    data_len = _u32(buf, offsets + 4 + h)
    data_at = offsets + 8 + h
    if (data_at + data_len > size).any():
        raise _Unsupported("message data past the end of the chunk")
    return buf, data_at, data_len


def _scan_columns(
    raw: Any, buf: npt.NDArray[np.uint8], at: npt.NDArray[np.int64], length: Any
) -> tuple[Any, Any, Any, list[str], Any]:
    """ROS 1 LaserScans at ``at`` (data offsets in the chunk): (stamps, fields (n, 4), beam
    counts, frames, offsets of the ranges), in the layout scan_fields accepts, else
    _Unsupported."""
    end = at + length
    if (length < 16).any():
        raise _Unsupported("scan shorter than its header")
    sec = buf[at[:, None] + 4 + np.arange(4)].view(_LE_I32).reshape(-1)
    nsec = buf[at[:, None] + 8 + np.arange(4)].view(_LE_U32).reshape(-1)
    frame_len = _u32(buf, at + 12)
    pos = at + 16 + frame_len
    if (pos + 32 > end).any():
        raise _Unsupported("scan fields past the end of the message")
    f = buf[pos[:, None] + np.arange(32)].view(_LE_U32).reshape(-1, 8)
    count = f[:, 7].astype(np.int64)
    stop = pos + 32 + 4 * count
    if (stop + 4 > end).any():
        raise _Unsupported("ranges past the end of the message")
    n_int = _u32(buf, stop)
    tail = stop + 4 + 4 * n_int
    if ((tail > end) | (end > tail + 3)).any():
        raise _Unsupported("scan of another length than its fields say")
    fields = f[:, [0, 2, 5, 6]].view(_LE_F32)  # angle_min, angle_increment, range_min, max
    stamp_s = sec.astype(np.float64) + 1e-9 * nsec.astype(np.float64)
    n = int(at.size)
    first_len = int(frame_len[0])
    frames: list[str]
    same = (frame_len == first_len).all()
    if same and first_len:
        same = (buf[at[:, None] + 16 + np.arange(first_len)] == buf[at[0] + 16 : pos[0]]).all()
    if same:
        frames = [bytes(raw[int(at[0]) + 16 : int(pos[0])]).decode("utf-8", "replace")] * n
    else:
        starts, ends = (at + 16).tolist(), pos.tolist()
        frames = [
            bytes(raw[a:b]).decode("utf-8", "replace") for a, b in zip(starts, ends, strict=True)
        ]
    return stamp_s, fields, count, frames, pos + 32


def _fill_ranges(
    out: npt.NDArray[np.float32], rows: Any, raw: Any, first: npt.NDArray[np.int64], beams: int
) -> None:
    """``out[rows]`` = the ranges of ``beams`` little-endian float32 at each offset of
    ``first`` in ``raw``: one strided copy when the scans lie evenly spaced in the chunk."""
    k = int(first.size)
    step = np.diff(first)
    if k > 1 and (step == step[0]).all() and step[0] >= 4 * beams:
        out[rows] = np.ndarray(
            (k, beams), dtype=_LE_F32, buffer=raw, offset=int(first[0]), strides=(int(step[0]), 4)
        )
        return
    view = memoryview(raw)  # (a no-op for a view already)
    out[rows] = np.frombuffer(
        b"".join([view[a : a + 4 * beams] for a in first.tolist()]), dtype=_LE_F32
    ).reshape(k, beams)


def read_ros1_columns(
    reader: Any, connections: Sequence[Any], scan_topic: str, odom_topic: str | None
) -> Ros1Columns | None:
    """Read ``connections`` of an open ROS 1 AnyReader column-wise (module docstring), or
    None when the bag should be read message by message."""
    try:
        return _read(reader, connections, scan_topic, odom_topic)
    except _Unsupported as exc:
        logger.debug("reading message by message: %s", exc)
        return None
    except Exception as exc:  # a damaged chunk: the message-by-message read reports it
        logger.debug("reading message by message: %s: %s", type(exc).__name__, exc)
        return None


def _read(
    reader: Any, connections: Sequence[Any], scan_topic: str, odom_topic: str | None
) -> Ros1Columns | None:
    readers = getattr(reader, "readers", None)
    if getattr(reader, "is2", True) or not readers or len(readers) != 1 or not connections:
        return None
    r1 = readers[0]
    indexes, chunks, bio = (getattr(r1, k, None) for k in ("indexes", "chunks", "bio"))
    if not isinstance(indexes, dict) or not isinstance(chunks, dict) or bio is None:
        return None
    # rosbags merges the connections' time-sorted index lists with heapq.merge: by time,
    # ties in the order of the connections, then of the list; a stable sort of the
    # concatenated lists gives the same order.
    lists = [indexes[c.id] for c in connections]
    n = sum(len(x) for x in lists)
    if n == 0:
        return None
    entries = np.fromiter(
        itertools.chain.from_iterable(itertools.chain.from_iterable(lists)),
        dtype=np.int64,
        count=3 * n,
    ).reshape(n, 3)
    which = np.repeat(np.arange(len(lists)), [len(x) for x in lists])
    order = np.argsort(entries[:, 0], kind="stable")
    entries, which = entries[order], which[order]
    t_ns, chunk_pos, offset = entries[:, 0], entries[:, 1], entries[:, 2]
    conn_ids = np.array([c.id for c in connections], dtype=np.int64)[which]
    topic_of = [c.topic for c in connections]
    topics = list(dict.fromkeys(topic_of))
    topic_k = np.array([topics.index(t) for t in topic_of], dtype=np.int64)[which]
    kind = np.array(
        [0 if t == scan_topic else 1 if t == odom_topic else 2 for t in topic_of], dtype=np.int8
    )[which]
    positions = np.unique(chunk_pos)

    is_scan = kind == 0
    n_scans = int(np.count_nonzero(is_scan))
    scan_index = np.cumsum(is_scan) - 1  # message -> its row among the scans
    stamp_s = np.empty(n_scans)
    fields = np.empty((n_scans, 4), dtype=np.float32)
    count = np.empty(n_scans, dtype=np.int64)
    frames: list[str] = [""] * n_scans
    pieces: list[tuple[Any, Any, Any]] = []  # per chunk: scan rows, chunk, range offsets
    other: dict[int, Any] = {}  # message -> its data (odometry and commands)
    # the messages of each chunk (several chunks when times overlap), read chunk by chunk
    # the file mapped, not read: uncompressed chunks are used where they lie
    whole = memoryview(mmap.mmap(bio.fileno(), 0, access=mmap.ACCESS_READ))
    held = 0
    by_chunk = np.argsort(chunk_pos, kind="stable")
    bounds = np.searchsorted(chunk_pos[by_chunk], positions)
    for k, p in enumerate(positions.tolist()):
        rows = by_chunk[bounds[k] : bounds[k + 1] if k + 1 < bounds.size else n]
        chunk = chunks[p]
        if chunk.datapos + chunk.datasize > len(whole):
            raise _Unsupported("chunk past the end of the file")
        stored = whole[chunk.datapos : chunk.datapos + chunk.datasize]
        raw = chunk.decompressor(stored)
        if raw is not stored:  # a compressed chunk, decompressed into memory
            held += len(raw)
            if held > MAX_COLUMN_BYTES:
                raise _Unsupported("more decompressed chunks than the column-wise read holds")
        buf, at, length = _chunk_records(raw, offset[rows], conn_ids[rows], t_ns[rows])
        scans = is_scan[rows]
        if scans.any():
            s_rows = scan_index[rows[scans]]
            st, fi, co, fr, first = _scan_columns(raw, buf, at[scans], length[scans])
            stamp_s[s_rows], fields[s_rows], count[s_rows] = st, fi, co
            for j, frame in zip(s_rows.tolist(), fr, strict=True):
                frames[j] = frame
            pieces.append((s_rows, raw, first))
        view = memoryview(raw)
        for m, a, ln in zip(
            rows[~scans].tolist(), at[~scans].tolist(), length[~scans].tolist(), strict=True
        ):
            other[m] = view[a : a + ln]

    times = {topic: t_ns[topic_k == k].tolist() for k, topic in enumerate(topics)}
    t_list = t_ns.tolist()
    columns = Ros1Columns(
        times=times,
        last_t_ns=t_list[-1],
        scan_t_ns=t_ns[is_scan],
        scan_stamp_s=stamp_s,
        scan_fields=fields,
        scan_count=count,
        scan_frame=frames,
        pieces=pieces,
        scan_pos=np.flatnonzero(is_scan),
    )
    odom_pos: list[int] = []
    types = [c.msgtype for c in connections]
    for m in sorted(other):
        msgtype = types[int(which[m])]
        if kind[m] == 1:
            pose = decode_odom_pose(other[m], True)
            if pose is None:
                raise _Unsupported("odometry the fast decoder does not take")
            odom_pos.append(m)
            columns.odom_t_ns.append(t_list[m])
            columns.odom_pose.append(pose)
        else:
            cmd = decode_twist(other[m], msgtype, True)
            if cmd is None:
                raise _Unsupported("a command the fast decoder does not take")
            columns.cmd_t_ns.append(t_list[m])
            columns.cmd_values.append(cmd)
    columns.odom_pos = np.array(odom_pos, dtype=np.int64)
    return columns
