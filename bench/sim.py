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
    c0 = time.process_time()
    while time.perf_counter() - t0 < seconds:
        for _ in range(200):
            _o, _r, te, tr, _i = env.step(actions[steps % 4096])
            steps += 1
            if te or tr:
                episodes += 1
                env.reset()
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return {
        "num_envs": 1,
        "sensor": sensor,
        "beams": env.sim.sensor.n_beams,
        "policy": "random",
        "env_steps_per_s": round(steps / dt, 1),
        "env_steps_per_cpu_s": round(steps / cpu, 1),
        "us_per_env_step": round(1e6 * dt / steps, 2),
        "mean_episode_length_steps": round(steps / max(episodes, 1), 1),
        "wall_s": round(dt, 2),
    }


def _contract_floor_us() -> float:
    """CPU µs per single-env step spent in the three contract calls alone (N = 1)."""
    from mapless.runtime.contract import (
        Contract,
        actions_to_commands,
        build_states,
        compute_sectors_batch,
    )
    from mapless.sim.sensors import LDS01

    contract = Contract()
    spec = contract.sector_spec(0.0)
    ranges = np.random.default_rng(0).uniform(0.2, 3.4, (1, 360)).astype(np.float32)
    action = np.array([[0.3, 0.5]])
    pose = np.zeros((1, 3))
    goal = np.ones((1, 2))
    n = 2000
    c0 = time.process_time()
    for _ in range(n):
        cmd = actions_to_commands(action, contract.robot)
        sec = compute_sectors_batch(
            ranges, LDS01.angle_min_rad, LDS01.angle_increment_rad, 0.12, 3.5, spec
        )
        build_states(sec.distances, pose, goal, cmd.action, contract)
    return round(1e6 * (time.process_time() - c0) / n, 1)


def _contract_one_row_us() -> float:
    """CPU µs per single-env step in the contract's per-scan calls, which the one-env simulator
    uses (``actions_to_commands`` on one action, ``sectors_from_ranges`` on one scan,
    ``build_state``; each equals its batch row exactly)."""
    from mapless.runtime.contract import (
        Contract,
        actions_to_commands,
        build_state,
        sector_layout,
        sectors_from_ranges,
    )
    from mapless.sim.sensors import LDS01

    contract = Contract()
    layout = sector_layout(LDS01.angle_min_rad, LDS01.angle_increment_rad, LDS01.n_beams, 0.0)
    ranges = np.random.default_rng(0).uniform(0.2, 3.4, 360).astype(np.float32)
    ranges[::7] = np.inf  # some "no return" beams, as in a room larger than the range
    action = np.array([0.3, 0.5])
    pose = np.zeros(3)
    goal = np.ones(2)
    n = 2000
    c0 = time.process_time()
    for _ in range(n):
        cmd = actions_to_commands(action, contract.robot)
        sec = sectors_from_ranges(ranges, layout, 0.12, 3.5, contract.max_range_m)
        build_state(sec.distances, pose, goal, cmd.action, contract)
    return round(1e6 * (time.process_time() - c0) / n, 1)


