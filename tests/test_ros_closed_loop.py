"""(e) The closed loop over localhost DDS: the simulator publishes its scans and odometry,
``mapless node`` (a separate process) answers with wheel velocities, and those drive the
simulated robot to the goal.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("pymunk")

from conftest import REPO_ROOT
from ros_support import write_onnx_policy

from mapless.sim.ros_bridge import closed_loop

pytestmark = [pytest.mark.ros]

SHIPPED_POLICY = REPO_ROOT / "train" / "pretrained" / "policy.onnx"


def goal_seeker(path: Path) -> Path:
    """A hand-written policy: turn toward the goal, drive forward when facing it.

    left = tanh(0.6·cos β − 1.5·sin β), right = tanh(0.6·cos β + 1.5·sin β), β the goal bearing
    (state entries 10 and 11). It ignores obstacles: a check of the plumbing, not of learning.
    """
    w = np.zeros((14, 2))
    w[10] = [-1.5, 1.5]
    w[11] = [0.6, 0.6]
    return write_onnx_policy(path, [(w, np.zeros(2))], architecture="goal-seeker")


def check_loop(result: object) -> None:
    from mapless.sim.ros_bridge import ClosedLoopResult

    assert isinstance(result, ClosedLoopResult)
    summary = result.as_dict()
    assert result.outcome == "goal", summary
    assert result.final_distance_m <= 0.2 < result.start_distance_m, summary
    # One node answer per simulated scan, and the node saw exactly the simulator's state.
    assert len(result.statuses) == result.steps > 0
    assert result.obs_max_abs_diff <= 1e-6, summary
    assert all(s["state"] == "running" for s in result.statuses), summary
    assert result.latency_ms["n"] == result.steps and result.latency_ms["max"] > 0
    # Stopping the node (SIGTERM) published a zero command before it exited cleanly.
    assert result.stopped_with_zero and result.node_exit_code == 0, summary


@pytest.mark.timeout(60)
def test_closed_loop_reaches_goal_with_a_goal_seeking_policy(tmp_path: Path) -> None:
    policy = goal_seeker(tmp_path / "goal_seeker.onnx")
    check_loop(closed_loop(policy, scenario="easy", seed=0, timeout_s=30.0))


@pytest.mark.timeout(90)
def test_closed_loop_reaches_goal_with_the_shipped_policy() -> None:
    if not SHIPPED_POLICY.exists():
        pytest.skip(f"the shipped policy {SHIPPED_POLICY} does not exist yet (issue 4/5)")
    check_loop(closed_loop(SHIPPED_POLICY, scenario="easy", seed=0, timeout_s=60.0))


@pytest.mark.timeout(60)
def test_measure_node_latency_reports_every_scan(tmp_path: Path) -> None:
    from mapless.bench.node_latency import measure_node_latency

    policy = goal_seeker(tmp_path / "goal_seeker.onnx")
    result = measure_node_latency(policy, n_scans=10, rate_hz=50.0)
    assert result["running"] == 10
    for key in ("latency_ms", "inference_ms", "round_trip_ms"):
        assert result[key]["n"] == 10 and 0 < result[key]["p50"] <= result[key]["max"], result
    # Each round trip contains the node's own latency, so its median cannot be smaller.
    assert result["round_trip_ms"]["p50"] >= result["latency_ms"]["p50"]
    assert result["latency_ms"]["p50"] >= result["inference_ms"]["p50"]
