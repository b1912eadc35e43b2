"""mapless.train.models and .checkpoint: normalizer, architectures, checkpoints."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from mapless.runtime.contract import Contract
from mapless.runtime.errors import MaplessError, MaplessRuntimeError
from mapless.train.checkpoint import (
    atomic_torch_save,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from mapless.train.errors import TrainError
from mapless.train.models import ActorCritic, ModelConfig, ObsNormalizer


def test_normalizer_matches_numpy_moments_over_batches() -> None:
    rng = np.random.default_rng(0)
    data = rng.normal(loc=3.0, scale=2.0, size=(1000, 14))
    norm = ObsNormalizer(14)
    norm.train()
    for chunk in np.array_split(data, 7):
        assert norm.update(torch.as_tensor(chunk))
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-4)
    assert norm.count.item() == pytest.approx(1000, abs=1e-3)
    out = norm(torch.as_tensor(data, dtype=torch.float32))
    assert out.dtype == torch.float32
    np.testing.assert_allclose(out.numpy().mean(0), 0.0, atol=1e-3)
    np.testing.assert_allclose(out.numpy().std(0), 1.0, atol=1e-2)


def test_normalizer_frozen_in_eval_and_forward_never_updates() -> None:
    norm = ObsNormalizer(3)
    x = torch.tensor([[1.0, 2.0, 3.0], [3.0, 4.0, 5.0]])
    norm.train()
    norm(x)  # forward alone changes nothing
    assert torch.equal(norm.mean, torch.zeros(3, dtype=torch.float64))
    norm.update(x)
    before = {k: v.clone() for k, v in norm.state_dict().items()}
    norm.eval()
    assert not norm.update(x * 100)
    for k, v in norm.state_dict().items():
        assert torch.equal(v, before[k]), k
    assert set(before) == {"mean", "var", "count"}


def test_normalizer_clips() -> None:
    norm = ObsNormalizer(2, clip=2.0)
    y = norm(torch.tensor([[100.0, -100.0]]))
    assert y.tolist() == [[2.0, -2.0]]


def test_normalizer_rejects_nan() -> None:
    norm = ObsNormalizer(2)
    with pytest.raises(TrainError, match="non-finite"):
        norm.update(torch.tensor([[float("nan"), 0.0]]))


@pytest.mark.parametrize("arch", ["residual", "vanilla", "plain"])
def test_actor_critic_shapes_and_no_batchnorm_dropout(arch: str) -> None:
    torch.manual_seed(0)
    model = ActorCritic(ModelConfig(arch=arch))
    obs = torch.rand(5, 14)
    action, logprob, entropy, value = model.get_action_and_value(obs)
    assert action.shape == (5, 2) and logprob.shape == (5,) and entropy.shape == (5,)
    assert value.shape == (5,)
    # actor and critic are separate networks of identical architecture
    assert model.actor is not model.critic
    actor_shapes = [p.shape for p in model.actor.parameters()][:-2]
    critic_shapes = [p.shape for p in model.critic.parameters()][:-2]
    assert actor_shapes == critic_shapes
    banned = (nn.BatchNorm1d, nn.Dropout, nn.LayerNorm)
    assert not any(isinstance(m, banned) for m in model.modules())
    # scoring a given action reproduces its logprob
    _, logprob2, _, _ = model.get_action_and_value(obs, action)
    torch.testing.assert_close(logprob, logprob2)


def test_rollout_fast_path_matches_distribution() -> None:
    torch.manual_seed(5)
    model = ActorCritic(arch="residual")
    obs = torch.rand(6, 14)
    action, logprob, value = model.sample_action_and_value(obs)
    _, logprob_ref, _, value_ref = model.get_action_and_value(obs, action)
    torch.testing.assert_close(logprob, logprob_ref)
    torch.testing.assert_close(value, value_ref)
    # samples are spread around the mean with the policy's std
    many = torch.rand(1, 14).expand(20000, 14)
    samples, _, _ = model.sample_action_and_value(many)
    std = model.actor_logstd.exp().detach()[0]
    torch.testing.assert_close(samples.std(0), std, rtol=0.03, atol=0.0)
    torch.testing.assert_close(
        samples.mean(0), model.action_mean(many[:1])[0].detach(), rtol=0.0, atol=0.02
    )


@pytest.mark.parametrize("arch", ["residual", "vanilla"])
def test_closed_form_gaussian_matches_torch_distributions(arch: str) -> None:
    """The update's closed-form logprob/entropy equal torch's Normal, values and gradients."""
    torch.manual_seed(3)
    model = ActorCritic(ModelConfig(arch=arch))
    with torch.no_grad():
        model.actor_logstd.copy_(torch.tensor([[-0.3, 0.4]]))
    obs, action = torch.rand(32, 14), 2.0 * torch.randn(32, 2)
    _, logprob, entropy, _ = model.get_action_and_value(obs, action)
    dist = model.distribution(obs)
    logprob_ref = dist.log_prob(action).sum(-1)
    entropy_ref = dist.entropy().sum(-1)
    torch.testing.assert_close(logprob, logprob_ref)
    torch.testing.assert_close(entropy, entropy_ref)
    grads = torch.autograd.grad((logprob + entropy).sum(), list(model.actor.parameters()))
    grads_ref = torch.autograd.grad(
        (logprob_ref + entropy_ref).sum(), list(model.actor.parameters())
    )
    for g, g_ref in zip(grads, grads_ref, strict=True):
        torch.testing.assert_close(g, g_ref)


def test_vanilla_is_2x64_and_residual_has_skips() -> None:
    vanilla = ActorCritic(arch="vanilla")
    linears = [m for m in vanilla.actor if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(14, 64), (64, 64), (64, 2)]
    residual = ActorCritic(arch="residual", width=32, depth=3)
    blocks = [m for m in residual.actor.modules() if type(m).__name__ == "ResidualBlock"]
    assert len(blocks) == 3
    x = torch.randn(4, 32)
    with torch.no_grad():
        for p in blocks[0].fc2.parameters():
            p.zero_()
    torch.testing.assert_close(blocks[0](x), x)  # zeroed branch = identity (skip connection)
    plain = ActorCritic(arch="plain", width=32, depth=3)
    plain_blocks = [m for m in plain.actor.modules() if type(m).__name__ == "ResidualBlock"]
    assert [p.shape for p in plain.parameters()] == [p.shape for p in residual.parameters()]
    with torch.no_grad():
        for p in plain_blocks[0].fc2.parameters():
            p.zero_()
    torch.testing.assert_close(plain_blocks[0](x), torch.zeros_like(x))  # no skip


def test_policy_module_is_clamped_mean_with_normalizer() -> None:
    torch.manual_seed(1)
    model = ActorCritic(arch="residual")
    with torch.no_grad():
        model.actor[-1].bias.fill_(3.0)  # push the mean out of range
        model.obs_normalizer.mean.fill_(0.5)
    policy = model.policy_module()
    obs = torch.rand(7, 14)
    out = policy(obs)
    assert out.shape == (7, 2) and out.dtype == torch.float32
    assert out.min() >= -1.0 and out.max() <= 1.0
    torch.testing.assert_close(out, torch.clamp(model.action_mean(obs), -1, 1))
    # the policy shares the model's parameters and buffers
    assert policy.obs_normalizer is model.obs_normalizer
    np.testing.assert_array_equal(model.act(obs.numpy()[0]), out[0].detach().numpy())


def test_model_config_rejects_bad_arch() -> None:
    with pytest.raises(TrainError, match="arch"):
        ModelConfig(arch="transformer")


def _trained_model() -> tuple[ActorCritic, torch.optim.Optimizer]:
    torch.manual_seed(2)
    model = ActorCritic(arch="residual", width=32, depth=1)
    model.train()
    model.obs_normalizer.update(torch.rand(64, 14) * 3)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    loss = model.get_value(torch.rand(8, 14)).square().mean()
    loss.backward()
    optimizer.step()
    return model, optimizer


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    model, optimizer = _trained_model()
    path = save_checkpoint(
        tmp_path / "ck.pt",
        model,
        optimizer,
        config={"lr": 1e-3, "arch": "residual"},
        global_step=1234,
        extra={"rng": torch.get_rng_state()},
    )
    loaded, ck = load_checkpoint(path)
    assert not loaded.training
    for (k, v), (k2, v2) in zip(
        model.state_dict().items(), loaded.state_dict().items(), strict=True
    ):
        assert k == k2 and torch.equal(v, v2), k
    assert ck["global_step"] == 1234
    assert ck["config"] == {"lr": 1e-3, "arch": "residual"}
    assert ck["contract_fingerprint"] == Contract().fingerprint
    assert ck["contract"] == Contract().to_dict()
    assert {"torch", "numpy", "python", "mapless"} <= set(ck["versions"])
    assert isinstance(ck["git_commit"], str) and ck["git_commit"]
    obs = torch.rand(3, 14)
    torch.testing.assert_close(loaded.policy_module()(obs), model.policy_module()(obs))
    # optimizer state restores
    opt2 = torch.optim.Adam(loaded.parameters(), lr=1e-3)
    opt2.load_state_dict(ck["optimizer_state"])
    assert opt2.state_dict()["state"].keys() == optimizer.state_dict()["state"].keys()


def test_checkpoint_refuses_other_contract(tmp_path: Path) -> None:
    model, _ = _trained_model()
    path = save_checkpoint(tmp_path / "ck.pt", model)
    other = dataclasses.replace(Contract(), max_range_m=12.0)
    with pytest.raises(MaplessRuntimeError, match="max_range_m"):
        load_checkpoint(path, contract=other)
    waffle = Contract.for_profile("turtlebot3_waffle_pi")
    with pytest.raises(MaplessError, match="robot"):
        load_checkpoint(path, contract=waffle)


def test_checkpoint_missing_and_corrupt(tmp_path: Path) -> None:
    with pytest.raises(TrainError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt")
    model, _ = _trained_model()
    path = save_checkpoint(tmp_path / "ck.pt", model)
    truncated = tmp_path / "trunc.pt"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(TrainError, match="could not be read"):
        load_checkpoint(truncated)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(TrainError, match="not a mapless checkpoint"):
        read_checkpoint(foreign)


def test_checkpoint_refuses_garbled_tensors(tmp_path: Path) -> None:
    """torch's zip container does not check its data: the tensor digest does."""
    model, _ = _trained_model()
    optimizer = torch.optim.Adam(model.parameters())
    path = save_checkpoint(tmp_path / "ck.pt", model, optimizer)
    assert read_checkpoint(path)["tensor_sha256"]  # intact: loads
    # one weight changed after saving (what garbled bytes inside a tensor blob amount to)
    data = torch.load(path, weights_only=True)
    key = next(iter(data["model_state"]))
    data["model_state"][key].view(-1)[0] += 1.0
    torch.save(data, tmp_path / "changed.pt")
    with pytest.raises(TrainError, match="SHA-256 of its tensors differs"):
        load_checkpoint(tmp_path / "changed.pt")
    # 512 garbage bytes in the middle of the file: refused, whichever check sees it first
    raw = bytearray(path.read_bytes())
    mid = len(raw) // 2
    raw[mid : mid + 512] = np.random.default_rng(0).integers(0, 256, 512, np.uint8).tobytes()
    (tmp_path / "garbled.pt").write_bytes(bytes(raw))
    with pytest.raises(TrainError, match="corrupt"):
        load_checkpoint(tmp_path / "garbled.pt")
    # a checkpoint from before the digest still loads (the shipped one, for instance)
    del data["tensor_sha256"]
    torch.save(data, tmp_path / "old.pt")
    assert "tensor_sha256" not in read_checkpoint(tmp_path / "old.pt")


class _Evil:
    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (os.system, ("echo pwned",))


def test_checkpoint_never_unpickles_code(tmp_path: Path) -> None:
    path = tmp_path / "evil.pt"
    torch.save({"format": "mapless.train.checkpoint", "x": _Evil()}, path)
    with pytest.raises(TrainError, match="could not be read"):
        read_checkpoint(path)


def test_atomic_save_leaves_old_file_on_failure(tmp_path: Path) -> None:
    path = tmp_path / "ck.pt"
    atomic_torch_save({"a": torch.ones(2)}, path)

    class Unsaveable:
        def __reduce__(self) -> tuple[object, ...]:
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        atomic_torch_save({"a": Unsaveable()}, path)
    assert torch.equal(torch.load(path, weights_only=True)["a"], torch.ones(2))
    assert [p.name for p in tmp_path.iterdir()] == ["ck.pt"]  # no temp file left behind
    mask = os.umask(0)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask
