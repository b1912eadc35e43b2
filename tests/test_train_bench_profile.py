"""``mapless bench train --profile``: the per-phase split of PPO iterations adds up."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from mapless.bench import train as bench
from mapless.bench.train_profile import PHASES, PhaseTimer


def test_phase_timer_accumulates_wall_and_cpu() -> None:
    timer = PhaseTimer()
    busy = timer.wrap("busy", lambda n: sum(i * i for i in range(n)))
    assert busy(20_000) == sum(i * i for i in range(20_000))
    busy(20_000)
    assert timer.wall["busy"] > 0.0 and timer.cpu["busy"] > 0.0
    assert set(timer.wall) == {"busy"}


def test_bench_train_profile_splits_the_iteration(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    bench.configure(parser)
    argv = ["--scenario", "toy", "--arch", "vanilla", "--updates", "3", "--num-envs", "4"]
    args = parser.parse_args([*argv, "--profile", "--profile-top", "5"])
    args.out = str(tmp_path / "b.json")
    assert bench.run(args) == 0
    profile = json.loads((tmp_path / "b.json").read_text())["profile"]
    assert profile["updates"] == 3 and len(profile["pinned_cpu"]) == 1
    cpu = profile["cpu_ms_per_iteration"]
    assert set(cpu) == set(PHASES)
    # every timed phase ran; the shares of the iteration's CPU time add up to one
    for phase in ("env_step", "policy_rollout", "gae", "update"):
        assert cpu[phase] > 0.0, phase
    assert sum(profile["cpu_share"].values()) == pytest.approx(1.0, abs=1e-3)
    assert profile["env_steps_per_cpu_s"] > 0 and profile["env_steps_per_s"] > 0
    assert any("ppo.py" in line for line in profile["cprofile_tottime"])
    assert (
        profile["table"][0].startswith("| phase |") and len(profile["table"]) == 2 + len(PHASES) + 1
    )


def test_bench_train_profile_splits_sb3_alike(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3", reason="the optional peers extra is not installed")
    pytest.importorskip("mapless.sim.env")
    parser = argparse.ArgumentParser()
    bench.configure(parser)
    argv = ["--scenario", "paper", "--arch", "vanilla", "--updates", "2", "--num-envs", "4"]
    argv += ["--profile", "--peer-updates", "2"]
    args = parser.parse_args(argv)
    args.peer, args.out = "sb3", None
    profile = bench.phase_profile(args, tmp_path)
    sb3 = profile["sb3"]
    assert sb3["updates"] == 2 and sb3["batch_size"] == 4 * 64
    for phase in ("env_step", "rollout_other", "update"):
        assert sb3["cpu_ms_per_iteration"][phase] > 0.0, phase
    assert sb3["cpu_ms_per_iteration"]["policy_rollout"] == 0.0  # inside SB3's rollout_other
    assert sum(sb3["cpu_share"].values()) == pytest.approx(1.0, abs=1e-3)
