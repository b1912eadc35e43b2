"""mapless.train.experiment (table, figures, results.md), eval CLI and bench on the toy env."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from mapless.bench import train as bench
from mapless.train import eval_cli, experiment
from mapless.train.experiment import (
    BEGIN,
    END,
    load_run,
    moving_average,
    plot_curves,
    table_rows,
    update_results_md,
)


def _fake_run(root: Path, arch: str, seed: int, to_target: int, accs: list[float]) -> Path:
    d = root / f"{arch}-s{seed}"
    d.mkdir(parents=True)
    summary = {
        "episodes_to_target": to_target,
        "time_to_target_s": 10.0 * seed,
        "steps_to_target": 1000 * seed,
    }
    (d / "summary.json").write_text(json.dumps(summary))
    rows = ["episode,global_step,update,return,length,outcome"]
    rows += [f"{i + 1},{i * 10},1,{float(i)},{10 + seed},1" for i in range(60)]
    (d / "episodes.csv").write_text("\n".join(rows) + "\n")
    evals = ["trial,success_rate"] + [f"{i + 1},{a}" for i, a in enumerate(accs)]
    (d / "evals.csv").write_text("\n".join(evals) + "\n")
    return d


def test_moving_average_latest_50() -> None:
    x = list(range(100))
    m = moving_average([float(v) for v in x], 50)
    assert m[0] == 0.0 and m[1] == 0.5
    assert m[99] == pytest.approx(np.mean(x[50:]))


def test_table_figures_and_results_md(tmp_path: Path) -> None:
    runs = [
        load_run(_fake_run(tmp_path, "vanilla", 1, 100, [0.0, 0.5, 0.9]), "vanilla", 1),
        load_run(_fake_run(tmp_path, "vanilla", 2, -1, [0.0, 0.2]), "vanilla", 2),
        load_run(_fake_run(tmp_path, "residual", 1, 50, [0.1, 0.9]), "residual", 1),
        load_run(_fake_run(tmp_path, "residual", 2, 70, [0.3, 0.8]), "residual", 2),
    ]
    rows = table_rows(runs)
    mean, _std, n = rows["vanilla"]["episodes_to_80"]
    assert (mean, n) == (100.0, 1)  # a run that never reached 80% is not averaged in
    assert rows["residual"]["episodes_to_80"][:2] == (60.0, pytest.approx(math.sqrt(200)))
    assert rows["residual"]["test_accuracy"][0] == pytest.approx((0.5 + 0.55) / 2)
    assert rows["vanilla"]["steps_per_episode"][0] == pytest.approx(11.5)
    assert rows["vanilla"]["reward_per_episode"][0] == pytest.approx(29.5)
    figs = plot_curves(runs, tmp_path / "figs")
    for f in figs:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 5000
    docs = tmp_path / "docs" / "results.md"
    docs.parent.mkdir()
    docs.write_text("# Results\n\n## Shipped policy\n\nkeep me\n")
    settings = {
        "command": "x",
        "scenario": "paper",
        "seeds": 2,
        "budget": "b",
        "eval_every": 5,
        "date": "d",
        "reward": "shaped",
        "verdict": experiment.verdict(runs),
    }
    section = experiment.results_section(runs, figs, docs.parent, settings)
    assert "795" in section and "73.12" in section and "1/2 seeds reached 80%" in section
    update_results_md(docs, section)
    update_results_md(docs, section)  # idempotent: replaces its own section
    text = docs.read_text()
    assert text.count(BEGIN) == 1 and text.count(END) == 1 and "keep me" in text
    assert "../figs/fig5_reward.png" in text
    # another sensor's experiment gets its own section; the default one stays
    paper30 = experiment.results_section(runs, figs, docs.parent, {**settings, "sensor": "paper30"})
    begin30, end30 = experiment.section_markers("paper30")
    assert paper30.startswith(begin30) and "`paper30`" in paper30
    update_results_md(docs, paper30, "paper30")
    update_results_md(docs, paper30, "paper30")
    text = docs.read_text()
    assert text.count(BEGIN) == 1 and text.count(begin30) == 1 and text.count(end30) == 1
    assert text.index(END) < text.index(begin30) and "keep me" in text


def test_eval_cli_and_bench_on_toy(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from mapless.train.config import TrainConfig
    from mapless.train.models import ModelConfig
    from mapless.train.ppo import PPOConfig
    from mapless.train.trainer import train

    train(
        TrainConfig(
            scenario="toy",
            total_steps=2000,
            eval_every=2,
            eval_episodes=5,
            final_eval_episodes=0,
            run_dir=str(tmp_path / "r"),
            progress=False,
            tensorboard=False,
            model=ModelConfig(arch="vanilla"),
            ppo=PPOConfig(num_envs=4, num_steps=32),
        )
    )
    parser = argparse.ArgumentParser()
    eval_cli.configure(parser)
    out = tmp_path / "eval.json"
    args = parser.parse_args(
        [
            str(tmp_path / "r" / "best.pt"),
            "--scenario",
            "toy",
            "--episodes",
            "12",
            "--seed",
            "5",
            "--out",
            str(out),
        ]
    )
    assert eval_cli.run(args) == 0
    report = json.loads(out.read_text())
    assert report["episodes"] == 12
    rates = report["success_rate"] + report["collision_rate"] + report["timeout_rate"]
    assert rates == pytest.approx(1.0)
    assert report["policy"]["kind"] == "checkpoint"
    # the same seeds give the same figures
    assert eval_cli.run(args) == 0
    assert json.loads(out.read_text())["mean_return"] == report["mean_return"]
    assert "toy" in capsys.readouterr().out

    parser = argparse.ArgumentParser()
    bench.configure(parser)
    args = parser.parse_args(
        ["--scenario", "toy", "--updates", "2", "--out", str(tmp_path / "b.json")]
    )
    assert bench.run(args) == 0
    result = json.loads((tmp_path / "b.json").read_text())
    assert result["throughput"]["updates"] == 2
    assert result["throughput"]["env_steps_per_s_incl_updates"] > 0


def test_experiment_runs_subprocesses_and_writes_report(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    experiment.configure(parser)
    docs = tmp_path / "docs" / "results.md"
    args = parser.parse_args(
        ["paper", "--scenario", "toy", "--seeds", "1", "--total-steps", "1500",
         "--time-budget", "60", "--eval-every", "2", "--jobs", "2",
         "--out-dir", str(tmp_path / "runs"), "--docs", str(docs),
         "--figures", str(tmp_path / "docs" / "figures")]
    )  # fmt: skip
    assert experiment.run(args) == 0
    text = docs.read_text()
    assert "| **vanilla**" in text and "| **residual**" in text
    assert (tmp_path / "docs" / "figures" / "fig6_accuracy.png").is_file()
    assert (tmp_path / "runs" / "residual-s1" / "summary.json").is_file()


def test_bench_train_peer_sb3_reports_ratio(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3", reason="the optional peers extra is not installed")
    pytest.importorskip("mapless.sim.env")
    parser = argparse.ArgumentParser()
    bench.configure(parser)
    argv = ["--scenario", "paper", "--arch", "vanilla", "--updates", "1", "--num-envs", "4"]
    argv += ["--peer", "sb3", "--repeats", "2", "--peer-updates", "1"]
    args = parser.parse_args([*argv, "--out", str(tmp_path / "b.json")])
    assert bench.run(args) == 0
    peer = json.loads((tmp_path / "b.json").read_text())["peer_comparison"]
    assert len(peer["mapless_env_steps_per_s"]) == len(peer["sb3_env_steps_per_s"]) == 2
    assert peer["ratio"] == pytest.approx(peer["mapless_median"] / peer["sb3_median"], rel=1e-2)
    assert peer["peer"].startswith("stable-baselines3 2.9") and len(peer["pinned_cpu"]) == 1
    assert len(peer["sb3_env_steps_per_cpu_s"]) == 2 and peer["ratio_per_cpu_s"] > 0
