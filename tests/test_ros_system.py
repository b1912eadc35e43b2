"""The node in a ROS 2 system (issue 16, items 2, 3, 5, 6, 7) over real localhost DDS:
/diagnostics, markers on ~/sectors, simulated time with a paused clock, two robots in two
namespaces on one domain, and the shipped parameter files.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("onnx")

import ros_support
from ros_support import RosEndpoint, Stepper, assert_zero, write_test_policy

from mapless.runtime.contract import Contract
from mapless.runtime.health import Level, fault_level
from mapless.runtime.markers import DELETE, LINE_STRIP, SPHERE, TRIANGLE_LIST
from mapless.runtime.ros.launch import NodeProcess
from mapless.runtime.ros.paramfiles import shipped_params

pytestmark = [pytest.mark.ros]

policy_path = ros_support.policy_path
domain_id = ros_support.domain_id
endpoint = ros_support.endpoint

OK, WARN, ERROR = (bytes([int(level)]) for level in (Level.OK, Level.WARN, Level.ERROR))


@pytest.mark.timeout(60)
def test_diagnostics_and_markers(policy_path: Path, domain_id: int, endpoint: RosEndpoint) -> None:
    node = ros_support.start_node(
        policy_path,
        domain_id,
        endpoint,
        goal_x=2.0,
        goal_y=1.0,
        markers=True,
        diagnostics_rate=10.0,
        scan_frame="base_scan",
    )
    try:
        assert endpoint.spin_until(lambda: endpoint.marker_sub.get_publisher_count() > 0, 10.0)
        stepper = Stepper(endpoint)
        running = stepper.until(lambda s: s["state"] == "running")
        for _ in range(5):
            stepper.step()
        n_diag = len(endpoint.diagnostics)
        assert endpoint.spin_until(lambda: len(endpoint.diagnostics) > n_diag, 5.0)
        status = endpoint.diagnostics[-1][1]
        assert status.level == OK and status.message == "running", status
        assert status.hardware_id == Contract().robot.name
        values = endpoint.diagnostic_values()
        assert values["state"] == "running" and values["fault"] == ""
        assert float(values["expected_scan_rate_hz"]) == pytest.approx(5.0)
        assert float(values["scan_rate_hz"]) > 0 and float(values["odom_rate_hz"]) > 0
        p50, p99 = float(values["inference_ms_p50"]), float(values["inference_ms_p99"])
        assert 0 < p50 <= p99 <= float(values["callback_ms_max"])
        assert values["policy_file"] == str(policy_path)
        assert values["contract_fingerprint"] == running["contract"]
        assert values["integrity"]

        # Markers: 9 sector wedges, the goal, the commanded arc; same frame as the commands.
        assert endpoint.spin_until(lambda: len(endpoint.markers) >= 5, 5.0)
        markers = endpoint.markers[-1][1].markers
        assert [(m.ns, m.type) for m in markers] == [("sectors", TRIANGLE_LIST)] * 9 + [
            ("goal", SPHERE),
            ("command", LINE_STRIP),
        ]
        assert {m.header.frame_id for m in markers} == {"base_link"}
        wedge = markers[4]  # straight ahead: the test scan's wall at 1.5 m
        far = max(math.hypot(p.x, p.y) for p in wedge.points)
        assert far == pytest.approx(1.5, abs=0.02)
        assert wedge.color.r > wedge.color.g  # near: towards red
        goal = markers[9]
        assert (goal.pose.position.x, goal.pose.position.y) == pytest.approx((2.0, 1.0))
        assert len(markers[10].points) > 2 and markers[10].points[-1].x > 0  # driving forward

        # A transient fault is WARN, a wiring fault ERROR, both with the reason.
        stepper.step(ros_support.make_scan([float("nan")] * 360, **ros_support.LDS))
        n_diag = len(endpoint.diagnostics)
        assert endpoint.spin_until(lambda: len(endpoint.diagnostics) > n_diag, 5.0)
        assert endpoint.diagnostics[-1][1].level == WARN
        assert endpoint.diagnostics[-1][1].message.startswith("no_valid_frontal_beam")
        assert endpoint.markers[-1][1].markers[9].action != DELETE
        stepper.step(ros_support.lds_scan(0.0, frame_id="laser"))
        n_diag = len(endpoint.diagnostics)
        assert endpoint.spin_until(lambda: len(endpoint.diagnostics) > n_diag, 5.0)
        assert endpoint.diagnostics[-1][1].level == ERROR
        assert "frame_id is 'laser'" in endpoint.diagnostics[-1][1].message
    finally:
        node.stop()


def test_fault_levels_follow_the_fault_table() -> None:
    """docs/deploy.md's level table and runtime/health.py agree, for every fault."""
    from conftest import REPO_ROOT

    rows = {}
    text = (REPO_ROOT / "docs" / "deploy.md").read_text()
    section = text[text.index("### Diagnostic levels") :]
    for line in section.splitlines()[2:]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 2 or not cells[0].startswith("`"):
            if rows:
                break
            continue
        rows[cells[0].strip("`")] = cells[1]
    assert rows, "no level table in docs/deploy.md"
    for fault, level in rows.items():
        assert fault_level("fault", fault).name == level, (fault, level)


