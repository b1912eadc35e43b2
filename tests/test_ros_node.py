"""The ROS 2 node over real localhost DDS: node in its own process, test endpoints here.

(a) real scans from every shared bag, replayed as live LaserScan messages, each get exactly one
command, equal to what the same Controller computes offline; (b) the watchdog stops the robot
when scans stop; (c) reaching the goal stops it; (d) bad messages get zero commands and a
status that says why; plus: stale odometry, SIGINT/SIGTERM publish zero before exiting, a model
for another contract is refused at startup.
"""

from __future__ import annotations

import math
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("onnx")  # the test policies are written with onnx.helper

import ros_support
from conftest import BAGS, require_shared
from ros_support import (
    LDS,
    NodeProcess,
    RosEndpoint,
    Stepper,
    assert_outputs_consistent,
    assert_zero,
    lds_scan,
    make_scan,
    start_node,
    write_onnx_policy,
)

from mapless.runtime.controller import Controller, ControllerConfig
from mapless.runtime.onnx_policy import OnnxPolicy

pytestmark = [pytest.mark.ros]

policy_path = ros_support.policy_path
domain_id = ros_support.domain_id
endpoint = ros_support.endpoint

# --------------------------------------------------------------------------- (a) real bags


def read_bag_scans(path: Path) -> list[Any]:
    """Every LaserScan on /scan in a shared bag (ROS 1 or ROS 2, no type definitions needed)."""
    pytest.importorskip("rosbags")
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [
            c
            for c in reader.connections
            if c.topic == "/scan" and c.msgtype == "sensor_msgs/msg/LaserScan"
        ]
        return [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(conns)]


@pytest.mark.timeout(150)
def test_replayed_bag_scans_get_one_matching_command_each(
    policy_path: Path, domain_id: int, endpoint: RosEndpoint
) -> None:
    bags = {name: read_bag_scans(require_shared(BAGS[name])) for name in sorted(BAGS)}
    assert all(len(scans) > 50 for scans in bags.values()), {k: len(v) for k, v in bags.items()}
    pose, goal = (0.4, -0.3, 0.7), (4.0, -2.0)
    # Generous time-outs: this test is about one matching answer per scan, and a loaded
    # machine must not turn a slow answer into a stale-odometry fault.
    node = start_node(
        policy_path,
        domain_id,
        endpoint,
        goal_x=goal[0],
        goal_y=goal[1],
        odom_timeout=5.0,
        scan_timeout=5.0,
    )
    offline = Controller(OnnxPolicy(policy_path), ControllerConfig(odom_timeout_s=5.0))
    offline.set_goal(*goal)
    try:
        stepper = Stepper(endpoint)
        stepper.pose = pose
        # Warm up until the node has odometry, then reset its previous action with an all-NaN
        # scan (a fault commands zero), so it starts from the same state as `offline`.
        stepper.until(lambda s: s["state"] == "running")
        nan_scan = make_scan(np.full(360, np.nan), stamp_s=0.0, **LDS)
        assert stepper.step(nan_scan)["fault"] == "no_valid_frontal_beam"
        first = stepper.stamp + 1.0
        expected: list[tuple[str, Any]] = []
        for name, scans in bags.items():
            for scan in scans:
                msg = make_scan(
                    scan.ranges,
                    scan.angle_min,
                    scan.angle_increment,
                    scan.range_min,
                    scan.range_max,
                    frame_id=scan.header.frame_id,
                )
                offline.update_odom(*pose, stamp_s=0.0)
                expected.append((name, offline.on_scan(msg, 0.0)))
                try:
                    stepper.step(msg, timeout_s=5.0)
                except Exception as exc:
                    raise AssertionError(
                        f"{name} scan {len(expected)}: {exc}\n{node.log_tail()}"
                    ) from exc
        assert_outputs_consistent(endpoint)
    finally:
        node.stop()

    answers = [s for s in endpoint.scan_statuses() if s["scan_stamp"] >= first]
    stamps = [s["scan_stamp"] for s in answers]
    assert stamps == [first + i for i in range(len(expected))], "one answer per scan, in order"
    running = {name: 0 for name in bags}
    for (name, want), got in zip(expected, answers, strict=True):
        assert got["state"] == want.state.value and got["fault"] == want.fault, (name, got)
        np.testing.assert_array_equal(got["wheel_radps"], want.command.wheel_radps)
        assert got["linear_x"] == float(want.command.linear_x)
        assert got["angular_z"] == float(want.command.angular_z)
        assert got["latency_ms"] is not None and got["latency_ms"] > 0
        running[name] += got["state"] == "running" and got["wheel_radps"] != [0.0, 0.0]
    # The comparison above is only meaningful if the policy actually drove on most scans.
    for name, scans in bags.items():
        assert running[name] >= 0.9 * len(scans), (name, running[name], len(scans))
    # Replayed as fast as the node answers, the scans arrive far faster than the 5 Hz the
    # policy was trained for: the node says so, on the status topic and in its log.
    warning = answers[-1]["rate_warning"]
    assert warning and "trained for a 200 ms control period" in warning, warning
    assert warning in node.log()


