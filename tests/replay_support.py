"""Helpers for the replay tests: a tiny mapless ONNX policy, bags written with rosbags, CSV.

Not a test module (no tests here); imported by tests/test_replay_*.py.
"""

from __future__ import annotations

import csv
import json
import math
import sqlite3
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mapless.runtime.contract import N_SECTORS, Contract
from mapless.runtime.onnx_policy import (
    FORMAT,
    FORMAT_VERSION,
    KEY_ACTION_DIM,
    KEY_ARCHITECTURE,
    KEY_CONTRACT,
    KEY_CONTRACT_FINGERPRINT,
    KEY_CONTRACT_VERSION,
    KEY_FORMAT,
    KEY_FORMAT_VERSION,
    KEY_OBS_DIM,
)


def write_tiny_policy(path: Path, contract: Contract | None = None, forward: float = 0.0) -> Path:
    """A 14→2 linear+tanh ONNX policy with mapless metadata: steers toward the goal.

    left = tanh(0.8·cos β − 1.2·sin β − 0.6·front), right = tanh(0.8·cos β + 1.2·sin β +
    0.6·front) where β is the goal bearing and ``front`` the middle sector's closeness: turns
    toward the goal, and left when something is ahead. Under a history contract (obs 14·k)
    the weights read the newest state and, with half the weight, the oldest one. ``forward``
    is added to both wheels' bias (a policy that drives forward more).
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    contract = contract or Contract()
    newest = np.zeros((14, 2), dtype=np.float32)
    newest[11] = [-1.2, 1.2]  # sin(bearing): goal to the left -> right wheel faster
    newest[12] = [0.8, 0.8]  # cos(bearing): goal ahead -> forward
    newest[4] = [0.6, -0.6]  # middle sector distance (normalized): far -> no turn
    obs_dim = contract.obs_dim
    w = np.zeros((obs_dim, 2), dtype=np.float32)
    w[obs_dim - 14 :] = newest
    if obs_dim > 14:
        w[:14] += 0.5 * newest
    b = np.array([-0.6 + forward, 0.6 + forward], dtype=np.float32)
    graph = helper.make_graph(
        [
            helper.make_node("Gemm", ["obs", "W", "b"], ["z"]),
            helper.make_node("Tanh", ["z"], ["action"]),
        ],
        "tiny_policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", obs_dim])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 2])],
        [numpy_helper.from_array(w, "W"), numpy_helper.from_array(b, "b")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 9
    entries = {
        KEY_FORMAT: FORMAT,
        KEY_FORMAT_VERSION: FORMAT_VERSION,
        KEY_CONTRACT_VERSION: contract.to_dict()["contract_version"],
        KEY_CONTRACT_FINGERPRINT: contract.fingerprint,
        KEY_CONTRACT: json.dumps(contract.to_dict(), sort_keys=True),
        KEY_OBS_DIM: str(obs_dim),
        KEY_ACTION_DIM: "2",
        KEY_ARCHITECTURE: "test-linear",
    }
    for key, value in entries.items():
        prop = model.metadata_props.add()
        prop.key, prop.value = key, value
    onnx.checker.check_model(model)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path


class GoalSeekingStub:
    """A policy object (not ONNX): turns toward the goal; counts its calls."""

    def __init__(self) -> None:
        self.calls = 0

    def act(self, state: np.ndarray) -> np.ndarray:
        self.calls += 1
        s, c = float(state[10]), float(state[11])
        return np.array([0.5 * c - 0.5 * s, 0.5 * c + 0.5 * s], dtype=np.float32)


# --------------------------------------------------------------------------- bags


def typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _time(store: Any, t_ns: int) -> Any:
    return store.types["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)


def _header(store: Any, t_ns: int, frame: str) -> Any:
    return store.types["std_msgs/msg/Header"](stamp=_time(store, t_ns), frame_id=frame)


def laser_scan(
    store: Any,
    t_ns: int,
    ranges: Sequence[float] | np.ndarray,
    angle_min: float = 0.0,
    angle_increment: float | None = None,
    range_min: float = 0.12,
    range_max: float = 3.5,
    frame: str = "base_scan",
) -> Any:
    r = np.asarray(ranges, dtype=np.float32)
    inc = angle_increment if angle_increment is not None else 2 * math.pi / max(r.size, 1)
    return store.types["sensor_msgs/msg/LaserScan"](
        header=_header(store, t_ns, frame),
        angle_min=angle_min,
        angle_max=angle_min + inc * max(r.size - 1, 0),
        angle_increment=inc,
        time_increment=0.0,
        scan_time=0.2,
        range_min=range_min,
        range_max=range_max,
        ranges=r,
        intensities=np.zeros(0, dtype=np.float32),
    )


def odometry(store: Any, t_ns: int, x: float, y: float, yaw: float) -> Any:
    t = store.types
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
        ),
    )
    twist = t["geometry_msgs/msg/Twist"](
        linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
        angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
    )
    return t["nav_msgs/msg/Odometry"](
        header=_header(store, t_ns, "odom"),
        child_frame_id="base_footprint",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
    )


def twist(store: Any, v: float, w: float) -> Any:
    t = store.types
    return t["geometry_msgs/msg/Twist"](
        linear=t["geometry_msgs/msg/Vector3"](x=v, y=0.0, z=0.0),
        angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=w),
    )


def twist_stamped(store: Any, t_ns: int, v: float, w: float) -> Any:
    return store.types["geometry_msgs/msg/TwistStamped"](
        header=_header(store, t_ns, "base_link"), twist=twist(store, v, w)
    )


@dataclass
class Message:
    topic: str
    msgtype: str
    t_ns: int
    msg: Any


def write_ros2_bag(
    path: Path,
    messages: Iterable[Message],
    store: Any | None = None,
    storage: str = "sqlite3",
    topics: Sequence[tuple[str, str]] = (),
    chunk_crcs: bool = True,
) -> Path:
    """Write a ROS 2 bag with the rosbags writer (``topics``: extra, possibly empty, topics).

    An MCAP bag gets the chunk CRCs that ``ros2 bag record`` writes (rosbags leaves them 0)
    unless ``chunk_crcs`` is False."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = store or typestore()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    msgs = list(messages)
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns: dict[str, Any] = {}
        for topic, msgtype in [*topics, *((m.topic, m.msgtype) for m in msgs)]:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
        for m in msgs:
            writer.write(conns[m.topic], m.t_ns, store.serialize_cdr(m.msg, m.msgtype))
    if storage == "mcap" and chunk_crcs:
        from mapless.runtime.replay.mcap_crc import write_chunk_crcs

        assert write_chunk_crcs(next(path.glob("*.mcap"))) > 0
    return path


