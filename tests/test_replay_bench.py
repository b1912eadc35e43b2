"""`mapless bench replay` runs end to end on small bags (a smoke test, not timed)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import BAGS, require_shared
from replay_support import write_tiny_policy

from mapless.bench.replay import write_bench_bag, write_repeated_bag
from mapless.cli import main
from mapless.runtime.replay import open_bag


def test_bench_bag_is_a_360_beam_recording(tmp_path: Path) -> None:
    bag = write_bench_bag(tmp_path / "bag", n_scans=12)
    with open_bag(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        scans = [c for c in reader.connections if c.topic == "/scan"]
        _, _, raw = next(iter(reader.messages(connections=scans)))
        scan = reader.deserialize(raw, "sensor_msgs/msg/LaserScan")
    assert counts == {"/scan": 12, "/odom": 12, "/cmd_vel": 12}
    assert len(scan.ranges) == 360


def test_repeated_real_bag_is_a_longer_recording_of_the_same_scans(tmp_path: Path) -> None:
    src = require_shared(BAGS["hokuyo"])
    n = 1265 + 100  # one full round and the start of the next
    bag = write_repeated_bag(src, tmp_path / "long.bag", n)
    with open_bag(src) as reader:
        first = [bytes(raw) for _, _, raw in reader.messages()][:100]
    with open_bag(bag) as reader:
        assert [c.msgcount for c in reader.connections] == [n]
        rows = [(t, bytes(raw)) for _, t, raw in reader.messages()]
    times = np.array([t for t, _ in rows])
    assert len(rows) == n and (np.diff(times) > 0).all()  # recording time goes on
    assert [raw for _, raw in rows[1265:]] == first  # the same bytes again


def test_bench_cli_writes_the_ratio(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = write_tiny_policy(tmp_path / "tiny.onnx")
    out = tmp_path / "bench.json"
    args = ["bench", "replay", "--scans", "40", "--repeats", "1", "--synthetic"]
    assert main([*args, "--model", str(model), "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["scans"] == 40 and result["model"] == str(model)
    floor = result["floor_scans_per_s_median"]
    mapless = result["mapless_end_to_end_scans_per_s_median"]
    assert floor > 0 and mapless > 0
    assert result["ratio"] == pytest.approx(mapless / floor)
    assert result["machine"]["cpu"] and result["policy_steps"] > 0
    printed = capsys.readouterr().out
    assert "floor: rosbags read + deserialize" in printed and "ratio" in printed
