"""``mapless train --rollout-workers N --ray [ADDRESS]``: one PPO run, rollouts on Ray actors.

Synchronous PPO, the local trainer's algorithm (:class:`~mapless.train.trainer.Trainer`,
whose loop, update, test trials, checkpoints and resume are used unchanged): only *where*
``collect`` runs differs. Each of the ``N`` :class:`RolloutWorker` actors (1 CPU each) holds a
batched simulator of ``num_envs / N`` envs. Every PPO iteration the learner puts the current
weights (with the observation normalizer) into the object store once, each worker fills its
part of the rollout with :func:`~mapless.train.ppo.collect_rollout`, and the learner
concatenates the parts along the env axis into its buffer and runs
:func:`~mapless.train.ppo.ppo_update` as usual.

Worker ``k`` holds envs ``k·n .. k·n + n − 1`` of the local trainer's ``num_envs`` (its
resets use seed ``s + k·n``, and env ``i`` of a reset with seed ``s`` is seeded ``s + i``),
and worker 0 samples actions from the learner's torch RNG stream (its state travels with
the weights and back). With ``N = 1`` a run therefore repeats the local trainer's run
(tested on the toy env); with ``N > 1`` workers ``k > 0`` draw from their own streams.

A worker whose process dies is restarted by Ray (``max_restarts``) and the interrupted
collection retried (``max_task_retries``); the new worker resets its envs with the
segment's seed and goes on, the learner's state is untouched. If the learner dies,
``mapless train --resume`` continues from ``last.pt`` as for a local run. Each change of a
worker's process is logged to ``<run_dir>/rollout_workers.jsonl``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mapless.train.config import TrainConfig
from mapless.train.distributed.cluster import init_ray, node_id
from mapless.train.errors import TrainError
from mapless.train.ppo import EpisodeRecord, RolloutBuffer, RolloutState
from mapless.train.trainer import Trainer, TrainResult

log = logging.getLogger(__name__)

WORKERS_LOG = "rollout_workers.jsonl"
BUFFER_FIELDS = tuple(f.name for f in dataclasses.fields(RolloutBuffer))


@dataclass
class RolloutPart:
    """What one worker returns for one iteration."""

    buffer: RolloutBuffer
    episodes: list[EpisodeRecord]
    steps: int
    rng_state: torch.Tensor
    pid: int
    node_id: str


class RolloutWorker:
    """A batched simulator and a copy of the policy, collecting rollouts (a Ray actor)."""

    def __init__(self, config: dict[str, Any], index: int, workers: int) -> None:
        from mapless.train.envs import make_vec_env
        from mapless.train.models import ActorCritic
        from mapless.train.trainer import _env_kwargs

        torch.set_num_threads(1)
        self.config = TrainConfig.from_dict(config)
        ppo, model = self.config.ppo, self.config.model
        self.num_envs = ppo.num_envs // workers
        self.index = index
        self.env = make_vec_env(
            self.config.scenario, self.num_envs, self.config.seed, **_env_kwargs(self.config)
        )
        self.model = ActorCritic(model)
        self.model.train()
        self.buffer = RolloutBuffer.empty(
            ppo.num_steps, self.num_envs, model.obs_dim, model.action_dim
        )
        self.rollout: RolloutState | None = None  # None: new, or restarted by Ray

    def start_segment(self, seed: int) -> None:
        """Reset this worker's envs for a segment (env seeds as in the local trainer)."""
        self.rollout = RolloutState.start(self.env, seed=seed + self.index * self.num_envs)

    def collect(
        self, weights: dict[str, torch.Tensor], rng_state: torch.Tensor, segment_seed: int
    ) -> RolloutPart:
        """One rollout with ``weights``, sampling from ``rng_state``."""
        from mapless.train.ppo import collect_rollout

        if self.rollout is None:  # a restarted actor: its segment state is gone
            self.start_segment(segment_seed)
        assert self.rollout is not None
        self.model.load_state_dict(weights)
        torch.set_rng_state(rng_state)
        self.rollout.episodes.clear()
        steps = collect_rollout(self.env, self.model, self.rollout, self.buffer)
        part = RolloutPart(
            buffer=self.buffer,
            episodes=list(self.rollout.episodes),
            steps=int(steps),
            rng_state=torch.get_rng_state(),
            pid=os.getpid(),
            node_id=node_id(),
        )
        return part

    def pid(self) -> int:
        return os.getpid()


