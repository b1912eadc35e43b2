"""``mapless experiment paper --ray [ADDRESS]``: each (architecture, seed) run as a Tune trial.

A trial trains with exactly the config the local path's ``mapless train`` subprocess would
get (the same command line, parsed by the same ``mapless train`` parser), in the same run dir,
so the report and the figures built from the run dirs are the local path's.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from mapless.train.config import TrainConfig
from mapless.train.distributed.cluster import ray_session
from mapless.train.distributed.trials import run_tuner, trial_config
from mapless.train.errors import TrainError

log = logging.getLogger(__name__)


def run_config(arch: str, seed: int, run_dir: Path, args: argparse.Namespace) -> TrainConfig:
    """The config the local path's ``mapless train`` command for this run resolves to."""
    from mapless.train import cli as train_cli
    from mapless.train.experiment import run_command

    command = run_command(arch, seed, run_dir, args)
    argv = command[next(i for i, a in enumerate(command) if a.startswith("--")) :]
    parser = argparse.ArgumentParser(prog="mapless train")
    train_cli.configure(parser)
    return train_cli.config_from_cli(parser.parse_args(argv))


def run_matrix_ray(args: argparse.Namespace) -> list[tuple[str, int, Path]]:
    """Run the experiment's unfinished runs as Tune trials (one CPU each) on ``args.ray``."""
    out = Path(args.out_dir).resolve()
    jobs = [(a, s, out / f"{a}-s{s}") for a in args.archs for s in range(1, args.seeds + 1)]
    pending = [j for j in jobs if not (j[2] / "summary.json").exists()]
    if not pending:
        return [(a, s, Path(args.out_dir) / d.name) for a, s, d in jobs]
    configs = [trial_config(run_config(a, s, d, args).to_dict()) for a, s, d in pending]
    with ray_session(args.ray):  # first: Ray reads its environment at import
        from ray import tune

        grid = run_tuner(
            {"run": tune.grid_search(configs)},
            out / "tune",
            "experiment-paper",
            max_concurrent=args.jobs if args.ray in (None, "", "local") else 0,
        )
    failed = [r for r in grid if r.error is not None]
    for result in failed:
        log.error("trial %s failed: %s", result.path, result.error)
    if failed and len(failed) == len(pending):
        raise TrainError(f"every trial of the experiment failed; see {out / 'tune'}")
    return [(a, s, Path(args.out_dir) / d.name) for a, s, d in jobs]


__all__ = ["run_config", "run_matrix_ray"]
