"""``mapless bench train``: training throughput and wall time to the test-accuracy target.

Throughput is environment steps per second of training *including* PPO updates (rollout +
update time; the periodic test episodes are excluded and reported separately). With
``--to-target`` the run continues until the test accuracy reaches ``--target`` (or
``--time-budget``) and reports the wall time to get there, evaluations included.
Results print as JSON and go to ``--out``; docs/benchmarks.md records them with the command.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path
from typing import Any


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="paper", help="scenario (default paper)")
    parser.add_argument("--arch", default="residual", choices=("residual", "vanilla", "plain"))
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
    parser.add_argument("--sensor", default="lds01", help="simulated LiDAR (lds01_frontal: faster)")
    parser.add_argument("--sim-workers", type=int, default=1, help="simulator worker processes")
    parser.add_argument("--num-envs", type=int, default=None, help="override ppo.num_envs")
    parser.add_argument("--out", metavar="JSON", help="write the results here")
    parser.add_argument(
        "--config", metavar="JSON", help="training config to benchmark (default: the defaults)"
    )


def _config(args: argparse.Namespace, run_dir: Path, **overrides: Any) -> Any:
    import dataclasses

    from mapless.train.config import TrainConfig

    base = TrainConfig.load(args.config) if args.config else TrainConfig()
    model = dataclasses.replace(base.model, arch=args.arch)
    ppo = base.ppo
    if args.num_envs:
        ppo = dataclasses.replace(ppo, num_envs=args.num_envs)
    fields = dict(
        ppo=ppo,
        sensor=args.sensor,
        sim_workers=args.sim_workers,
        scenario=args.scenario,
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

    results: dict[str, Any] = {
        "scenario": args.scenario,
        "arch": args.arch,
        "sensor": args.sensor,
        "sim_workers": args.sim_workers,
        "machine": f"{platform.machine()}, {os.cpu_count()} cpus",
        "load_avg_at_start": os.getloadavg()[0],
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
    results["load_avg_at_end"] = os.getloadavg()[0]
    text = json.dumps(results, indent=2)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    print(text)
    return 0
