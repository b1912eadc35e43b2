"""``mapless eval POLICY``: deterministic evaluation of a checkpoint (.pt) or ONNX policy.

Without ``--scenario``/``--map`` it runs the held-out evaluation: ``--episodes`` procedural
episodes from the held-out test split plus ``--map-episodes`` in each shared map found. With
``--scenario NAME`` (held-out split for ``procedural``) or ``--map YAML`` it evaluates there
only. ``--out FILE`` writes the figures as JSON (``success_rate``, ``collision_rate``,
``timeout_rate``, ``mean_steps``, ``mean_return``, the 95% Wilson intervals
``success_ci95_low/high`` and ``collision_ci95_low/high``, ...); the printed table shows the
same figures.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from mapless.runtime.errors import MaplessRuntimeError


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
    parser.add_argument(
        "--sensor",
        help="simulated LiDAR profile (default: the simulator's lds01; paper30: the paper's "
        "30 beams over the frontal 180°)",
    )
    add_failure_arguments(parser)
    from mapless.train.distributed.cluster import add_ray_argument

    add_ray_argument(parser, "the episodes, sharded over Ray tasks")


def add_failure_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--failures",
        metavar="DIR",
        help="draw every failed episode (PNG: layout, path, LiDAR sectors, outcome) and write "
        "DIR/index.json",
    )
    parser.add_argument(
        "--gif", action="store_true", help="with --failures: also a GIF of each failed episode"
    )


def run(args: argparse.Namespace) -> int:
    if getattr(args, "follow_path", False):
        return _run_follow_path(args)
    from mapless.train.distributed.evaluation import evaluator_for
    from mapless.train.envs import heldout_env_kwargs
    from mapless.train.errors import TrainError
    from mapless.train.evaluate import Place, heldout_evaluation, heldout_places, heldout_seed

    if args.episodes < 1:
        raise TrainError(f"--episodes must be >= 1, got {args.episodes}")
    if args.gif and not args.failures:
        raise TrainError("--gif needs --failures DIR")
    if args.failures and args.scenario == "toy":
        raise TrainError("--failures draws simulator episodes; the toy env has no pictures")
    policy, meta = _load(args.policy, args)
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
                env_kwargs=_sim_options(args),
                per_episode=bool(args.failures),
                evaluator=evaluator,
            )
            places = heldout_places("procedural", args.map_episodes > 0, _sim_options(args))
        else:
            if args.map is not None:
                if not Path(args.map).is_file():
                    raise TrainError(f"--map {args.map}: no such file (expected a map_server YAML)")
                map_path = Path(args.map)
                name = map_path.stem if map_path.stem != "map" else map_path.parent.name
                place = Place(name, "map", {"map_yaml": args.map, **_sim_options(args)}, True)
            else:
                name = args.scenario
                kwargs = {} if name == "toy" else {**_sim_options(args), **heldout_env_kwargs(name)}
                place = Place(name, name, kwargs)
            result = evaluator(
                place.scenario, place.env_kwargs, args.episodes, seed, args.batch, name
            ).to_dict(per_episode=True)
            report = {**result, "results": {name: result}}
            places = [place]
    report["policy"] = meta
    report["sensor"] = args.sensor or "lds01"
    if args.failures:
        report["failures"] = _draw_failures(policy, report, places, seed, args)
    _drop_per_episode(report)
    text = json.dumps(report, indent=2, sort_keys=True)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
    print(format_table(report["results"], f"policy {meta['path']} ({meta['kind']}), seed {seed}"))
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

    if args.map is None or not Path(args.map).is_file():
        raise TrainError("--follow-path needs --map YAML (a map_server map with far goals)")
    policy, meta = _load(args.policy, args)
    seed = 0 if args.seed is None else args.seed
    env = make_env(
        "map", map_yaml=args.map, reward=args.reward, **MISSION_ENV, **args.contract_options
    )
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


def _sim_options(args: argparse.Namespace) -> dict[str, Any]:
    """Simulator options of the evaluated envs: the reward, and the sensor when given."""
    options: dict[str, Any] = {"reward": args.reward, **getattr(args, "contract_options", {})}
    if getattr(args, "sensor", None):
        options["sensor"] = args.sensor
    return options


def _drop_per_episode(report: dict[str, Any]) -> None:
    for r in [report, *report["results"].values()]:
        for key in ("outcomes", "returns", "lengths"):
            r.pop(key, None)


def _draw_failures(
    policy: Any, report: dict[str, Any], places: list[Any], seed: int, args: argparse.Namespace
) -> dict[str, Any]:
    """``--failures``: draw the failed episodes; returns the JSON's ``failures`` summary."""
    from mapless.train.failures import write_failures

    runs = [(p, report["results"][p.name]["outcomes"], seed) for p in places]
    index = write_failures(policy, runs, args.failures, gif=args.gif)
    return {"dir": str(args.failures), "index": "index.json", "counts": index["counts"]}


