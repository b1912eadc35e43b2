"""``mapless bench train``: training throughput and wall time to the test-accuracy target.

Throughput is environment steps per second of training *including* PPO updates (rollout +
update time; the periodic test episodes are excluded and reported separately). With
``--to-target`` the run continues until the test accuracy reaches ``--target`` (or
``--time-budget``) and reports the wall time to get there, evaluations included.
Results print as JSON and go to ``--out``; docs/benchmarks.md records them with the command.

``--peer sb3`` also measures Stable-Baselines3's PPO (the optional ``peers`` extra:
``stable-baselines3==2.9.2``) with the same PPO shape on the same simulator (``num_envs`` ×
``NavEnv`` in SB3's ``DummyVecEnv``, ``num_steps`` steps per env, ``update_epochs`` epochs,
minibatch ``batch_size / num_minibatches``; SB3's default 2×64 MLP, so compare with
``--arch vanilla``). Both run in this process pinned to one core, interleaved
(mapless, SB3, mapless, ...) ``--repeats`` times; the JSON gives both medians and the ratio.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

from mapless.bench.machine import cpu_model


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--recipe",
        default=None,
        help="benchmark a training recipe (mapless train --recipe; make train: transfer): its "
        "scenario, reward, randomization, sensor, sim workers and model unless given",
    )
    parser.add_argument(
        "--scenario", default=None, help="scenario (default paper, or the recipe's)"
    )
    parser.add_argument(
        "--arch",
        default=None,
        choices=("residual", "vanilla", "plain"),
        help="default residual, or the recipe's",
    )
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--updates", type=int, default=20, help="PPO updates for the throughput run (default 20)"
    )
    parser.add_argument(
        "--to-target", action="store_true", help="also train to --target and time it"
    )
    parser.add_argument("--target", type=float, default=0.8, help="test accuracy target")
    parser.add_argument(
        "--time-budget", type=float, default=1200.0, help="limit of the --to-target run (s)"
    )
    parser.add_argument(
        "--sensor",
        default=None,
        help="simulated LiDAR (default lds01, or the recipe's; lds01_frontal: faster)",
    )
    parser.add_argument(
        "--sim-workers",
        type=int,
        default=None,
        help="simulator worker processes (default 1, or the recipe's)",
    )
    parser.add_argument("--num-envs", type=int, default=None, help="override ppo.num_envs")
    parser.add_argument("--out", metavar="JSON", help="write the results here")
    parser.add_argument(
        "--config", metavar="JSON", help="training config to benchmark (default: the defaults)"
    )
    parser.add_argument(
        "--peer", choices=("sb3",), help="also measure SB3 PPO (peers extra) and the ratio"
    )
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats with --peer")
    parser.add_argument(
        "--peer-updates", type=int, default=2, help="PPO updates per SB3 repeat (default 2)"
    )
    parser.add_argument(
        "--profile",
        action="store_true",
        help="also time each phase of --updates iterations (pinned to one core, like --peer)",
    )
    parser.add_argument(
        "--profile-top", type=int, default=0, help="with --profile: cProfile's top N functions"
    )


def sb3_ppo(config: Any) -> tuple[Any, Any]:
    """SB3's PPO and its ``DummyVecEnv`` with ``config``'s PPO shape on its scenario."""
    try:
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import DummyVecEnv
    except ImportError as exc:
        raise SystemExit(
            "bench train --peer sb3 needs stable-baselines3: pip install 'mapless[peers]'"
        ) from exc
    from mapless.sim.env import make_env

    ppo = config.ppo
    env = DummyVecEnv(
        [lambda: make_env(config.scenario, sensor=config.sensor) for _ in range(ppo.num_envs)]
    )
    env.seed(config.seed)
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=ppo.num_steps,
        batch_size=ppo.batch_size // ppo.num_minibatches,
        n_epochs=ppo.update_epochs,
        learning_rate=ppo.learning_rate,
        device="cpu",
        seed=config.seed,
        verbose=0,
    )
    return model, env


def sb3_env_steps_per_s(config: Any, updates: int) -> tuple[float, float]:
    """SB3 PPO env-steps per second and per CPU-second (rollout + update) with ``config``'s
    PPO shape on its scenario."""
    model, env = sb3_ppo(config)
    steps = updates * config.ppo.batch_size
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=steps)
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    env.close()
    return float(steps / elapsed), float(steps / cpu)


def peer_comparison(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    """mapless vs SB3, interleaved, this process pinned to one core; medians and ratio."""
    import statistics

    from mapless.train.trainer import train

    pinned = _pin_one_core()
    ours: list[float] = []
    peer: list[float] = []
    ours_cpu: list[float] = []
    peer_cpu: list[float] = []
    for k in range(args.repeats):
        base = _config(args, tmp / f"peer-{k}", stop_at_target=False)
        config = _config(
            args,
            tmp / f"peer-{k}",
            stop_at_target=False,
            total_steps=args.updates * base.ppo.batch_size,
            eval_every=args.updates,
            eval_episodes=1,  # not timed; only the end-of-run test trial
            sim_workers=1,
        )
        result = train(config)
        ours.append(result.sps)
        ours_cpu.append(result.global_step / max(result.train_cpu_s, 1e-9))
        sps, cpu_sps = sb3_env_steps_per_s(config, args.peer_updates)
        peer.append(sps)
        peer_cpu.append(cpu_sps)
    mapless_sps, sb3_sps = statistics.median(ours), statistics.median(peer)
    mapless_cpu, sb3_cpu = statistics.median(ours_cpu), statistics.median(peer_cpu)
    return {
        "peer": "stable-baselines3 " + _version("stable-baselines3"),
        "pinned_cpu": pinned,
        "repeats": args.repeats,
        "mapless_env_steps_per_s": [round(v, 1) for v in ours],
        "sb3_env_steps_per_s": [round(v, 1) for v in peer],
        "mapless_median": round(mapless_sps, 1),
        "sb3_median": round(sb3_sps, 1),
        "ratio": round(mapless_sps / sb3_sps, 2),
        # Both sides run in this one pinned process, so CPU seconds are the same one core's;
        # per CPU-second is the figure that other agents' load on the core does not inflate.
        "mapless_env_steps_per_cpu_s": [round(v, 1) for v in ours_cpu],
        "sb3_env_steps_per_cpu_s": [round(v, 1) for v in peer_cpu],
        "ratio_per_cpu_s": round(mapless_cpu / sb3_cpu, 2),
    }


def _pin_one_core() -> list[int] | None:
    """Pin this process to its lowest allowed core and torch to one thread (both sides alike)."""
    import os

    import torch

    torch.set_num_threads(1)
    if not hasattr(os, "sched_setaffinity"):
        return None
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    return sorted(os.sched_getaffinity(0))


def phase_profile(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    """Per-phase wall times (and optionally cProfile) of mapless PPO at the benchmark's shape."""
    from mapless.bench.train_profile import phase_table, profile_iterations
    from mapless.train.trainer import Trainer

    pinned = _pin_one_core()
    config = _config(args, tmp / "profile", stop_at_target=False, eval_episodes=1, sim_workers=1)
    trainer = Trainer(config)
    try:
        profile = profile_iterations(trainer, args.updates, top=args.profile_top)
    finally:
        trainer.env.close()
        trainer.eval_env.close()
    profile["pinned_cpu"] = pinned
    profile["table"] = phase_table(profile).splitlines()
    if args.peer == "sb3":
        from mapless.bench.train_profile import profile_sb3

        model, env = sb3_ppo(config)
        try:
            peer = profile_sb3(model, args.peer_updates, config.ppo.batch_size)
        finally:
            env.close()
        peer["table"] = phase_table(peer).splitlines()
        profile["sb3"] = peer
    return profile