# --------------------------------------------------------------------------- (b) watchdog


@pytest.mark.timeout(60)
def test_watchdog_stops_the_robot_when_scans_stop(
    policy_path: Path, domain_id: int, endpoint: RosEndpoint
) -> None:
    import time

    timeout, rate = 0.3, 20.0
    node = start_node(
        policy_path,
        domain_id,
        endpoint,
        goal_x=3.0,
        goal_y=1.0,
        scan_timeout=timeout,
        watchdog_rate=rate,
    )
    try:
        stepper = Stepper(endpoint)
        running = stepper.until(lambda s: s["state"] == "running")
        assert running["wheel_radps"] != [0.0, 0.0]
        for _ in range(5):  # a few scans at 20 Hz, as a driver would send them
            assert stepper.step()["state"] == "running"
            endpoint.spin_for(0.05)
        stepper.step()
        t_last = time.monotonic()
        n_before = len(endpoint.statuses)
        assert endpoint.spin_until(
            lambda: any(s["fault"] == "scan_timeout" for _, s in endpoint.statuses[n_before:]),
            timeout_s=3.0,
        ), "the watchdog never stopped the robot"
        t_stop, stop = next(
            (t, s) for t, s in endpoint.statuses[n_before:] if s["fault"] == "scan_timeout"
        )
        assert stop["trigger"] == "watchdog" and stop["state"] == "fault"
        assert "no scan for" in stop["detail"]
        assert_zero(stop)
        # Within the time-out plus one watchdog period (and a margin for a loaded machine).
        assert timeout - 0.02 <= t_stop - t_last <= timeout + 1.0 / rate + 0.4, t_stop - t_last

        # It keeps commanding zero while the scans stay away...
        def later() -> list[dict[str, Any]]:
            return [s for t, s in endpoint.statuses if t > t_stop]

        assert endpoint.spin_until(lambda: len(later()) >= 3, timeout_s=3.0), later()
        assert all(s["fault"] == "scan_timeout" for s in later())
        for s in later():
            assert_zero(s)
        # ...and drives again when they come back.
        assert stepper.until(lambda s: s["state"] == "running")["wheel_radps"] != [0.0, 0.0]
        assert_outputs_consistent(endpoint)
        assert endpoint.commands[-1][1:] != (0.0, 0.0)
    finally:
        node.stop()


@pytest.mark.timeout(60)
def test_stale_odometry_stops_the_robot(
    policy_path: Path, domain_id: int, endpoint: RosEndpoint
) -> None:
    node = start_node(policy_path, domain_id, endpoint, goal_x=3.0, goal_y=1.0, odom_timeout=0.2)
    try:
        stepper = Stepper(endpoint)
        stepper.until(lambda s: s["state"] == "running")
        stale = stepper.until(lambda s: s["fault"] == "odometry_stale", odom=False)
        assert "odometry is" in stale["detail"]
        assert_zero(stale)
        assert stepper.until(lambda s: s["state"] == "running")["wheel_radps"] != [0.0, 0.0]

        # Odometry in another frame is refused: the pose goes stale and the status says why.
        def wrong_frame_odom(s: dict[str, Any]) -> bool:
            endpoint.publish_odom(0.0, 0.0, 0.0, frame_id="map")
            return s["fault"] == "odometry_stale"

        refused = stepper.until(wrong_frame_odom, odom=False)
        assert "odometry frame_id is 'map', expected 'odom'" in refused["detail"]
        assert_zero(refused)
        assert stepper.until(lambda s: s["state"] == "running")["wheel_radps"] != [0.0, 0.0]
        assert_outputs_consistent(endpoint)
    finally:
        node.stop()


# --------------------------------------------------------------------------- (c) goal


