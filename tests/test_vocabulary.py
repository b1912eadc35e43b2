"""The shared vocabulary: one home each for the policy loader, percentiles, outcomes, the data
root, atomic writes and the controller defaults (issue 11 item 3). Golden values, properties and
fault cases; under 10 s."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapless.runtime import data
from mapless.runtime.atomic import atomic_write
from mapless.runtime.contract import Contract
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.policy_loader import load_policy
from mapless.runtime.stats import empty_percentiles, percentile_key, percentiles

# ----------------------------------------------------------------------------- percentiles


def test_percentiles_golden() -> None:
    s = percentiles(np.arange(1, 1001) * 1000, (50, 90, 99, 99.9), scale=1e-3)  # 1..1000 µs
    assert list(s) == ["n", "mean", "p50", "p90", "p99", "p99_9", "max"]
    assert s["n"] == 1000 and isinstance(s["n"], int)
    assert s["p50"] == pytest.approx(500.5) and s["p90"] == pytest.approx(900.1)
    assert s["p99"] == pytest.approx(990.01) and s["p99_9"] == pytest.approx(999.001)
    assert s["max"] == pytest.approx(1000.0) and s["mean"] == pytest.approx(500.5)
    assert percentiles([1.0, 2.0, 3.0, 4.0, 100.0]) == pytest.approx(
        {"n": 5, "mean": 22.0, "p50": 3.0, "p90": 61.6, "p99": 96.16, "max": 100.0}
    )


def test_percentiles_rounding_and_empty() -> None:
    assert percentiles([1.23456, 2.0], (50,), digits=2) == {
        "n": 2,
        "mean": 1.62,
        "p50": 1.62,
        "max": 2.0,
    }
    with pytest.raises(MaplessRuntimeError, match="no samples"):
        percentiles([])
    assert empty_percentiles((50, 99.9)) == {
        "n": 0,
        "mean": None,
        "p50": None,
        "p99_9": None,
        "max": None,
    }


def test_percentile_keys() -> None:
    assert [percentile_key(q) for q in (0, 50, 99, 99.9, 100)] == [
        "p0",
        "p50",
        "p99",
        "p99_9",
        "p100",
    ]
    for bad in (-1.0, 100.5):
        with pytest.raises(ValueError, match=r"\[0, 100\]"):
            percentile_key(bad)


def test_a_nan_sample_is_not_hidden() -> None:
    assert np.isnan(percentiles([1.0, np.nan, 3.0])["p50"])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False), min_size=1, max_size=50))
def test_percentiles_are_ordered_and_bounded(values: list[float]) -> None:
    s = percentiles(values, (0, 50, 90, 99, 100))
    lo, hi = min(values), max(values)
    ordered = [s["p0"], s["p50"], s["p90"], s["p99"], s["p100"]]
    assert ordered == sorted(ordered)
    assert s["p0"] == pytest.approx(lo) and s["p100"] == pytest.approx(hi) == s["max"]
    assert lo - 1e-6 <= s["mean"] <= hi + 1e-6 and s["n"] == len(values)


# ----------------------------------------------------------------------------- outcomes


def _outcome_enum() -> Any:
    """mapless.sim's Outcome (the runtime-only Python 3.12 run has no sim extra: skip there)."""
    pytest.importorskip("gymnasium", reason="mapless.sim needs the sim extra")
    from mapless.sim.outcomes import Outcome

    return Outcome


def test_outcome_codes_and_labels() -> None:
    Outcome = _outcome_enum()
    assert [(int(o), o.label) for o in Outcome] == [
        (0, "running"),
        (1, "goal"),
        (2, "collision"),
        (3, "timeout"),
    ]
    assert Outcome.label_of(np.int64(2)) == "collision" and Outcome.label_of(9) == "unknown"
    codes = np.array([1, 2, 1, 3])
    assert (codes == Outcome.GOAL).tolist() == [True, False, True, False]


def test_the_simulator_reports_outcomes_with_the_enum() -> None:
    Outcome = _outcome_enum()
    from mapless.sim.env import make_vec_env

    env = make_vec_env("easy", num_envs=4, max_steps=3)
    env.reset(seed=0)
    seen: set[int] = set()
    for _ in range(4):
        _, _, terminated, truncated, info = env.step(np.zeros((4, 2), np.float32))
        codes = info["episode_outcome"]
        seen |= set(codes.tolist())
        assert np.all((codes == Outcome.TIMEOUT) == (truncated & ~terminated))
    env.close()
    assert Outcome.TIMEOUT in seen and seen <= {int(o) for o in Outcome}