def strip_definitions(bag: Path) -> None:
    """Delete the message definitions of a sqlite3 bag, like bags from older rosbag2 versions
    (the Neato recording): readers then need a default typestore, and custom types are unknown.
    """
    db = next(bag.glob("*.db3"))
    con = sqlite3.connect(db)
    with con:
        con.execute("DELETE FROM message_definitions")
    con.close()


def _rebuild(msg: Any, store: Any) -> Any:
    """A message rebuilt with another store's classes (ROS 1 Header gets seq = 0)."""
    import dataclasses

    msgtype = getattr(msg, "__msgtype__", None)
    if msgtype is None:
        return [_rebuild(m, store) for m in msg] if isinstance(msg, list) else msg
    cls = store.types[msgtype]
    return cls(
        **{
            f.name: _rebuild(getattr(msg, f.name), store) if hasattr(msg, f.name) else 0
            for f in dataclasses.fields(cls)
            if f.name != "__msgtype__"
        }
    )


def write_ros1_bag(path: Path, messages: Iterable[Message], compression: str = "") -> Path:
    """Write a ROS 1 bag with the rosbags writer (ROS 1 Noetic types; chunks optionally
    compressed with "BZ2" or "LZ4")."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store1 = get_typestore(Stores.ROS1_NOETIC)
    msgs = list(messages)
    writer = Writer(path)
    if compression:
        writer.set_compression(Writer.CompressionFormat[compression])
    with writer:
        conns: dict[str, Any] = {}
        for m in msgs:
            if m.topic not in conns:
                conns[m.topic] = writer.add_connection(m.topic, m.msgtype, typestore=store1)
            writer.write(
                conns[m.topic], m.t_ns, store1.serialize_ros1(_rebuild(m.msg, store1), m.msgtype)
            )
    return path


def convert_to_mcap(src: Path, dst: Path) -> Path:
    """Copy every decodable connection of a ROS 2 bag into a new MCAP bag (rosbags Reader +
    Writer), with ROS 2 Humble definitions for bags that carry none."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = typestore()
    with (
        AnyReader([src], default_typestore=store) as reader,
        Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as writer,
    ):
        known = [c for c in reader.connections if c.msgtype in store.fielddefs]
        conns = {}
        for c in known:
            if c.topic not in conns:
                conns[c.topic] = writer.add_connection(c.topic, c.msgtype, typestore=store)
        for c, t_ns, raw in reader.messages(connections=known):
            writer.write(conns[c.topic], t_ns, raw)
    return dst


