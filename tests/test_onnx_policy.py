"""OnnxPolicy: loading, contract check, session settings, act() shapes and errors.

The policies here are small ONNX graphs built with onnx.helper (no torch): a linear layer and
a clip, ``clip(obs @ W + b, -1, 1)``, stamped with mapless metadata, so the expected action is
known exactly.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from onnx import TensorProto, helper, numpy_helper

from mapless.export import metadata as md
from mapless.runtime import onnx_policy as op
from mapless.runtime.contract import ACTION_DIM, STATE_DIM, Contract
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.onnx_policy import OnnxPolicy

RNG = np.random.default_rng(7)
W = RNG.normal(0.0, 0.8, size=(STATE_DIM, ACTION_DIM)).astype(np.float32)
B = np.array([0.1, -0.2], dtype=np.float32)


def reference(states: np.ndarray) -> np.ndarray:
    return np.clip(states.astype(np.float32) @ W + B, -1.0, 1.0)


def linear_model(
    input_name: str = "obs", in_dim: int = STATE_DIM, batch: str | int = "batch"
) -> onnx.ModelProto:
    w = W if in_dim == STATE_DIM else RNG.normal(size=(in_dim, ACTION_DIM)).astype(np.float32)
    nodes = [
        helper.make_node("MatMul", [input_name, "W"], ["xw"]),
        helper.make_node("Add", ["xw", "B"], ["raw"]),
        helper.make_node("Clip", ["raw", "lo", "hi"], ["action"]),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny",
        [helper.make_tensor_value_info(input_name, TensorProto.FLOAT, [batch, in_dim])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, [batch, ACTION_DIM])],
        [
            numpy_helper.from_array(w, "W"),
            numpy_helper.from_array(B, "B"),
            numpy_helper.from_array(np.array(-1.0, dtype=np.float32), "lo"),
            numpy_helper.from_array(np.array(1.0, dtype=np.float32), "hi"),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 10
    onnx.checker.check_model(model)
    return model


def stamp(model: onnx.ModelProto, contract: Contract) -> onnx.ModelProto:
    entries = md.build_metadata(
        contract=contract,
        graph="obs -> linear -> clip -> action",
        architecture={"module": "tiny linear (test)"},
        parameter_count=W.size + B.size,
        train_config={"test": True},
        checkpoint_name="none.pt",
        checkpoint_sha256="0" * 64,
        train_git_commit="test",
        train_global_step=0,
        train_versions={},
        exporter="onnx.helper (test)",
        opset=18,
    )
    md.set_metadata(model, entries)
    return model


def write(tmp_path: Path, model: onnx.ModelProto, name: str = "policy.onnx") -> Path:
    """Write ``model``; a mapless policy gets its integrity hash, as ``mapless export`` does."""
    path = tmp_path / name
    ours = any(p.key == op.KEY_FORMAT for p in model.metadata_props)
    path.write_bytes(md.stamp_integrity(model) if ours else model.SerializeToString())
    return path


@pytest.fixture
def policy_file(tmp_path: Path) -> Path:
    return write(tmp_path, stamp(linear_model(), Contract()))


@pytest.fixture
def policy(policy_file: Path) -> OnnxPolicy:
    return OnnxPolicy(policy_file)


def in_bounds(n: int, seed: int = 0) -> np.ndarray:
    low, high = Contract().state_bounds()
    return np.random.default_rng(seed).uniform(low, high, (n, STATE_DIM)).astype(np.float32)


# --------------------------------------------------------------------------- behaviour


def test_act_single_and_batch_match_the_graph(policy: OnnxPolicy) -> None:
    states = in_bounds(64)
    batch = policy.act(states)
    assert batch.shape == (64, ACTION_DIM) and batch.dtype == np.float32
    np.testing.assert_allclose(batch, reference(states), atol=1e-6)
    single = policy.act(states[3])
    assert single.shape == (ACTION_DIM,) and single.dtype == np.float32
    np.testing.assert_allclose(single, reference(states[3:4])[0], atol=1e-6)
    # float64 and list input are converted, not refused
    np.testing.assert_allclose(policy.act(states[3].astype(np.float64)), single, atol=1e-7)
    np.testing.assert_allclose(policy.act(states[3].tolist()), single, atol=1e-7)
    assert policy.act(np.zeros((0, STATE_DIM), np.float32)).shape == (0, ACTION_DIM)


def test_returned_actions_do_not_alias_the_reused_buffer(policy: OnnxPolicy) -> None:
    states = in_bounds(2, seed=1)
    first = policy.act(states[0])
    kept = first.copy()
    policy.act(states[1])
    np.testing.assert_array_equal(first, kept)  # a later call must not change an old result


def test_single_state_path_uses_io_binding_and_out(policy: OnnxPolicy) -> None:
    """One state goes through the preallocated, bound buffers; session.run is not called."""

    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("single-state act() must not call session.run (it allocates)")

    policy._session.run = forbidden  # type: ignore[method-assign]
    state = in_bounds(1, seed=2)[0]
    out = np.empty(ACTION_DIM, dtype=np.float32)
    returned = policy.act(state, out=out)
    assert returned is out
    np.testing.assert_allclose(out, reference(state[None])[0], atol=1e-6)
    np.testing.assert_array_equal(policy._obs1[0], state)  # the bound input buffer was reused


@settings(max_examples=60, deadline=None)
@given(arrays(np.float32, (5, STATE_DIM), elements=st.floats(-1.0, 1.0, width=32)))
def test_batch_rows_equal_single_calls_and_stay_in_range(states: np.ndarray) -> None:
    policy = _shared_policy()
    batch = policy.act(states)
    singles = np.stack([policy.act(s) for s in states])
    np.testing.assert_allclose(singles, batch, atol=1e-6)
    assert np.all(np.abs(batch) <= 1.0)


_SHARED: list[OnnxPolicy] = []


def _shared_policy() -> OnnxPolicy:
    if not _SHARED:
        import tempfile

        d = Path(tempfile.mkdtemp(prefix="mapless-onnx-"))
        _SHARED.append(OnnxPolicy(write(d, stamp(linear_model(), Contract()))))
    return _SHARED[0]


def test_attributes(policy: OnnxPolicy, policy_file: Path) -> None:
    assert policy.obs_dim == STATE_DIM and policy.action_dim == ACTION_DIM
    assert policy.contract == Contract()
    assert policy.fingerprint == Contract().fingerprint
    assert policy.metadata[op.KEY_CONTRACT_FINGERPRINT] == Contract().fingerprint
    assert json.loads(policy.metadata[op.KEY_CONTRACT]) == Contract().to_dict()
    assert policy.path == policy_file
    assert policy.parity is None  # not exported by `mapless export`, so no parity recorded


def test_session_settings(policy: OnnxPolicy) -> None:
    assert policy._session.get_providers() == ["CPUExecutionProvider"]
    options = policy._session.get_session_options()
    assert options.intra_op_num_threads == 1
    assert options.inter_op_num_threads == 1
    assert options.execution_mode.name == "ORT_SEQUENTIAL"
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert options.get_session_config_entry("session.inter_op.allow_spinning") == "0"


def test_intra_op_threads_is_configurable(policy_file: Path) -> None:
    two = OnnxPolicy(policy_file, intra_op_threads=2)
    assert two._session.get_session_options().intra_op_num_threads == 2
    for bad in (0, -1, 1.5, True):
        with pytest.raises(MaplessRuntimeError, match="intra_op_threads"):
            OnnxPolicy(policy_file, intra_op_threads=bad)  # type: ignore[arg-type]


def test_runtime_module_imports_neither_torch_nor_onnx() -> None:
    code = (
        "import sys, mapless.runtime.onnx_policy; "
        "bad = [m for m in ('torch', 'onnx', 'gymnasium', 'pymunk', 'rclpy') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


# --------------------------------------------------------------------------- refusals


def _refused(path: Path, match: str, **kwargs: object) -> MaplessRuntimeError:
    with pytest.raises(MaplessRuntimeError, match=match) as info:
        OnnxPolicy(path, **kwargs)  # type: ignore[arg-type]
    err = info.value
    assert str(path) in str(err), f"message must name the file: {err}"
    shown_context = err.__context__ is not None and not err.__suppress_context__
    assert err.__cause__ is None and not shown_context, "no chained onnxruntime traceback"
    return err


def test_missing_file(tmp_path: Path) -> None:
    _refused(tmp_path / "nope.onnx", "no such file")


def test_empty_truncated_and_garbage_files(tmp_path: Path, policy_file: Path) -> None:
    data = policy_file.read_bytes()
    empty = tmp_path / "empty.onnx"
    empty.write_bytes(b"")
    _refused(empty, "is empty")
    truncated = tmp_path / "truncated.onnx"
    truncated.write_bytes(data[: len(data) // 2])
    _refused(truncated, "not a loadable ONNX model")
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"this is not a protobuf \x00\xff" * 20)
    _refused(garbage, "not a loadable ONNX model")


def test_onnx_model_without_our_metadata(tmp_path: Path) -> None:
    err = _refused(write(tmp_path, linear_model(), "foreign.onnx"), "not a mapless policy")
    assert "mapless export" in str(err)


def test_model_for_another_contract_names_the_parameter(tmp_path: Path) -> None:
    waffle = Contract.for_profile("turtlebot3_waffle_pi")
    path = write(tmp_path, stamp(linear_model(), waffle), "waffle.onnx")
    err = _refused(path, "was made for contract")
    assert "robot.name" in str(err) and "turtlebot3_waffle_pi" in str(err)
    assert OnnxPolicy(path, contract=waffle).contract == waffle  # fine under its own contract
    longer = Contract(max_range_m=5.0)
    path2 = write(tmp_path, stamp(linear_model(), longer), "range.onnx")
    assert "max_range_m: 5.0 vs 3.5" in str(_refused(path2, "Differences"))


def test_edited_contract_params_are_detected(tmp_path: Path) -> None:
    model = stamp(linear_model(), Contract())
    params = Contract().to_dict()
    params["max_range_m"] = 12.0  # edited by hand, fingerprint kept
    md.set_metadata(model, {op.KEY_CONTRACT: md.canonical_json(params)})
    err = _refused(write(tmp_path, model, "edited.onnx"), "was made for contract")
    assert "max_range_m: 12.0 vs 3.5" in str(err)


def test_incomplete_or_malformed_metadata(tmp_path: Path) -> None:
    model = stamp(linear_model(), Contract())
    md.set_metadata(model, {op.KEY_CONTRACT: "{not json"})
    _refused(write(tmp_path, model, "badjson.onnx"), "not valid JSON")
    model = stamp(linear_model(), Contract())
    keep = [p for p in model.metadata_props if p.key != op.KEY_CONTRACT_FINGERPRINT]
    del model.metadata_props[:]
    model.metadata_props.extend(keep)
    _refused(write(tmp_path, model, "nofp.onnx"), "incomplete")
    model = stamp(linear_model(), Contract())
    md.set_metadata(model, {op.KEY_FORMAT_VERSION: "2"})
    _refused(write(tmp_path, model, "future.onnx"), "format version")


def test_graph_with_wrong_inputs(tmp_path: Path) -> None:
    _refused(write(tmp_path, stamp(linear_model(input_name="x"), Contract()), "x.onnx"), "graph")
    _refused(write(tmp_path, stamp(linear_model(in_dim=13), Contract()), "13.onnx"), "graph")
    _refused(write(tmp_path, stamp(linear_model(batch=1), Contract()), "b1.onnx"), "fixed batch")


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros(13, np.float32),
        np.zeros(15, np.float32),
        np.zeros((4, 13), np.float32),
        np.zeros((2, 2, STATE_DIM), np.float32),
        np.zeros((), np.float32),
        np.array(["a"] * STATE_DIM),
    ],
    ids=["13", "15", "batch13", "rank3", "scalar", "strings"],
)
def test_wrong_input_at_act(policy: OnnxPolicy, bad: np.ndarray) -> None:
    with pytest.raises(MaplessRuntimeError, match=r"expects a state of shape \(14,\)") as info:
        policy.act(bad)
    assert str(policy.path) in str(info.value)
    assert info.value.__cause__ is None


# --------------------------------------------------------------------------- integrity (14.5)


def _weights_offset(data: bytes, model: onnx.ModelProto) -> int:
    """Where the largest initializer's raw bytes sit in the serialized file."""
    raw = max((t.raw_data for t in model.graph.initializer), key=len)
    offset = data.find(raw)
    assert offset >= 0 and len(raw) > 0
    return offset