def _version(dist: str) -> str:
    from importlib.metadata import version

    return version(dist)


def _base_config(args: argparse.Namespace) -> Any:
    """The config the options apply to: ``--config``, else ``--recipe``, else the defaults."""
    from mapless.train.config import TrainConfig
    from mapless.train.recipes import recipe_config

    if args.config:
        return TrainConfig.load(args.config)
    return recipe_config(args.recipe) if args.recipe else TrainConfig()


def _config(args: argparse.Namespace, run_dir: Path, **overrides: Any) -> Any:
    import dataclasses

    base = _base_config(args)
    model = dataclasses.replace(base.model, arch=args.arch or base.model.arch)
    ppo = base.ppo
    if args.num_envs:
        ppo = dataclasses.replace(ppo, num_envs=args.num_envs)
    fields = dict(
        ppo=ppo,
        sensor=args.sensor or base.sensor,
        sim_workers=args.sim_workers or base.sim_workers,
        scenario=args.scenario or base.scenario,
        seed=args.seed,
        run_dir=str(run_dir),
        progress=False,
        tensorboard=False,
        final_eval_episodes=0,
        model=model,
    )
    fields.update(overrides)
    return dataclasses.replace(base, **fields)


def run(args: argparse.Namespace) -> int:
    import os

    from mapless.train.trainer import train

    chosen = _config(args, Path("unused"))
    results: dict[str, Any] = {
        "recipe": args.recipe,
        "scenario": chosen.scenario,
        "arch": chosen.model.arch,
        "sensor": chosen.sensor,
        "reward": chosen.reward,
        "domain_randomization": chosen.domain_randomization,
        "sim_workers": chosen.sim_workers,
        "machine": f"{platform.machine()}, {os.cpu_count()} cpus",
        "load_avg_at_start": os.getloadavg()[0],
        "cpu_model": cpu_model(),
    }
    with tempfile.TemporaryDirectory() as tmp:
        config = _config(args, Path(tmp) / "sps", stop_at_target=False)
        config = _config(
            args,
            Path(tmp) / "sps",
            stop_at_target=False,
            total_steps=args.updates * config.ppo.batch_size,
            eval_every=args.updates,
        )
        t0 = time.perf_counter()
        result = train(config)
        wall = time.perf_counter() - t0
        results["throughput"] = {
            "updates": result.updates,
            "env_steps": result.global_step,
            "num_envs": config.ppo.num_envs,
            "num_steps": config.ppo.num_steps,
            "env_steps_per_s_incl_updates": round(result.sps, 1),
            "train_time_s": round(result.train_time_s, 2),
            "wall_time_s_incl_setup_and_eval": round(wall, 2),
        }
        if args.to_target:
            config = _config(
                args,
                Path(tmp) / "target",
                stop_at_target=True,
                target_success=args.target,
                time_budget_s=args.time_budget,
            )
            result = train(config)
            results["to_target"] = {
                "target": args.target,
                "reached": result.reached_target,
                "wall_time_s": round(result.time_to_target_s, 1) if result.reached_target else None,
                "env_steps": result.steps_to_target if result.reached_target else None,
                "episodes": result.episodes_to_target if result.reached_target else None,
                "best_test_accuracy": result.best_success,
                "run_wall_time_s": round(result.wall_time_s, 1),
                "env_steps_per_s_incl_updates": round(result.sps, 1),
            }
        if args.profile:
            results["profile"] = phase_profile(args, Path(tmp))
        if args.peer:
            results["peer_comparison"] = peer_comparison(args, Path(tmp))
    results["load_avg_at_end"] = os.getloadavg()[0]
    text = json.dumps(results, indent=2)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    print(text)
    return 0
