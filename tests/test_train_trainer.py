"""mapless.train.trainer / config / cli on the toy env: determinism, resume, config, logs."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import pytest
import torch

from mapless.train import trainer as trainer_module
from mapless.train.checkpoint import load_checkpoint
from mapless.train.cli import configure, run
from mapless.train.config import TrainConfig, add_config_arguments, config_from_args
from mapless.train.errors import TrainError
from mapless.train.models import ModelConfig
from mapless.train.ppo import PPOConfig
from mapless.train.trainer import LAST, Trainer, train


def _config(run_dir: Path, **kwargs: object) -> TrainConfig:
    base = dict(
        scenario="toy",
        seed=3,
        total_steps=8 * 32 * 8,
        eval_every=2,
        eval_episodes=10,
        stop_at_target=False,
        final_eval_episodes=0,
        run_dir=str(run_dir),
        progress=False,
        tensorboard=False,
        model=ModelConfig(arch="residual", width=16, depth=1, init_log_std=0.0),
        ppo=PPOConfig(num_envs=8, num_steps=32, learning_rate=3e-3),
    )
    base.update(kwargs)
    return TrainConfig(**base)  # type: ignore[arg-type]


def _weights(path: Path) -> dict[str, torch.Tensor]:
    model, _ = load_checkpoint(path)
    return model.state_dict()


def _assert_same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_same_seed_same_weights_other_seed_differs(tmp_path: Path) -> None:
    r1 = train(_config(tmp_path / "a"))
    r2 = train(_config(tmp_path / "b"))
    r3 = train(_config(tmp_path / "c", seed=4))
    wa, wb, wc = (_weights(tmp_path / d / LAST) for d in "abc")
    _assert_same(wa, wb)
    assert not torch.equal(wa["actor.0.weight"], wc["actor.0.weight"])
    assert r1.global_step == r2.global_step and r1.evals == [
        {**e, "wall_time_s": r1.evals[i]["wall_time_s"]} for i, e in enumerate(r2.evals)
    ]
    assert r3.updates == 8


def test_resume_after_kill_equals_uninterrupted_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    train(_config(tmp_path / "full"))
    original_save = Trainer.save
    calls = {"last": 0}

    def killing_save(self: Trainer, name: str) -> Path:
        path = original_save(self, name)
        if name == LAST:
            calls["last"] += 1
            if calls["last"] == 2:
                raise KeyboardInterrupt  # killed right after the second segment's checkpoint
        return path

    monkeypatch.setattr(trainer_module.Trainer, "save", killing_save)
    with pytest.raises(KeyboardInterrupt):
        train(_config(tmp_path / "killed"))
    monkeypatch.setattr(trainer_module.Trainer, "save", original_save)
    progress = trainer_module.checkpoint_progress(tmp_path / "killed" / LAST)
    assert progress["update"] == 4
    # a partial third segment's rows that reached the CSVs before the kill are cut on resume
    result = train(_config(tmp_path / "killed"), resume=True)
    assert result.updates == 8
    _assert_same(_weights(tmp_path / "full" / LAST), _weights(tmp_path / "killed" / LAST))
    full_rows = (tmp_path / "full" / "episodes.csv").read_text()
    assert (tmp_path / "killed" / "episodes.csv").read_text() == full_rows
    with (tmp_path / "killed" / "evals.csv").open() as fh:
        assert [int(r["trial"]) for r in csv.DictReader(fh)] == [1, 2, 3, 4]


def test_stops_at_target_and_writes_artifacts(tmp_path: Path) -> None:
    config = _config(
        tmp_path / "run", stop_at_target=True, total_steps=200_000, final_eval_episodes=30
    )
    result = train(config)
    assert result.stopped == "target" and result.reached_target
    assert result.global_step < 200_000
    assert result.evals[-1]["success_rate"] >= 0.8
    assert result.final_eval is not None
    assert result.final_eval["results"]["toy"]["success_rate"] >= 0.8
    run_dir = tmp_path / "run"
    for name in (
        "config.json",
        "last.pt",
        "best.pt",
        "metrics.csv",
        "episodes.csv",
        "evals.csv",
        "summary.json",
        "final_eval.json",
    ):
        assert (run_dir / name).is_file(), name
    saved = TrainConfig.load(run_dir / "config.json")
    assert saved.model.obs_dim == 2 and saved.model.action_dim == 1  # resolved from the env
    assert saved.seed == 3
    with (run_dir / "metrics.csv").open() as fh:
        row = next(csv.DictReader(fh))
    for key in (
        "policy_loss",
        "value_loss",
        "entropy",
        "approx_kl",
        "clipfrac",
        "explained_variance",
        "sps",
    ):
        assert key in row


def test_time_budget_stops(tmp_path: Path) -> None:
    result = train(_config(tmp_path / "t", time_budget_s=1e-6, total_steps=10**7))
    assert result.stopped == "time" and result.updates == 2


def test_config_cli_options_and_round_trip(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    add_config_arguments(parser)
    args = parser.parse_args(
        [
            "--arch",
            "vanilla",
            "--num-envs",
            "4",
            "--target-kl",
            "0.02",
            "--no-stop-at-target",
            "--seed",
            "9",
            "--learning-rate",
            "1e-3",
        ]
    )
    config = config_from_args(args)
    assert config.model.arch == "vanilla" and config.ppo.num_envs == 4
    assert config.ppo.target_kl == 0.02 and config.stop_at_target is False
    assert config.seed == 9 and config.ppo.learning_rate == 1e-3
    assert config.scenario == TrainConfig().scenario
    path = config.save(tmp_path / "c.json")
    assert TrainConfig.load(path) == config
    help_text = parser.format_help()
    assert "surrogate clipping" in help_text and "--eval-every" in help_text
    with pytest.raises(TrainError, match="unknown"):
        TrainConfig.from_dict({"nope": 1})
    with pytest.raises(TrainError, match="arch"):
        config_from_args(parser.parse_args(["--arch", "cnn"]))


def test_cli_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    configure(parser)
    args = parser.parse_args(
        [
            "--scenario",
            "toy",
            "--run-dir",
            str(tmp_path / "cli"),
            "--total-steps",
            "600",
            "--num-envs",
            "4",
            "--num-steps",
            "32",
            "--eval-every",
            "1",
            "--eval-episodes",
            "4",
            "--final-eval-episodes",
            "0",
            "--no-progress",
            "--no-tensorboard",
            "--no-stop-at-target",
        ]
    )
    assert run(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["global_step"] >= 600 and summary["stopped"] == "steps"


def test_init_from_checkpoint(tmp_path: Path) -> None:
    train(_config(tmp_path / "a", total_steps=512))
    trainer = Trainer(_config(tmp_path / "b", init_from=str(tmp_path / "a" / LAST)))
    _assert_same(trainer.model.state_dict(), _weights(tmp_path / "a" / LAST))
    with pytest.raises(TrainError, match="differs"):
        Trainer(
            _config(
                tmp_path / "c",
                init_from=str(tmp_path / "a" / LAST),
                model=ModelConfig(arch="vanilla"),
            )
        )