def _measure_batched(
    scenario: str,
    sensor: str,
    num_envs: int,
    seconds: float,
    policy: str = "random",
    num_workers: int = 1,
    **config: Any,
) -> dict[str, Any]:
    from mapless.sim.env import make_vec_env
    from mapless.sim.policies import goal_seeking_policy

    env = make_vec_env(
        scenario, num_envs=num_envs, sensor=sensor, num_workers=num_workers, **config
    )
    try:
        rng = np.random.default_rng(0)
        obs, _ = env.reset(seed=0)
        actions = rng.uniform(-0.3, 1.0, size=(64, num_envs, 2)).astype(np.float32)
        heuristic = goal_seeking_policy()

        def act(k: int, obs: np.ndarray) -> np.ndarray:
            return heuristic(obs) if policy == "heuristic" else actions[k % 64]

        for k in range(20):
            obs, *_ = env.step(act(k, obs))
        calls = finished = goals = 0
        t0 = time.perf_counter()
        c0 = time.process_time()
        while time.perf_counter() - t0 < seconds:
            for _ in range(10):
                obs, _r, te, tr, info = env.step(act(calls, obs))
                finished += int(np.count_nonzero(te | tr))
                goals += int(np.count_nonzero(info["episode_outcome"] == 1))
                calls += 1
        dt = time.perf_counter() - t0
        cpu = time.process_time() - c0
    finally:
        env.close()
    steps = calls * num_envs
    out = {
        "num_envs": num_envs,
        "num_workers": num_workers,
        "sensor": sensor,
        "beams": env.sim.sensor.n_beams,
        "policy": policy,
        "randomization": config.get("randomization", "off"),
        "env_steps_per_s": round(steps / dt, 1),
        "us_per_env_step": round(1e6 * dt / steps, 2),
        "mean_episode_length_steps": round(steps / max(finished, 1), 1),
        "goal_fraction_of_episodes": round(goals / max(finished, 1), 3),
        "wall_s": round(dt, 2),
    }
    if num_workers == 1:
        out["env_steps_per_cpu_s"] = round(steps / cpu, 1)
    return out


def run_benchmark(
    scenario: str = "paper", num_envs: int = 256, seconds: float = 3.0, workers: bool = True
) -> dict[str, Any]:
    """All measurements as one JSON-serializable dict."""
    results: dict[str, Any] = {
        "benchmark": "mapless bench sim",
        "scenario": scenario,
        "policies": {
            "random": "uniform random wheel fractions in [-0.3, 1] (short episodes, many resets)",
            "heuristic": "mapless.sim.policies.goal_seeking_policy (navigating episodes)",
        },
        "note": "resets (autoreset) are included in every timing",
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "loadavg_1min_at_start": round(os.getloadavg()[0], 2),
        },
    }
    training: dict[str, Any] = {"sensor": "lds01_frontal"}
    results["single_lds01_360"] = _measure_single(scenario, "lds01", seconds)
    results["single_lds01_frontal_181"] = _measure_single(scenario, "lds01_frontal", seconds)
    # the batched contract calls at N = 1 (what a one-env step used to make) ...
    results["single_contract_calls_cpu_us_per_step"] = _contract_floor_us()
    # ... and the per-scan calls the one-env simulator makes now
    results["single_contract_one_row_calls_cpu_us_per_step"] = _contract_one_row_us()
    results["batched_training_random"] = _measure_batched(
        scenario, num_envs=num_envs, seconds=seconds, **training
    )
    results["batched_training_heuristic"] = _measure_batched(
        scenario, num_envs=num_envs, seconds=seconds, policy="heuristic", **training
    )
    results["batched_training_heuristic_randomized"] = _measure_batched(
        scenario,
        num_envs=num_envs,
        seconds=seconds,
        policy="heuristic",
        randomization="training",
        **training,
    )
    if workers:
        results["batched_training_heuristic_2_workers"] = _measure_batched(
            scenario,
            num_envs=num_envs,
            seconds=seconds,
            policy="heuristic",
            num_workers=2,
            **training,
        )
    results["batched_lds01_360_heuristic"] = _measure_batched(
        scenario, "lds01", num_envs, seconds, policy="heuristic"
    )
    if workers:  # full runs only: how throughput scales with the batch size
        results["batched_training_heuristic_by_num_envs"] = {
            str(n): _measure_batched(
                scenario, num_envs=n, seconds=seconds, policy="heuristic", **training
            )["env_steps_per_s"]
            for n in (64, 1024)
        }
    results["machine"]["loadavg_1min_at_end"] = round(os.getloadavg()[0], 2)
    results["targets_env_steps_per_s"] = {"batched_training": 50_000, "single_360_beams": 5_000}
    return results


def run(args: argparse.Namespace) -> int:
    seconds = 0.3 if args.quick else args.seconds
    results = run_benchmark(args.scenario, args.num_envs, seconds, workers=not args.quick)
    text = json.dumps(results, indent=2)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    print(text)
    return 0
