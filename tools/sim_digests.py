"""Digests of simulator trajectories, to check that a speed change is behaviour-neutral.

For each configuration, SHA-256 (first 16 hex digits) of every observation, reward and flag of
a seeded single env (``NavEnv``, 150 random steps with resets) and of 6 batched envs
(``NavVecEnv``); ``--big`` adds the ``make train`` recipe's simulator at 64 envs with and
without the worker process. Digests are bit-exact, so compare them only on the same machine::

    .venv/bin/python tools/sim_digests.py --out before.json      # on the old code
    .venv/bin/python tools/sim_digests.py --compare before.json  # new code: exit 1 on a change
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

MAPS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "maps"
TRANSFER = {
    "scenario": "procedural",
    "reward": "geodesic",
    "sensor": "lds01_frontal",
    "randomization": "training",
}
CONFIGS: list[dict[str, Any]] = [
    {"scenario": "paper"},
    {"scenario": "paper", "sensor": "lds01_frontal"},
    {"scenario": "paper", "sensor": "generic_180"},
    {"scenario": "paper", "randomization": "training"},
    {"scenario": "paper", "moving_obstacles": 2},
    {"scenario": "paper", "fixed_start_goal": True},
    {"scenario": "paper", "reward": "paper"},
    {"scenario": "easy"},
    {"scenario": "easy", "randomization": "training"},
    {"scenario": "procedural"},
    {"scenario": "procedural", "randomization": "training", "moving_obstacles": 2},
    {"scenario": "procedural", "episodes_per_layout": 3},
    {"scenario": "procedural", "split": "test"},
    {"scenario": "procedural", "layout_seed": 5},
    {"scenario": "map", "map_yaml": "turtlebot3_world/map.yaml"},
    {"scenario": "map", "map_yaml": "turtlebot3_world/map.yaml", "randomization": "training"},
    {"scenario": "paper", "substeps": 8},
    {"scenario": "paper", "max_path_ratio": 1.2},
    {"scenario": "paper", "min_goal_distance_m": 0.5, "max_goal_distance_m": 2.0},
    {"scenario": "easy", "moving_obstacles": 1},
    {"scenario": "paper", "robot": "turtlebot3_waffle_pi"},
    {"scenario": "procedural", "sensor": "lds01_frontal", "randomization": "training"},
    {"scenario": "paper", "sensor": "lds01_frontal", "randomization": "training"},
    {"scenario": "map", "map_yaml": "nav2/warehouse.yaml", "moving_obstacles": 1},
    TRANSFER,
    {"scenario": "procedural", "reward": "geodesic_safe", "sensor": "lds01_frontal"},
    {"scenario": "paper", "reward": "geodesic"},
    {**TRANSFER, "episodes_per_layout": 2},
    {**TRANSFER, "hard_goal_fraction": 0.4},
    {"scenario": "procedural", "reward": "geodesic_safe", "hard_goal_fraction": 0.8},
]


def _options(cfg: dict[str, Any]) -> dict[str, Any]:
    if "map_yaml" in cfg:
        return {**cfg, "map_yaml": str(MAPS / cfg["map_yaml"])}
    return cfg


def digest_vec(cfg: dict[str, Any], n: int = 6, steps: int = 150) -> str:
    from mapless.sim.env import make_vec_env

    h = hashlib.sha256()
    rng = np.random.default_rng(7)
    env = make_vec_env(num_envs=n, **_options(cfg))
    try:
        obs, _info = env.reset(seed=11)
        h.update(obs.tobytes())
        for _ in range(steps):
            obs, r, te, tr, info = env.step(rng.uniform(-0.3, 1.0, (n, 2)).astype(np.float32))
            for a in (obs, r, te, tr, info["episode_outcome"], info["goal_distance"]):
                h.update(np.ascontiguousarray(a).tobytes())
    finally:
        env.close()
    return h.hexdigest()[:16]


def digest_single(cfg: dict[str, Any], steps: int = 150) -> str:
    from mapless.sim.env import make_env

    h = hashlib.sha256()
    rng = np.random.default_rng(7)
    env = make_env(**_options(cfg))
    obs, _info = env.reset(seed=11)
    h.update(obs.tobytes())
    for _ in range(steps):
        obs, r, te, tr, info = env.step(rng.uniform(-0.3, 1.0, 2).astype(np.float32))
        h.update(obs.tobytes())
        h.update(np.float64(r).tobytes())
        h.update(bytes([te, tr]))
        h.update(json.dumps(info, sort_keys=True).encode())
        if te or tr:
            obs, _info = env.reset()
            h.update(obs.tobytes())
    return h.hexdigest()[:16]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="write the digests here (JSON)")
    parser.add_argument("--compare", help="digests to compare with (JSON); exit 1 on a change")
    parser.add_argument("--big", action="store_true", help="also the recipe's 64 envs")
    parser.add_argument("--only", type=int, nargs="*", help="configuration indices")
    args = parser.parse_args()
    out: dict[str, list[str]] = {}
    if args.big:
        big = [
            digest_vec(TRANSFER, n=64, steps=200),
            digest_vec({**TRANSFER, "num_workers": 2}, 64, 200),
        ]
        out["transfer64"] = big
    for k, cfg in enumerate(CONFIGS):
        if args.only is None or k in args.only:
            out[str(k)] = [digest_single(cfg), digest_vec(cfg)]
            print(k, cfg, out[str(k)], flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    if args.compare:
        ref = json.loads(Path(args.compare).read_text())
        changed = [k for k in out if k in ref and ref[k] != out[k]]
        print(f"{len(out)} digests, {len(changed)} changed: {changed}")
        return 1 if changed else 0
    return 0


if __name__ == "__main__":  # the vector env's worker processes start by forkserver
    sys.exit(main())
