"""``mapless eval POLICY``: deterministic evaluation of a checkpoint (.pt) or ONNX policy.

Without ``--scenario``/``--map`` it runs the held-out evaluation: ``--episodes`` procedural
episodes from the held-out test split plus ``--map-episodes`` in each shared map found. With
``--scenario NAME`` (held-out split for ``procedural``) or ``--map YAML`` it evaluates there
only. ``--out FILE`` writes the figures as JSON (``success_rate``, ``collision_rate``,
``timeout_rate``, ``mean_steps``, ``mean_return``, ...).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("policy", help="checkpoint (.pt, from mapless train) or ONNX (.onnx)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--scenario", help="simulator scenario (paper, easy, procedural, ...)")
    where.add_argument("--map", metavar="YAML", help="a map_server map YAML")
    parser.add_argument("--episodes", type=int, default=200, help="episodes (default 200)")
    parser.add_argument(
        "--map-episodes",
        type=int,
        default=20,
        help="episodes per shared map in the held-out evaluation (default 20; 0 skips maps)",
    )
    parser.add_argument(
        "--seed", type=int, default=None, help="first episode seed (default: held-out range)"
    )
    parser.add_argument("--batch", type=int, default=50, help="parallel envs (default 50)")
    parser.add_argument(
        "--reward", default="shaped", help="simulator reward the returns are in (default shaped)"
    )
    parser.add_argument("--out", metavar="FILE", help="write the figures as JSON")
    _configure_follow_path(parser)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "follow_path", False):
        return _run_follow_path(args)
    from mapless.runtime.contract import Contract
    from mapless.runtime.policy_loader import load_policy
    from mapless.train.envs import heldout_env_kwargs, make_vec_env
    from mapless.train.errors import TrainError
    from mapless.train.evaluate import evaluate, heldout_evaluation, heldout_seed

    if args.episodes < 1:
        raise TrainError(f"--episodes must be >= 1, got {args.episodes}")
    # every env this command builds runs under the default contract
    loaded = load_policy(args.policy, Contract())
    policy = loaded.act
    describe = getattr(loaded, "describe", None)
    meta: dict[str, Any] = {
        "kind": "onnx" if Path(args.policy).suffix == ".onnx" else "checkpoint",
        "path": str(args.policy),
        **(describe() if callable(describe) else {}),
    }
    seed = heldout_seed() if args.seed is None else args.seed
    report: dict[str, Any]
    if args.scenario is None and args.map is None:
        report = heldout_evaluation(
            policy,
            "procedural",
            episodes=args.episodes,
            maps=args.map_episodes > 0,
            map_episodes=max(args.map_episodes, 1),
            seed=seed,
            batch=args.batch,
            env_kwargs={"reward": args.reward},
        )
    else:
        if args.map is not None:
            if not Path(args.map).is_file():
                raise TrainError(f"--map {args.map}: no such file (expected a map_server YAML)")
            env = make_vec_env(
                "map", min(args.batch, args.episodes), seed, map_yaml=args.map, reward=args.reward
            )
            map_path = Path(args.map)
            name = map_path.stem if map_path.stem != "map" else map_path.parent.name
        else:
            name = args.scenario
            kwargs = {} if name == "toy" else {"reward": args.reward, **heldout_env_kwargs(name)}
            env = make_vec_env(name, min(args.batch, args.episodes), seed, **kwargs)
        result = evaluate(env, policy, args.episodes, seed, name).to_dict(per_episode=False)
        env.close()
        report = {**result, "results": {name: result}}
    report["policy"] = meta
    text = json.dumps(report, indent=2, sort_keys=True)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
    lines = [f"policy {meta['path']} ({meta['kind']}), seed {seed}"]
    for where, r in report["results"].items():
        lines.append(
            f"  {where:24s} {r['episodes']:4d} episodes  success {r['success_rate']:6.1%}  "
            f"collision {r['collision_rate']:6.1%}  timeout {r['timeout_rate']:6.1%}  "
            f"steps {r['mean_steps']:6.1f}  return {r['mean_return']:8.2f}"
        )
    print("\n".join(lines))
    return 0


# --------------------------------------------------------------------------- --follow-path
# Long missions: single far goal vs following an A* path (sim/follow.py; docs/deploy.md).


def _configure_follow_path(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--follow-path",
        action="store_true",
        help="with --map: goals 15-30 m away, each run twice on the same seed, once toward the "
        "goal and once along an A* path with the node's look-ahead waypoint; reports both "
        "success rates (--episodes, default 200)",
    )
    parser.add_argument(
        "--lookahead", type=float, default=1.0, help="--follow-path look-ahead (m, default 1.0)"
    )


def _run_follow_path(args: argparse.Namespace) -> int:
    from mapless.sim import make_env
    from mapless.sim.follow import MISSION_ENV, compare_missions
    from mapless.train.errors import TrainError
    from mapless.train.evaluate import load_policy

    if args.map is None or not Path(args.map).is_file():
        raise TrainError("--follow-path needs --map YAML (a map_server map with far goals)")
    policy, meta = load_policy(args.policy)
    seed = 0 if args.seed is None else args.seed
    env = make_env("map", map_yaml=args.map, reward=args.reward, **MISSION_ENV)
    try:
        report = compare_missions(env, policy, args.episodes, seed, args.lookahead)
    finally:
        env.close()
    report["policy"] = meta
    report["map"] = args.map
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=2, sort_keys=True) + "\n")
    lines = [f"policy {meta['path']} ({meta['kind']}), map {args.map}, seeds {seed}.."]
    for mode in ("single_goal", "follow_path"):
        r = report[mode]
        lines.append(
            f"  {mode:12s} {args.episodes:4d} episodes  success {r['success_rate']:6.1%}  "
            f"collision {r['collision_rate']:6.1%}  timeout {r['timeout_rate']:6.1%}  "
            f"start distance {r['mean_start_distance_m']:5.1f} m  "
            f"path {r['mean_path_length_m']:5.1f} m"
        )
    print("\n".join(lines))
    return 0
