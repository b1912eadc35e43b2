"""The training loop: PPO iterations, the paper's test protocol, stopping, checkpoints, resume.

The run is a sequence of *segments* of ``eval_every`` PPO updates. Each segment starts by
resetting the training envs with a seed derived from (seed, segment) and ends with the test
evaluation (``eval_episodes`` deterministic episodes on seeds ``eval_seed + i``) and a
checkpoint (``last.pt``; ``best.pt`` holds the best test accuracy so far). Because a segment
depends only on the checkpoint it starts from, ``--resume`` after a kill reproduces the
uninterrupted run exactly (tested). Training stops when test accuracy reaches
``target_success``, or at the step or time budget. At the end, the best policy gets the
held-out evaluation (``final_eval.json``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch

from mapless.runtime.contract import Contract
from mapless.sim.outcomes import Outcome
from mapless.train.checkpoint import (
    load_checkpoint,
    model_from_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from mapless.train.config import TrainConfig
from mapless.train.envs import make_vec_env
from mapless.train.errors import TrainError
from mapless.train.evaluate import EvalResult, evaluate, torch_policy, write_json
from mapless.train.logger import TrainLogger
from mapless.train.models import ActorCritic
from mapless.train.ppo import (
    RolloutBuffer,
    RolloutState,
    annealed_learning_rate,
    collect_rollout,
    compute_gae,
    ppo_update,
)
from mapless.train.recurrent import (
    AnyActorCritic,
    RolloutMemory,
    make_model,
    recurrent_of,
    recurrent_ppo_update,
)

log = logging.getLogger(__name__)

LAST = "last.pt"
BEST = "best.pt"


@dataclass
class Progress:
    """Counters carried in checkpoints (everything needed to resume)."""

    update: int = 0
    global_step: int = 0
    episodes: int = 0
    successes: int = 0
    train_time_s: float = 0.0
    train_cpu_s: float = 0.0  # CPU time of this process in the iterations (not sim workers')
    wall_time_s: float = 0.0
    best_success: float = -1.0
    evals: list[dict[str, Any]] = field(default_factory=list)
    target_step: int = -1
    target_episodes: int = -1
    target_time_s: float = -1.0
    target_update: int = -1
    stopped: str = ""
    log_rows: dict[str, int] = field(default_factory=dict)

    @property
    def reached_target(self) -> bool:
        return self.target_step >= 0


@dataclass
class TrainResult:
    """Summary of a finished run (also written to ``summary.json``)."""

    run_dir: str
    stopped: str
    reached_target: bool
    global_step: int
    updates: int
    episodes: int
    wall_time_s: float
    train_time_s: float
    sps: float
    train_cpu_s: float
    steps_to_target: int
    episodes_to_target: int
    time_to_target_s: float
    best_success: float
    mean_episode_return: float
    mean_episode_length: float
    mean_test_accuracy: float
    final_eval: dict[str, Any] | None
    evals: list[dict[str, Any]]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def segment_seed(seed: int, segment: int) -> int:
    """Training-env reset seed of a segment: distinct per (seed, segment), below the test ranges."""
    return int(np.random.SeedSequence([seed, segment]).generate_state(1)[0] % 900_000)


def _env_kwargs(config: TrainConfig, training: bool = True) -> dict[str, Any]:
    """Simulator options of the training (or test) envs."""
    if config.scenario == "toy":
        return {}
    kwargs: dict[str, Any] = {
        "reward": config.reward,
        "sensor": config.sensor,
        **config.contract_variant(),
    }
    if training and config.domain_randomization:
        kwargs["randomization"] = "training"
    if training and config.episodes_per_layout > 1:
        kwargs["episodes_per_layout"] = config.episodes_per_layout
    if training and config.hard_goal_fraction > 0:
        kwargs["hard_goal_fraction"] = config.hard_goal_fraction
        kwargs["hard_min_path_ratio"] = config.hard_min_path_ratio
    if training and config.sim_workers > 1:
        kwargs["num_workers"] = config.sim_workers
    return kwargs


class Trainer:
    """One training run (see the module docstring). ``run()`` returns a :class:`TrainResult`."""

    def __init__(
        self,
        config: TrainConfig,
        resume: bool = False,
        on_eval: Callable[[Trainer, dict[str, Any]], None] | None = None,
    ) -> None:
        self.config = config
        #: called after each test trial and its ``last.pt`` (Ray Tune reports through it)
        self.on_eval = on_eval
        self.run_dir = Path(config.run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        torch.set_num_threads(max(1, config.torch_threads))
        torch.manual_seed(config.seed)
        ppo = config.ppo
        self.env = make_vec_env(config.scenario, ppo.num_envs, config.seed, **_env_kwargs(config))
        if int(self.env.num_envs) != ppo.num_envs:
            raise TrainError(
                f"env has {self.env.num_envs} sub-envs, config.ppo.num_envs is {ppo.num_envs}"
            )
        #: the contract the envs run (its variants included); None for the toy env
        self.contract: Contract | None = getattr(self.env, "contract", None)
        obs_shape = self.env.single_observation_space.shape
        act_shape = self.env.single_action_space.shape
        if obs_shape is None or act_shape is None or len(obs_shape) != 1 or len(act_shape) != 1:
            raise TrainError(
                f"PPO needs flat Box observations and actions, got {obs_shape} and {act_shape}"
            )
        model_config = dataclasses.replace(
            config.model, obs_dim=int(obs_shape[0]), action_dim=int(act_shape[0])
        )
        self.config = dataclasses.replace(config, model=model_config)
        self.model: AnyActorCritic = make_model(model_config)
        self.model.train()
        #: the recurrent variant's per-env hidden states (None for a feed-forward model)
        recurrent = recurrent_of(self.model)
        self.memory = (
            RolloutMemory(recurrent, ppo.num_steps, ppo.num_envs) if recurrent is not None else None
        )
        # fused: one kernel per step for all parameters instead of ~10 tensor operations per
        # parameter (docs/benchmarks.md, train profile: a third less update time on CPU).
        self.optimizer = torch.optim.Adam(
            self.model.parameters(), lr=ppo.learning_rate, eps=ppo.adam_eps, fused=True
        )
        self.eval_env = make_vec_env(
            config.scenario,
            min(config.eval_episodes, 64),
            config.eval_seed,
            **_env_kwargs(config, training=False),
        )
        self.buffer = RolloutBuffer.empty(
            ppo.num_steps, ppo.num_envs, model_config.obs_dim, model_config.action_dim
        )
        self.progress = Progress()
        self.logger = TrainLogger(self.run_dir, tensorboard=config.tensorboard)
        self.recent_returns: deque[float] = deque(maxlen=50)
        self.recent_success: deque[float] = deque(maxlen=100)
        if config.init_from:
            self._init_from(Path(config.init_from))
        if resume:
            self._resume()
        self.config.save(self.run_dir / "config.json")

    # -- checkpoints

    def _extra(self) -> dict[str, Any]:
        self.progress.log_rows = self.logger.row_counts()
        return {
            "progress": dataclasses.asdict(self.progress),
            "torch_rng": torch.get_rng_state(),
            "recent_returns": list(self.recent_returns),
            "recent_success": list(self.recent_success),
        }

    def save(self, name: str) -> Path:
        return save_checkpoint(
            self.run_dir / name,
            self.model,
            self.optimizer,
            config=self.config.to_dict(),
            global_step=self.progress.global_step,
            contract=self.contract,
            extra=self._extra(),
        )

    def _init_from(self, path: Path) -> None:
        model = self._init_model(path)
        if model.config != self.config.model:
            raise TrainError(
                f"--init-from {path}: its model {model.config} differs from this run's "
                f"{self.config.model}; pass the same --arch/--width/--depth/--activation"
            )
        self.model.load_state_dict(model.state_dict())
        self.model.train()
        log.info("initialized weights and normalizer from %s", path)

    def _init_model(self, path: Path) -> AnyActorCritic:
        """The model to start from: a checkpoint of this run's contract, or of the same
        contract with other variants (docs/contract.md, 5a: fine-tuning a default-contract
        policy under the clearance cap); this run's checkpoints carry this run's contract."""
        if self.contract is None or not self.contract.is_variant:
            model, _ = load_checkpoint(path, contract=self.contract)
            return model
        checkpoint = read_checkpoint(path)
        params = checkpoint.get("contract")
        base = Contract.from_dict(params) if isinstance(params, dict) else Contract()
        same_base = dataclasses.replace(base, clearance=None, history=1) == dataclasses.replace(
            self.contract, clearance=None, history=1
        )
        if not same_base:  # another robot, range, ...: refused as load_checkpoint does
            load_checkpoint(path, contract=self.contract)
        if base.fingerprint != self.contract.fingerprint:
            log.info(
                "--init-from %s: contract %s, fine-tuned here under %s",
                path,
                base.fingerprint,
                self.contract.fingerprint,
            )
        return model_from_checkpoint(checkpoint, str(path))

    def _resume(self) -> None:
        path = self.run_dir / LAST
        if not path.exists():
            log.info("no %s to resume from; starting a new run", path)
            return
        model, checkpoint = load_checkpoint(path, contract=self.contract)
        saved = TrainConfig.from_dict(checkpoint["config"])
        if saved.model != self.config.model or saved.ppo.num_envs != self.config.ppo.num_envs:
            raise TrainError(
                f"cannot resume {path}: its model/env config differs from this run's "
                f"(saved model {saved.model}, now {self.config.model})"
            )
        self.model.load_state_dict(model.state_dict())
        self.model.train()
        if checkpoint.get("optimizer_state") is not None:
            self.optimizer.load_state_dict(checkpoint["optimizer_state"])
        extra = checkpoint.get("extra", {})
        self.progress = Progress(**extra["progress"])
        torch.set_rng_state(extra["torch_rng"])
        self.recent_returns.extend(extra.get("recent_returns", []))
        self.recent_success.extend(extra.get("recent_success", []))
        self.logger.truncate(self.progress.log_rows)
        self.progress.stopped = ""
        log.info(
            "resumed %s at update %d, step %d",
            path,
            self.progress.update,
            self.progress.global_step,
        )

    # -- evaluation

    def test(self) -> EvalResult:
        """The paper's test trial: deterministic policy on the fixed test episodes."""
        self.model.eval()
        try:
            return evaluate(
                self.eval_env,
                torch_policy(self.model),
                self.config.eval_episodes,
                self.config.eval_seed,
                self.config.scenario,
            )
        finally:
            self.model.train()

    # -- the loop

    @property
    def num_updates(self) -> int:
        """Updates in the step budget: ceil(total_steps / batch_size)."""
        return max(1, math.ceil(self.config.total_steps / self.config.ppo.batch_size))

    def budget_spent(self) -> bool:
        p = self.progress
        return p.update >= self.num_updates or p.global_step >= self.config.total_steps

    def _iteration(self) -> dict[str, Any]:
        config, ppo, p = self.config, self.config.ppo, self.progress
        num_updates = self.num_updates
        if ppo.anneal_lr:
            lr = annealed_learning_rate(ppo.learning_rate, p.update / num_updates)
            for group in self.optimizer.param_groups:
                group["lr"] = lr
        t0, c0 = time.perf_counter(), time.process_time()
        self.rollout.episodes.clear()
        steps = self.collect()
        t1 = time.perf_counter()
        advantages, returns = compute_gae(
            self.buffer.rewards * np.float32(ppo.reward_scale),
            self.buffer.values,
            self.buffer.next_values,
            self.buffer.terminations,
            self.buffer.episode_ends,
            ppo.gamma,
            ppo.gae_lambda,
        )
        rng = np.random.default_rng([config.seed, p.update])
        if self.memory is None:
            assert isinstance(self.model, ActorCritic)
            stats = ppo_update(
                self.model, self.optimizer, self.buffer, advantages, returns, ppo, rng
            )
        else:
            stats = recurrent_ppo_update(
                self.memory, self.optimizer, self.buffer, advantages, returns, ppo, rng
            )
        t2 = time.perf_counter()
        p.update += 1
        p.global_step += steps
        p.train_time_s += t2 - t0
        p.train_cpu_s += time.process_time() - c0
        for ep in self.rollout.episodes:
            p.episodes += 1
            success = ep.outcome == Outcome.GOAL
            p.successes += int(success)
            self.recent_returns.append(ep.episode_return)
            self.recent_success.append(float(success))
            self.logger.episode(
                {
                    "episode": p.episodes,
                    "global_step": p.global_step,
                    "update": p.update,
                    "return": round(ep.episode_return, 5),
                    "length": ep.length,
                    "outcome": ep.outcome,
                }
            )
        row = {
            "update": p.update,
            "global_step": p.global_step,
            "episodes": p.episodes,
            **{k: round(v, 6) for k, v in stats.items()},
            "sps": round(steps / max(t2 - t0, 1e-9), 1),
            "rollout_s": round(t1 - t0, 4),
            "update_s": round(t2 - t1, 4),
            "train_success_100": round(float(np.mean(self.recent_success)), 4)
            if self.recent_success
            else "",
            "return_50": round(float(np.mean(self.recent_returns)), 4)
            if self.recent_returns
            else "",
        }
        self.logger.metrics(row)
        return row

    def start_segment(self, seed: int) -> None:
        """Reset the training envs at the start of a segment (rollout workers override it)."""
        self.rollout = RolloutState.start(self.env, seed=seed)
        if self.memory is not None:
            self.memory.restart()

    def collect(self) -> int:
        """Fill ``self.buffer`` with one rollout; returns the env steps collected."""
        if self.memory is not None:
            model = cast("ActorCritic", self.model)  # unused: the memory's model acts
            return int(collect_rollout(self.env, model, self.rollout, self.buffer, self.memory))
        assert isinstance(self.model, ActorCritic)
        return int(collect_rollout(self.env, self.model, self.rollout, self.buffer))

    def run(self) -> TrainResult:
        config, p = self.config, self.progress
        from tqdm import tqdm

        bar = tqdm(
            total=config.total_steps,
            initial=min(p.global_step, config.total_steps),
            unit="step",
            unit_scale=True,
            disable=not config.progress,
            dynamic_ncols=True,
        )
        start_wall = time.perf_counter() - p.wall_time_s
        try:
            while not p.stopped:
                segment = p.update // config.eval_every
                self.start_segment(segment_seed(config.seed, segment))
                for _ in range(config.eval_every):
                    before = p.global_step
                    row = self._iteration()
                    bar.update(
                        min(p.global_step, config.total_steps) - min(before, config.total_steps)
                    )
                    bar.set_postfix(
                        sps=row["sps"],
                        test=f"{p.evals[-1]['success_rate']:.2f}" if p.evals else "-",
                        success=row["train_success_100"],
                        ret=row["return_50"],
                        refresh=False,
                    )
                    if self.budget_spent():
                        break
                result = self.test()
                p.wall_time_s = time.perf_counter() - start_wall
                eval_row = {
                    "trial": len(p.evals) + 1,
                    "update": p.update,
                    "global_step": p.global_step,
                    "episodes": p.episodes,
                    "wall_time_s": round(p.wall_time_s, 3),
                    **{
                        k: round(v, 6) if isinstance(v, float) else v
                        for k, v in result.to_dict(per_episode=False).items()
                        if k not in ("scenario",)
                    },
                }
                p.evals.append(eval_row)
                self.logger.evaluation(eval_row)
                log.debug("test trial %d: %s", eval_row["trial"], eval_row)
                if result.success_rate >= p.best_success:
                    p.best_success = result.success_rate
                    self.save(BEST)
                if result.success_rate >= config.target_success and not p.reached_target:
                    p.target_step, p.target_episodes = p.global_step, p.episodes
                    p.target_time_s, p.target_update = p.wall_time_s, p.update
                    log.info(
                        "test accuracy %.2f >= %.2f after %d steps, %d episodes, %.1f s",
                        result.success_rate,
                        config.target_success,
                        p.global_step,
                        p.episodes,
                        p.wall_time_s,
                    )
                    if config.stop_at_target:
                        p.stopped = "target"
                if not p.stopped and self.budget_spent():
                    p.stopped = "steps"
                if (
                    not p.stopped
                    and config.time_budget_s > 0
                    and p.wall_time_s >= config.time_budget_s
                ):
                    p.stopped = "time"
                self.save(LAST)
                if self.on_eval is not None:
                    self.on_eval(self, eval_row)
        finally:
            bar.close()
            self.env.close()
            self.eval_env.close()
        final = self.final_evaluation() if config.final_eval_episodes > 0 else None
        summary = self.result(final)
        write_json(summary.to_dict(), self.run_dir / "summary.json")
        self.logger.close()
        return summary

    def final_evaluation(self) -> dict[str, Any]:
        """Held-out evaluation of the best policy; written to ``final_eval.json``."""
        from mapless.train.evaluate import heldout_evaluation

        model, _ = load_checkpoint(self.run_dir / BEST, contract=self.contract)
        report = heldout_evaluation(
            torch_policy(model),
            self.config.scenario,
            episodes=self.config.final_eval_episodes,
            maps=self.config.final_eval_maps,
            map_episodes=self.config.final_eval_map_episodes,
            env_kwargs=_env_kwargs(self.config, training=False),
        )
        write_json(report, self.run_dir / "final_eval.json")
        return report

    def result(self, final: dict[str, Any] | None) -> TrainResult:
        p = self.progress
        episodes = read_csv_column(self.run_dir / "episodes.csv", ("return", "length"))
        accuracies = [e["success_rate"] for e in p.evals]
        return TrainResult(
            run_dir=str(self.run_dir),
            stopped=p.stopped,
            reached_target=p.reached_target,
            global_step=p.global_step,
            updates=p.update,
            episodes=p.episodes,
            wall_time_s=p.wall_time_s,
            train_time_s=p.train_time_s,
            sps=p.global_step / max(p.train_time_s, 1e-9),
            train_cpu_s=p.train_cpu_s,
            steps_to_target=p.target_step,
            episodes_to_target=p.target_episodes,
            time_to_target_s=p.target_time_s,
            best_success=p.best_success,
            mean_episode_return=float(np.mean(episodes["return"]))
            if episodes["return"]
            else math.nan,
            mean_episode_length=float(np.mean(episodes["length"]))
            if episodes["length"]
            else math.nan,
            mean_test_accuracy=float(np.mean(accuracies)) if accuracies else math.nan,
            final_eval=final,
            evals=p.evals,
        )


def read_csv_column(path: Path, columns: tuple[str, ...]) -> dict[str, list[float]]:
    """Numeric columns of a CSV log (empty lists when the file is missing)."""
    import csv

    out: dict[str, list[float]] = {c: [] for c in columns}
    if not path.exists():
        return out
    with path.open(newline="") as fh:
        for row in csv.DictReader(fh):
            for c in columns:
                if row.get(c, "") != "":
                    out[c].append(float(row[c]))
    return out


def train(config: TrainConfig, resume: bool = False) -> TrainResult:
    """Train to the stopping criterion (see :class:`Trainer`)."""
    return Trainer(config, resume=resume).run()


def checkpoint_progress(path: str | Path) -> dict[str, Any]:
    """The progress counters stored in a training checkpoint."""
    return dict(read_checkpoint(path).get("extra", {}).get("progress", {}))


__all__ = [
    "BEST",
    "LAST",
    "Progress",
    "TrainResult",
    "Trainer",
    "checkpoint_progress",
    "segment_seed",
    "train",
]