@pytest.mark.timeout(60)
def test_goal_from_goal_pose_topic_and_reaching_it_stops(policy_path: Path, domain_id: int) -> None:
    # This node publishes TwistStamped, as Jazzy's diff_drive_controller expects.
    endpoint = RosEndpoint(domain_id, cmd_vel_stamped=True)
    node = start_node(
        policy_path,
        domain_id,
        endpoint,
        goal_tolerance=0.2,
        cmd_vel_stamped=True,
        base_frame="base_footprint",
    )
    try:
        stepper = Stepper(endpoint)
        waiting = stepper.until(lambda s: s["state"] == "no_goal")
        assert waiting["goal"] is None
        assert_zero(waiting)
        # A goal in another frame is refused (no tf2 here): still no goal.
        endpoint.publish_goal(1.0, 0.0, frame_id="map")
        endpoint.spin_for(0.3)
        assert stepper.step()["state"] == "no_goal"
        assert "refusing goal in frame 'map'" in node.log()
        endpoint.publish_goal(1.0, 0.0, frame_id="odom")
        driving = stepper.until(lambda s: s["state"] == "running")
        assert driving["goal"] == [1.0, 0.0]
        assert driving["goal_distance_m"] == pytest.approx(1.0)
        assert driving["wheel_radps"] != [0.0, 0.0]
        stepper.pose = (0.7, 0.0, 0.3)
        near = stepper.until(lambda s: s["goal_distance_m"] == pytest.approx(0.3))
        assert near["state"] == "running" and near["wheel_radps"] != [0.0, 0.0]
        stepper.pose = (0.85, 0.05, 0.3)
        reached = stepper.until(lambda s: s["state"] == "goal_reached")
        assert reached["goal_distance_m"] == pytest.approx(math.hypot(0.15, 0.05))
        assert_zero(reached)
        for _ in range(3):  # it stays stopped
            again = stepper.step()
            assert again["state"] == "goal_reached"
            assert_zero(again)
        assert_outputs_consistent(endpoint)
        assert endpoint.commands[-1][1:] == (0.0, 0.0)
        assert set(endpoint.command_frames) == {"base_footprint"}
        assert len(endpoint.command_frames) == len(endpoint.commands)
    finally:
        node.stop()
        endpoint.close()


@pytest.mark.timeout(60)
def test_goal_parameters_change_at_runtime_and_the_rest_are_read_only(
    policy_path: Path, domain_id: int, endpoint: RosEndpoint
) -> None:
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    node = start_node(policy_path, domain_id, endpoint)
    try:
        client = AsyncParameterClient(endpoint.node, "mapless")
        assert client.wait_for_services(timeout_sec=10.0)

        def call(future: Any) -> Any:
            assert endpoint.spin_until(future.done, 5.0)
            return future.result()

        described = call(client.describe_parameters(["max_range", "threads", "goal_x"]))
        max_range, threads, goal_x = described.descriptors
        assert max_range.read_only and "sector distances" in max_range.description
        fp = max_range.floating_point_range[0]
        assert (fp.from_value, fp.to_value) == (0.1, 100.0)
        assert threads.integer_range[0].from_value == 1 and not goal_x.read_only

        stepper = Stepper(endpoint)
        assert stepper.until(lambda s: s["state"] == "no_goal")["goal"] is None
        results = call(
            client.set_parameters([Parameter("goal_x", value=1.0), Parameter("goal_y", value=0.5)])
        ).results
        assert all(r.successful for r in results)
        driving = stepper.until(lambda s: s["state"] == "running")
        assert driving["goal"] == [1.0, 0.5]
        refused = call(client.set_parameters([Parameter("max_range", value=5.0)])).results[0]
        assert not refused.successful and "read-only" in refused.reason
        assert stepper.step()["state"] == "running"
        call(client.set_parameters([Parameter("goal_x", value=math.nan)]))
        assert stepper.until(lambda s: s["state"] == "no_goal")["goal"] is None
    finally:
        node.stop()


# --------------------------------------------------------------------------- (d) bad messages