def format_table(results: dict[str, dict[str, Any]], title: str) -> str:
    """The printed evaluation table: per place, success with its 95% Wilson interval,
    collisions with theirs, timeouts, mean steps and return."""
    lines = [
        title,
        f"  {'where':24s} {'episodes':>8s}  {'success [95% CI]':>22s}  "
        f"{'collision [95% CI]':>22s}  {'timeout':>7s}  {'steps':>6s}  {'return':>8s}",
    ]
    for where, r in results.items():
        success = _rate_with_ci(r, "success")
        collision = _rate_with_ci(r, "collision")
        lines.append(
            f"  {where:24s} {r['episodes']:8d}  {success:>22s}  {collision:>22s}  "
            f"{r['timeout_rate']:7.1%}  {r['mean_steps']:6.1f}  {r['mean_return']:8.2f}"
        )
    return "\n".join(lines)


def _rate_with_ci(r: dict[str, Any], name: str) -> str:
    rate = float(r[f"{name}_rate"])
    low, high = r.get(f"{name}_ci95_low"), r.get(f"{name}_ci95_high")
    if low is None or high is None:
        return f"{rate:.1%}"
    return f"{rate:6.1%} [{100 * low:4.1f}, {100 * high:5.1f}]"


def _stored_contract(path: str) -> dict[str, Any]:
    """The contract parameters stored in a policy file (.onnx metadata or .pt checkpoint);
    empty when there are none (then the loader says what is wrong with the file)."""
    try:
        if Path(path).suffix == ".onnx":
            from mapless.runtime import onnx_policy as op

            session = op.create_session(Path(path).read_bytes(), path)
            params = json.loads(op.read_metadata(session)[op.KEY_CONTRACT])
        else:
            from mapless.train.checkpoint import read_checkpoint

            params = read_checkpoint(path).get("contract")
    except Exception:  # load_policy below reports the problem
        return {}
    return params if isinstance(params, dict) else {}


def _load(path: str, args: argparse.Namespace) -> tuple[Any, dict[str, Any]]:
    """The policy's act function and its description. Every env this command builds runs
    under the default contract with the policy's own contract variants (clearance cap,
    history; docs/contract.md), which are set as ``args.contract_options``."""
    from mapless.runtime.contract import Contract
    from mapless.runtime.policy_loader import load_policy
    from mapless.runtime.variants import variant_of
    from mapless.sim.config import contract_variant_options

    try:
        variant = variant_of(_stored_contract(path))
    except MaplessRuntimeError:
        variant = {}  # load_policy names the difference
    contract = Contract(**variant)
    args.contract_options = contract_variant_options(contract)
    loaded = load_policy(path, contract)
    describe = getattr(loaded, "describe", None)
    meta: dict[str, Any] = {
        "kind": "onnx" if Path(path).suffix == ".onnx" else "checkpoint",
        "path": str(path),
        **(describe() if callable(describe) else {}),
    }
    # a recurrent policy goes as the object: evaluation zeroes its hidden state per episode
    act = loaded if callable(getattr(loaded, "reset_hidden", None)) else loaded.act
    return act, meta
