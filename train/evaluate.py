"""Deterministic evaluation of a policy: the paper's test protocol and the held-out evaluation.

A policy here is any callable mapping observations (N, 14) float32 to actions (N, 2) in
[−1, 1] — :func:`torch_policy` wraps a model's :meth:`~mapless.train.models.ActorCritic.
policy_module`, :class:`CheckpointPolicy` is a checkpoint file as a policy (open any policy file
with :func:`mapless.runtime.policy_loader.load_policy`). Episode ``i`` of an
evaluation with seed ``s`` is the first episode of a vector env reset with ``seed=s + i``
(Gymnasium's vector convention), so the same (seed, episodes) always means the same episodes.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from mapless.runtime.contract import Contract
from mapless.runtime.data import SHARED_MAPS, existing_shared
from mapless.runtime.stats import wilson_interval
from mapless.sim.outcomes import Outcome
from mapless.train.errors import TrainError
from mapless.train.models import ActorCritic
from mapless.train.ppo import autoreset_mode, episode_outcome
from mapless.train.recurrent import AnyActorCritic, RecurrentTorchPolicy

log = logging.getLogger(__name__)

Policy = Callable[[npt.NDArray[np.float32]], npt.NDArray[np.float32]]
#: Upper bound on steps of one evaluation batch (a guard against envs that never finish).
MAX_EVAL_STEPS = 100_000


@dataclass
class EvalResult:
    """Figures of one evaluation (rates are fractions of ``episodes``).

    :meth:`to_dict` adds the 95% Wilson intervals of the success and collision rates
    (``success_ci95_low`` ... ``collision_ci95_high``), so every report carries its spread.
    """

    episodes: int
    success_rate: float
    collision_rate: float
    timeout_rate: float
    mean_steps: float
    mean_return: float
    seed: int
    scenario: str = ""
    outcomes: list[int] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)

    def rate_interval(self, rate: float) -> tuple[float, float]:
        """95% Wilson interval of one of the rates (a fraction of ``episodes``)."""
        return wilson_interval(round(rate * self.episodes), self.episodes)

    def intervals(self) -> dict[str, float]:
        """``success_ci95_low/high`` and ``collision_ci95_low/high`` (95% Wilson)."""
        out: dict[str, float] = {}
        for name in ("success", "collision"):
            low, high = self.rate_interval(float(getattr(self, f"{name}_rate")))
            out[f"{name}_ci95_low"], out[f"{name}_ci95_high"] = low, high
        return out

    def to_dict(self, per_episode: bool = True) -> dict[str, Any]:
        data = {**asdict(self), **self.intervals()}
        if not per_episode:
            for key in ("outcomes", "returns", "lengths"):
                data.pop(key)
        return data

    @classmethod
    def from_episodes(
        cls,
        outcomes: list[int],
        returns: list[float],
        lengths: list[int],
        seed: int,
        scenario: str = "",
    ) -> EvalResult:
        n = len(outcomes)
        if n == 0:
            raise TrainError("evaluation produced no episodes")
        o = np.asarray(outcomes)
        return cls(
            episodes=n,
            success_rate=float(np.mean(o == Outcome.GOAL)),
            collision_rate=float(np.mean(o == Outcome.COLLISION)),
            timeout_rate=float(np.mean(o == Outcome.TIMEOUT)),
            mean_steps=float(np.mean(lengths)),
            mean_return=float(np.mean(returns)),
            seed=seed,
            scenario=scenario,
            outcomes=[int(x) for x in outcomes],
            returns=[float(x) for x in returns],
            lengths=[int(x) for x in lengths],
        )


def torch_policy(model: AnyActorCritic) -> Policy:
    """The deterministic policy of a model (its :meth:`policy_module`) as a numpy callable;
    for a recurrent model a :class:`~mapless.train.recurrent.RecurrentTorchPolicy`, which
    carries the hidden state per env (``reset_hidden`` zeroes it when episodes start)."""
    if not isinstance(model, ActorCritic):
        return RecurrentTorchPolicy(model)
    module = model.policy_module()

    def act(obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        with torch.no_grad():
            out = module(torch.as_tensor(np.asarray(obs, dtype=np.float32)))
        result: npt.NDArray[np.float32] = out.numpy()
        return result

    return act


def run_episodes(
    env: Any, policy: Policy, episodes: int, seed: int
) -> tuple[list[int], list[float], list[int]]:
    """Run the first episode of each env, in batches of ``env.num_envs``, with seeds
    ``seed + i``; returns per-episode (outcomes, returns, lengths). A recurrent policy (one
    with ``reset_hidden``) has its hidden state zeroed at each batch's reset and wherever an
    episode ends."""
    n = int(env.num_envs)
    reset_hidden = getattr(policy, "reset_hidden", None)
    mode = autoreset_mode(env)
    outcomes: list[int] = []
    returns: list[float] = []
    lengths: list[int] = []
    start = 0
    while start < episodes:
        count = min(n, episodes - start)
        obs, _ = env.reset(seed=seed + start)
        if reset_hidden is not None:
            reset_hidden()
        active = np.zeros(n, bool)
        active[:count] = True
        ep_return = np.zeros(n)
        ep_length = np.zeros(n, np.int64)
        outcome = np.zeros(n, np.int64)
        for _ in range(MAX_EVAL_STEPS):
            if not active.any():
                break
            actions = np.clip(np.asarray(policy(np.asarray(obs, np.float32))), -1.0, 1.0)
            obs, reward, terminated, truncated, infos = env.step(actions.astype(np.float32))
            ep_return += np.where(active, np.asarray(reward, np.float64), 0.0)
            ep_length += active
            done = active & (np.asarray(terminated) | np.asarray(truncated))
            for i in np.flatnonzero(done):
                outcome[i] = episode_outcome(infos, int(i), mode, bool(np.asarray(terminated)[i]))
            if reset_hidden is not None and done.any():
                reset_hidden(done)
            active &= ~done
        else:
            raise TrainError(f"evaluation episodes did not finish within {MAX_EVAL_STEPS} steps")
        outcomes += outcome[:count].tolist()
        returns += ep_return[:count].tolist()
        lengths += ep_length[:count].tolist()
        start += count
    return outcomes, returns, lengths


def evaluate(env: Any, policy: Policy, episodes: int, seed: int, scenario: str = "") -> EvalResult:
    """Evaluate ``policy`` deterministically on ``episodes`` fixed-seed episodes of ``env``."""
    outcomes, returns, lengths = run_episodes(env, policy, episodes, seed)
    return EvalResult.from_episodes(outcomes, returns, lengths, seed, scenario)


class CheckpointPolicy:
    """A training checkpoint (``.pt``) as a policy: the deterministic action (the Gaussian's
    mean), as evaluation runs it.

    This is what :func:`mapless.runtime.policy_loader.load_policy` returns for a ``.pt`` file
    (train offers it for that suffix through the ``mapless.policy_loaders`` entry point).
    A checkpoint made under another contract than ``contract`` is refused.
    """

    def __init__(self, path: str | Path, contract: Contract) -> None:
        from mapless.train.checkpoint import load_checkpoint

        self.path = Path(path)
        self.contract = contract
        model, checkpoint = load_checkpoint(self.path, contract=contract)
        self._act = torch_policy(model)
        self._meta: dict[str, Any] = {
            "kind": "checkpoint",
            "path": str(self.path),
            "arch": model.arch,
            "global_step": checkpoint.get("global_step"),
            "git_commit": checkpoint.get("git_commit"),
            "contract_fingerprint": checkpoint.get("contract_fingerprint"),
        }

    def act(self, state: npt.ArrayLike) -> npt.NDArray[np.float32]:
        """Action(s) (2,) or (N, 2) in [−1, 1] for state(s) (14,) or (N, 14)."""
        return self._act(np.asarray(state, dtype=np.float32))

    def reset_hidden(self, rows: npt.ArrayLike | None = None) -> None:
        """A recurrent checkpoint: zero the hidden state (all rows, or ``rows``); a
        feed-forward one has none (no-op)."""
        if isinstance(self._act, RecurrentTorchPolicy):
            self._act.reset_hidden(rows)

    def __call__(self, state: npt.ArrayLike) -> npt.NDArray[np.float32]:
        return self.act(state)

    def describe(self) -> dict[str, Any]:
        """Where the checkpoint comes from (for reports)."""
        return dict(self._meta)


#: Evaluates ``episodes`` episodes from ``seed`` of env ``(name, kwargs)`` with ``batch``
#: parallel envs, labelled ``label``: :func:`local_evaluator` here, or sharded over Ray tasks
#: (:func:`mapless.train.distributed.evaluation.ray_evaluator`). Same seeds, same numbers.
EnvEvaluator = Callable[[str, dict[str, Any], int, int, int, str], EvalResult]


def local_evaluator(policy: Policy) -> EnvEvaluator:
    """Evaluate ``policy`` in this process (one vector env of ``min(batch, episodes)``)."""

    def run(
        name: str, kwargs: dict[str, Any], episodes: int, seed: int, batch: int, label: str
    ) -> EvalResult:
        from mapless.train.envs import make_vec_env

        env = make_vec_env(name, min(batch, episodes), seed, **kwargs)
        try:
            return evaluate(env, policy, episodes, seed, label)
        finally:
            env.close()

    return run


def shared_maps() -> dict[str, Path]:
    """The real map_server maps in the shared data (:mod:`mapless.runtime.data`) that exist on
    this machine, by name."""
    return existing_shared(SHARED_MAPS)


@dataclass(frozen=True)
class Place:
    """Where a set of episodes is evaluated: a report name and how to build its simulator."""

    name: str
    scenario: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    is_map: bool = False


def heldout_places(
    scenario: str,
    maps: bool = True,
    env_kwargs: dict[str, Any] | None = None,
) -> list[Place]:
    """The places of the held-out evaluation: the procedural test split (and the training
    scenario, when it is not procedural), then each shared map (``map:<name>``)."""
    from mapless.train.envs import TOY, heldout_env_kwargs

    names = [TOY] if scenario == TOY else ["procedural"]
    if scenario not in names:
        names.append(scenario)
    places = [Place(n, n, {**(env_kwargs or {}), **heldout_env_kwargs(n)}) for n in names]
    if maps and scenario != TOY:
        for name, path in shared_maps().items():
            kwargs = {**(env_kwargs or {}), "map_yaml": str(path)}
            places.append(Place(f"map:{name}", "map", kwargs, is_map=True))
    return places


def heldout_evaluation(
    policy: Policy,
    scenario: str,
    episodes: int = 200,
    maps: bool = True,
    map_episodes: int = 20,
    seed: int | None = None,
    batch: int = 50,
    env_kwargs: dict[str, Any] | None = None,
    per_episode: bool = False,
    evaluator: EnvEvaluator | None = None,
) -> dict[str, Any]:
    """The final evaluation: ``episodes`` held-out procedural episodes (and the training
    scenario's, when it is not procedural), plus ``map_episodes`` in each shared map
    (see :func:`heldout_places`); ``per_episode`` keeps each episode's outcome, return and
    length in the results. ``evaluator`` runs each place (default: here, in this process;
    :func:`mapless.train.distributed.evaluation.ray_evaluator` shards it over Ray tasks)."""

    run = evaluator or local_evaluator(policy)
    if seed is None:
        seed = heldout_seed()
    results: dict[str, Any] = {}
    for place in heldout_places(scenario, maps, env_kwargs):
        n = map_episodes if place.is_map else episodes
        label = place.name.removeprefix("map:")
        result = run(place.scenario, place.env_kwargs, n, seed, batch, label)
        results[place.name] = result.to_dict(per_episode=per_episode)
        log.info("held-out %s: %s", place.name, result.to_dict(per_episode=False))
    return {"seed": seed, "episodes": episodes, "map_episodes": map_episodes, "results": results}


def heldout_seed() -> int:
    """First seed of the held-out test range (the simulator's TEST_SEEDS when available)."""
    try:
        from mapless.sim.scenarios import TEST_SEEDS
    except ImportError:
        return 2_000_000
    return int(TEST_SEEDS.start)


def write_json(data: dict[str, Any], path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    return p


__all__ = [
    "CheckpointPolicy",
    "EnvEvaluator",
    "EvalResult",
    "Place",
    "Policy",
    "evaluate",
    "heldout_evaluation",
    "heldout_places",
    "heldout_seed",
    "local_evaluator",
    "run_episodes",
    "torch_policy",
    "write_json",
]
