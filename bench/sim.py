"""``mapless bench sim``: simulator throughput in env-steps per second, and its ratio to IR-SIM.

Measures one env with the 360-beam TurtleBot3 LDS-01 and N batched envs with the training
sensor profile (``lds01_frontal``: the 181 frontal beams the contract uses) and with the full
LDS-01, with and without the training randomization preset. Actions are uniform random,
forward-biased (episodes end by collision, goal or timeout and autoreset; resets are
included in the time).

Peer: when IR-SIM (``pip install 'mapless[peers]'``, ir-sim 2.12) is installed, the same run
measures it on the paper room (same walls, boxes and pillars, a 360-beam LiDAR, random
actions, reset on collision, arrival or 300 steps) interleaved with mapless' one env (360
beams) and 1,024 batched envs (training sensor): ``--repeats`` rounds of the three, in this
process pinned to one CPU (as ``taskset -c CPU``), and reports the medians and the ratios.
Without IR-SIM it reports the absolute numbers and says that the peer is missing.
Writes JSON (``--out``) whose keys name their units.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from mapless.bench.machine import cpu_model

log = logging.getLogger(__name__)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default=None, help="write results as JSON here")
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--num-envs", type=int, default=256, help="batched envs")
    parser.add_argument("--seconds", type=float, default=3.0, help="time per measurement")
    parser.add_argument("--quick", action="store_true", help="short run (for tests)")
    parser.add_argument(
        "--repeats", type=int, default=5, help="interleaved rounds of the IR-SIM comparison"
    )
    parser.add_argument(
        "--peer-num-envs", type=int, default=1024, help="batched envs in the IR-SIM comparison"
    )
    parser.add_argument(
        "--cpu",
        type=int,
        default=None,
        help="pin this process to this CPU (default: the last one; -1: do not pin)",
    )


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


#: IR-SIM's version the ratios are defined against.
IRSIM_VERSION = "2.12.0"
#: Targets: mapless / IR-SIM env-steps per second, measured in the same run. Also reported
#: per CPU-second of this process (``ratio_to_irsim_cpu_time``), which other jobs on a shared
#: machine disturb far less than the wall clock.
RATIO_TARGETS = {"single_360": 15.0, "batched_training_1024": 200.0}


def irsim_world(path: Path, beams: int = 360) -> Path:
    """Write an IR-SIM world file of the paper room: its boxes as polygons, its pillars as
    circles, the walls as a closed line, a TurtleBot3-sized diff-drive robot with a LiDAR of
    ``beams`` beams over 360° (0.12–3.5 m), the paper's fixed start and goal."""
    import yaml  # an IR-SIM dependency

    from mapless.sim.scenarios import PAPER_FIXED_GOAL, PAPER_FIXED_START, paper_layout

    layout = paper_layout()
    xmin, ymin, xmax, ymax = layout.bounds
    obstacles: list[dict[str, Any]] = [
        {"shape": {"name": "polygon", "vertices": np.round(p, 6).tolist()}, "state": [0, 0, 0]}
        for p in layout.polygons[4:]  # the first four are the walls
    ]
    obstacles += [
        {"shape": {"name": "circle", "radius": float(r)}, "state": [float(x), float(y), 0.0]}
        for x, y, r in layout.circles
    ]
    ring = [[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax], [xmin, ymin]]
    obstacles.append({"shape": {"name": "linestring", "vertices": ring}, "state": [0, 0, 0]})
    world = {
        "world": {
            "width": xmax - xmin + 0.4,
            "height": ymax - ymin + 0.4,
            "offset": [xmin - 0.2, ymin - 0.2],
            "step_time": 0.2,
            "sample_time": 0.2,
            "collision_mode": "stop",
            "control_mode": "auto",
        },
        "robot": [
            {
                "kinematics": {"name": "diff"},
                "shape": {"name": "circle", "radius": 0.105},
                "state": list(PAPER_FIXED_START),
                "goal": [*PAPER_FIXED_GOAL, 0.0],
                "vel_max": [0.22, 2.84],
                "vel_min": [-0.22, -2.84],
                "sensors": [
                    {
                        "name": "lidar2d",
                        "range_min": 0.12,
                        "range_max": 3.5,
                        "angle_range": 2 * math.pi,
                        "number": beams,
                    }
                ],
            }
        ],
        "obstacle": obstacles,
    }
    path.write_text(yaml.safe_dump(world))
    return path


