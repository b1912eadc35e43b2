"""``mapless bench node`` (issue 13, item 5) runs end to end and reports what it promises."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("onnx")

from ros_support import write_test_policy

pytestmark = [pytest.mark.ros]


@pytest.mark.timeout(90)
def test_bench_node_measures_node_and_relay_interleaved(tmp_path: Path) -> None:
    from mapless.bench.node_latency import bench_node

    policy = write_test_policy(tmp_path / "policy.onnx")
    result = bench_node(policy, executors=("events",), scans_per_block=10, blocks=2, rate_hz=50.0)
    # the relay with rclpy's default executor, and with the node's executor class
    assert set(result["targets"]) == {"relay", "relay_events", "node_events"}
    for name, target in result["targets"].items():
        assert target["lost"] == 0, (name, target)
        assert len(target["blocks"]) == 2 and all(b["n"] == 10 for b in target["blocks"])
        assert 0 < target["p50_ms"] <= target["p99_ms"] < 1000.0, (name, target)
    ratio = result["ratios"]["node_events"]
    assert math.isfinite(ratio["p50"]) and math.isfinite(ratio["p99"])
    targets = result["targets"]
    assert ratio["p99"] == pytest.approx(
        targets["node_events"]["p99_ms"] / targets["relay_events"]["p99_ms"]
    )
    default = result["ratios_to_single_relay"]["node_events"]
    assert default["p99"] == pytest.approx(
        targets["node_events"]["p99_ms"] / targets["relay"]["p99_ms"]
    )
    conversion = result["conversion"]
    # The node reads ranges through the buffer protocol: far cheaper than a per-beam loop.
    assert conversion["buffer_protocol_us"] < conversion["python_list_us"]
    assert result["cpu"] and result["load_average_1min"]["start"] >= 0.0
