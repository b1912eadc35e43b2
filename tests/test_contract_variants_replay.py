"""Bag replay of a contract-variant policy (history + clearance cap) gives what the node's
controller gives when fed the bag's messages one by one; a default-contract runtime refuses it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="bag replay needs rosbags")
pytest.importorskip("onnx", reason="writing a test policy needs onnx")

from replay_support import (
    read_steps,
    simple_bag_messages,
    typestore,
    write_ros2_bag,
    write_tiny_policy,
)

from mapless.runtime.clearance import ClearanceCap
from mapless.runtime.contract import STATE_LAYOUT, Contract
from mapless.runtime.controller import (
    Controller,
    ControllerConfig,
    yaw_from_quaternion,
)
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.onnx_policy import OnnxPolicy
from mapless.runtime.replay import ReplayOptions, open_bag, replay_bag

VARIANT = Contract(clearance=ClearanceCap(0.5, 3.0), history=3)


def sequential(bag: Path, policy: Any, goal: tuple[float, float]) -> list[Any]:
    ctrl = Controller(policy, ControllerConfig(contract=VARIANT))
    ctrl.set_goal(*goal)
    results = []
    with open_bag(bag) as reader:
        for conn, t_ns, raw in reader.messages():
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/odom":
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                ctrl.update_odom(p.x, p.y, yaw_from_quaternion(q.x, q.y, q.z, q.w), t_ns * 1e-9)
            elif conn.topic == "/scan":
                results.append(ctrl.on_scan(msg, t_ns * 1e-9))
    return results


def test_history_policy_replays_like_the_controller(tmp_path: Path) -> None:
    bag = write_ros2_bag(tmp_path / "bag", simple_bag_messages(typestore(), n_scans=30))
    model = write_tiny_policy(tmp_path / "h3.onnx", VARIANT, forward=2.0)
    goal = (3.0, 0.0)
    summary = replay_bag(  # the contract comes from the file: the variant
        bag, model, tmp_path / "out", ReplayOptions(goal=goal, write_bag=False, plots=False)
    )
    assert summary["n_scans"] == 30
    expected = sequential(bag, OnnxPolicy(model, contract=VARIANT), goal)
    steps = read_steps(tmp_path / "out" / "steps.csv")
    assert steps["state"] == [r.state.value for r in expected]
    assert steps["fault"] == [r.fault.value for r in expected]
    for name in ("linear_x", "angular_z"):
        got = np.array([float(v) for v in steps[name]])
        want = np.array([float(getattr(r.command, name)) for r in expected])
        np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-12)
    obs = np.array([[float(steps[f"obs_{c}"][i]) for c in STATE_LAYOUT] for i in range(30)])
    running = [i for i, r in enumerate(expected) if r.obs is not None]
    assert len(running) >= 20
    for i in running:  # steps.csv holds the newest of the stacked states
        np.testing.assert_allclose(obs[i], expected[i].obs[-14:], rtol=1e-6, atol=1e-7)
    # the history mattered: the stacked observation is not the current state repeated
    assert any(not np.allclose(expected[i].obs[:14], expected[i].obs[-14:]) for i in running)
    # the cap mattered: the wall at 0.8 m, +45..+90°, reaches into the central sectors
    raw = np.array([r.raw_action for r in expected if r.raw_action is not None])
    sent = np.array([r.command.action for r in expected if r.raw_action is not None])
    assert (sent.mean(axis=1) < raw.mean(axis=1) - 1e-6).any()


def test_default_runtime_refuses_the_variant_policy(tmp_path: Path) -> None:
    bag = write_ros2_bag(tmp_path / "bag", simple_bag_messages(typestore(), n_scans=3))
    model = write_tiny_policy(tmp_path / "h3.onnx", VARIANT)
    with pytest.raises(MaplessRuntimeError, match="history: 3 vs missing"):
        replay_bag(bag, model, tmp_path / "out", ReplayOptions(goal=(1.0, 0.0)), Contract())