@pytest.mark.timeout(60)
def test_bad_scans_get_zero_commands_and_a_reason(
    policy_path: Path, domain_id: int, endpoint: RosEndpoint
) -> None:
    node = start_node(
        policy_path, domain_id, endpoint, goal_x=3.0, goal_y=1.0, scan_frame="base_scan"
    )
    try:
        stepper = Stepper(endpoint)
        stepper.until(lambda s: s["state"] == "running")
        bad = {
            "empty ranges": (make_scan([], **LDS), "scan_invalid", "no beams"),
            "all NaN": (
                make_scan(np.full(360, np.nan), **LDS),
                "no_valid_frontal_beam",
                "no valid",
            ),
            "wrong frame": (
                lds_scan(0.0, frame_id="laser"),
                "wrong_frame",
                "frame_id is 'laser', expected 'base_scan'",
            ),
            "half coverage": (
                make_scan(np.ones(90), 0.0, math.radians(1.0), 0.12, 3.5),
                "scan_geometry",
                "does not cover the frontal 180°",
            ),
        }
        for name, (scan, fault, words) in bad.items():
            good = stepper.step()
            assert good["state"] == "running" and good["wheel_radps"] != [0.0, 0.0], name
            answer = stepper.step(scan)
            assert answer["state"] == "fault" and answer["fault"] == fault, (name, answer)
            assert words in answer["detail"], (name, answer["detail"])
            assert_zero(answer)
        assert_outputs_consistent(endpoint)
        # The twist that answered each bad scan really was zero on /cmd_vel.
        for (_, v, w), (_, s) in zip(endpoint.commands, endpoint.statuses, strict=True):
            if s["fault"]:
                assert (v, w) == (0.0, 0.0)
    finally:
        node.stop()


@pytest.mark.timeout(60)
def test_a_policy_returning_nan_gets_a_zero_command(tmp_path: Path, domain_id: int) -> None:
    # sqrt(0·obs − 1) = NaN for every state: a broken export, as the node must survive it.
    broken = write_onnx_policy(
        tmp_path / "nan.onnx", [(np.zeros((14, 2)), -np.ones(2))], activation="Sqrt"
    )
    with RosEndpoint(domain_id) as endpoint:
        node = start_node(broken, domain_id, endpoint, goal_x=3.0, goal_y=1.0)
        try:
            answer = Stepper(endpoint).until(lambda s: s["fault"] == "policy_error")
            assert answer["state"] == "fault" and "expected 2 finite numbers" in answer["detail"]
            assert_zero(answer)
            assert_outputs_consistent(endpoint)
        finally:
            node.stop()


# --------------------------------------------------------------------------- shutdown, startup


@pytest.mark.timeout(60)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_publishes_zero_before_exiting(
    policy_path: Path, domain_id: int, endpoint: RosEndpoint, sig: signal.Signals
) -> None:
    node = start_node(policy_path, domain_id, endpoint, goal_x=3.0, goal_y=1.0)
    stepper = Stepper(endpoint)
    try:
        moving = stepper.until(lambda s: s["state"] == "running")
        assert moving["wheel_radps"] != [0.0, 0.0]
    finally:
        code = node.stop(sig)
    assert code == 0, node.log_tail()
    assert endpoint.spin_until(
        lambda: bool(endpoint.statuses) and endpoint.statuses[-1][1]["trigger"] == "shutdown",
        timeout_s=3.0,
    ), node.log_tail()
    last = endpoint.statuses[-1][1]
    assert last["state"] == "shutdown" and sig.name in last["detail"]
    assert_zero(last)
    assert_outputs_consistent(endpoint)
    assert endpoint.commands[-1][1:] == (0.0, 0.0)
    assert endpoint.wheels[-1][1] == [0.0, 0.0]


@pytest.mark.timeout(30)
def test_model_for_another_contract_is_refused_at_startup(
    policy_path: Path, domain_id: int
) -> None:
    node = NodeProcess(policy_path, domain_id, {"robot_profile": "turtlebot3_waffle_pi"})
    try:
        code = node.process.wait(timeout=20)
    finally:
        node.stop()
    log = node.log()
    assert code == 2, log
    assert "was made for contract" in log and "robot.name" in log, log
    assert "turtlebot3_waffle_pi" in log


def test_deploy_doc_lists_every_parameter_with_its_default() -> None:
    from conftest import REPO_ROOT

    from mapless.runtime.ros.params import PARAMETERS

    rows = {}
    for line in (REPO_ROOT / "docs" / "deploy.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 5 and cells[0].startswith("`"):
            rows[cells[0].strip("`")] = cells
    for spec in PARAMETERS:
        assert spec.name in rows, f"docs/deploy.md has no row for parameter {spec.name}"
        d = spec.default
        if isinstance(d, bool):
            text = f"`{str(d).lower()}`"
        elif isinstance(d, float) and math.isnan(d):
            text = "NaN (none)"
        else:
            text = f"`{d}`" if d != "" else '`""`'
        assert rows[spec.name][1] == text, (spec.name, rows[spec.name][1], text)
        assert (rows[spec.name][3] == "yes") == (not spec.read_only), spec.name
    assert set(rows) == {spec.name for spec in PARAMETERS}
