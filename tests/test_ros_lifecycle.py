"""``mapless node --managed`` (issue 16, item 1): the lifecycle driven from another process.

The node starts unconfigured; this process calls its lifecycle services (lifecycle_msgs
ChangeState / GetState) as a Nav2 lifecycle manager would, and checks that a command appears
only while active, that deactivate publishes zero, and that cleanup and shutdown release the
interfaces.
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("onnx")

import ros_support
from ros_support import RosEndpoint, Stepper, assert_zero

pytestmark = [pytest.mark.ros]

policy_path = ros_support.policy_path
domain_id = ros_support.domain_id
endpoint = ros_support.endpoint

#: What "no command" waits for: 10 probe scans over half a second.
QUIET_S = 0.5


def assert_no_command(endpoint: RosEndpoint) -> None:
    """Publish scans for QUIET_S and check that no command and no scan answer comes back."""
    n_commands, n_status = len(endpoint.commands), len(endpoint.statuses)
    stepper = Stepper(endpoint)
    for _ in range(10):
        stepper.stamp += 1.0
        endpoint.publish_odom(0.0, 0.0, 0.0)
        endpoint.publish_scan(ros_support.lds_scan(stepper.stamp))
        endpoint.spin_for(QUIET_S / 10)
    assert len(endpoint.commands) == n_commands, endpoint.commands[n_commands:]
    assert len(endpoint.statuses) == n_status, endpoint.statuses[n_status:]


@pytest.mark.timeout(90)
def test_managed_node_commands_only_while_active(
    policy_path: Path, domain_id: int, endpoint: RosEndpoint
) -> None:
    from lifecycle_msgs.msg import Transition

    node = ros_support.NodeProcess(
        policy_path, domain_id, {"goal_x": 3.0, "goal_y": 1.0}, managed=True
    )
    try:
        lifecycle = endpoint.lifecycle()
        lifecycle.wait()
        assert lifecycle.state() == "unconfigured"
        # Unconfigured: no subscriptions, no publishers yet.
        assert endpoint.scan_pub.get_subscription_count() == 0
        assert endpoint._subs[0].get_publisher_count() == 0

        assert lifecycle.transition(Transition.TRANSITION_CONFIGURE)
        assert lifecycle.state() == "inactive"
        endpoint.wait_for_node(process=node, handshake=False)
        assert_no_command(endpoint)  # configured but inactive: silent

        assert lifecycle.transition(Transition.TRANSITION_ACTIVATE)
        assert lifecycle.state() == "active"
        stepper = Stepper(endpoint)
        running = stepper.until(lambda s: s["state"] == "running")
        assert running["wheel_radps"] != [0.0, 0.0]

        n_commands = len(endpoint.commands)
        assert lifecycle.transition(Transition.TRANSITION_DEACTIVATE)
        assert lifecycle.state() == "inactive"
        assert endpoint.spin_until(lambda: len(endpoint.commands) > n_commands, 5.0)
        assert endpoint.commands[-1][1:] == (0.0, 0.0)
        last = endpoint.statuses[-1][1]
        assert last["trigger"] == "deactivate" and last["state"] == "inactive"
        assert_zero(last)
        assert_no_command(endpoint)

        assert lifecycle.transition(Transition.TRANSITION_ACTIVATE)  # again: commands resume
        assert stepper.until(lambda s: s["state"] == "running")["wheel_radps"] != [0.0, 0.0]
        assert lifecycle.transition(Transition.TRANSITION_DEACTIVATE)
        assert lifecycle.transition(Transition.TRANSITION_CLEANUP)
        assert lifecycle.state() == "unconfigured"
        assert endpoint.spin_until(
            lambda: (
                endpoint.scan_pub.get_subscription_count() == 0
                and endpoint._subs[0].get_publisher_count() == 0
            ),
            5.0,
        ), "cleanup left the interfaces in place"

        # Configure and activate once more, then shut down from active: zero, then exit 0.
        assert lifecycle.transition(Transition.TRANSITION_CONFIGURE)
        endpoint.wait_for_node(process=node, handshake=False)
        assert lifecycle.transition(Transition.TRANSITION_ACTIVATE)
        assert stepper.until(lambda s: s["state"] == "running")["wheel_radps"] != [0.0, 0.0]
        n_commands = len(endpoint.commands)
        assert lifecycle.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
        assert endpoint.spin_until(lambda: len(endpoint.commands) > n_commands, 5.0)
        assert endpoint.commands[-1][1:] == (0.0, 0.0)
        assert endpoint.statuses[-1][1]["state"] == "shutdown"
        assert node.process.wait(timeout=15) == 0, node.log_tail()
    finally:
        node.stop()


@pytest.mark.timeout(60)
def test_managed_configure_fails_cleanly_for_a_policy_of_another_contract(
    policy_path: Path, domain_id: int, endpoint: RosEndpoint
) -> None:
    from lifecycle_msgs.msg import Transition

    node = ros_support.NodeProcess(
        policy_path, domain_id, {"robot_profile": "turtlebot3_waffle_pi"}, managed=True
    )
    try:
        lifecycle = endpoint.lifecycle()
        lifecycle.wait()
        assert not lifecycle.transition(Transition.TRANSITION_CONFIGURE)
        assert lifecycle.state() == "unconfigured"  # still there, to be reconfigured
        assert node.poll() is None
    finally:
        node.stop()
    assert "configure failed" in node.log() and "was made for contract" in node.log()
