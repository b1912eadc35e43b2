"""``visualization_msgs/msg/MarkerArray`` as ROS 2 CDR bytes, fast enough to write one per scan.

rosbags' ``serialize_cdr`` of one step's markers (9 sector wedges, goal, commanded arc) takes
about a millisecond, several times what replaying the scan costs. :func:`cdr_marker_array`
writes the same bytes directly from :class:`~mapless.runtime.markers.MarkerData`
(tests/test_replay_markers.py checks them byte for byte against rosbags' serialization with
the typestore the output bag uses). Layout: little-endian CDR, each primitive aligned to its
size counted from the end of the 4-byte encapsulation header, strings as length (with the
terminating NUL) + bytes + NUL, sequences as a uint32 count + elements.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence

import numpy as np

from mapless.runtime.markers import MarkerData

_HEADER = b"\x00\x01\x00\x00"  # CDR, little endian
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_IDS = struct.Struct("<iii")
_POSE_SCALE = struct.Struct("<10d")  # position, orientation (identity), scale
_COLOR = struct.Struct("<4f")
_LIFETIME_LOCKED = _STAMP.pack(0, 0) + b"\x01"
_PAD = tuple(b"\x00" * k for k in range(8))


class _Buffer:
    """A growing CDR stream (offsets count from after the encapsulation header)."""

    __slots__ = ("data",)

    def __init__(self) -> None:
        self.data = bytearray()

    def align(self, size: int) -> None:
        pad = -len(self.data) % size
        if pad:
            self.data += b"\x00" * pad

    def u32(self, value: int) -> None:
        self.align(4)
        self.data += _U32.pack(value)

    def string(self, text: str) -> None:
        raw = text.encode()
        self.u32(len(raw) + 1)
        self.data += raw
        self.data += b"\x00"

    def stamp(self, sec: int, nanosec: int) -> None:
        self.align(4)
        self.data += _STAMP.pack(sec, nanosec)


def _marker(data: bytearray, m: MarkerData, stamp: bytes) -> None:
    data += _PAD[-len(data) % 4]
    data += stamp  # header.stamp
    data += _names(m.frame_id, m.ns, len(data) % 4)  # header.frame_id, ns
    data += _IDS.pack(m.id, m.type, m.action)
    data += _PAD[-len(data) % 8]
    x, y, z = m.position
    sx, sy, sz = m.scale
    data += _POSE_SCALE.pack(x, y, z, 0.0, 0.0, 0.0, 1.0, sx, sy, sz)
    data += _COLOR.pack(*m.color)  # offset is a multiple of 8 here
    data += _LIFETIME_LOCKED  # lifetime 0 (forever), frame_locked
    data += _PAD[-len(data) % 4]
    data += _U32.pack(len(m.points))
    if m.points:
        data += _PAD[-len(data) % 8]
        data += np.asarray(m.points, dtype="<f8").tobytes()
    data += _U32.pack(len(m.colors))  # aligned: points are 24 bytes each
    if m.colors:
        data += np.asarray(m.colors, dtype="<f4").tobytes()
    data += _tail(len(data) % 4)


@functools.cache
def _names(frame_id: str, ns: str, offset: int) -> bytes:
    """header.frame_id and ns written ``offset`` past a multiple of 4, padded for the ids."""
    buf = _Buffer()
    buf.data += b"\x00" * offset
    buf.string(frame_id)
    buf.string(ns)
    buf.align(4)
    return bytes(buf.data[offset:])


@functools.cache
def _tail(offset: int) -> bytes:
    """The constant end of a Marker (texture, uv_coordinates, text, mesh fields: all empty),
    written at an offset that is ``offset`` past a multiple of 4."""
    buf = _Buffer()
    buf.data += b"\x00" * offset
    buf.string("")  # texture_resource
    buf.stamp(0, 0)  # texture: sensor_msgs/CompressedImage header, format, data
    buf.string("")
    buf.string("")
    buf.u32(0)
    buf.u32(0)  # uv_coordinates
    buf.string("")  # text
    buf.string("")  # mesh_resource
    buf.string("")  # mesh_file: filename, data
    buf.u32(0)
    buf.data += b"\x00"  # mesh_use_embedded_materials
    return bytes(buf.data[offset:])


def cdr_marker_array(markers: Sequence[MarkerData], stamp_ns: int) -> bytes:
    """One ``visualization_msgs/msg/MarkerArray`` (every header stamped ``stamp_ns``) as CDR.

    Each marker has the identity orientation, an infinite lifetime, ``frame_locked`` true and
    empty texture, mesh and text fields, as the node's ``~/sectors`` markers have.
    """
    stamp = _STAMP.pack(*divmod(int(stamp_ns), 1_000_000_000))
    data = bytearray(_U32.pack(len(markers)))
    for m in markers:
        _marker(data, m, stamp)
    return _HEADER + bytes(data)


__all__ = ["cdr_marker_array"]
