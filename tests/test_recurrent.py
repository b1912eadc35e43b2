"""The recurrent memory variant end to end (docs/contract.md, "recurrent"): the contract key
and fingerprint, export with h_in/h_out and its sequence parity, the runtime policy that
carries the hidden state, the controller's resets, sim-vs-controller parity over an episode,
bag replay one scan at a time, and the node's parameter path."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("onnx")
import torch

from mapless.runtime.contract import Contract, Scan
from mapless.runtime.controller import Controller, ControllerConfig, ControllerState, Fault
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.memory import HIDDEN_INPUT_NAME, HIDDEN_OUTPUT_NAME
from mapless.runtime.onnx_policy import OnnxPolicy
from mapless.runtime.policy_loader import load_policy
from mapless.runtime.recurrent_policy import RecurrentOnnxPolicy
from mapless.runtime.variants import contract_variant, variant_of
from mapless.train.checkpoint import save_checkpoint
from mapless.train.models import ModelConfig
from mapless.train.recurrent import RecurrentActorCritic, RecurrentTorchPolicy

H = 16
CONTRACT = Contract(recurrent=H)
DEFAULT_FINGERPRINT = "4b44c96da99f957c"


def make_model(seed: int = 0) -> RecurrentActorCritic:
    torch.manual_seed(seed)
    model = RecurrentActorCritic(ModelConfig(width=32, depth=1, recurrent=H))
    model.train()
    low, high = Contract().state_bounds()
    stats = np.random.default_rng(seed).uniform(low, high, size=(256, 14)) * 0.6 + 0.2
    model.obs_normalizer.update(torch.as_tensor(stats))
    with torch.no_grad():
        model.actor[-1].weight.mul_(100.0)  # actions that depend visibly on the hidden state
        model.gru.weight_hh.mul_(1.5)
    return model.eval()


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, RecurrentActorCritic]:
    from mapless.export.exporter import export_checkpoint

    root = tmp_path_factory.mktemp("gru")
    model = make_model()
    ckpt = save_checkpoint(root / "gru.pt", model, config={"note": "test"}, contract=CONTRACT)
    report = export_checkpoint(
        ckpt, root / "gru.onnx", n_states=600, sources=("random",), min_states=500
    )
    assert report.parity.passed and report.parity.n_states == 600
    return root / "gru.onnx", model


# --------------------------------------------------------------------------- contract


def test_recurrent_enters_the_fingerprint_only_when_set() -> None:
    assert Contract().fingerprint == DEFAULT_FINGERPRINT
    assert Contract(recurrent=0).fingerprint == DEFAULT_FINGERPRINT
    assert "recurrent" not in Contract().to_dict()
    params = CONTRACT.to_dict()
    assert params["recurrent"] == H and CONTRACT.is_variant and CONTRACT.obs_dim == 14
    assert CONTRACT.fingerprint not in (DEFAULT_FINGERPRINT, Contract(recurrent=32).fingerprint)
    assert Contract.from_dict(params) == CONTRACT
    assert variant_of(params) == {"recurrent": H} == contract_variant(recurrent=H)
    for bad in (-1, 2000, True, 1.5, "16"):
        with pytest.raises(MaplessRuntimeError, match="recurrent"):
            Contract(recurrent=bad)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- export + runtime


def test_export_has_hidden_io_and_the_contract(exported: tuple[Path, Any]) -> None:
    import onnxruntime as ort

    path, _ = exported
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["obs", HIDDEN_INPUT_NAME]
    assert [o.name for o in session.get_outputs()] == ["action", HIDDEN_OUTPUT_NAME]
    assert [i.shape[1] for i in session.get_inputs()] == [14, H]
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["mapless.contract_fingerprint"] == CONTRACT.fingerprint
    assert f"h_in: float32 [batch, {H}]" in meta["mapless.input"]
    from mapless.runtime.inspection import inspect_file  # `mapless inspect` loads it too

    info = inspect_file(path, CONTRACT)
    assert not info.load_error and info.self_check["passed"], info.load_error
    assert info.runtime_contract_match == "yes"


def test_loaders_refuse_a_mismatch_naming_both_sides(exported: tuple[Path, Any]) -> None:
    path, _ = exported
    with pytest.raises(MaplessRuntimeError, match=f"recurrent: {H} vs missing"):
        OnnxPolicy(path, contract=Contract())
    with pytest.raises(MaplessRuntimeError, match=f"recurrent: {H} vs 32"):
        load_policy(path, Contract(recurrent=32))
    assert isinstance(load_policy(path, CONTRACT), RecurrentOnnxPolicy)


def test_onnx_carries_the_hidden_state_like_torch_over_a_sequence(
    exported: tuple[Path, RecurrentActorCritic],
) -> None:
    path, model = exported
    policy = RecurrentOnnxPolicy(path, CONTRACT)
    torch_policy = RecurrentTorchPolicy(model)
    low, high = CONTRACT.state_bounds()
    states = np.random.default_rng(1).uniform(low, high, size=(60, 14)).astype(np.float32)
    onnx_actions = np.array([policy.act(s) for s in states])
    torch_actions = np.array([torch_policy(s) for s in states])
    np.testing.assert_allclose(onnx_actions, torch_actions, atol=1e-5)
    # the memory matters: the same state after another history gives another action
    policy.reset_hidden()
    assert not np.allclose(policy.act(states[-1]), onnx_actions[-1], atol=1e-3)
    # rows of a batch carry their own hidden state: a batch of 3 equals 3 single sequences
    policy.reset_hidden()
    batch = np.stack([states[:20], states[20:40], states[40:]], axis=1)  # (20, 3, 14)
    rows = np.array([policy.act(b) for b in batch])
    for j in range(3):
        policy.reset_hidden()
        alone = np.array([policy.act(s) for s in batch[:, j]])
        np.testing.assert_allclose(rows[:, j], alone, atol=1e-6)
    # a non-finite hidden state out of the graph is an error, and the state is dropped
    policy.hidden = np.full((1, H), np.nan, np.float32)
    with pytest.raises(MaplessRuntimeError, match="non-finite hidden state"):
        policy.act(states[0])
    assert policy.hidden is None


def _scan(front: float = 2.0) -> Scan:
    n = 181
    return Scan(-math.pi / 2, math.pi / (n - 1), 0.12, 3.5, np.full(n, front, np.float32))


def test_controller_zeroes_the_hidden_state_on_every_restart_event(
    exported: tuple[Path, Any],
) -> None:
    path, _ = exported
    policy = RecurrentOnnxPolicy(path, CONTRACT)
    policy.hidden = np.ones((1, H), np.float32)
    ctrl = Controller(policy, ControllerConfig(contract=CONTRACT))
    assert policy.hidden is None  # start-up

    def drive(n: int, t0: float) -> list[np.ndarray]:
        out = []
        for i in range(n):
            t = t0 + 0.2 * i
            ctrl.update_odom(0.01 * i, 0.0, 0.0, t)
            result = ctrl.on_scan(_scan(), t)
            assert result.state is ControllerState.RUNNING, result.detail
            out.append(result.raw_action)
        return out

    ctrl.set_goal(3.0, 1.0)
    first = drive(4, 0.0)
    assert policy.hidden is not None and np.abs(policy.hidden).max() > 0
    ctrl.set_goal(3.0, 1.0)  # the same goal: the memory stays
    assert policy.hidden is not None
    ctrl.set_goal(2.0, -1.0)  # a new goal: zeroed
    assert policy.hidden is None
    drive(3, 10.0)
    stale = ctrl.on_scan(_scan(), 30.0)  # odometry 20 s old: a fault, zero command
    assert stale.fault is Fault.ODOM_STALE and policy.hidden is None
    drive(2, 40.0)
    assert ctrl.watchdog(100.0) is not None and policy.hidden is None  # the watchdog
    ctrl.set_goal(3.0, 1.0)
    again = drive(4, 200.0)  # after every restart the run repeats from zeros
    np.testing.assert_allclose(np.array(again), np.array(first), atol=1e-6)


def test_controller_refuses_a_policy_without_a_hidden_state() -> None:
    class Stateless:
        def act(self, state: np.ndarray) -> np.ndarray:
            return np.zeros(2, np.float32)

    with pytest.raises(MaplessRuntimeError, match="reset_hidden"):
        Controller(Stateless(), ControllerConfig(contract=CONTRACT))


def test_sim_and_controller_agree_over_an_episode(exported: tuple[Path, Any]) -> None:
    """The simulator episode driven by the ONNX policy (the evaluation's path) and the
    controller fed the simulator's scans, odometry and goal give the same actions."""
    pytest.importorskip("gymnasium")
    from mapless.sim.env import NavEnv

    path, _ = exported
    env = NavEnv(scenario="paper", recurrent=H)
    assert env.contract == CONTRACT
    sim_policy = RecurrentOnnxPolicy(path, CONTRACT)
    ctrl_policy = RecurrentOnnxPolicy(path, CONTRACT)
    sensor = env.sim.sensor
    obs, _ = env.reset(seed=3)
    ctrl = Controller(ctrl_policy, ControllerConfig(contract=CONTRACT))
    ctrl.set_goal(float(env.sim.goal[0, 0]), float(env.sim.goal[0, 1]))
    steps = 0
    for steps in range(1, 80):
        t = 0.2 * steps
        x, y, yaw = (float(v) for v in env.sim.odom[0])
        ctrl.update_odom(x, y, yaw, t)
        scan = Scan(
            sensor.angle_min_rad,
            sensor.angle_increment_rad,
            sensor.range_min_m,
            sensor.range_max_m,
            np.array(env.sim.ranges[0], dtype=np.float32),
        )
        result = ctrl.on_scan(scan, t)
        assert result.state is ControllerState.RUNNING, result.detail
        np.testing.assert_allclose(result.obs, obs, atol=1e-6)
        action = sim_policy.act(obs.astype(np.float32))
        np.testing.assert_allclose(result.raw_action, action, atol=1e-6)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    assert steps >= 10


def test_replay_runs_it_one_scan_at_a_time_like_the_controller(
    exported: tuple[Path, Any], tmp_path: Path
) -> None:
    pytest.importorskip("rosbags")
    from replay_support import read_steps, simple_bag_messages, typestore, write_ros2_bag

    from mapless.runtime.controller import yaw_from_quaternion
    from mapless.runtime.replay import ReplayOptions, open_bag, replay_bag

    path, _ = exported
    bag = write_ros2_bag(tmp_path / "bag", simple_bag_messages(typestore(), n_scans=25))
    goal = (3.0, 0.0)
    replay_bag(bag, path, tmp_path / "out", ReplayOptions(goal=goal, write_bag=False, plots=False))
    ctrl = Controller(RecurrentOnnxPolicy(path, CONTRACT), ControllerConfig(contract=CONTRACT))
    ctrl.set_goal(*goal)
    expected = []
    with open_bag(bag) as reader:
        for conn, t_ns, raw in reader.messages():
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/odom":
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                ctrl.update_odom(p.x, p.y, yaw_from_quaternion(q.x, q.y, q.z, q.w), t_ns * 1e-9)
            elif conn.topic == "/scan":
                expected.append(ctrl.on_scan(msg, t_ns * 1e-9))
    steps = read_steps(tmp_path / "out" / "steps.csv")
    assert steps["state"] == [r.state.value for r in expected]
    got = np.array([float(v) for v in steps["angular_z"]])
    np.testing.assert_allclose(got, [r.command.angular_z for r in expected], atol=1e-9)
    assert sum(r.state is ControllerState.RUNNING for r in expected) >= 15


def test_node_parameters_build_the_recurrent_contract(exported: tuple[Path, Any]) -> None:
    """The node's parameters (``recurrent``) give the contract its loader and controller use:
    the same path as the node's _configure/_load_policy, without DDS."""
    pytest.importorskip("rcl_interfaces", reason="the ROS parameter table needs rcl_interfaces")
    from mapless.runtime.ros.params import PARAMETERS

    spec = {s.name: s for s in PARAMETERS}["recurrent"]
    assert spec.default == 0 and "hidden state" in spec.description
    path, _ = exported
    contract = Contract.for_profile("turtlebot3_burger", **contract_variant(0.0, 0.0, 1, H))
    assert contract == CONTRACT
    default = Contract.for_profile("turtlebot3_burger", **contract_variant(0.0, 0.0, 1, 0))
    with pytest.raises(MaplessRuntimeError, match=f"recurrent: {H} vs missing"):
        OnnxPolicy(path, contract=default)
    ctrl = Controller(RecurrentOnnxPolicy(path, contract), ControllerConfig(contract=contract))
    ctrl.set_goal(1.0, 0.0)
    ctrl.update_odom(0.0, 0.0, 0.0, 0.0)
    assert ctrl.on_scan(_scan(), 0.0).state is ControllerState.RUNNING