class DistributedTrainer(Trainer):  # type: ignore[misc]  # (Any when mypy runs on train/ alone)
    """:class:`~mapless.train.trainer.Trainer` whose rollouts run on Ray actors."""

    def __init__(self, config: TrainConfig, workers: int, ray: Any, resume: bool = False) -> None:
        if workers < 1:
            raise TrainError(f"--rollout-workers must be >= 1, got {workers}")
        if config.ppo.num_envs % workers:
            raise TrainError(
                f"--num-envs {config.ppo.num_envs} does not split over {workers} rollout "
                "workers; pass a multiple of --rollout-workers"
            )
        if config.sim_workers > 1:
            log.info("rollout workers use one simulator process each (sim_workers=1)")
            config = dataclasses.replace(config, sim_workers=1)
        super().__init__(config, resume=resume)
        self.ray = ray
        actor = ray.remote(num_cpus=1, max_restarts=3, max_task_retries=3)(RolloutWorker)
        self.workers = [
            actor.remote(self.config.to_dict(), k, workers)  # type: ignore[attr-defined]
            for k in range(workers)
        ]
        self.worker_pids: list[int] = ray.get([w.pid.remote() for w in self.workers])
        self._log_workers("started")
        self.segment = 0

    def _log_workers(self, event: str, nodes: list[str] | None = None) -> None:
        with (self.run_dir / WORKERS_LOG).open("a") as fh:
            row = {"event": event, "update": self.progress.update, "pids": self.worker_pids}
            if nodes is not None:
                row["nodes"] = nodes
            fh.write(json.dumps({**row, "time": time.time()}) + "\n")

    def start_segment(self, seed: int) -> None:
        self.segment = seed
        num_envs = self.config.ppo.num_envs
        self.rollout = RolloutState(
            next_obs=np.zeros((num_envs, self.config.model.obs_dim), np.float32),
            mode="",
            pending_reset=np.zeros(num_envs, bool),
            episode_return=np.zeros(num_envs),
            episode_length=np.zeros(num_envs, np.int64),
        )
        self.ray.get([w.start_segment.remote(seed) for w in self.workers])

    def _rng_states(self) -> list[torch.Tensor]:
        """Worker 0 continues the learner's stream; the others get their own."""
        states = [torch.get_rng_state()]
        for k in range(1, len(self.workers)):
            seq = np.random.SeedSequence([self.config.seed, self.progress.update, k])
            gen = torch.Generator().manual_seed(int(seq.generate_state(1)[0]))
            states.append(gen.get_state())
        return states

    def collect(self) -> int:
        weights = self.ray.put({k: v.detach().clone() for k, v in self.model.state_dict().items()})
        refs = [
            w.collect.remote(weights, rng, self.segment)
            for w, rng in zip(self.workers, self._rng_states(), strict=True)
        ]
        parts: list[RolloutPart] = self.ray.get(refs)
        for name in BUFFER_FIELDS:
            np.concatenate(
                [getattr(p.buffer, name) for p in parts], axis=1, out=getattr(self.buffer, name)
            )
        offset = 0
        for part in parts:
            for ep in part.episodes:
                self.rollout.episodes.append(
                    dataclasses.replace(ep, env_index=ep.env_index + offset)
                )
            offset += part.buffer.rewards.shape[1]
        torch.set_rng_state(parts[0].rng_state)
        pids = [p.pid for p in parts]
        if pids != self.worker_pids:
            log.warning("rollout worker restarted: pids %s -> %s", self.worker_pids, pids)
            self.worker_pids = pids
            self._log_workers("restarted", [p.node_id for p in parts])
        return sum(p.steps for p in parts)


def train_distributed(
    config: TrainConfig, workers: int, address: str | None, resume: bool = False
) -> TrainResult:
    """Train with ``workers`` rollout actors on Ray at ``address`` (embedded when None)."""
    if workers < 1:
        raise TrainError(
            "--ray needs --rollout-workers N (N >= 1) for mapless train; got "
            f"--rollout-workers {workers}"
        )
    if config.model.recurrent:
        raise TrainError(
            f"--recurrent {config.model.recurrent}: the recurrent actor trains in one process "
            "(Ray rollout workers are feed-forward only); leave out --rollout-workers"
        )
    ray = init_ray(address)
    try:
        return DistributedTrainer(config, workers, ray, resume=resume).run()
    finally:
        ray.shutdown()


__all__ = ["DistributedTrainer", "RolloutWorker", "train_distributed"]
