"""The Ray Tune trainable: one training run (:class:`~mapless.train.trainer.Trainer`) per trial.

A trial's config is ``{"train": TrainConfig.to_dict(), "heldout_episodes": n}``. The trial
writes the usual run dir (``config.json``, CSV logs, ``last.pt``/``best.pt``,
``summary.json``) and reports to Tune after each test trial, with ``last.pt`` as the Tune
checkpoint. When Tune restarts a trial whose process died (``FailureConfig``), the trial
resumes from ``last.pt`` in its run dir, or from the Tune checkpoint when the run dir lost it;
the trainer's resume reproduces the uninterrupted run. Each attempt appends a line to
``<run_dir>/attempts.jsonl`` (pid, Ray node id, update it resumed from): the record the
cluster tests use to see where trials ran and that a killed trial was resumed.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from mapless.train.distributed.cluster import node_id

log = logging.getLogger(__name__)

ATTEMPTS = "attempts.jsonl"
#: metric the sweep's scheduler reads (held-out success of the latest test trial)
HELDOUT_SUCCESS = "heldout_success"


def trial_config(
    train: dict[str, Any], heldout_episodes: int = 0, runs_root: str = ""
) -> dict[str, Any]:
    """The Tune config of a run: the training config (a dict, possibly holding Tune search
    spaces), held-out episodes per report, and where run dirs go (empty: train's run_dir)."""
    return {"train": train, "heldout_episodes": heldout_episodes, "runs_root": runs_root}


def read_attempts(run_dir: str | Path) -> list[dict[str, Any]]:
    """The attempts a trial made (one per process that ran it)."""
    path = Path(run_dir) / ATTEMPTS
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _restore(run_dir: Path) -> None:
    """Put the Tune checkpoint's ``last.pt`` into the run dir when the run dir lacks it."""
    from ray import tune

    from mapless.train.trainer import LAST

    checkpoint = tune.get_checkpoint()
    if checkpoint is None or (run_dir / LAST).exists():
        return
    with checkpoint.as_directory() as src:
        if (Path(src) / LAST).exists():
            shutil.copy2(Path(src) / LAST, run_dir / LAST)
            log.info("restored %s from the Tune checkpoint", run_dir / LAST)


def run_trial(config: dict[str, Any]) -> None:
    """Tune function trainable: train one run, reporting after each test trial.

    ``config["run"]`` (a grid over whole runs) or ``config`` itself is the trial config;
    without a ``run_dir`` in it, the run dir is ``runs_root/<trial name>``.
    """
    from ray import tune

    from mapless.train.config import TrainConfig
    from mapless.train.evaluate import evaluate, heldout_seed, torch_policy
    from mapless.train.trainer import LAST, Trainer, _env_kwargs, checkpoint_progress

    config = config.get("run", config)
    train = dict(config["train"])
    if config.get("runs_root"):
        train["run_dir"] = str(Path(config["runs_root"]) / tune.get_context().get_trial_name())
    train_config = TrainConfig.from_dict(train)
    run_dir = Path(train_config.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    _restore(run_dir)
    resume = (run_dir / LAST).exists()
    attempt = {
        "pid": os.getpid(),
        "node_id": node_id(),
        "resumed_from_update": int(checkpoint_progress(run_dir / LAST).get("update", 0))
        if resume
        else -1,
        "time": time.time(),
    }
    with (run_dir / ATTEMPTS).open("a") as fh:
        fh.write(json.dumps(attempt) + "\n")
    heldout_episodes = int(config.get("heldout_episodes", 0))
    heldout_env = None
    if heldout_episodes > 0:
        from mapless.train.envs import heldout_env_kwargs, make_vec_env

        kwargs = {
            **_env_kwargs(train_config, training=False),
            **heldout_env_kwargs(train_config.scenario),
        }
        heldout_env = make_vec_env(
            train_config.scenario, min(heldout_episodes, 64), heldout_seed(), **kwargs
        )

    def on_eval(trainer: Trainer, row: dict[str, Any]) -> None:
        metrics: dict[str, Any] = {
            k: v for k, v in row.items() if isinstance(v, int | float) and not isinstance(v, bool)
        }
        metrics["test_success"] = float(row["success_rate"])
        metrics["node_id"] = attempt["node_id"]
        metrics["run_dir"] = str(run_dir)
        if heldout_env is not None:
            trainer.model.eval()
            try:
                result = evaluate(
                    heldout_env,
                    torch_policy(trainer.model),
                    heldout_episodes,
                    heldout_seed(),
                    train_config.scenario,
                )
            finally:
                trainer.model.train()
            metrics[HELDOUT_SUCCESS] = result.success_rate
        else:
            metrics[HELDOUT_SUCCESS] = metrics["test_success"]
        with tempfile.TemporaryDirectory() as tmp:
            shutil.copy2(run_dir / LAST, Path(tmp) / LAST)
            tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(tmp))

    try:
        Trainer(train_config, resume=resume, on_eval=on_eval).run()
    finally:
        if heldout_env is not None:
            heldout_env.close()


__all__ = ["ATTEMPTS", "HELDOUT_SUCCESS", "read_attempts", "run_trial", "trial_config"]


def run_tuner(
    param_space: dict[str, Any],
    storage: Path,
    name: str,
    *,
    num_samples: int = 1,
    scheduler: Any = None,
    max_concurrent: int = 0,
    max_failures: int = 3,
    cpus_per_trial: float = 1.0,
    search_seed: int | None = None,
    verbose: int = 1,
) -> Any:
    """Run :func:`run_trial` over ``param_space`` with Tune; returns the ``ResultGrid``.

    A trial whose process or node dies is restarted up to ``max_failures`` times, from its
    checkpoint (see the module docstring). Tune's status table is the terminal progress.
    """
    from ray import tune
    from ray.tune.search import BasicVariantGenerator

    tuner = tune.Tuner(
        tune.with_resources(run_trial, {"cpu": cpus_per_trial}),
        param_space=param_space,
        tune_config=tune.TuneConfig(
            num_samples=num_samples,
            scheduler=scheduler,
            search_alg=BasicVariantGenerator(random_state=search_seed),
            max_concurrent_trials=max_concurrent or None,
            reuse_actors=False,
        ),
        run_config=tune.RunConfig(
            name=name,
            storage_path=str(storage.resolve()),
            failure_config=tune.FailureConfig(max_failures=max_failures),
            checkpoint_config=tune.CheckpointConfig(num_to_keep=1),
            verbose=verbose,
        ),
    )
    return tuner.fit()
