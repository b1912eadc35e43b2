"""``mapless bench sim``: simulator throughput in env-steps per second.

Measures one env with the 360-beam TurtleBot3 LDS-01 and N batched envs with the training
sensor profile (``lds01_frontal``: the 181 frontal beams the contract uses) and with the full
LDS-01, with and without the training randomization preset. Actions are uniform random,
forward-biased (episodes end by collision, goal or timeout and autoreset; resets are
included in the time). Writes JSON (``--out``) whose keys name their units.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default=None, help="write results as JSON here")
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--num-envs", type=int, default=256, help="batched envs")
    parser.add_argument("--seconds", type=float, default=3.0, help="time per measurement")
    parser.add_argument("--quick", action="store_true", help="short run (for tests)")


def _measure_single(scenario: str, sensor: str, seconds: float, **config: Any) -> dict[str, Any]:
    from mapless.sim.env import make_env

    env = make_env(scenario, sensor=sensor, **config)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    actions = rng.uniform(-0.3, 1.0, size=(4096, 2)).astype(np.float32)
    for k in range(50):
        _o, _r, te, tr, _i = env.step(actions[k])
        if te or tr:
            env.reset()
    steps = episodes = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(200):
            _o, _r, te, tr, _i = env.step(actions[steps % 4096])
            steps += 1
            if te or tr:
                episodes += 1
                env.reset()
    dt = time.perf_counter() - t0
    return {
        "num_envs": 1,
        "sensor": sensor,
        "beams": env.sim.sensor.n_beams,
        "env_steps_per_s": round(steps / dt, 1),
        "us_per_env_step": round(1e6 * dt / steps, 2),
        "mean_episode_length_steps": round(steps / max(episodes, 1), 1),
        "wall_s": round(dt, 2),
    }


def _measure_batched(
    scenario: str, sensor: str, num_envs: int, seconds: float, **config: Any
) -> dict[str, Any]:
    from mapless.sim.env import make_vec_env

    env = make_vec_env(scenario, num_envs=num_envs, sensor=sensor, **config)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    actions = rng.uniform(-0.3, 1.0, size=(64, num_envs, 2)).astype(np.float32)
    for k in range(20):
        env.step(actions[k % 64])
    calls = finished = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(10):
            _o, _r, te, tr, _i = env.step(actions[calls % 64])
            finished += int(np.count_nonzero(te | tr))
            calls += 1
    dt = time.perf_counter() - t0
    steps = calls * num_envs
    return {
        "num_envs": num_envs,
        "sensor": sensor,
        "beams": env.sim.sensor.n_beams,
        "randomization": config.get("randomization", "off"),
        "env_steps_per_s": round(steps / dt, 1),
        "us_per_env_step": round(1e6 * dt / steps, 2),
        "mean_episode_length_steps": round(steps / max(finished, 1), 1),
        "wall_s": round(dt, 2),
    }


def run_benchmark(
    scenario: str = "paper", num_envs: int = 256, seconds: float = 3.0
) -> dict[str, Any]:
    """All measurements as one JSON-serializable dict."""
    results: dict[str, Any] = {
        "benchmark": "mapless bench sim",
        "scenario": scenario,
        "policy": "uniform random actions in [-0.3, 1] per wheel (resets included)",
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "loadavg_1min_at_start": round(os.getloadavg()[0], 2),
        },
    }
    results["single_lds01_360"] = _measure_single(scenario, "lds01", seconds)
    results["single_lds01_frontal_181"] = _measure_single(scenario, "lds01_frontal", seconds)
    results["batched_training_frontal_181"] = _measure_batched(
        scenario, "lds01_frontal", num_envs, seconds
    )
    results["batched_training_frontal_181_randomized"] = _measure_batched(
        scenario, "lds01_frontal", num_envs, seconds, randomization="training"
    )
    results["batched_lds01_360"] = _measure_batched(scenario, "lds01", num_envs, seconds)
    results["machine"]["loadavg_1min_at_end"] = round(os.getloadavg()[0], 2)
    results["targets_env_steps_per_s"] = {"batched_training": 50_000, "single_360_beams": 5_000}
    return results


def run(args: argparse.Namespace) -> int:
    seconds = 0.3 if args.quick else args.seconds
    results = run_benchmark(args.scenario, args.num_envs, seconds)
    text = json.dumps(results, indent=2)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    print(text)
    return 0
