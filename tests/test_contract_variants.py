"""The opt-in contract variants (docs/contract.md, "Contract variants"): the clearance safety
cap and the stacked-state history. Golden values and properties of each rule, the fingerprint
and loader behaviour, the controller's history restarts, and simulator-vs-runtime parity."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapless.runtime.clearance import ClearanceCap
from mapless.runtime.contract import (
    STATE_DIM,
    Contract,
    Scan,
    actions_to_commands,
    contract_actions_to_commands,
)
from mapless.runtime.controller import Controller, ControllerConfig, ControllerState, Fault
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.history import OneHistory, StateHistory
from mapless.runtime.variants import contract_variant, variant_of

#: Contract().fingerprint: the paper's 14-value contract, which every shipped artifact carries.
#: sha256 of canonical JSON, the same on every machine; a change here invalidates them all.
DEFAULT_FINGERPRINT = "4b44c96da99f957c"
CAP = ClearanceCap(0.15, 0.30)
PROPS = settings(max_examples=150, deadline=None)


def sectors_with_front(d: float, sides: float = 3.5) -> np.ndarray:
    """9 sectors: the five central ones (2..6) at ``d``, the others at ``sides``."""
    s = np.full(9, sides, dtype=np.float32)
    s[2:7] = d
    return s


# --------------------------------------------------------------------------- default contract


def test_default_contract_and_fingerprint_are_unchanged() -> None:
    c = Contract()
    assert c.fingerprint == DEFAULT_FINGERPRINT
    assert c.obs_dim == STATE_DIM == 14 and not c.is_variant
    assert "clearance_cap" not in c.to_dict() and "history" not in c.to_dict()
    assert Contract(**contract_variant()).fingerprint == DEFAULT_FINGERPRINT


def test_shipped_policy_still_loads_under_the_default_contract() -> None:
    pytest.importorskip("onnxruntime")
    from mapless.runtime.onnx_policy import OnnxPolicy

    shipped = Path(__file__).resolve().parents[1] / "runtime" / "assets" / "policy.onnx"
    policy = OnnxPolicy(shipped, contract=Contract())
    assert policy.obs_dim == 14
    with pytest.raises(MaplessRuntimeError, match="clearance_cap: missing vs"):
        OnnxPolicy(shipped, contract=Contract(clearance=CAP))


# --------------------------------------------------------------------------- clearance cap


@pytest.mark.parametrize(
    ("action", "front", "expected"),
    [
        ((1.0, 1.0), 0.225, (0.5, 0.5)),  # halfway between d_stop and d_slow: v capped at 0.5
        ((1.0, 0.5), 0.225, (0.75, 0.25)),  # v 0.75 -> 0.5, turning part -0.25 kept
        ((1.0, 1.0), 0.15, (0.0, 0.0)),  # at d_stop: no forward motion
        ((1.0, 1.0), 0.05, (0.0, 0.0)),  # closer still
        ((0.8, 1.0), 0.10, (-0.1, 0.1)),  # turning in place stays allowed
        ((-1.0, -1.0), 0.05, (-1.0, -1.0)),  # reversing is never capped
        ((-1.0, 1.0), 0.05, (-1.0, 1.0)),  # spinning in place is never capped
        ((1.0, 1.0), 0.30, (1.0, 1.0)),  # at d_slow: identity
        ((0.3, 0.9), 0.20, (1 / 3 - 0.3, 1 / 3 + 0.3)),  # v 0.6 -> 1/3, turning 0.3 kept
    ],
)
def test_cap_golden_values(
    action: tuple[float, float], front: float, expected: tuple[float, float]
) -> None:
    got = CAP.apply_pair(*action, sectors_with_front(front))
    np.testing.assert_allclose(got, expected, atol=1e-6)  # sectors are float32
    batch = CAP.apply(np.array([action]), sectors_with_front(front)[None])
    np.testing.assert_array_equal(batch[0], got)


def test_cap_reads_only_the_five_central_sectors() -> None:
    s = sectors_with_front(3.0)
    s[[0, 1, 7, 8]] = 0.05  # obstacles beside the robot (beyond ±50°)
    assert CAP.apply_pair(1.0, 1.0, s) == (1.0, 1.0)
    s[2] = 0.05  # one central sector (−50..−30°)
    assert CAP.apply_pair(1.0, 1.0, s) == (0.0, 0.0)


def test_cap_with_a_nan_sector_allows_no_forward_motion() -> None:
    s = sectors_with_front(3.0)
    s[4] = np.nan
    assert CAP.apply_pair(1.0, 1.0, s) == (0.0, 0.0)
    np.testing.assert_array_equal(CAP.apply(np.ones((1, 2)), s[None]), [[0.0, 0.0]])


actions = st.floats(allow_nan=True, allow_infinity=True, width=64)
distances = st.floats(0.0, 3.5, width=32)


@PROPS
@given(
    st.tuples(actions, actions),
    st.lists(distances, min_size=9, max_size=9),
    st.floats(0.0, 1.0),
    st.floats(0.01, 1.0),
)
def test_cap_properties(
    action: tuple[float, float], sectors: list[float], d_stop: float, span: float
) -> None:
    cap = ClearanceCap(d_stop, d_stop + span)
    contract = Contract(clearance=cap)
    s = np.array(sectors, dtype=np.float32)
    capped = contract_actions_to_commands(np.array(action), s, contract)
    free = actions_to_commands(np.array(action), contract.robot)
    values = [capped.action, capped.wheel_mps, capped.wheel_radps]
    values += [capped.linear_x, capped.angular_z]
    assert all(np.isfinite(v).all() for v in values)  # never non-finite
    assert float(capped.linear_x) <= float(free.linear_x) + 1e-12  # never faster forward
    assert np.all(np.abs(capped.action) <= 1.0 + 1e-12)
    d = float(s[2:7].min())
    if d <= cap.d_stop_m:
        assert float(capped.linear_x) <= 1e-12  # no forward motion at d <= d_stop
    if d >= cap.d_slow_m:  # identity when far
        np.testing.assert_array_equal(capped.action, free.action)
        np.testing.assert_array_equal(capped.wheel_radps, free.wheel_radps)
    # the batch path equals the one-action path row for row
    batch = contract_actions_to_commands(np.array([action, action]), np.stack([s, s]), contract)
    np.testing.assert_allclose(batch.action[0], capped.action, atol=1e-12)


def test_contract_command_path_without_cap_is_actions_to_commands() -> None:
    c = Contract()
    a = np.array([[0.9, 0.2], [np.nan, 3.0]])
    s = np.zeros((2, 9), np.float32)  # sectors are ignored without a cap
    got = contract_actions_to_commands(a, s, c)
    np.testing.assert_array_equal(got.wheel_radps, actions_to_commands(a, c.robot).wheel_radps)


@pytest.mark.parametrize(("stop", "slow"), [(0.3, 0.3), (0.4, 0.2), (-0.1, 0.2), (0.1, math.nan)])
def test_cap_refuses_bad_parameters(stop: float, slow: float) -> None:
    with pytest.raises(MaplessRuntimeError, match="clearance cap"):
        ClearanceCap(stop, slow)


# --------------------------------------------------------------------------- fingerprints


def test_variants_have_their_own_fingerprints_and_round_trip() -> None:
    variants = [
        Contract(),
        Contract(clearance=CAP),
        Contract(clearance=ClearanceCap(0.2, 0.5)),
        Contract(history=4),
        Contract(history=8),
        Contract(clearance=CAP, history=4),
    ]
    prints = [c.fingerprint for c in variants]
    assert len(set(prints)) == len(prints)
    for c in variants:
        again = Contract.from_dict(c.to_dict())
        assert again.fingerprint == c.fingerprint and again == c
        assert Contract(**variant_of(c.to_dict())).fingerprint == c.fingerprint


def test_a_cap_mismatch_is_refused_naming_both_caps() -> None:
    runtime = Contract(clearance=ClearanceCap(0.2, 0.5))
    artifact = Contract(clearance=CAP)
    with pytest.raises(MaplessRuntimeError) as info:
        runtime.check_matches(artifact.to_dict(), artifact.fingerprint, "policy.onnx")
    message = str(info.value)
    assert "clearance_cap.d_stop_m: 0.15 vs 0.2" in message
    assert "clearance_cap.d_slow_m: 0.3 vs 0.5" in message
    with pytest.raises(MaplessRuntimeError, match=r"history: 4 vs missing"):
        Contract().check_matches(
            Contract(history=4).to_dict(), Contract(history=4).fingerprint, "p"
        )


def test_from_dict_refuses_another_cap_rule() -> None:
    params = Contract(clearance=CAP).to_dict()
    params["clearance_cap"]["sectors"] = [3, 4, 5]
    with pytest.raises(MaplessRuntimeError, match="another rule or sectors"):
        Contract.from_dict(params)


@pytest.mark.parametrize("k", [0, -1, 65, 2.0, True, "4"])
def test_history_length_is_checked(k: Any) -> None:
    with pytest.raises(MaplessRuntimeError, match="history must be an integer"):
        Contract(history=k)


def test_onnx_metadata_and_loader_follow_the_history_variant(tmp_path: Path) -> None:
    pytest.importorskip("onnx")
    from replay_support import write_tiny_policy

    from mapless.runtime.onnx_policy import KEY_OBS_DIM, OnnxPolicy

    contract = Contract(history=3, clearance=CAP)
    path = write_tiny_policy(tmp_path / "h3.onnx", contract)
    policy = OnnxPolicy(path, contract=contract)
    assert policy.obs_dim == 42 and policy.metadata[KEY_OBS_DIM] == "42"
    assert policy.act(np.zeros(42, np.float32)).shape == (2,)
    with pytest.raises(MaplessRuntimeError, match="history: 3 vs missing") as info:
        OnnxPolicy(path, contract=Contract(clearance=CAP))
    assert "clearance" not in str(info.value).split("Differences")[1]


# --------------------------------------------------------------------------- history


def test_state_history_restart_and_push_golden() -> None:
    h = StateHistory(2, 3, 2)
    first = h.restart([0, 1], [[1, 2], [5, 6]])
    np.testing.assert_array_equal(first, [[1, 2, 1, 2, 1, 2], [5, 6, 5, 6, 5, 6]])
    out = h.push([[3, 4], [7, 8]])
    np.testing.assert_array_equal(out, [[1, 2, 1, 2, 3, 4], [5, 6, 5, 6, 7, 8]])
    out[:] = 0  # a copy: the buffer is not the caller's
    out = h.push([[9, 9], [0, 0]])
    np.testing.assert_array_equal(out, [[1, 2, 3, 4, 9, 9], [5, 6, 7, 8, 0, 0]])
    np.testing.assert_array_equal(h.restart([1], [[4, 4]]), [[4, 4, 4, 4, 4, 4]])
    with pytest.raises(MaplessRuntimeError, match="history expects states"):
        h.push(np.zeros((2, 3)))


def test_history_bounds_are_the_state_bounds_tiled() -> None:
    low, high = Contract().state_bounds()
    hl, hh = Contract(history=3).state_bounds()
    np.testing.assert_array_equal(hl, np.tile(low, 3))
    np.testing.assert_array_equal(hh, np.tile(high, 3))


class Recorder:
    """A policy stub that records what it saw and drives forward."""

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []

    def act(self, state: np.ndarray) -> np.ndarray:
        self.seen.append(np.array(state))
        return np.array([0.6, 0.6], dtype=np.float32)


def free_scan(front: float = 3.0) -> Scan:
    ranges = np.full(181, 3.0, dtype=np.float32)
    ranges[50:131] = front  # the central ±40°
    return Scan(-math.pi / 2, math.pi / 180, 0.1, 3.5, ranges)


def test_controller_history_restarts_at_start_goal_change_fault_and_watchdog() -> None:
    k = 3
    policy = Recorder()
    ctrl = Controller(policy, ControllerConfig(contract=Contract(history=k)))
    ctrl.set_goal(3.0, 0.0)
    t = 0.0

    def step(x: float) -> Any:
        nonlocal t
        t += 0.2
        ctrl.update_odom(x, 0.0, 0.0, t)
        return ctrl.on_scan(free_scan(), t)

    def blocks(obs: np.ndarray) -> np.ndarray:
        return obs.reshape(k, STATE_DIM)

    r = step(0.0)
    assert r.state is ControllerState.RUNNING and r.obs is not None and r.obs.shape == (42,)
    b = blocks(r.obs)
    assert (b == b[0]).all()  # start-up: every slot is the current state
    r2 = step(0.1)
    b2 = blocks(r2.obs)
    np.testing.assert_array_equal(b2[:2], b[1:])  # shifted, oldest first
    assert b2[2, 9] < b2[1, 9]  # the newest goal distance is the smallest
    np.testing.assert_allclose(b2[2, -2:], r.command.action, atol=1e-7)  # previous command
    ctrl.set_goal(3.0, 1.0)  # a new goal restarts it
    b3 = blocks(step(0.2).obs)
    assert (b3 == b3[0]).all()
    step(0.3)
    # a fault (stale odometry) commands zero and restarts the history
    t += 1.0
    stale = ctrl.on_scan(free_scan(), t)
    assert stale.fault is Fault.ODOM_STALE and stale.obs is None
    b4 = blocks(step(0.4).obs)
    assert (b4 == b4[0]).all() and b4[0, -2:].tolist() == [0.0, 0.0]
    step(0.5)
    assert ctrl.watchdog(t + 5.0) is not None  # the watchdog stops the robot ...
    b5 = blocks(step(0.6).obs)
    assert (b5 == b5[0]).all()  # ... and the history restarts
    assert ctrl.watchdog(t) is None  # a quiet watchdog does not restart it
    b6 = blocks(step(0.7).obs)
    assert not (b6 == b6[0]).all()
    assert all(s.shape == (42,) for s in policy.seen)


def test_one_history_observe() -> None:
    h = OneHistory(2, 2)
    np.testing.assert_array_equal(h.observe(np.array([1, 2], np.float32)), [1, 2, 1, 2])
    np.testing.assert_array_equal(h.observe(np.array([3, 4], np.float32)), [1, 2, 3, 4])
    h.restart()
    np.testing.assert_array_equal(h.observe(np.array([5, 6], np.float32)), [5, 6, 5, 6])


def test_controller_applies_the_cap_with_this_scans_sectors() -> None:
    ctrl = Controller(Recorder(), ControllerConfig(contract=Contract(clearance=CAP)))
    ctrl.set_goal(3.0, 0.0)
    ctrl.update_odom(0.0, 0.0, 0.0, 0.0)
    far = ctrl.on_scan(free_scan(3.0), 0.0)
    np.testing.assert_allclose(far.command.action, [0.6, 0.6])  # identity when far
    near = ctrl.on_scan(free_scan(0.2), 0.1)  # f = (0.2 - 0.15) / 0.15 = 1/3
    np.testing.assert_allclose(near.command.action, [1 / 3, 1 / 3], atol=1e-7)
    assert near.raw_action is not None and near.raw_action.tolist() == pytest.approx([0.6, 0.6])
    stop = ctrl.on_scan(free_scan(0.12), 0.2)
    assert stop.state is ControllerState.RUNNING and float(stop.command.linear_x) == 0.0
    # the accel limiter sees the capped action
    limited = Controller(
        Recorder(), ControllerConfig(contract=Contract(clearance=CAP), accel_limit=True)
    )
    limited.set_goal(3.0, 0.0)
    limited.update_odom(0.0, 0.0, 0.0, 0.0)
    assert float(limited.on_scan(free_scan(0.12), 0.0).command.linear_x) == 0.0


# --------------------------------------------------------------------------- sim vs runtime


class LinearPolicy:
    """A deterministic policy on any observation size: forward-biased, steered by the state."""

    def __init__(self, obs_dim: int) -> None:
        rng = np.random.default_rng(3)
        self.w = rng.normal(0.0, 0.4, size=(obs_dim, 2)).astype(np.float32)

    def act(self, obs: np.ndarray) -> np.ndarray:
        z = np.asarray(obs, np.float32) @ self.w
        return np.clip(0.7 + 0.5 * np.tanh(z), -1.0, 1.0).astype(np.float32)


@pytest.mark.parametrize(
    "variant", [{"clearance_cap": (0.15, 0.30)}, {"clearance_cap": (0.2, 0.5), "history": 3}]
)
def test_sim_and_controller_agree_step_by_step(variant: dict[str, Any]) -> None:
    """The simulator's observations and commands equal the runtime controller's when the
    controller is fed the simulator's scans, odometry and goal (one path, one contract)."""
    pytest.importorskip("gymnasium")
    from mapless.sim.env import NavEnv

    env = NavEnv(scenario="paper", **variant)
    contract = env.contract
    assert contract.is_variant and env.observation_space.shape == (contract.obs_dim,)
    sim = env.sim
    sensor = sim.sensor
    policy = LinearPolicy(contract.obs_dim)
    capped_steps = 0
    for seed in (1, 2):
        obs, _ = env.reset(seed=seed)
        ctrl = Controller(
            policy, ControllerConfig(contract=contract, mount_yaw_rad=sensor.mount_yaw_rad)
        )
        ctrl.set_goal(float(sim.goal[0, 0]), float(sim.goal[0, 1]))
        for step in range(120):
            t = 0.2 * step
            x, y, yaw = (float(v) for v in sim.odom[0])
            ctrl.update_odom(x, y, yaw, t)
            scan = Scan(
                sensor.angle_min_rad,
                sensor.angle_increment_rad,
                sensor.range_min_m,
                sensor.range_max_m,
                np.array(sim.ranges[0], dtype=np.float32),
            )
            result = ctrl.on_scan(scan, t)
            assert result.state is ControllerState.RUNNING, result.detail
            np.testing.assert_allclose(result.obs, obs, rtol=0, atol=1e-6)
            action = policy.act(obs)
            free = actions_to_commands(action.astype(np.float64), contract.robot).action
            obs, _, terminated, truncated, _ = env.step(action)
            np.testing.assert_allclose(sim.prev_action[0], result.command.action, atol=1e-9)
            capped_steps += int(not np.allclose(free, result.command.action))
            if terminated or truncated:
                break
    assert capped_steps > 0  # the cap was exercised


def test_vec_env_history_restarts_per_episode_and_passes_check_env() -> None:
    pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    from mapless.sim.env import NavEnv, NavVecEnv

    check_env(
        NavEnv(scenario="paper", history=2, clearance_cap=(0.15, 0.3)), skip_render_check=True
    )
    envs = NavVecEnv(num_envs=3, scenario="easy", history=2)
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (3, 28) and np.array_equal(obs[:, :14], obs[:, 14:])
    seen_reset = False
    for _ in range(150):
        prev = obs
        obs, _, term, trunc, info = envs.step(np.tile([[0.8, 0.3]], (3, 1)).astype(np.float32))
        done = term | trunc
        for i in range(3):
            if done[i]:  # the new episode's first observation: both slots equal
                seen_reset = True
                assert np.array_equal(obs[i, :14], obs[i, 14:])
                np.testing.assert_array_equal(info["final_obs"][i][:14], prev[i, 14:])
            else:
                np.testing.assert_array_equal(obs[i, :14], prev[i, 14:])
        if seen_reset:
            break
    assert seen_reset
    envs.close()
