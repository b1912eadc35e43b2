"""The ROS 2 test harness: an endpoint that plays the robot, test policies, steps, checks.

Test-only (it was in ``sim/ros_bridge.py``): :class:`RosEndpoint` extends the simulator's
:class:`~mapless.sim.ros_bridge.SimRobotEndpoint` with what tests also listen to or drive
(/diagnostics, ~/sectors markers, /clock, lifecycle services, parameters);
:class:`~mapless.runtime.ros.launch.NodeProcess` starts the node in its own process. Every
wait is on matched endpoints or on an answer, never a bare sleep.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mapless.runtime import onnx_policy as op
from mapless.runtime.contract import Contract
from mapless.runtime.ros.launch import NodeProcess, random_domain_id
from mapless.sim.errors import SimError
from mapless.sim.ros_bridge import SimRobotEndpoint, make_scan


class RosEndpoint(SimRobotEndpoint):
    """The robot's side of the node, plus what tests listen to and drive.

    Attributes (besides :class:`SimRobotEndpoint`'s):
        diagnostics: (receive time, diagnostic_msgs/DiagnosticStatus) of our node, in order.
        markers: (receive time, visualization_msgs/MarkerArray) from ``~/sectors``.
    """

    def __init__(self, domain_id: int, *, node_name: str = "mapless", **kwargs: Any) -> None:
        super().__init__(domain_id, **kwargs)
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from visualization_msgs.msg import MarkerArray

        namespace = kwargs.get("namespace", "").strip("/")
        self.fqn = f"/{namespace}/{node_name}" if namespace else f"/{node_name}"
        reliable = QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
        )
        self.diagnostics: list[tuple[float, Any]] = []
        self.markers: list[tuple[float, Any]] = []
        self._subs.append(
            self.node.create_subscription(
                DiagnosticArray, "/diagnostics", self._on_diagnostics, reliable
            )
        )
        self.marker_sub = self.node.create_subscription(
            MarkerArray,
            f"{self.fqn}/sectors",
            lambda m: self.markers.append((time.monotonic(), m)),
            reliable,
        )
        self.clock_pub = self.node.create_publisher(Clock, "/clock", reliable)

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if status.name.startswith(self.fqn.lstrip("/") + ":"):
                self.diagnostics.append((time.monotonic(), status))

    def publish_clock(self, seconds: float) -> None:
        """Publish /clock (simulated time) at ``seconds``."""
        from rosgraph_msgs.msg import Clock

        msg = Clock()
        msg.clock.sec = math.floor(seconds)
        msg.clock.nanosec = round((seconds - math.floor(seconds)) * 1e9) % 1_000_000_000
        self.clock_pub.publish(msg)

    def call(self, future: Any, timeout_s: float = 10.0) -> Any:
        """Spin until a service future is done; its result."""
        assert self.spin_until(future.done, timeout_s), "service call timed out"
        return future.result()

    def lifecycle(self) -> LifecycleClient:
        """A client of the node's lifecycle services."""
        return LifecycleClient(self)

    def diagnostic_values(self, index: int = -1) -> dict[str, str]:
        """The key/value pairs of one received diagnostic status."""
        return {kv.key: kv.value for kv in self.diagnostics[index][1].values}


class LifecycleClient:
    """Drives ``<node>/change_state`` and reads ``<node>/get_state`` (lifecycle_msgs)."""

    def __init__(self, endpoint: RosEndpoint) -> None:
        from lifecycle_msgs.srv import ChangeState, GetState

        self.ep = endpoint
        self.change = endpoint.node.create_client(ChangeState, f"{endpoint.fqn}/change_state")
        self.get = endpoint.node.create_client(GetState, f"{endpoint.fqn}/get_state")

    def wait(self, timeout_s: float = 15.0) -> None:
        assert self.ep.spin_until(
            lambda: self.change.service_is_ready() and self.get.service_is_ready(), timeout_s
        ), "the lifecycle services never appeared"

    def state(self) -> str:
        from lifecycle_msgs.srv import GetState

        return str(self.ep.call(self.get.call_async(GetState.Request())).current_state.label)

    def transition(self, transition_id: int) -> bool:
        from lifecycle_msgs.srv import ChangeState

        request = ChangeState.Request()
        request.transition.id = transition_id
        return bool(self.ep.call(self.change.call_async(request), 30.0).success)


ROBOT = Contract().robot
MAX_WHEEL_RADPS = ROBOT.max_wheel_speed_mps / ROBOT.wheel_radius_m
LDS = {"angle_min": 0.0, "angle_increment": 2 * math.pi / 360, "range_min": 0.12, "range_max": 3.5}


def write_onnx_policy(
    path: Path,
    layers: list[tuple[np.ndarray, np.ndarray]],
    contract: Contract | None = None,
    architecture: str = "test-mlp",
    activation: str = "Tanh",
) -> Path:
    """An ONNX policy obs → activation(W·x + b) per layer → action, with mapless metadata.

    The metadata is what ``mapless export`` writes and :class:`OnnxPolicy` checks, so the node
    loads it exactly like a shipped policy.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    contract = contract or Contract()
    nodes, inits, x = [], [], "obs"
    for k, (w, b) in enumerate(layers):
        out = "action" if k == len(layers) - 1 else f"h{k}"
        nodes += [
            helper.make_node("Gemm", [x, f"w{k}", f"b{k}"], [f"z{k}"]),
            helper.make_node(activation, [f"z{k}"], [out]),
        ]
        inits += [
            numpy_helper.from_array(np.asarray(w, np.float32), f"w{k}"),
            numpy_helper.from_array(np.asarray(b, np.float32), f"b{k}"),
        ]
        x = out
    graph = helper.make_graph(
        nodes,
        "test_policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 14])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 2])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    params = contract.to_dict()
    helper.set_model_props(
        model,
        {
            op.KEY_FORMAT: op.FORMAT,
            op.KEY_FORMAT_VERSION: op.FORMAT_VERSION,
            op.KEY_CONTRACT_VERSION: params["contract_version"],
            op.KEY_CONTRACT_FINGERPRINT: contract.fingerprint,
            op.KEY_CONTRACT: json.dumps(params),
            op.KEY_OBS_DIM: "14",
            op.KEY_ACTION_DIM: "2",
            op.KEY_ARCHITECTURE: architecture,
        },
    )
    onnx.save(model, str(path))
    return path


def write_test_policy(path: Path, contract: Contract | None = None, seed: int = 0) -> Path:
    """A small random MLP (14→16→2, tanh).

    Its outputs vary with every input, so a node that dropped or reordered a scan, or used a
    stale pose, would give different commands than the offline Controller.
    """
    rng = np.random.default_rng(seed)
    layers = [
        (rng.normal(0.0, 1.2, (14, 16)), rng.normal(0.0, 0.3, 16)),
        (rng.normal(0.0, 0.6, (16, 2)), np.array([0.3, 0.2])),
    ]
    return write_onnx_policy(path, layers, contract, "test-mlp-14-16-2")


def lds_scan(stamp_s: float, distance: float = 1.5, frame_id: str = "base_scan") -> Any:
    """A TurtleBot3 LDS-01-shaped scan: a wall ``distance`` ahead-ish, open elsewhere."""
    angles = np.arange(360) * LDS["angle_increment"]
    ranges = np.where(np.cos(angles) > 0.5, distance / np.maximum(np.cos(angles), 1e-3), np.inf)
    return make_scan(ranges, frame_id=frame_id, stamp_s=stamp_s, **LDS)


class Stepper:
    """Publishes odometry + a scan per step, each with a fresh stamp, and returns the answer."""

    def __init__(self, endpoint: RosEndpoint) -> None:
        self.ep = endpoint
        self.stamp = 0.0
        self.pose = (0.0, 0.0, 0.0)

    def step(self, scan: Any = None, odom: bool = True, timeout_s: float = 2.0) -> dict[str, Any]:
        self.stamp += 1.0
        if odom:
            self.ep.publish_odom(*self.pose)
        msg = scan if scan is not None else lds_scan(0.0)
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(self.stamp), 0
        self.ep.publish_scan(msg)
        return self.ep.wait_for_scan_answer(self.stamp, timeout_s)

    def until(self, predicate: Any, timeout_s: float = 5.0, **kwargs: Any) -> dict[str, Any]:
        """Step (at about 50 Hz) until an answer satisfies ``predicate``; return it."""
        import time

        end = time.monotonic() + timeout_s
        last: dict[str, Any] = {}
        while time.monotonic() < end:
            try:
                last = self.step(**kwargs)
            except SimError:  # a lost best-effort scan: try again with the next one
                continue
            if predicate(last):
                return last
            self.ep.spin_for(0.02)
        raise AssertionError(f"no answer satisfied the condition in {timeout_s} s; last {last}")


def assert_zero(status: dict[str, Any]) -> None:
    assert status["linear_x"] == 0.0 and status["angular_z"] == 0.0, status
    assert status["wheel_radps"] == [0.0, 0.0], status


def assert_in_limits(linear_x: float, angular_z: float, wheels: list[float]) -> None:
    values = [linear_x, angular_z, *wheels]
    assert all(math.isfinite(v) for v in values), values
    assert abs(linear_x) <= ROBOT.max_linear_mps + 1e-9
    assert abs(angular_z) <= ROBOT.max_angular_radps + 1e-9
    assert len(wheels) == 2 and all(abs(w) <= MAX_WHEEL_RADPS + 1e-9 for w in wheels)


def assert_outputs_consistent(ep: RosEndpoint) -> None:
    """Every status has its /cmd_vel and wheel message (same order), each finite, in limits."""
    assert ep.spin_until(
        lambda: len(ep.commands) == len(ep.statuses) == len(ep.wheels), timeout_s=10.0
    ), (len(ep.commands), len(ep.wheels), len(ep.statuses))
    for (_, v, w), (_, wheels), (_, status) in zip(
        ep.commands, ep.wheels, ep.statuses, strict=True
    ):
        assert (v, w) == (status["linear_x"], status["angular_z"])
        assert wheels == status["wheel_radps"]
        assert_in_limits(v, w, wheels)


def start_node(
    policy: Path | None,
    domain_id: int,
    endpoint: SimRobotEndpoint,
    *,
    managed: bool = False,
    ros_args: tuple[str, ...] = (),
    handshake: bool = True,
    **params: Any,
) -> NodeProcess:
    """Start ``mapless node`` and wait until it answers (the process is stopped on failure)."""
    node = NodeProcess(policy, domain_id, params, managed=managed, ros_args=ros_args)
    try:
        endpoint.wait_for_node(process=node, handshake=handshake)
    except BaseException:
        node.stop()
        raise
    return node


def wait_for(predicate: Callable[[], bool], endpoint: SimRobotEndpoint, timeout_s: float) -> bool:
    """Spin ``endpoint`` until ``predicate()`` holds."""
    return endpoint.spin_until(predicate, timeout_s)


@pytest.fixture(scope="module")
def policy_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small random ONNX MLP with the default contract."""
    return write_test_policy(tmp_path_factory.mktemp("ros") / "test_policy.onnx")


@pytest.fixture(scope="module")
def domain_id() -> int:
    """A random ROS domain per test module."""
    return random_domain_id()


@pytest.fixture
def endpoint(domain_id: int) -> Iterator[RosEndpoint]:
    """A RosEndpoint on the module's domain."""
    with RosEndpoint(domain_id) as ep:
        yield ep