@pytest.mark.timeout(60)
def test_sim_time_watchdog_does_not_fire_while_the_clock_is_paused(
    policy_path: Path, domain_id: int, endpoint: RosEndpoint
) -> None:
    clock = [100.0]
    endpoint.publish_clock(clock[0])
    node = NodeProcess(
        policy_path,
        domain_id,
        {
            "use_sim_time": True,
            "goal_x": 3.0,
            "goal_y": 1.0,
            "scan_timeout": 0.3,
            "odom_timeout": 0.3,
            "watchdog_rate": 20.0,
        },
    )
    try:

        def clock_ticks() -> bool:  # the simulator keeps publishing its clock
            endpoint.publish_clock(clock[0])
            return node.poll() is not None or endpoint.connected()

        assert endpoint.spin_until(clock_ticks, 15.0), node.log_tail()
        endpoint.wait_for_node(process=node)
        stepper = Stepper(endpoint)

        def advancing(s: dict[str, object]) -> bool:
            clock[0] += 0.05
            endpoint.publish_clock(clock[0])
            return s["state"] == "running"

        stepper.until(advancing)
        # Pause the clock for 1 s of wall time (3x the time-outs): no watchdog stop, and a
        # scan afterwards still finds its odometry fresh, because no ROS time has passed.
        endpoint.publish_odom(0.0, 0.0, 0.0)
        endpoint.spin_for(0.05)
        n_status = len(endpoint.statuses)
        for _ in range(20):
            endpoint.publish_clock(clock[0])
            endpoint.spin_for(0.05)
        assert [s for _, s in endpoint.statuses[n_status:] if s["trigger"] == "watchdog"] == []
        assert stepper.step(odom=False)["state"] == "running"
        # Let ROS time run on: the watchdog fires after 0.3 s of simulated time.
        clock[0] += 0.5
        endpoint.publish_clock(clock[0])
        assert endpoint.spin_until(
            lambda: any(s["fault"] == "scan_timeout" for _, s in endpoint.statuses[n_status:]),
            5.0,
        ), node.log_tail()
        stop = next(s for _, s in endpoint.statuses[n_status:] if s["fault"] == "scan_timeout")
        assert stop["trigger"] == "watchdog" and "no scan for 0.5" in stop["detail"], stop
        assert_zero(stop)
    finally:
        node.stop()