def simple_bag_messages(
    store: Any,
    n_scans: int = 20,
    beams: int = 360,
    period_ns: int = 200_000_000,
    t0_ns: int = 1_700_000_000_000_000_000,
    odom: bool = True,
    cmd: str | None = "twist",
) -> list[Message]:
    """A robot driving +x at 0.1 m/s past a wall on its left, with odom and cmd_vel."""
    out: list[Message] = []
    for k in range(n_scans):
        t = t0_ns + k * period_ns
        ranges = np.full(beams, np.inf, dtype=np.float32)
        ranges[beams // 8 : beams // 4] = 0.8  # something at +45..+90 degrees
        ranges[0] = np.nan
        out.append(
            Message(
                "/scan", "sensor_msgs/msg/LaserScan", t + 5_000_000, laser_scan(store, t, ranges)
            )
        )
        if odom:
            out.append(
                Message("/odom", "nav_msgs/msg/Odometry", t, odometry(store, t, 0.02 * k, 0.0, 0.0))
            )
        if cmd == "twist" and k % 2 == 0:
            out.append(
                Message(
                    "/cmd_vel",
                    "geometry_msgs/msg/Twist",
                    t + 1_000_000,
                    twist(store, 0.1, -0.3 if k < n_scans // 2 else 0.3),
                )
            )
        elif cmd == "stamped" and k % 2 == 0:
            out.append(
                Message(
                    "/cmd_vel",
                    "geometry_msgs/msg/TwistStamped",
                    t + 1_000_000,
                    twist_stamped(store, t, 0.1, -0.3),
                )
            )
    return out


# --------------------------------------------------------------------------- outputs


def read_steps(path: Path) -> dict[str, list[str]]:
    """steps.csv as columns of strings."""
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    return {name: [r[i] for r in body] for i, name in enumerate(header)}


def floats(values: Sequence[str]) -> np.ndarray:
    return np.array([float(v) for v in values], dtype=np.float64)


def recompute_summary(steps: dict[str, list[str]]) -> dict[str, Any]:
    """summary.json's numbers recomputed from steps.csv with numpy, independently."""
    n = len(steps["step"])
    states = np.array(steps["state"])
    running = states == "running"
    blind = np.stack([floats(steps[f"blind_{k}"]) for k in range(N_SECTORS)], axis=1) > 0
    valid = np.isfinite(floats(steps["sector_0"]))
    faults: dict[str, int] = {}
    for f in steps["fault"]:
        if f:
            faults[f] = faults.get(f, 0) + 1
    v = floats(steps["linear_x"])
    w = floats(steps["angular_z"])
    inf_us = floats(steps["inference_us"])[running]
    rec_w = floats(steps["recorded_angular_z"])
    out: dict[str, Any] = {
        "n_scans": n,
        "n_policy_steps": int(running.sum()),
        "n_faults": sum(faults.values()),
        "faults": faults,
        "n_scan_faults": int((floats(steps["scan_fault"]) > 0).sum()),
        "blind_sector_rate": float(blind[valid].mean()) if valid.any() else None,
        "blind_sector_rate_per_sector": blind[valid].mean(axis=0).tolist() if valid.any() else None,
        "linear_mean": float(v.mean()),
        "angular_max": float(w.max()),
        "inference_p50": float(np.median(inf_us)) if inf_us.size else None,
        "inference_max": float(inf_us.max()) if inf_us.size else None,
    }
    both = running & np.isfinite(rec_w)
    if both.any():
        p, r = w[both], rec_w[both]

        def sign(x: np.ndarray) -> np.ndarray:
            return np.where(x > 0.05, 1, np.where(x < -0.05, -1, 0))

        out["agreement_n"] = int(both.sum())
        out["angular_sign_agreement"] = float((sign(p) == sign(r)).mean())
        ok = p.size >= 3 and p.std() > 0 and r.std() > 0
        out["angular_correlation"] = float(np.corrcoef(p, r)[0, 1]) if ok else None
    return out


def mcap_chunk_records(data: bytes) -> list[tuple[int, int]]:
    """(file offset, opcode) of every record inside the first chunk of an MCAP file (the
    format: magic, then records of opcode u8, length u64, body; a chunk's body is start and
    end time, uncompressed size, CRC, compression string, then its records)."""
    import struct

    pos = 8  # magic
    while pos < len(data):
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        body = pos + 9
        if op == 0x06:  # chunk
            (n_comp,) = struct.unpack_from("<I", data, body + 28)
            assert n_comp == 0, "the helper reads uncompressed chunks only"
            (records_len,) = struct.unpack_from("<Q", data, body + 32)
            rec, end = body + 40, body + 40 + records_len
            out = []
            while rec < end:
                out.append((rec, data[rec]))
                rec += 9 + struct.unpack_from("<Q", data, rec + 1)[0]
            return out
        pos = body + length
    raise AssertionError("no chunk in the MCAP file")


def garble_mcap_chunk(src: Path, dst: Path, fraction: float = 0.25, n: int = 512) -> int:
    """Copy the MCAP bag folder ``src`` to ``dst`` with ``n`` random bytes written over its
    first chunk, starting at the message record ``fraction`` of the way through it; returns
    the offset."""
    import shutil

    shutil.copytree(src, dst)
    mcap = next(dst.glob("*.mcap"))
    mcap.chmod(0o644)
    data = bytearray(mcap.read_bytes())
    messages = [off for off, op in mcap_chunk_records(bytes(data)) if op == 0x05]
    offset = messages[int(fraction * len(messages))]
    data[offset : offset + n] = np.random.default_rng(0).bytes(n)
    mcap.write_bytes(bytes(data))
    return offset