def irsim_version() -> str | None:
    """The installed IR-SIM version, or None."""
    try:
        from importlib.metadata import PackageNotFoundError, version

        return version("ir-sim")
    except PackageNotFoundError:
        return None


def _measure_irsim(world: Path, seconds: float) -> dict[str, Any]:
    """IR-SIM env-steps/s: step with a random (v, ω), read the scan, reset when done."""
    import irsim

    logging.getLogger("matplotlib").setLevel(logging.ERROR)
    env = irsim.make(str(world), headless=True, log_level="ERROR")
    rng = np.random.default_rng(0)
    actions = np.stack(
        [rng.uniform(-0.05, 0.22, 4096), rng.uniform(-2.8, 2.8, 4096)], axis=1
    ).reshape(4096, 2, 1)
    steps = episodes = k = 0
    beams = 0
    t0 = time.perf_counter()
    c0 = time.process_time()
    while time.perf_counter() - t0 < seconds:
        env.step(actions[steps % 4096])
        beams = len(env.get_lidar_scan()["ranges"])
        steps += 1
        k += 1
        if env.done() or k >= 300:
            env.reset()
            episodes += 1
            k = 0
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return {
        "beams": beams,
        "env_steps_per_s": round(steps / dt, 1),
        "env_steps_per_cpu_s": round(steps / cpu, 1),
        "mean_episode_length_steps": round(steps / max(episodes, 1), 1),
        "wall_s": round(dt, 2),
    }


def _median(values: list[float]) -> float:
    return float(np.median(np.asarray(values, dtype=np.float64)))


def compare_with_irsim(
    scenario: str, seconds: float, repeats: int, num_envs: int
) -> dict[str, Any]:
    """Interleaved rounds of mapless (1 env, 360 beams; ``num_envs`` batched, training sensor)
    and IR-SIM (1 env, 360 beams); medians and ratios. Without IR-SIM: mapless only."""
    import tempfile

    have = irsim_version()
    out: dict[str, Any] = {
        "peer": "IR-SIM",
        "peer_version": have,
        "peer_version_expected": IRSIM_VERSION,
        "repeats": repeats,
        "seconds_per_measurement": seconds,
        "actions": "uniform random; mapless wheel fractions in [-0.3, 1], IR-SIM v in "
        "[-0.05, 0.22] m/s and w in [-2.8, 2.8] rad/s; resets included",
        "ratio_targets": RATIO_TARGETS,
    }
    if have is None:
        out["peer_missing"] = (
            "IR-SIM is not installed (pip install 'mapless[peers]'): absolute numbers only"
        )
    names = ["mapless_single_360", "mapless_batched_training"]
    if have is not None:
        names.append("irsim_single_360")
    runs: dict[str, list[float]] = {k: [] for k in names}
    cpu_runs: dict[str, list[float]] = {k: [] for k in names}

    def record(name: str, result: dict[str, Any]) -> None:
        runs[name].append(result["env_steps_per_s"])
        cpu_runs[name].append(result["env_steps_per_cpu_s"])

    with tempfile.TemporaryDirectory() as tmp:
        world = irsim_world(Path(tmp) / "paper.yaml") if have is not None else None
        for _ in range(repeats):
            record("mapless_single_360", _measure_single(scenario, "lds01", seconds))
            if world is not None:
                record("irsim_single_360", _measure_irsim(world, seconds))
            batched = _measure_batched(scenario, "lds01_frontal", num_envs, seconds)
            record("mapless_batched_training", batched)
    out["batched_num_envs"] = num_envs
    batched_key = f"batched_training_{num_envs}"
    for label, data in (("env_steps_per_s", runs), ("env_steps_per_cpu_s", cpu_runs)):
        med = {k: round(_median(v), 1) for k, v in data.items()}
        out[f"runs_{label}"] = data
        out[f"median_{label}"] = med
        if have is None:
            continue
        peer = med["irsim_single_360"]
        ratios = {
            "single_360": round(med["mapless_single_360"] / peer, 2),
            batched_key: round(med["mapless_batched_training"] / peer, 2),
        }
        suffix = "" if label == "env_steps_per_s" else "_cpu_time"
        out[f"ratio_to_irsim{suffix}"] = ratios
        out[f"ratio_targets_met{suffix}"] = {
            k: bool(ratios[k] >= t) for k, t in RATIO_TARGETS.items() if k in ratios
        }
    return out


