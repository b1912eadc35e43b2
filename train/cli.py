"""``mapless train``: train a PPO policy to the stopping criterion.

Every field of the training config is an option (``mapless train --help``); ``--config FILE``
starts from a saved ``config.json``, ``--recipe NAME`` from a named preset
(:mod:`mapless.train.recipes`; ``transfer`` is the shipped policy's), and options override
either. ``--resume`` continues the run in ``--run-dir`` from its ``last.pt``.
"""

from __future__ import annotations

import argparse
import json
import logging

from mapless.train.config import TrainConfig, add_config_arguments, config_from_args
from mapless.train.errors import TrainError

log = logging.getLogger(__name__)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="JSON", help="start from this config.json")
    from mapless.train.recipes import RECIPES

    parser.add_argument(
        "--recipe",
        choices=sorted(RECIPES),
        help="start from this named recipe (transfer: the shipped policy's; docs/training.md)",
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue the run in --run-dir from its last.pt"
    )
    parser.add_argument(
        "--rollout-workers",
        type=int,
        default=0,
        metavar="N",
        help="collect experience on N Ray actors (embedded Ray unless --ray ADDRESS; "
        "docs/cluster.md)",
    )
    from mapless.train.distributed.cluster import add_ray_argument

    add_ray_argument(parser, "the rollouts (with --rollout-workers)")
    add_config_arguments(parser)


def config_from_cli(args: argparse.Namespace) -> TrainConfig:
    """The run's config: ``--config`` (or, with ``--resume``, the run dir's config.json)
    with the given options on top."""
    if args.config and getattr(args, "recipe", None):
        raise TrainError("give --config or --recipe, not both")
    base = TrainConfig.load(args.config) if args.config else None
    if getattr(args, "recipe", None):
        from mapless.train.recipes import recipe_config

        base = recipe_config(args.recipe)
    if args.resume and base is None and args.run_dir:
        from pathlib import Path

        saved = Path(args.run_dir) / "config.json"
        if saved.exists():
            base = TrainConfig.load(saved)
    skip = ("config", "recipe", "resume", "command", "rollout_workers", "ray", "verbose")
    options = argparse.Namespace(**{k: v for k, v in vars(args).items() if k not in skip})
    return config_from_args(options, base)


def run(args: argparse.Namespace) -> int:
    from mapless.train.trainer import train

    config = config_from_cli(args)
    if args.rollout_workers or args.ray is not None:
        from mapless.train.distributed.rollouts import train_distributed

        result = train_distributed(config, args.rollout_workers, args.ray, resume=args.resume)
    else:
        result = train(config, resume=args.resume)
    summary = {
        "run_dir": result.run_dir,
        "stopped": result.stopped,
        "global_step": result.global_step,
        "episodes": result.episodes,
        "wall_time_s": round(result.wall_time_s, 1),
        "env_steps_per_s": round(result.sps, 1),
        "best_test_accuracy": result.best_success,
        "steps_to_target": result.steps_to_target,
        "time_to_target_s": round(result.time_to_target_s, 1),
    }
    if result.final_eval:
        summary["heldout"] = {
            name: {k: r[k] for k in ("success_rate", "collision_rate", "timeout_rate")}
            for name, r in result.final_eval["results"].items()
        }
    print(json.dumps(summary, indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m mapless.train.cli``: what ``mapless train`` runs, for child processes of
    train/ (the experiment runner), which may not launch the higher-layer ``mapless.cli``."""
    import sys

    from mapless.runtime.errors import MaplessError

    parser = argparse.ArgumentParser(prog="mapless train", description=__doc__)
    configure(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        return run(args)
    except MaplessError as exc:
        sys.stderr.write(f"mapless train: error: {exc}\n")
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
