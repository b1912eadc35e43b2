"""Training under a contract variant: checkpoints carry the variant, and ``--init-from``
fine-tunes a default-contract policy under the clearance cap (same observation size) but
refuses one whose observation size or base contract differs."""

from __future__ import annotations

from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from mapless.runtime.contract import Contract  # noqa: E402
from mapless.runtime.errors import MaplessRuntimeError  # noqa: E402
from mapless.train.checkpoint import read_checkpoint  # noqa: E402
from mapless.train.config import TrainConfig  # noqa: E402
from mapless.train.errors import TrainError  # noqa: E402
from mapless.train.models import ModelConfig  # noqa: E402
from mapless.train.ppo import PPOConfig  # noqa: E402
from mapless.train.trainer import Trainer  # noqa: E402

PRETRAINED = Path(__file__).resolve().parents[1] / "train" / "pretrained" / "policy.pt"


def _config(run_dir: Path, **kwargs: object) -> TrainConfig:
    base: dict[str, object] = dict(
        scenario="easy",
        total_steps=2 * 16,
        eval_every=1,
        eval_episodes=2,
        stop_at_target=False,
        final_eval_episodes=0,
        run_dir=str(run_dir),
        progress=False,
        tensorboard=False,
        model=ModelConfig(arch="residual"),
        ppo=PPOConfig(num_envs=2, num_steps=16, num_minibatches=1, update_epochs=1),
    )
    base.update(kwargs)
    return TrainConfig(**base)  # type: ignore[arg-type]


def test_cap_run_starts_from_a_default_policy_and_saves_its_own_contract(tmp_path: Path) -> None:
    config = _config(
        tmp_path / "cap", clearance_stop_m=0.15, clearance_slow_m=0.3, init_from=str(PRETRAINED)
    )
    trainer = Trainer(config)
    assert trainer.contract is not None and trainer.contract.clearance is not None
    shipped = read_checkpoint(PRETRAINED)["model_state"]
    for name, value in trainer.model.state_dict().items():
        assert torch.equal(value, shipped[name]), name
    saved = read_checkpoint(trainer.save("x.pt"))
    assert saved["contract_fingerprint"] == trainer.contract.fingerprint
    assert saved["contract_fingerprint"] != Contract().fingerprint
    assert saved["contract"]["clearance_cap"]["d_stop_m"] == 0.15


def test_init_from_refuses_another_observation_size_or_robot(tmp_path: Path) -> None:
    with pytest.raises(TrainError, match="obs_dim=28"):
        Trainer(_config(tmp_path / "h", history=2, init_from=str(PRETRAINED)))
    # a cap run of another robot: the base contract differs, refused naming it
    cap = _config(
        tmp_path / "w",
        clearance_stop_m=0.15,
        clearance_slow_m=0.3,
        init_from=str(PRETRAINED),
    )
    trainer = Trainer(cap)
    assert trainer.contract is not None
    other = _config(tmp_path / "w2", clearance_stop_m=0.2, clearance_slow_m=0.4)
    other_trainer = Trainer(other)
    path = other_trainer.save("other.pt")
    # same base contract, other cap: a fine-tune start is allowed
    assert trainer._init_model(path) is not None
    checkpoint = read_checkpoint(path)
    checkpoint["contract"]["robot"]["name"] = "other_robot"
    torch.save(checkpoint, tmp_path / "robot.pt")
    with pytest.raises(MaplessRuntimeError, match=r"robot\.name"):
        trainer._init_model(tmp_path / "robot.pt")
