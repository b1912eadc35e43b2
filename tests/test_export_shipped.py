"""The shipped pretrained policy: its ONNX is the checkpoint, exported and verified.

``train/pretrained/policy.onnx`` must be ``mapless export train/pretrained/policy.pt``: this
re-exports the shipped checkpoint (parity on simulator, random and real-bag states), checks the
shipped ONNX gives the same actions as the re-export and records the shipped checkpoint's
hash, and runs it the way the robot does (one thread).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import BAGS, REPO_ROOT, require_shared

from mapless.export import metadata as md
from mapless.export import sources
from mapless.export.inspect import inspect_file
from mapless.runtime import onnx_policy as op
from mapless.runtime.contract import Contract
from mapless.runtime.onnx_policy import OnnxPolicy

PRETRAINED = REPO_ROOT / "train" / "pretrained"
SHIPPED_PT = PRETRAINED / "policy.pt"
SHIPPED_ONNX = PRETRAINED / "policy.onnx"

pytestmark = pytest.mark.skipif(
    not SHIPPED_PT.exists(),
    reason="train/pretrained/policy.pt is not in the repository yet (issue 4 ships it); "
    "these tests run as soon as it exists",
)


def test_shipped_onnx_is_the_shipped_checkpoint() -> None:
    assert SHIPPED_ONNX.is_file(), (
        f"{SHIPPED_ONNX} is missing: run `mapless export {SHIPPED_PT} -o {SHIPPED_ONNX}`"
    )
    meta = OnnxPolicy(SHIPPED_ONNX).metadata
    assert meta[op.KEY_CHECKPOINT_SHA256] == md.sha256_file(SHIPPED_PT), (
        "policy.onnx was exported from another policy.pt: re-export it"
    )
    assert meta[op.KEY_CONTRACT_FINGERPRINT] == Contract().fingerprint
    parity = json.loads(meta[op.KEY_PARITY])
    assert parity["passed"] and parity["max_abs_diff"] <= 1e-5
    for name in ("sim", "random", "bags"):  # shipped with every source checked
        assert parity["sources"][name]["n"] >= 10_000, parity["sources"][name]


def test_reexport_passes_parity_and_matches_the_shipped_onnx(tmp_path: Path) -> None:
    from mapless.export.exporter import export_checkpoint

    for bag in BAGS.values():
        require_shared(bag)
    out = tmp_path / "policy.onnx"
    report = export_checkpoint(SHIPPED_PT, out)
    assert report.parity.passed, report.parity.failures()
    assert {s.name for s in report.parity.checked} == {"sim", "random", "bags"}
    assert report.parity.max_abs_diff <= 1e-5
    assert all(s.n == 10_000 for s in report.parity.checked)
    # the shipped file computes the same function as a fresh export of the shipped checkpoint
    shipped = OnnxPolicy(SHIPPED_ONNX)
    fresh = OnnxPolicy(out)
    states = np.concatenate(
        [
            sources.random_states(Contract(), 5000, seed=11).states,
            sources.bag_states(Contract(), 5000, seed=11).states,
        ]
    )
    np.testing.assert_allclose(shipped.act(states), fresh.act(states), rtol=0, atol=1e-6)
    assert shipped.metadata[op.KEY_GRAPH] == fresh.metadata[op.KEY_GRAPH]
    assert shipped.metadata[op.KEY_ARCHITECTURE] == fresh.metadata[op.KEY_ARCHITECTURE]


def test_shipped_onnx_runs_with_one_thread_and_inspects_clean() -> None:
    policy = OnnxPolicy(SHIPPED_ONNX, intra_op_threads=1)
    assert policy._session.get_session_options().intra_op_num_threads == 1
    low, high = Contract().state_bounds()
    state = ((low + high) / 2).astype(np.float32)
    action = policy.act(state)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    info = inspect_file(SHIPPED_ONNX)
    assert info.checker == "passed" and not info.problems
    assert info.runtime_contract_match == "yes"
    assert info.size_bytes < 1_000_000