def kernel_first_call() -> dict[str, Any]:
    """Time of the raycast kernel's first call in this process (numba import + compile, or
    loading it from the on-disk cache) and whether it came from the cache."""
    from mapless.sim import kernels
    from mapless.sim.raycast import _beam_cos_sin

    if not kernels.use_numba():
        return {"kernel": "numpy (numba missing or MAPLESS_SIM_KERNEL=numpy)"}
    t0 = time.perf_counter()
    ck, sk = _beam_cos_sin(360, 2 * math.pi / 360)
    kernels.cast_rays_compiled(
        np.zeros((1, 2)), np.zeros(1), 360, 2 * math.pi / 360,
        np.zeros((1, 1, 4)), np.zeros((1, 1, 3)), ck, sk,
    )  # fmt: skip
    stats = kernels.cast_kernel().stats
    return {
        "kernel": "numba",
        "first_call_s": round(time.perf_counter() - t0, 3),
        "from_cache": sum(stats.cache_hits.values()) > 0,
    }


def pin(cpu: int | None) -> list[int]:
    """Pin this process to one CPU (default: the last allowed one; -1: leave it); the CPUs
    it may run on afterwards."""
    allowed = sorted(os.sched_getaffinity(0))
    if cpu != -1:
        os.sched_setaffinity(0, {allowed[-1] if cpu is None else cpu})
    return sorted(os.sched_getaffinity(0))


def summary_lines(results: dict[str, Any]) -> list[str]:
    """Human-readable lines of the peer comparison."""
    peer = results.get("peer_irsim", {})
    med = peer.get("median_env_steps_per_s", {})
    lines = [f"CPU {results['machine']['cpu_model']}, pinned to {results['machine']['cpus']}"]
    for key, value in med.items():
        lines.append(f"  {key}: {value:,.0f} env-steps/s (median of {peer['repeats']})")
    if "peer_missing" in peer:
        lines.append("  " + peer["peer_missing"])
    cpu = peer.get("ratio_to_irsim_cpu_time", {})
    for key, ratio in peer.get("ratio_to_irsim", {}).items():
        target = RATIO_TARGETS.get(key)
        met = (
            ""
            if target is None
            else f" (target >= {target:g}x: {'met' if ratio >= target else 'NOT met'})"
        )
        lines.append(f"  ratio {key}: {ratio:.1f}x{met}")
        if key in cpu:
            lines.append(f"  ratio {key} per CPU-second: {cpu[key]:.1f}x")
    return lines


def run(args: argparse.Namespace) -> int:
    cpus = pin(args.cpu)
    first = kernel_first_call()
    seconds = 0.3 if args.quick else args.seconds
    results = run_benchmark(args.scenario, args.num_envs, seconds, workers=not args.quick)
    results["machine"]["cpu_model"] = cpu_model()
    results["machine"]["cpus"] = cpus
    results["raycast_kernel"] = first
    results["peer_irsim"] = compare_with_irsim(
        args.scenario,
        seconds,
        1 if args.quick else args.repeats,
        args.num_envs if args.quick else args.peer_num_envs,
    )
    results["machine"]["loadavg_1min_at_end"] = round(os.getloadavg()[0], 2)
    text = json.dumps(results, indent=2)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    print(text)
    for line in summary_lines(results):
        print(line, file=sys.stderr)
    return 0
