"""Following a nav_msgs/Path on ~/plan (issue 16, item 4) over real localhost DDS.

(a) the plan's look-ahead waypoint, advancing, stopping at the end, replacing, cancelling and
refusing another frame, with the node in its own process; (b) the closed loop: on a shared
real map a goal 15+ m away that the single-goal mode fails to reach (checked in the simulator
with the same contract and policy), reached over ROS by following an A* path.
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("onnx")

import ros_support
from conftest import MAPS, REPO_ROOT, require_shared
from ros_support import RosEndpoint, Stepper, assert_zero

pytestmark = [pytest.mark.ros]

policy_path = ros_support.policy_path
domain_id = ros_support.domain_id
endpoint = ros_support.endpoint

SHIPPED_POLICY = REPO_ROOT / "train" / "pretrained" / "policy.onnx"


@pytest.mark.timeout(60)
def test_plan_topic_waypoints_end_replace_cancel_and_frame(
    policy_path: Path, domain_id: int, endpoint: RosEndpoint
) -> None:
    node = ros_support.start_node(policy_path, domain_id, endpoint, lookahead=1.0)
    try:
        stepper = Stepper(endpoint)
        assert stepper.until(lambda s: s["state"] == "no_goal")["path"] is None
        endpoint.publish_path([(0.0, 0.0), (2.0, 0.0), (4.0, 0.0)])
        first = stepper.until(lambda s: s["path"] is not None)
        assert first["goal"] == pytest.approx([1.0, 0.0]) and first["state"] == "running"
        assert first["path"]["length_m"] == pytest.approx(4.0)
        assert first["path"]["end"] == [4.0, 0.0]
        stepper.pose = (1.5, 0.2, 0.0)
        ahead = stepper.until(lambda s: s["goal"] == pytest.approx([2.5, 0.0]))
        assert ahead["path"]["remaining_m"] == pytest.approx(2.5)
        stepper.pose = (3.5, 0.0, 0.0)
        assert stepper.until(lambda s: s["goal"] == [4.0, 0.0])["state"] == "running"
        stepper.pose = (3.9, 0.05, 0.0)
        done = stepper.until(lambda s: s["state"] == "goal_reached")
        assert_zero(done)
        # A new path replaces the old one, from the robot's place on it.
        endpoint.publish_path([(3.9, 0.0), (3.9, 3.0)])
        turned = stepper.until(lambda s: s["goal"] == pytest.approx([3.9, 1.05], abs=0.06))
        assert turned["state"] == "running" and turned["path"]["end"] == [3.9, 3.0]
        # Another frame is refused with a clear fault, and the robot stops.
        endpoint.publish_path([(0.0, 0.0), (1.0, 0.0)], frame_id="map")
        refused = stepper.until(lambda s: s["fault"] == "plan_rejected")
        assert "path frame_id is 'map', expected 'odom'" in refused["detail"]
        assert refused["state"] == "fault" and refused["path"] is None
        assert_zero(refused)
        # A valid path clears the fault; an empty one cancels it.
        endpoint.publish_path([(3.9, 0.0), (5.0, 0.0)])
        assert stepper.until(lambda s: s["state"] == "running")["fault"] == ""
        endpoint.publish_path([])
        cancelled = stepper.until(lambda s: s["state"] == "no_goal")
        assert cancelled["path"] is None and cancelled["goal"] is None
        assert_zero(cancelled)
        # A single goal replaces a path as well.
        endpoint.publish_path([(3.9, 0.0), (5.0, 0.0)])
        stepper.until(lambda s: s["path"] is not None)
        endpoint.publish_goal(3.9, -1.0)
        single = stepper.until(lambda s: s["path"] is None and s["goal"] == [3.9, -1.0])
        assert single["state"] == "running"
    finally:
        node.stop()


@pytest.mark.timeout(120)
def test_closed_loop_follows_an_astar_path_to_a_far_goal_the_single_goal_misses() -> None:
    pytest.importorskip("pymunk")
    if not SHIPPED_POLICY.exists():
        pytest.skip(f"the shipped policy {SHIPPED_POLICY} does not exist")
    from mapless.runtime.onnx_policy import OnnxPolicy
    from mapless.sim import make_env
    from mapless.sim.follow import MISSION_ENV, run_mission
    from mapless.sim.ros_bridge import closed_loop

    warehouse = str(require_shared(MAPS["warehouse"]))
    env_config = {**MISSION_ENV, "map_yaml": warehouse, "max_steps": 900}
    env = make_env("map", **env_config)
    policy = OnnxPolicy(SHIPPED_POLICY)
    missed = None
    for seed in range(1, 7):  # an episode whose far goal the single-goal mode misses
        single = run_mission(env, policy.act, seed, follow_path=False)
        if single.outcome != "goal":
            missed = seed, single
            break
    env.close()
    assert missed is not None, "the single-goal mode reached every far goal tried"
    seed, single = missed
    assert single.start_distance_m >= 15.0
    result = closed_loop(
        SHIPPED_POLICY, "map", seed, timeout_s=90.0, follow_path=True, **env_config
    )
    summary = result.as_dict()
    assert result.outcome == "goal", (summary, single)
    assert result.start_distance_m >= 15.0 and result.final_distance_m <= 0.2, summary
    assert all(s["path"] is not None for s in result.statuses), "the node followed the path"
    assert result.stopped_with_zero and result.node_exit_code == 0, summary
