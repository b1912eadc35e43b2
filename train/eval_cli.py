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
    from mapless.train.distributed.cluster import add_ray_argument

    add_ray_argument(parser, "the episodes, sharded over Ray tasks")


def run(args: argparse.Namespace) -> int:
    from mapless.train.distributed.evaluation import evaluator_for
    from mapless.train.envs import heldout_env_kwargs
    from mapless.train.errors import TrainError
    from mapless.train.evaluate import heldout_evaluation, heldout_seed, load_policy

    if args.episodes < 1:
        raise TrainError(f"--episodes must be >= 1, got {args.episodes}")
    policy, meta = load_policy(args.policy)
    seed = heldout_seed() if args.seed is None else args.seed
    report: dict[str, Any]
    # --ray: the episodes (and maps) sharded over Ray tasks; the same numbers as here.
    with evaluator_for(policy, args.policy, args.ray) as evaluator:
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
                evaluator=evaluator,
            )
        else:
            if args.map is not None:
                if not Path(args.map).is_file():
                    raise TrainError(f"--map {args.map}: no such file (expected a map_server YAML)")
                env_name, kwargs = "map", {"map_yaml": args.map, "reward": args.reward}
                map_path = Path(args.map)
                name = map_path.stem if map_path.stem != "map" else map_path.parent.name
            else:
                env_name = name = args.scenario
                kwargs = (
                    {} if name == "toy" else {"reward": args.reward, **heldout_env_kwargs(name)}
                )
            result = evaluator(env_name, kwargs, args.episodes, seed, args.batch, name).to_dict(
                per_episode=False
            )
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
