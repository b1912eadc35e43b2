"""The node never dies on a message (issue 14, item 3), over real localhost DDS.

Every malformed message and parameter value the message types can carry is sent to a node in
its own process; after each one the node must still answer a valid scan with a running
command. Exceptions below a callback are injected (``tests/ros_fault_node.py``): each must
stop the robot (zero command), be reported as ``node_error`` on the status topic and on
/diagnostics, be logged at most once per second, and leave the node serving.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("onnx")

import ros_support
from ros_support import (
    LDS,
    NodeProcess,
    RosEndpoint,
    Stepper,
    assert_in_limits,
    assert_outputs_consistent,
    assert_zero,
    lds_scan,
    make_scan,
)

pytestmark = [pytest.mark.ros]

policy_path = ros_support.policy_path
domain_id = ros_support.domain_id
endpoint = ros_support.endpoint

FAULT_NODE = Path(__file__).with_name("ros_fault_node.py")
GOAL = (3.0, 1.0)


def malformed_scans() -> dict[str, Any]:
    """Scans whose numbers are non-finite, absurd or inconsistent (all fit a LaserScan)."""
    base = dict(LDS)
    ranges = np.full(360, 1.0)
    cases = {
        "range_min +inf": make_scan(ranges, **{**base, "range_min": math.inf}),
        "range_max NaN": make_scan(ranges, **{**base, "range_max": math.nan}),
        "increment 0": make_scan(ranges, **{**base, "angle_increment": 0.0}),
        "increment NaN": make_scan(ranges, **{**base, "angle_increment": math.nan}),
        "angle_min -inf": make_scan(ranges, **{**base, "angle_min": -math.inf}),
        "float32 max ranges": make_scan(np.full(360, 3.4e38), **base),
        "mixed inf/-inf/NaN/negative": make_scan(
            np.tile([math.inf, -math.inf, math.nan, -1.0], 90), **base
        ),
        "100k beams": make_scan(np.ones(100_000), 0.0, 2 * math.pi / 100_000, 0.12, 3.5),
        "empty": make_scan([], **base),
    }
    huge_stamp = lds_scan(0.0)
    huge_stamp.header.stamp.sec = 2**31 - 1
    huge_stamp.header.stamp.nanosec = 999_999_999
    cases["max stamp"] = huge_stamp
    return cases


@pytest.mark.timeout(90)
def test_malformed_messages_and_parameters_never_stop_the_node(
    policy_path: Path, domain_id: int, endpoint: RosEndpoint
) -> None:
    from nav_msgs.msg import Odometry
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    node = ros_support.start_node(
        policy_path, domain_id, endpoint, goal_x=GOAL[0], goal_y=GOAL[1], odom_timeout=5.0
    )
    try:
        stepper = Stepper(endpoint)
        stepper.until(lambda s: s["state"] == "running")

        def still_serving(case: str) -> None:
            assert node.poll() is None, f"{case}: the node died\n{node.log_tail()}"
            answer = stepper.until(lambda s: s["state"] == "running")
            assert answer["wheel_radps"] != [0.0, 0.0], case

        for case, scan in malformed_scans().items():
            answer = stepper.step(scan, timeout_s=5.0)
            # Which fault each case is, is the controller's business (its own tests and the
            # fuzz suite); here: an answer within the limits, and the node still serving.
            assert_in_limits(answer["linear_x"], answer["angular_z"], answer["wheel_radps"])
            still_serving(case)

        for case, (x, y, qz, qw) in {
            "NaN position": (math.nan, 0.0, 0.0, 1.0),
            "inf position": (math.inf, -math.inf, 0.0, 1.0),
            "1e308 position": (1e308, -1e308, 0.0, 1.0),
            "NaN quaternion": (0.0, 0.0, math.nan, math.nan),
            "zero quaternion": (0.0, 0.0, 0.0, 0.0),
        }.items():
            odom = Odometry()
            odom.header.frame_id = "odom"
            odom.pose.pose.position.x, odom.pose.pose.position.y = x, y
            odom.pose.pose.orientation.z, odom.pose.pose.orientation.w = qz, qw
            endpoint.odom_pub.publish(odom)
            stepper.step(odom=False)
            still_serving(f"odometry {case}")

        for case, (gx, gy) in {
            "NaN goal": (math.nan, 0.0),
            "inf goal": (math.inf, 1.0),
            "1e300 goal": (1e300, 1e300),
        }.items():
            endpoint.publish_goal(gx, gy)
            stepper.step()
            still_serving(f"goal {case}")

        for case, points in {
            "NaN pose": [(0.0, 0.0), (math.nan, 1.0)],
            "1e300 pose": [(0.0, 0.0), (1e300, 0.0)],
        }.items():
            endpoint.publish_path(points)
            refused = stepper.until(lambda s: s["fault"] == "plan_rejected")
            assert "path pose 1" in refused["detail"], refused
            assert_zero(refused)
            endpoint.publish_goal(*GOAL)  # a goal replaces the refused plan
            still_serving(f"path {case}")

        client = AsyncParameterClient(endpoint.node, "mapless")
        assert client.wait_for_services(timeout_sec=10.0)
        for case, value, words in [
            ("huge int", 2**63 - 1, "out of range"),
            ("1e300", 1e300, "out of range"),
            ("inf", math.inf, "out of range"),
            ("a string", "far", ""),
            ("a bool", True, ""),
        ]:
            result = endpoint.call(client.set_parameters([Parameter("goal_x", value=value)]))
            assert not result.results[0].successful, case
            assert words in result.results[0].reason, (case, result.results[0].reason)
            still_serving(f"parameter goal_x = {case}")
        # An integer goal in range is taken as metres.
        result = endpoint.call(client.set_parameters([Parameter("goal_x", value=4)]))
        assert result.results[0].successful, result.results[0].reason
        assert stepper.until(lambda s: s["goal"] == [4.0, GOAL[1]])["state"] == "running"
        assert_outputs_consistent(endpoint)
    finally:
        code = node.stop()
    assert code == 0, node.log_tail()
    assert "Traceback" not in node.log(), node.log()


@pytest.mark.timeout(60)
def test_an_exception_in_a_callback_stops_the_robot_is_reported_and_survived(
    policy_path: Path, domain_id: int, endpoint: RosEndpoint
) -> None:
    command = [
        sys.executable,
        str(FAULT_NODE),
        "--model",
        str(policy_path),
        "--ros-args",
        "-p",
        f"goal_x:={GOAL[0]}",
        "-p",
        f"goal_y:={GOAL[1]}",
        "-p",
        "diagnostics_rate:=20.0",
    ]
    node = NodeProcess(None, domain_id, command=command)
    try:
        endpoint.wait_for_node(process=node)
        stepper = Stepper(endpoint)
        stepper.until(lambda s: s["state"] == "running")
        poisoned = make_scan(np.full(360, 1.0), **{**LDS, "range_max": 77.0})
        n_status = len(endpoint.statuses)
        for _ in range(5):  # a burst: five exceptions within well under a second
            endpoint.publish_scan(poisoned)
        assert endpoint.spin_until(
            lambda: sum(s["fault"] == "node_error" for _, s in endpoint.statuses[n_status:]) >= 5,
            timeout_s=5.0,
        ), node.log_tail()
        errors = [s for _, s in endpoint.statuses[n_status:] if s["fault"] == "node_error"]
        for status in errors:
            assert status["state"] == "fault" and status["trigger"] == "error"
            assert "scan callback raised OverflowError" in status["detail"], status
            assert_zero(status)
        assert endpoint.spin_until(
            lambda: any(
                d.message.startswith("node_error") and d.level == b"\x02"
                for _, d in endpoint.diagnostics
            ),
            timeout_s=5.0,
        ), "no ERROR on /diagnostics"
        # ...and the node keeps serving: the next valid scan drives again.
        assert stepper.until(lambda s: s["state"] == "running")["wheel_radps"] != [0.0, 0.0]
        assert endpoint.spin_until(
            lambda: endpoint.diagnostics[-1][1].level == b"\x00", timeout_s=5.0
        ), "diagnostics did not return to OK"
        assert int(endpoint.diagnostic_values()["node_errors"]) == 5
        # An exception in the odometry callback stops the robot too.
        n_status = len(endpoint.statuses)
        endpoint.publish_odom(77.0, 0.0, 0.0)
        assert endpoint.spin_until(
            lambda: any(s["fault"] == "node_error" for _, s in endpoint.statuses[n_status:]),
            timeout_s=5.0,
        )
        odom_error = next(s for _, s in endpoint.statuses[n_status:] if s["fault"])
        assert "odom callback raised OverflowError" in odom_error["detail"]
        assert_zero(odom_error)
        assert stepper.until(lambda s: s["state"] == "running")["wheel_radps"] != [0.0, 0.0]
        assert_outputs_consistent(endpoint)
    finally:
        code = node.stop()
    assert code == 0, node.log_tail()
    log = node.log()
    # Logged at most once per second: the burst of five gives one line (two if the burst
    # straddles the end of a one-second window).
    lines = [line for line in log.splitlines() if "scan callback raised OverflowError" in line]
    assert 1 <= len(lines) <= 2, log
    assert "Traceback" not in log, log