def big_linear_model() -> onnx.ModelProto:
    """A graph with more than 4 KiB of weights (obs -> 14x128 -> 128x2 -> clip)."""
    rng = np.random.default_rng(3)
    w1 = rng.normal(0.0, 0.3, (STATE_DIM, 128)).astype(np.float32)
    w2 = rng.normal(0.0, 0.3, (128, ACTION_DIM)).astype(np.float32)
    nodes = [
        helper.make_node("MatMul", ["obs", "W1"], ["h"]),
        helper.make_node("Tanh", ["h"], ["t"]),
        helper.make_node("MatMul", ["t", "W2"], ["raw"]),
        helper.make_node("Clip", ["raw", "lo", "hi"], ["action"]),
    ]
    graph = helper.make_graph(
        nodes,
        "big",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", STATE_DIM])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", ACTION_DIM])],
        [
            numpy_helper.from_array(w1, "W1"),
            numpy_helper.from_array(w2, "W2"),
            numpy_helper.from_array(np.array(-1.0, dtype=np.float32), "lo"),
            numpy_helper.from_array(np.array(1.0, dtype=np.float32), "hi"),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 10
    return stamp(model, Contract())


def test_exported_file_carries_an_integrity_hash_that_verifies(policy: OnnxPolicy) -> None:
    from mapless.runtime.integrity import model_digest

    stored = policy.metadata[op.KEY_INTEGRITY]
    assert stored.startswith("sha256:") and len(stored) == len("sha256:") + 64
    assert model_digest(policy.path.read_bytes(), op.KEY_INTEGRITY) == stored
    # The hash is that of the file without its own entry (computable without onnx).
    model = onnx.load(str(policy.path))
    keep = [p for p in model.metadata_props if p.key != op.KEY_INTEGRITY]
    del model.metadata_props[:]
    model.metadata_props.extend(keep)
    import hashlib

    assert stored == "sha256:" + hashlib.sha256(model.SerializeToString()).hexdigest()


def test_4kib_of_corrupted_weights_are_refused(tmp_path: Path) -> None:
    """Issue 14 defect 6: a file with 4 KiB of its weights overwritten loaded and ran (NaN)."""
    model = big_linear_model()
    path = write(tmp_path, model, "policy.onnx")
    OnnxPolicy(path)  # the intact file loads
    data = bytearray(path.read_bytes())
    start = _weights_offset(bytes(data), model)
    data[start : start + 4096] = np.random.default_rng(0).bytes(4096)
    corrupt = tmp_path / "corrupt.onnx"
    corrupt.write_bytes(bytes(data))
    err = _refused(corrupt, "refusing a modified policy file")
    message = str(err)
    assert "\n" not in message and "mapless export" in message
    assert f"expected {OnnxPolicy(path).metadata[op.KEY_INTEGRITY]}, found sha256:" in message


def test_edited_metadata_is_refused_too(tmp_path: Path, policy_file: Path) -> None:
    model = onnx.load(str(policy_file))
    md.set_metadata(model, {op.KEY_ARCHITECTURE: "something else"})
    edited = tmp_path / "edited.onnx"
    edited.write_bytes(model.SerializeToString())  # hash entry kept, not recomputed
    _refused(edited, "refusing a modified policy file")


def test_file_without_a_hash_loads_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "old.onnx"
    path.write_bytes(stamp(linear_model(), Contract()).SerializeToString())  # pre-hash export
    with caplog.at_level("WARNING", logger="mapless.runtime.onnx_policy"):
        OnnxPolicy(path)
    assert any(
        "no integrity hash" in r.message and "mapless export" in r.message for r in caplog.records
    )


def test_shipped_policy_carries_a_verified_hash() -> None:
    from conftest import REPO_ROOT

    shipped = REPO_ROOT / "train" / "pretrained" / "policy.onnx"
    if not shipped.exists():
        pytest.skip(f"{shipped} is not in this checkout")
    assert OnnxPolicy(shipped).metadata[op.KEY_INTEGRITY].startswith("sha256:")