@pytest.mark.timeout(60)
def test_two_namespaced_robots_on_one_domain(policy_path: Path, domain_id: int) -> None:
    goals = {"robot1": (2.0, 1.0), "robot2": (-1.0, 3.0)}
    endpoints = {ns: RosEndpoint(domain_id, namespace=ns) for ns in goals}
    nodes: dict[str, NodeProcess] = {}
    try:
        for ns, (gx, gy) in goals.items():
            nodes[ns] = NodeProcess(
                policy_path,
                domain_id,
                {"goal_x": gx, "goal_y": gy},
                ros_args=("-r", f"__ns:=/{ns}"),
            )
        for ns, ep in endpoints.items():
            ep.wait_for_node(process=nodes[ns])
            assert ep.topics["status"] == f"/{ns}/mapless/status"
        answers = {
            ns: Stepper(ep).until(lambda s: s["state"] == "running") for ns, ep in endpoints.items()
        }
        for ns, answer in answers.items():
            assert answer["goal"] == list(goals[ns]), (ns, answer)
        # Scans for robot1 get answers from robot1's node only.
        counts = {ns: len(ep.statuses) for ns, ep in endpoints.items()}
        stepper = Stepper(endpoints["robot1"])
        stepper.stamp = 1000.0
        for _ in range(5):
            stepper.step()
        endpoints["robot2"].spin_for(0.3)
        assert len(endpoints["robot1"].statuses) >= counts["robot1"] + 5
        assert len(endpoints["robot2"].statuses) == counts["robot2"]
        # Parameters are namespaced too.
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(endpoints["robot2"].node, "/robot2/mapless")
        assert client.wait_for_services(timeout_sec=10.0)
        got = endpoints["robot2"].call(client.get_parameters(["goal_x"])).values[0]
        assert got.double_value == goals["robot2"][0]
        endpoints["robot2"].call(client.set_parameters([Parameter("goal_x", value=0.5)]))
        answer = Stepper(endpoints["robot2"]).until(lambda s: s["goal"] == [0.5, 3.0])
        assert answer["state"] == "running"
        assert Stepper(endpoints["robot1"]).step()["goal"] == list(goals["robot1"])
    finally:
        for node in nodes.values():
            node.stop()
        for ep in endpoints.values():
            ep.close()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("robot", ["turtlebot3_burger", "turtlebot3_waffle_pi"])
def test_node_starts_with_each_shipped_parameter_file(
    robot: str, tmp_path: Path, domain_id: int, endpoint: RosEndpoint
) -> None:
    path = shipped_params()[robot]
    policy = write_test_policy(tmp_path / f"{robot}.onnx", Contract.for_profile(robot))
    # The files switch the wheel topic off (turtlebot3_node has none); the endpoint waits for
    # it, so it is switched back on after the file (later arguments win). The Burger's file is
    # given by name (`--params NAME`), the Waffle Pi's by path (`--params-file PATH`).
    wheel = ("-p", "wheel_topic:=wheel_velocity_controller/commands")
    if robot == "turtlebot3_burger":
        node = NodeProcess(policy, domain_id, cli_args=("--params", robot), ros_args=wheel)
    else:
        node = NodeProcess(policy, domain_id, ros_args=("--params-file", str(path), *wheel))
    try:
        endpoint.wait_for_node(process=node)
        stepper = Stepper(endpoint)
        # The file sets scan_frame base_scan: a scan from another frame is refused.
        wrong = stepper.until(
            lambda s: s["fault"] == "wrong_frame", scan=ros_support.lds_scan(0.0, frame_id="x")
        )
        assert_zero(wrong)
    finally:
        node.stop()
    assert robot in node.log()


@pytest.mark.timeout(30)
def test_a_bad_value_in_a_parameter_file_is_refused_with_name_and_range(
    policy_path: Path, tmp_path: Path, domain_id: int
) -> None:
    text = shipped_params()["turtlebot3_burger"].read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("max_range: 3.5", "max_range: 500.0"))
    node = NodeProcess(policy_path, domain_id, ros_args=("--params-file", str(bad)))
    try:
        code = node.process.wait(timeout=20)
    finally:
        node.stop()
    log = node.log()
    assert code == 2, log
    lines = [line for line in log.splitlines() if "error" in line.lower()]
    assert any("max_range" in line and "0.1 … 100" in line for line in lines), log
    assert "Traceback" not in log
