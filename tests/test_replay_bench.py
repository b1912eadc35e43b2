"""`mapless bench replay` runs end to end on a tiny synthetic bag (a smoke test, not timed)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from replay_support import write_tiny_policy

from mapless.bench.replay import write_bench_bag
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


def test_bench_cli_writes_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = write_tiny_policy(tmp_path / "tiny.onnx")
    out = tmp_path / "bench.json"
    code = main(
        [
            "bench",
            "replay",
            "--scans",
            "40",
            "--repeats",
            "1",
            "--model",
            str(model),
            "--out",
            str(out),
        ]
    )
    assert code == 0
    result = json.loads(out.read_text())
    assert result["scans"] == 40 and result["beams"] == 360 and result["model"] == str(model)
    stages = result["scans_per_s_best"]
    assert set(stages) == {"read_raw", "read_decode", "replay_core", "replay_bag", "replay_full"}
    assert all(v > 0 for v in stages.values())
    assert result["policy_steps"] > 30
    assert "replay (csv+json)" in capsys.readouterr().out
