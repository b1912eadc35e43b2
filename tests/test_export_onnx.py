"""mapless export: the graph, its metadata, verification, atomic write, CLI and inspect.

The checkpoints here are built in-test from mapless.train's ActorCritic, with non-trivial
normalizer statistics and an enlarged actor head so that the [-1, 1] clamp is active on part
of the states: the test then shows that both normalization and clamp are inside the graph.
"""

from __future__ import annotations

import copy
import datetime as dt
import json
import re
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from conftest import BAGS, REPO_ROOT, require_shared

from mapless.cli import main
from mapless.export import exporter, sources
from mapless.export import metadata as md
from mapless.export.errors import ExportError
from mapless.export.inspect import format_inspection, inspect_file
from mapless.runtime import onnx_policy as op
from mapless.runtime.contract import STATE_DIM, Contract
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.onnx_policy import OnnxPolicy
from mapless.train.checkpoint import load_checkpoint, save_checkpoint
from mapless.train.models import ActorCritic, ModelConfig

TRAIN_CONFIG = {"total_steps": 1234, "lr": 3e-4, "note": "built in test"}


def make_model(arch: str = "residual", seed: int = 0) -> ActorCritic:
    torch.manual_seed(seed)
    model = ActorCritic(ModelConfig(arch=arch, width=32, depth=1))
    model.train()
    low, high = Contract().state_bounds()
    rng = np.random.default_rng(seed)
    stats = rng.uniform(low, high, size=(512, STATE_DIM)) * 0.6 + 0.2
    model.obs_normalizer.update(torch.as_tensor(stats))
    head = model.actor[-1]
    with torch.no_grad():
        head.weight.mul_(300.0)  # raw means well beyond [-1, 1]: the clamp matters
        head.bias.fill_(0.05)
    return model.eval()


def make_checkpoint(
    path: Path, arch: str = "residual", seed: int = 0, contract: Contract | None = None
) -> Path:
    save_checkpoint(
        path, make_model(arch, seed), config=TRAIN_CONFIG, global_step=4096, contract=contract
    )
    return path


def states_in_bounds(n: int, seed: int = 1) -> np.ndarray:
    low, high = Contract().state_bounds()
    return np.random.default_rng(seed).uniform(low, high, (n, STATE_DIM)).astype(np.float32)