# ----------------------------------------------------------------------------- data root


def test_data_root_prefers_the_environment_variable(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(data.ENV_VAR, str(tmp_path))
    assert data.find_shared_data() == tmp_path and data.shared_data_root() == tmp_path
    (tmp_path / "maps" / "nav2").mkdir(parents=True)
    (tmp_path / "maps" / "nav2" / "depot.yaml").write_text("image: depot.pgm\n")
    assert data.existing_shared(data.SHARED_MAPS) == {
        "depot": tmp_path / "maps" / "nav2" / "depot.yaml"
    }
    assert data.existing_shared(data.SHARED_BAGS) == {}


def test_a_wrong_environment_variable_is_an_error_not_a_fallback(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    missing = tmp_path / "nowhere"
    monkeypatch.setenv(data.ENV_VAR, str(missing))
    assert data.find_shared_data() is None and data.existing_shared(data.SHARED_BAGS) == {}
    with pytest.raises(MaplessRuntimeError, match=r"MAPLESS_SHARED_DATA is '.*nowhere'"):
        data.shared_data_root()


def test_data_root_falls_back_to_the_checkout(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(data.ENV_VAR, raising=False)
    checkout = data.checkout_root()
    assert checkout is not None and (checkout / "runtime" / "data.py").is_file()
    beside = checkout.parent / "shared" / "data"
    if beside.is_dir():
        assert data.shared_data_root() == beside
    else:
        with pytest.raises(MaplessRuntimeError, match="beside the checkout"):
            data.shared_data_root()


def test_an_installed_package_without_the_variable_names_both(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv(data.ENV_VAR, raising=False)
    monkeypatch.setattr(data, "checkout_root", lambda: None)
    assert data.find_shared_data() is None
    with pytest.raises(MaplessRuntimeError) as err:
        data.shared_data_root()
    assert "MAPLESS_SHARED_DATA is not set" in str(err.value)
    assert "not run from a checkout" in str(err.value)


# ----------------------------------------------------------------------------- atomic writes


def test_atomic_write_replaces_the_file_with_the_usual_mode(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "policy.onnx"
    with atomic_write(target) as fh:
        fh.write(b"first")
        fh.flush()
        assert Path(fh.name).parent == target.parent and Path(fh.name).read_bytes() == b"first"
        assert not target.exists()  # nothing under the final name before the exit
    assert target.read_bytes() == b"first"
    with atomic_write(target) as fh:
        fh.write(b"second, longer")
        fh.seek(0)
        fh.truncate()
        fh.write(b"2nd")
    assert target.read_bytes() == b"2nd"
    mask = os.umask(0)
    os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~mask
    assert sorted(p.name for p in target.parent.iterdir()) == ["policy.onnx"]


def test_atomic_write_leaves_the_old_file_after_an_error(tmp_path: Path) -> None:
    target = tmp_path / "checkpoint.pt"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"), atomic_write(target) as fh:
        fh.write(b"half")
        raise RuntimeError("boom")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]  # no temporary left


# ----------------------------------------------------------------------------- controller defaults


def test_controller_defaults_have_one_home() -> None:
    import argparse

    from mapless.runtime.controller import CONTROLLER_DEFAULTS, ControllerConfig
    from mapless.runtime.replay import ReplayOptions
    from mapless.runtime.replay_cli import configure

    assert ControllerConfig() == CONTROLLER_DEFAULTS
    opts = ReplayOptions()
    parser = argparse.ArgumentParser()
    configure(parser)
    cli = parser.parse_args(["bag", "--model", "policy.onnx", "--out", "out"])
    for replay_value, cli_value, name in (
        (opts.goal_tolerance_m, cli.goal_tolerance, "goal_tolerance_m"),
        (opts.odom_timeout_s, cli.odom_timeout, "odom_timeout_s"),
        (opts.accel_limit, cli.accel_limit, "accel_limit"),
    ):
        assert replay_value == cli_value == getattr(CONTROLLER_DEFAULTS, name), name


def test_node_parameter_defaults_are_the_controller_defaults() -> None:
    pytest.importorskip("rcl_interfaces", reason="the ROS parameter table needs rcl_interfaces")
    from mapless.runtime.controller import CONTROLLER_DEFAULTS
    from mapless.runtime.ros.params import PARAMETERS

    defaults = {spec.name: spec.default for spec in PARAMETERS}
    assert defaults["goal_tolerance"] == CONTROLLER_DEFAULTS.goal_tolerance_m
    assert defaults["scan_timeout"] == CONTROLLER_DEFAULTS.scan_timeout_s
    assert defaults["odom_timeout"] == CONTROLLER_DEFAULTS.odom_timeout_s
    assert defaults["mount_yaw"] == CONTROLLER_DEFAULTS.mount_yaw_rad
    assert defaults["accel_limit"] is CONTROLLER_DEFAULTS.accel_limit


# ----------------------------------------------------------------------------- load_policy

OTHER_CONTRACT = Contract(max_range_m=5.0)


def test_load_policy_opens_onnx_for_its_contract_and_refuses_another(tmp_path: Path) -> None:
    pytest.importorskip("onnx", reason="writing a test policy needs onnx")
    from replay_support import write_tiny_policy

    path = write_tiny_policy(tmp_path / "tiny.onnx")
    policy = load_policy(path, Contract(), threads=1)
    state = np.zeros(14, np.float32)
    state[12] = 1.0  # goal straight ahead
    action = policy.act(state)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    assert policy.act(np.stack([state, state])).shape == (2, 2)
    with pytest.raises(MaplessRuntimeError, match="max_range_m"):
        load_policy(path, OTHER_CONTRACT)


def test_load_policy_opens_a_checkpoint_through_the_train_layer(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from mapless.train.checkpoint import save_checkpoint
    from mapless.train.models import ActorCritic, ModelConfig

    path = save_checkpoint(tmp_path / "policy.pt", ActorCritic(ModelConfig()), global_step=7)
    policy = load_policy(path, Contract())
    action = policy.act(np.zeros((3, 14), np.float32))
    assert action.shape == (3, 2) and np.all(np.abs(action) <= 1.0)
    describe = getattr(policy, "describe")  # noqa: B009
    assert describe()["kind"] == "checkpoint" and describe()["global_step"] == 7
    with pytest.raises(MaplessRuntimeError, match="max_range_m"):
        load_policy(path, OTHER_CONTRACT)
    with pytest.raises(MaplessRuntimeError, match="does not exist"):
        load_policy(tmp_path / "missing.pt", Contract())


def test_load_policy_without_the_checkpoint_loader_names_the_extra(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mapless.runtime import policy_loader

    monkeypatch.setattr(policy_loader, "policy_loader", lambda suffix: None)
    with pytest.raises(MaplessRuntimeError, match=r"mapless\[train\]"):
        policy_loader.load_policy(tmp_path / "policy.pt", Contract())
    with pytest.raises(MaplessRuntimeError, match="not a policy file"):
        policy_loader.load_policy(tmp_path / "policy.bin", Contract())


def test_load_policy_checks_objects() -> None:
    class Constant:
        def __init__(self, contract: Contract) -> None:
            self.contract = contract

        def act(self, state: np.ndarray) -> np.ndarray:
            return np.zeros(2, np.float32)

    mine = Constant(Contract())
    assert load_policy(mine, Contract()) is mine
    with pytest.raises(MaplessRuntimeError, match="max_range_m"):
        load_policy(Constant(OTHER_CONTRACT), Contract())
    with pytest.raises(MaplessRuntimeError, match="act"):
        load_policy(object(), Contract())  # type: ignore[arg-type]


def test_the_node_health_window_summarizes_through_the_one_helper() -> None:
    from mapless.runtime.health import LatencyWindow

    window = LatencyWindow(size=3)
    assert window.summary_ms() == {}
    for seconds in (0.004, 0.001, float("nan"), 0.002, 0.003):  # NaN is dropped; keeps last 3
        window.add(seconds)
    assert window.summary_ms() == pytest.approx({"p50": 2.0, "p99": 2.98, "max": 3.0})
