"""What the policy sees in replay's output MCAP: one visualization_msgs/MarkerArray per scan on
/mapless/sectors (the node's ~/sectors markers), read back with rosbags and checked against
steps.csv and summary.json."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from replay_support import floats, read_steps
from rosbags.highlevel import AnyReader

from mapless.runtime.assets import example_bag, policy_onnx
from mapless.runtime.contract import N_SECTORS
from mapless.runtime.markers import DELETE, SPHERE, TRIANGLE_LIST, policy_markers
from mapless.runtime.replay import ReplayOptions, replay_bag
from mapless.runtime.replay.bag import typestore
from mapless.runtime.replay.marker_cdr import cdr_marker_array
from mapless.runtime.replay_cli import configure

TOPIC = "/mapless/sectors"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"


def read_topic(bag: Path, topic: str) -> list[tuple[int, bytes, Any]]:
    """(log time, raw CDR, decoded message) of every message on ``topic``, with rosbags."""
    with AnyReader([bag], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        assert all(c.msgtype == MARKER_ARRAY for c in conns)
        return [
            (t_ns, bytes(raw), reader.deserialize(raw, c.msgtype))
            for c, t_ns, raw in reader.messages(connections=conns)
        ]


@pytest.fixture(scope="module")
def replayed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("markers") / "out"
    replay_bag(example_bag(), policy_onnx(), out, ReplayOptions(plots=False))
    return out


def test_one_marker_array_per_step_readable_by_rosbags(replayed: Path) -> None:
    steps = read_steps(replayed / "steps.csv")
    arrays = read_topic(replayed / "replay_bag", TOPIC)
    assert len(arrays) == len(steps["step"]) == 100
    assert [t for t, _, _ in arrays] == [int(t) for t in steps["bag_time_ns"]]
    store = typestore()
    for (_, raw, msg), stamp_s in zip(arrays, floats(steps["header_stamp_s"]), strict=True):
        # The fast encoder writes exactly what rosbags' own serializer writes.
        assert store.serialize_cdr(msg, MARKER_ARRAY) == raw
        ns = [m.ns for m in msg.markers]
        assert ns == ["sectors"] * N_SECTORS + ["goal", "command"]
        for m in msg.markers:
            assert m.header.frame_id == "base_link" and m.frame_locked
            stamp = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
            assert stamp == pytest.approx(stamp_s, abs=1e-6)


def test_sector_wedges_follow_the_distances(replayed: Path) -> None:
    steps = read_steps(replayed / "steps.csv")
    sectors = np.stack([floats(steps[f"sector_{k}"]) for k in range(N_SECTORS)], axis=1)
    blind = np.stack([floats(steps[f"blind_{k}"]) for k in range(N_SECTORS)], axis=1) > 0
    radii, nearness = [], []
    for row, (_, _, msg) in enumerate(read_topic(replayed / "replay_bag", TOPIC)):
        wedges = [m for m in msg.markers if m.ns == "sectors"]
        assert [m.id for m in wedges] == list(range(N_SECTORS))
        for k, m in enumerate(wedges):
            assert m.type == TRIANGLE_LIST and len(m.points) % 3 == 0 and len(m.points) >= 3
            xy = np.array([(p.x, p.y) for p in m.points])
            radius = np.hypot(xy[:, 0], xy[:, 1]).max()
            assert radius == pytest.approx(sectors[row, k], rel=1e-5)
            # Sector k spans bearings -90° + 20° k .. -90° + 20° (k + 1) (REP 103: y left).
            far = xy[np.hypot(xy[:, 0], xy[:, 1]) > radius / 2]
            bearings = np.degrees(np.arctan2(far[:, 1], far[:, 0]))
            assert bearings.min() >= -90 + 20 * k - 1e-6
            assert bearings.max() <= -90 + 20 * (k + 1) + 1e-6
            if not blind[row, k]:
                radii.append(radius)
                nearness.append(m.color.r - m.color.g)
    order = np.argsort(radii)
    # Nearer is redder: red minus green never grows with the distance, and both ends occur.
    assert np.all(np.diff(np.asarray(nearness)[order]) <= 1e-6)
    assert min(nearness) < 0 < max(nearness)


def test_goal_marker_is_the_goal_seen_from_the_pose(replayed: Path) -> None:
    steps = read_steps(replayed / "steps.csv")
    summary = json.loads((replayed / "summary.json").read_text())
    gx, gy = summary["goal"]["x"], summary["goal"]["y"]
    x, y, yaw = (floats(steps[f"pose_{c}"]) for c in ("x", "y", "yaw"))
    arrays = read_topic(replayed / "replay_bag", TOPIC)
    for row, (_, _, msg) in enumerate(arrays):
        (goal,) = [m for m in msg.markers if m.ns == "goal"]
        assert goal.type == SPHERE and goal.action != DELETE
        dx, dy = gx - x[row], gy - y[row]
        c, s = math.cos(yaw[row]), math.sin(yaw[row])
        assert goal.pose.position.x == pytest.approx(c * dx + s * dy, abs=1e-5)
        assert goal.pose.position.y == pytest.approx(-s * dx + c * dy, abs=1e-5)
        distance = math.hypot(goal.pose.position.x, goal.pose.position.y)
        assert distance == pytest.approx(float(steps["goal_distance_m"][row]), rel=1e-4)
    # The commanded arc starts at the robot and heads where the command drives.
    linear = floats(steps["linear_x"])
    for row, (_, _, msg) in enumerate(arrays):
        (arc,) = [m for m in msg.markers if m.ns == "command"]
        assert (arc.points[0].x, arc.points[0].y) == (0.0, 0.0)
        assert np.sign(arc.points[1].x) == np.sign(round(linear[row], 9))


def test_step_without_sectors_or_goal_encodes_as_rosbags_does() -> None:
    # A faulted step: no readable scan, no goal, zero command.
    markers = policy_markers(None, None, math.nan, math.nan, 0.0, 0.0, 3.5, frame_id="base_ü")
    raw = cdr_marker_array(markers, 1_700_000_000_123_456_789)
    store = typestore()
    msg = store.deserialize_cdr(raw, MARKER_ARRAY)
    assert store.serialize_cdr(msg, MARKER_ARRAY) == raw
    assert [(m.ns, m.action) for m in msg.markers] == [("goal", DELETE), ("command", 0)]
    assert msg.markers[0].header.stamp.sec == 1_700_000_000
    assert msg.markers[0].header.stamp.nanosec == 123_456_789
    assert msg.markers[1].header.frame_id == "base_ü"


def test_no_markers_leaves_them_out(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    configure(parser)
    base = ["bag", "--model", "m.onnx", "--out", "o"]
    assert parser.parse_args(base).markers is True
    assert parser.parse_args([*base, "--no-markers"]).markers is False
    out = tmp_path / "out"
    replay_bag(example_bag(), policy_onnx(), out, ReplayOptions(plots=False, markers=False))
    with AnyReader([out / "replay_bag"], default_typestore=typestore()) as reader:
        topics = {c.topic for c in reader.connections}
    assert TOPIC not in topics and "/mapless/cmd_vel" in topics