@pytest.fixture(scope="module", params=["residual", "vanilla"])
def exported(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    d = tmp_path_factory.mktemp(f"export-{request.param}")
    ckpt = make_checkpoint(d / "ckpt.pt", request.param)
    out = d / "policy.onnx"
    # the full check (all three sources) once; the second architecture on random states only
    verify = {} if request.param == "residual" else {"sources": ["random"]}
    report = exporter.export_checkpoint(ckpt, out, **verify)
    return ckpt, out, report


# --------------------------------------------------------------------------- the graph


def test_graph_is_the_policy_module_with_normalizer_and_clamp(exported) -> None:
    ckpt, out, _ = exported
    model, _ = load_checkpoint(ckpt)
    policy = OnnxPolicy(out)
    states = states_in_bounds(2000)
    onnx_actions = policy.act(states)
    with torch.no_grad():
        x = torch.from_numpy(states)
        expected = model.policy_module()(x).numpy()
        without_norm = torch.clamp(model.actor(x), -1, 1).numpy()
        unclipped = model.actor(model.obs_normalizer(x)).numpy()
    np.testing.assert_allclose(onnx_actions, expected, atol=1e-5)
    # normalization is in the graph: skipping it gives clearly different actions
    assert np.abs(onnx_actions - without_norm).max() > 0.1
    # the clamp is in the graph: raw means exceed 1, the file's actions never do
    assert np.abs(unclipped).max() > 1.5
    assert np.abs(onnx_actions).max() <= 1.0
    assert np.isclose(np.abs(onnx_actions), 1.0).mean() > 0.05
    # and it is the deterministic action model.act gives (used by evaluation)
    np.testing.assert_allclose(policy.act(states[0]), model.act(states[0]), atol=1e-5)


def test_file_is_single_self_contained_with_pinned_opset_and_dynamic_batch(exported) -> None:
    _, out, _ = exported
    assert sorted(p.name for p in out.parent.iterdir()) == ["ckpt.pt", "policy.onnx"]
    model = onnx.load(str(out), load_external_data=False)
    onnx.checker.check_model(model, full_check=True)
    assert {o.domain or "ai.onnx": o.version for o in model.opset_import}["ai.onnx"] == 18
    assert not any(t.external_data for t in model.graph.initializer)
    (inp,) = model.graph.input
    (outp,) = model.graph.output
    assert inp.name == "obs" and outp.name == "action"
    in_dims = inp.type.tensor_type.shape.dim
    out_dims = outp.type.tensor_type.shape.dim
    assert in_dims[0].dim_param and not in_dims[0].dim_value
    assert in_dims[1].dim_value == STATE_DIM
    assert out_dims[0].dim_param and out_dims[1].dim_value == 2
    policy = OnnxPolicy(out)
    for n in (1, 7, 5000):
        assert policy.act(states_in_bounds(n)).shape == (n, 2)


# --------------------------------------------------------------------------- metadata


def test_metadata_keys_and_values(exported) -> None:
    ckpt, out, report = exported
    meta = OnnxPolicy(out).metadata
    assert meta == report.metadata
    keys = {v for k, v in vars(op).items() if k.startswith("KEY_")}
    assert keys <= set(meta), f"missing: {keys - set(meta)}"
    assert meta[op.KEY_FORMAT] == op.FORMAT
    assert meta[op.KEY_CONTRACT_FINGERPRINT] == Contract().fingerprint
    assert meta[op.KEY_CONTRACT_VERSION] == Contract().to_dict()["contract_version"]
    assert json.loads(meta[op.KEY_CONTRACT]) == Contract().to_dict()
    assert meta[op.KEY_CHECKPOINT_SHA256] == md.sha256_file(ckpt)
    assert meta[op.KEY_TRAIN_CONFIG_SHA256] == md.sha256_json(TRAIN_CONFIG)
    assert meta[op.KEY_CHECKPOINT] == "ckpt.pt"
    assert meta[op.KEY_TRAIN_GLOBAL_STEP] == "4096"
    assert meta[op.KEY_OPSET] == "18"
    assert "dynamo=True" in meta[op.KEY_EXPORTER]
    arch = json.loads(meta[op.KEY_ARCHITECTURE])
    assert arch["model_config"] == torch.load(ckpt, weights_only=True)["model_config"]
    assert int(meta[op.KEY_PARAMETER_COUNT]) == sum(
        p.numel() for p in make_model(arch["model_config"]["arch"]).policy_module().parameters()
    )
    stamp = dt.datetime.fromisoformat(meta[op.KEY_EXPORT_DATE].replace("Z", "+00:00"))
    assert abs((dt.datetime.now(dt.UTC) - stamp).total_seconds()) < 3600
    assert re.fullmatch(r"[0-9a-f]{7,40}(-dirty)?|unknown", meta[op.KEY_GIT_COMMIT])
    versions = json.loads(meta[op.KEY_VERSIONS])
    assert versions["export"]["torch"] == torch.__version__
    parity = json.loads(meta[op.KEY_PARITY])
    assert parity["passed"] is True and parity["n_states"] >= 10_000
    assert parity["max_abs_diff"] <= 1e-5 and parity["tolerance"] == 1e-5
    assert parity["sources"]["random"]["n"] == 10_000
    if arch["model_config"]["arch"] == "residual":  # exported with every source
        assert parity["sources"]["sim"]["n"] == 10_000, parity["sources"]["sim"]
        bags = parity["sources"]["bags"]
        if all(p.exists() for p in BAGS.values()):
            assert bags["n"] == 10_000 and "1496 real scans" in bags["detail"]
        else:
            assert "no recorded bags" in bags["skipped"]
        assert parity["n_states"] >= 20_000


def test_every_metadata_key_is_documented() -> None:
    doc = (REPO_ROOT / "docs" / "export.md").read_text()
    keys = sorted(v for k, v in vars(op).items() if k.startswith("KEY_"))
    undocumented = [k for k in keys if f"`{k}`" not in doc]
    assert not undocumented, f"docs/export.md lacks {undocumented}"


# --------------------------------------------------------------------------- verification


def test_parity_failure_writes_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A graph that differs from the checkpoint's module is caught; no file appears."""
    ckpt = make_checkpoint(tmp_path / "ckpt.pt")
    out = tmp_path / "policy.onnx"
    out.write_bytes(b"previous file")
    real = exporter.module_to_onnx

    def perturbed(
        module: torch.nn.Module, opset: int = exporter.OPSET, obs_dim: int = STATE_DIM
    ) -> onnx.ModelProto:
        other = copy.deepcopy(module)
        with torch.no_grad():
            other.obs_normalizer.mean.add_(1e-3)  # a normalizer-statistics bug
        return real(other, opset, obs_dim)

    monkeypatch.setattr(exporter, "module_to_onnx", perturbed)
    with pytest.raises(ExportError, match=r"parity check failed: source 'random'") as info:
        exporter.export_checkpoint(ckpt, out, sources=["random"])
    assert "tolerance 1e-05" in str(info.value)
    assert out.read_bytes() == b"previous file"  # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.pt", "policy.onnx"]  # no temp


def test_too_few_states_is_a_failure(tmp_path: Path) -> None:
    ckpt = make_checkpoint(tmp_path / "ckpt.pt")
    with pytest.raises(ExportError, match="only 500 states compared"):
        exporter.export_checkpoint(ckpt, tmp_path / "p.onnx", sources=["random"], n_states=500)
    assert not (tmp_path / "p.onnx").exists()


def test_check_against_another_checkpoint_fails(exported, tmp_path: Path) -> None:
    ckpt, out, _ = exported
    report = exporter.check_export(out, ckpt, sources=["random"])
    assert report.parity.passed and not report.notes
    arch = torch.load(ckpt, weights_only=True)["model_config"]["arch"]
    other = make_checkpoint(tmp_path / "other.pt", arch, seed=5)
    with pytest.raises(ExportError, match="parity check against"):
        exporter.check_export(out, other, sources=["random"])


def test_checkpoint_under_another_contract_exports_as_such(tmp_path: Path) -> None:
    waffle = Contract.for_profile("turtlebot3_waffle_pi")
    ckpt = make_checkpoint(tmp_path / "waffle.pt", contract=waffle)
    out = tmp_path / "waffle.onnx"
    exporter.export_checkpoint(ckpt, out, sources=["random"])
    with pytest.raises(MaplessRuntimeError, match=r"robot\.name") as info:
        OnnxPolicy(out)  # this runtime is configured for the default (burger) contract
    assert str(out) in str(info.value)
    assert OnnxPolicy(out, contract=waffle).fingerprint == waffle.fingerprint
    info_ = inspect_file(out)
    assert info_.runtime_contract_match.startswith("no:") and not info_.problems


def test_random_source_covers_the_bounds() -> None:
    src = sources.random_states(Contract(), 1000, seed=3)
    low, high = Contract().state_bounds()
    assert src.states.shape == (1000, STATE_DIM) and src.states.dtype == np.float32
    assert (src.states >= low).all() and (src.states <= high).all()
    np.testing.assert_array_equal(src.states[0], low)
    np.testing.assert_array_equal(src.states[1], high)


def test_bag_source_reads_the_real_scans() -> None:
    for name in BAGS:
        require_shared(BAGS[name])
    src = sources.bag_states(Contract(), 3000, seed=0)
    assert not src.skipped
    assert src.states.shape == (3000, STATE_DIM)
    low, high = Contract().state_bounds()
    assert (src.states >= low).all() and (src.states <= high).all()
    # 1265 Hokuyo + 153 Neato + 78 TurtleBot3 scans (see ../shared/data/README.md)
    assert "1496 real scans" in src.detail
    # real scans: some sectors see obstacles closer than max range, some are at max range
    sectors = src.states[:, :9]
    assert (sectors < 0.5).any() and (sectors == 1.0).any()


def test_sim_source_rolls_out_the_simulator() -> None:
    src = sources.sim_states(Contract(), 2000, seed=0)
    assert not src.skipped, src.skipped
    assert src.states.shape == (2000, STATE_DIM) and src.states.dtype == np.float32
    low, high = Contract().state_bounds()
    assert (src.states >= low).all() and (src.states <= high).all()
    assert "paper" in src.detail and "procedural" in src.detail
    assert len(np.unique(src.states, axis=0)) > 1900  # a rollout, not one state repeated
    again = sources.sim_states(Contract(), 2000, seed=0)
    np.testing.assert_array_equal(src.states, again.states)  # seeded


def test_bag_source_skips_with_reason_when_absent(tmp_path: Path) -> None:
    src = sources.bag_states(Contract(), 100, bags=[])
    assert src.skipped and src.n == 0


# --------------------------------------------------------------------------- CLI


def test_cli_export_check_and_inspect(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ckpt = make_checkpoint(tmp_path / "ckpt.pt")
    out = tmp_path / "policy.onnx"
    assert main(["export", str(ckpt), "-o", str(out), "--sources", "random"]) == 0
    text = capsys.readouterr().out
    assert "parity PASSED" in text and out.is_file()
    assert main(["export", str(ckpt), "-o", str(out), "--check", "--sources", "random"]) == 0
    assert "nothing written" in capsys.readouterr().out
    assert main(["inspect", str(out)]) == 0
    text = capsys.readouterr().out
    fp = Contract().fingerprint
    assert f"contract {fp}" in text
    assert "input  obs: float32 [batch, 14]" in text
    assert "output action: float32 [batch, 2]" in text
    assert "parameters:" in text and "parity PASSED" in text
    assert "turtlebot3_burger" in text and "onnx.checker (full): passed" in text
    assert main(["inspect", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["metadata"][op.KEY_CONTRACT] == Contract().to_dict()
    assert data["self_check"]["passed"] is True


def test_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(tmp_path / "missing.onnx")]) == 2
    err = capsys.readouterr().err
    assert "missing.onnx: no such file" in err and "Traceback" not in err
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\x08\x07garbage" * 10)
    assert main(["inspect", str(junk)]) == 2
    assert "junk.onnx" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "none.pt"), "-o", str(tmp_path / "x.onnx")]) == 2
    err = capsys.readouterr().err
    assert "none.pt" in err and err.count("\n") == 1


def test_inspect_foreign_onnx_says_so(tmp_path: Path) -> None:
    model = exporter.module_to_onnx(make_model().policy_module())
    path = tmp_path / "foreign.onnx"
    onnx.save(model, str(path))
    info = inspect_file(path)
    assert not info.is_mapless and "not a mapless policy" in info.load_error
    assert any("NOT a mapless policy" in line for line in format_inspection(info))
