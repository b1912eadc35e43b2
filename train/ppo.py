"""Proximal Policy Optimization, written as small importable functions (CleanRL-style names).

One PPO iteration is :func:`collect_rollout` (``num_steps`` steps of ``num_envs`` envs with
the current policy) followed by :func:`ppo_update` (``update_epochs`` passes of minibatch
gradient steps on the clipped surrogate, the value loss and the entropy bonus).

Truncation vs termination (Gymnasium 1.x)
-----------------------------------------
A transition that ends its episode by *termination* (goal, collision) has no future: its TD
target is ``r``. One that ends by *truncation* (time limit) does: its TD target is
``r + γ·V(final_obs)``. Advantages never flow across an episode boundary of either kind.
Where the final observation is depends on the vector env's autoreset mode
(``env.metadata["autoreset_mode"]``):

* ``NEXT_STEP`` (``SyncVectorEnv``'s default): the step that ends an episode returns the final
  observation; the *next* step ignores the action and returns the reset observation with
  reward 0. That step is not a real transition: it is kept out of the update (``valid`` mask).
* ``SAME_STEP`` (the simulator's batched env): the step that ends an episode returns the reset
  observation, and the final one is in ``infos["final_obs"]`` where ``infos["_final_obs"]``
  is true. We evaluate V on it for truncated episodes.

:func:`compute_gae` is written for explicit per-step ``next_values`` so both modes share it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from mapless.sim.outcomes import Outcome
from mapless.train.errors import TrainError
from mapless.train.models import ActorCritic, clip_action

NEXT_STEP = "NextStep"
SAME_STEP = "SameStep"
DISABLED = "Disabled"


@dataclass
class PPOConfig:
    """PPO hyperparameters (defaults tuned for the mapless navigation task).

    Attributes:
        num_envs: parallel environments per rollout.
        num_steps: steps per environment per rollout (batch = num_envs × num_steps).
        learning_rate: Adam step size (annealed linearly to 0 when ``anneal_lr``).
        anneal_lr: anneal the learning rate linearly over the step budget.
        gamma: discount factor.
        gae_lambda: GAE λ.
        num_minibatches: minibatches per epoch.
        update_epochs: passes over the batch per update.
        norm_adv: normalize advantages per minibatch.
        clip_coef: surrogate clipping ε (the paper's 0.2).
        clip_vloss: clip the value loss around the old values (with ``clip_coef``).
        ent_coef: entropy bonus coefficient.
        vf_coef: value loss coefficient.
        max_grad_norm: global gradient-norm clip.
        target_kl: stop the epochs early when approx-KL exceeds this (None: never).
        adam_eps: Adam epsilon.
        reward_scale: rewards are multiplied by this before GAE (value targets are in
            scaled units; logged returns are not scaled). Use ~0.01 for the paper's reward,
            whose terms are in the hundreds.
    """

    num_envs: int = 64
    num_steps: int = 64
    learning_rate: float = 3e-4
    anneal_lr: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    num_minibatches: int = 4
    update_epochs: int = 4
    norm_adv: bool = True
    clip_coef: float = 0.2
    clip_vloss: bool = True
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = None
    adam_eps: float = 1e-5
    reward_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.num_envs < 1 or self.num_steps < 1:
            raise TrainError(
                f"num_envs and num_steps must be >= 1, got {self.num_envs}, {self.num_steps}"
            )
        if self.num_minibatches < 1 or self.update_epochs < 1:
            raise TrainError("num_minibatches and update_epochs must be >= 1")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise TrainError(
                f"gamma and gae_lambda must be in [0, 1], got {self.gamma}, {self.gae_lambda}"
            )

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# --------------------------------------------------------------------------- pure functions


def compute_gae(
    rewards: npt.ArrayLike,
    values: npt.ArrayLike,
    next_values: npt.ArrayLike,
    terminations: npt.ArrayLike,
    episode_ends: npt.ArrayLike,
    gamma: float,
    gae_lambda: float,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Generalized advantage estimation over a (T, N) rollout; returns (advantages, returns).

    ``δ_t = r_t + γ·(1 − term_t)·next_values_t − values_t`` and
    ``A_t = δ_t + γλ·(1 − end_t)·A_{t+1}``; ``returns = advantages + values``.

    Args:
        rewards: (T, N) reward of each transition.
        values: (T, N) V(obs_t) under the rollout policy.
        next_values: (T, N) V of the observation that *followed* transition t in its own
            episode (for a truncated episode's last step: V(final_obs)); ignored where
            ``terminations`` is true.
        terminations: (T, N) true where transition t terminated its episode (no bootstrap).
        episode_ends: (T, N) true where transition t ended its episode (terminated or
            truncated): advantages do not propagate back across it.
        gamma: discount.
        gae_lambda: λ.
    """
    r = np.asarray(rewards, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    nv = np.asarray(next_values, dtype=np.float64)
    term = np.asarray(terminations, dtype=bool)
    end = np.asarray(episode_ends, dtype=bool) | term
    if not (r.shape == v.shape == nv.shape == term.shape == end.shape) or r.ndim != 2:
        raise TrainError(
            "compute_gae needs equal (T, N) arrays, got shapes "
            f"rewards {r.shape}, values {v.shape}, next_values {nv.shape}, "
            f"terminations {term.shape}, episode_ends {end.shape}"
        )
    deltas = r + gamma * np.where(term, 0.0, nv) - v
    advantages = np.zeros_like(r)
    last = np.zeros(r.shape[1], dtype=np.float64)
    for t in reversed(range(r.shape[0])):
        last = deltas[t] + gamma * gae_lambda * np.where(end[t], 0.0, last)
        advantages[t] = last
    returns = advantages + v
    return advantages.astype(np.float32), returns.astype(np.float32)


def normalize_advantages(advantages: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Zero mean, unit (sample) standard deviation; a single element is returned centred."""
    if advantages.numel() < 2:
        return advantages - advantages.mean()
    return (advantages - advantages.mean()) / (advantages.std() + eps)


def clipped_surrogate_loss(
    ratio: torch.Tensor, advantages: torch.Tensor, clip_coef: float
) -> torch.Tensor:
    """PPO's policy loss: ``mean(max(−A·ρ, −A·clip(ρ, 1−ε, 1+ε)))`` (to be minimized)."""
    pg_loss1 = -advantages * ratio
    pg_loss2 = -advantages * torch.clamp(ratio, 1.0 - clip_coef, 1.0 + clip_coef)
    return torch.max(pg_loss1, pg_loss2).mean()


def value_loss(
    new_values: torch.Tensor,
    old_values: torch.Tensor,
    returns: torch.Tensor,
    clip_coef: float | None = None,
) -> torch.Tensor:
    """``0.5·mean((V − R)²)``, or with ``clip_coef`` the pessimistic clipped form:
    ``0.5·mean(max((V − R)², (V_old + clip(V − V_old, ±ε) − R)²))``."""
    v_loss_unclipped = (new_values - returns).square()
    if clip_coef is None:
        return 0.5 * v_loss_unclipped.mean()
    v_clipped = old_values + torch.clamp(new_values - old_values, -clip_coef, clip_coef)
    v_loss_clipped = (v_clipped - returns).square()
    return 0.5 * torch.max(v_loss_unclipped, v_loss_clipped).mean()


def approx_kl(logratio: torch.Tensor) -> torch.Tensor:
    """Low-variance estimator of KL(old‖new): ``mean((ρ − 1) − log ρ)`` (Schulman's k3)."""
    return ((logratio.exp() - 1.0) - logratio).mean()


def clip_fraction(ratio: torch.Tensor, clip_coef: float) -> torch.Tensor:
    """Fraction of samples whose ratio lies outside [1 − ε, 1 + ε]."""
    return ((ratio - 1.0).abs() > clip_coef).float().mean()


def explained_variance(y_pred: npt.ArrayLike, y_true: npt.ArrayLike) -> float:
    """``1 − Var(y − ŷ)/Var(y)``; NaN when Var(y) is 0."""
    yp = np.asarray(y_pred, dtype=np.float64)
    yt = np.asarray(y_true, dtype=np.float64)
    var_y = float(np.var(yt))
    return math.nan if var_y == 0.0 else float(1.0 - np.var(yt - yp) / var_y)


def annealed_learning_rate(base_lr: float, progress: float) -> float:
    """Linear annealing: ``base_lr · (1 − progress)`` with progress in [0, 1] (clamped)."""
    return base_lr * (1.0 - min(max(progress, 0.0), 1.0))


# --------------------------------------------------------------------------- rollouts


def autoreset_mode(env: Any) -> str:
    """The vector env's autoreset mode as a string (``NextStep``, ``SameStep``, ``Disabled``)."""
    mode = getattr(env, "metadata", {}).get("autoreset_mode", NEXT_STEP)
    name = getattr(mode, "value", mode)
    name = str(name)
    if name not in (NEXT_STEP, SAME_STEP, DISABLED):
        raise TrainError(f"unknown autoreset_mode {mode!r} of {type(env).__name__}")
    if name == DISABLED:
        raise TrainError(
            f"{type(env).__name__} has autoreset disabled; PPO needs NEXT_STEP or SAME_STEP"
        )
    return name


@dataclass
class RolloutBuffer:
    """Storage for one rollout of T steps × N envs (CleanRL names, numpy arrays)."""

    obs: npt.NDArray[np.float32]
    actions: npt.NDArray[np.float32]
    logprobs: npt.NDArray[np.float32]
    rewards: npt.NDArray[np.float32]
    values: npt.NDArray[np.float32]
    next_values: npt.NDArray[np.float32]
    terminations: npt.NDArray[np.bool_]
    episode_ends: npt.NDArray[np.bool_]
    valid: npt.NDArray[np.bool_]

    @classmethod
    def empty(cls, num_steps: int, num_envs: int, obs_dim: int, action_dim: int) -> RolloutBuffer:
        t, n = num_steps, num_envs
        return cls(
            obs=np.zeros((t, n, obs_dim), np.float32),
            actions=np.zeros((t, n, action_dim), np.float32),
            logprobs=np.zeros((t, n), np.float32),
            rewards=np.zeros((t, n), np.float32),
            values=np.zeros((t, n), np.float32),
            next_values=np.zeros((t, n), np.float32),
            terminations=np.zeros((t, n), bool),
            episode_ends=np.zeros((t, n), bool),
            valid=np.ones((t, n), bool),
        )


@dataclass
class EpisodeRecord:
    """One finished training episode."""

    env_index: int
    episode_return: float
    length: int
    outcome: int  # a mapless.sim Outcome code (RUNNING when the env does not say)


@dataclass
class RolloutState:
    """What carries over between rollouts: the current obs and per-env episode accumulators."""

    next_obs: npt.NDArray[np.float32]
    mode: str
    pending_reset: npt.NDArray[np.bool_]  # NEXT_STEP: the next step is an autoreset step
    episode_return: npt.NDArray[np.float64]
    episode_length: npt.NDArray[np.int64]
    episodes: list[EpisodeRecord] = field(default_factory=list)

    @classmethod
    def start(cls, env: Any, seed: int | None) -> RolloutState:
        obs, _ = env.reset(seed=seed)
        n = int(env.num_envs)
        return cls(
            next_obs=np.asarray(obs, dtype=np.float32),
            mode=autoreset_mode(env),
            pending_reset=np.zeros(n, bool),
            episode_return=np.zeros(n, np.float64),
            episode_length=np.zeros(n, np.int64),
        )


def _final_obs(infos: dict[str, Any], which: npt.NDArray[np.bool_]) -> npt.NDArray[np.float32]:
    """Final observations of the envs in ``which`` from a SAME_STEP step's infos."""
    if "final_obs" not in infos:
        raise TrainError(
            "SAME_STEP vector env ended an episode but infos has no 'final_obs'; cannot "
            "bootstrap the truncated episode's value"
        )
    final = infos["final_obs"]
    rows = [np.asarray(final[i], dtype=np.float32) for i in np.flatnonzero(which)]
    return np.stack(rows)


def _info_value(infos: dict[str, Any], key: str, i: int, mode: str) -> Any:
    """``infos[key][i]`` of a finishing env (from ``final_info`` under SAME_STEP if present)."""
    source = infos
    if (
        mode == SAME_STEP
        and isinstance(infos.get("final_info"), dict)
        and key in infos["final_info"]
    ):
        source = infos["final_info"]
    if key not in source:
        return None
    mask = source.get(f"_{key}")
    if mask is not None and not bool(np.asarray(mask)[i]):
        return None
    return np.asarray(source[key])[i]


def episode_outcome(infos: dict[str, Any], i: int, mode: str, terminated: bool) -> int:
    """Outcome code of env i's finished episode: mapless.sim's ``episode_outcome`` info,
    else ``is_success`` (goal / timeout-or-failure), else 0 (unknown)."""
    outcome = _info_value(infos, "episode_outcome", i, mode)
    if outcome is not None:
        return int(outcome)
    success = _info_value(infos, "is_success", i, mode)
    if success is not None:
        if bool(success):
            return Outcome.GOAL
        return Outcome.COLLISION if terminated else Outcome.TIMEOUT
    return Outcome.RUNNING


class RecurrentRollout(Protocol):
    """What :func:`collect_rollout` runs instead of a feed-forward model: a recurrent model
    with its per-env hidden states (:class:`mapless.train.recurrent.RolloutMemory`)."""

    def sample(
        self, obs: torch.Tensor, step: int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]: ...

    def end_step(
        self, done: npt.NDArray[np.bool_], valid: npt.NDArray[np.bool_], mode: str
    ) -> None: ...

    def final_value(self, obs: torch.Tensor, rows: npt.NDArray[np.bool_]) -> torch.Tensor: ...

    def last_value(self, obs: torch.Tensor) -> torch.Tensor: ...


@torch.inference_mode()
def collect_rollout(
    env: Any,
    model: ActorCritic,
    state: RolloutState,
    buffer: RolloutBuffer,
    memory: RecurrentRollout | None = None,
) -> int:
    """Fill ``buffer`` with one rollout from ``env`` using the stochastic policy.

    Finished episodes are appended to ``state.episodes``. The observation normalizer is not
    updated here (it is frozen for the rollout so that logprobs and values stay consistent).
    Returns the number of real env steps collected (NEXT_STEP autoreset steps excluded).
    With ``memory`` (the recurrent variant) the memory's recurrent model acts and values
    instead of ``model``, carrying each env's hidden state.
    """
    num_steps, num_envs = buffer.rewards.shape
    steps = 0
    for step in range(num_steps):
        obs_t = torch.as_tensor(state.next_obs)
        if memory is None:
            action, logprob, value = model.sample_action_and_value(obs_t)
        else:
            action, logprob, value = memory.sample(obs_t, step)
        action_np = action.numpy()  # a view (no copy), as are the next two
        buffer.obs[step] = state.next_obs
        buffer.actions[step] = action_np
        buffer.logprobs[step] = logprob.numpy()
        buffer.values[step] = value.numpy()
        valid = ~state.pending_reset
        buffer.valid[step] = valid

        next_obs, reward, terminated, truncated, infos = env.step(clip_action(action_np))
        reward = np.where(valid, np.asarray(reward, dtype=np.float64), 0.0)
        terminated = np.asarray(terminated, dtype=bool) & valid
        truncated = np.asarray(truncated, dtype=bool) & valid
        done = terminated | truncated
        buffer.rewards[step] = reward
        buffer.terminations[step] = terminated
        buffer.episode_ends[step] = done
        steps += int(valid.sum())
        if memory is not None:
            memory.end_step(done, valid, state.mode)

        state.episode_return += reward
        state.episode_length += valid
        for i in np.flatnonzero(done):
            state.episodes.append(
                EpisodeRecord(
                    env_index=int(i),
                    episode_return=float(state.episode_return[i]),
                    length=int(state.episode_length[i]),
                    outcome=episode_outcome(infos, int(i), state.mode, bool(terminated[i])),
                )
            )
        state.episode_return[done] = 0.0
        state.episode_length[done] = 0

        next_obs = np.asarray(next_obs, dtype=np.float32)
        if state.mode == SAME_STEP:
            bootstrap = truncated & ~terminated
            if bootstrap.any():
                final_obs = torch.as_tensor(_final_obs(infos, bootstrap))
                if memory is None:
                    final_values = model.get_value(final_obs)
                else:
                    final_values = memory.final_value(final_obs, bootstrap)
                # Stored now, and kept: values[step + 1] belongs to the new episode.
                buffer.next_values[step, bootstrap] = final_values.numpy()
            state.pending_reset = np.zeros(num_envs, bool)
        else:  # NEXT_STEP: next_obs is the final obs of a finished episode; step after resets
            state.pending_reset = done.copy()
        state.next_obs = next_obs

    last_obs = torch.as_tensor(state.next_obs)
    if memory is None:
        last_value = model.get_value(last_obs).numpy()
    else:
        last_value = memory.last_value(last_obs).numpy()
    following = np.concatenate([buffer.values[1:], last_value[None]], axis=0)
    if state.mode == SAME_STEP:
        # Where an episode ended, the following value is the new episode's: keep the
        # bootstrap stored above for truncations (terminations ignore next_values).
        keep = buffer.episode_ends & ~buffer.terminations
        buffer.next_values[:] = np.where(keep, buffer.next_values, following)
    else:
        buffer.next_values[:] = following
    return steps


# --------------------------------------------------------------------------- update


def ppo_update(
    model: ActorCritic,
    optimizer: torch.optim.Optimizer,
    buffer: RolloutBuffer,
    advantages: npt.NDArray[np.float32],
    returns: npt.NDArray[np.float32],
    config: PPOConfig,
    rng: np.random.Generator,
) -> dict[str, float]:
    """Minibatch epochs of PPO on one rollout; returns the logged statistics.

    Only ``buffer.valid`` transitions are used. After the gradient steps the observation
    normalizer absorbs this rollout's observations (if the model is in training mode), so
    the statistics used during a rollout are always those of earlier rollouts.
    """
    valid = buffer.valid.reshape(-1)
    obs_dim = buffer.obs.shape[-1]
    b_obs = torch.as_tensor(buffer.obs.reshape(-1, obs_dim)[valid])
    b_actions = torch.as_tensor(buffer.actions.reshape(-1, buffer.actions.shape[-1])[valid])
    b_logprobs = torch.as_tensor(buffer.logprobs.reshape(-1)[valid])
    b_advantages = torch.as_tensor(advantages.reshape(-1)[valid])
    b_returns = torch.as_tensor(returns.reshape(-1)[valid])
    b_values = torch.as_tensor(buffer.values.reshape(-1)[valid])
    n = b_obs.shape[0]
    if n == 0:
        raise TrainError("rollout holds no valid transitions to learn from")

    clipfracs: list[float] = []
    losses: tuple[torch.Tensor, ...] = (torch.zeros(()),) * 5
    epochs_done = 0
    for _epoch in range(config.update_epochs):
        permutation = rng.permutation(n)
        for mb_inds_np in np.array_split(permutation, config.num_minibatches):
            if mb_inds_np.size == 0:
                continue
            mb_inds = torch.as_tensor(mb_inds_np)
            _, newlogprob, entropy, newvalue = model.get_action_and_value(
                b_obs[mb_inds], b_actions[mb_inds]
            )
            losses = minibatch_step(
                model,
                optimizer,
                config,
                newlogprob,
                entropy,
                newvalue,
                b_logprobs[mb_inds],
                b_advantages[mb_inds],
                b_values[mb_inds],
                b_returns[mb_inds],
                clipfracs,
            )
        epochs_done += 1
        if config.target_kl is not None and float(losses[3]) > config.target_kl:
            break

    model.obs_normalizer.update(b_obs)
    return update_stats(model, optimizer, losses, clipfracs, epochs_done, b_values, b_returns)


def minibatch_step(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    config: PPOConfig,
    newlogprob: torch.Tensor,
    entropy: torch.Tensor,
    newvalue: torch.Tensor,
    logprobs: torch.Tensor,
    advantages: torch.Tensor,
    values: torch.Tensor,
    returns: torch.Tensor,
    clipfracs: list[float],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One gradient step of PPO's loss on a minibatch (the new log-probabilities, entropies
    and values against the rollout's); appends the clip fraction to ``clipfracs`` and returns
    (policy loss, value loss, entropy, approx-KL, old approx-KL)."""
    logratio = newlogprob - logprobs
    ratio = logratio.exp()
    with torch.no_grad():
        old_kl = (-logratio).mean()
        kl = approx_kl(logratio)
        clipfracs.append(float(clip_fraction(ratio, config.clip_coef)))
    mb_advantages = advantages
    if config.norm_adv:
        mb_advantages = normalize_advantages(mb_advantages)
    pg_loss = clipped_surrogate_loss(ratio, mb_advantages, config.clip_coef)
    v_loss = value_loss(
        newvalue,
        values,
        returns,
        config.clip_coef if config.clip_vloss else None,
    )
    entropy_loss = entropy.mean()
    loss = pg_loss - config.ent_coef * entropy_loss + config.vf_coef * v_loss
    optimizer.zero_grad()
    loss.backward()  # type: ignore[no-untyped-call]  # unannotated in torch
    nn.utils.clip_grad_norm_(model.parameters(), config.max_grad_norm)
    optimizer.step()
    return pg_loss, v_loss, entropy_loss, kl, old_kl


def update_stats(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    losses: tuple[torch.Tensor, ...],
    clipfracs: list[float],
    epochs_done: int,
    values: torch.Tensor,
    returns: torch.Tensor,
) -> dict[str, float]:
    """The logged statistics of an update (the last minibatch's losses)."""
    pg_loss, v_loss, entropy_loss, kl, old_kl = losses
    logstd = model.actor_logstd
    assert isinstance(logstd, torch.Tensor)
    return {
        "policy_loss": float(pg_loss.detach()),
        "value_loss": float(v_loss.detach()),
        "entropy": float(entropy_loss.detach()),
        "approx_kl": float(kl),
        "old_approx_kl": float(old_kl),
        "clipfrac": float(np.mean(clipfracs)) if clipfracs else 0.0,
        "explained_variance": explained_variance(values.numpy(), returns.numpy()),
        "learning_rate": float(optimizer.param_groups[0]["lr"]),
        "epochs": float(epochs_done),
        "action_std": float(logstd.detach().exp().mean()),
    }


__all__ = [
    "NEXT_STEP",
    "SAME_STEP",
    "EpisodeRecord",
    "PPOConfig",
    "RecurrentRollout",
    "RolloutBuffer",
    "RolloutState",
    "annealed_learning_rate",
    "approx_kl",
    "autoreset_mode",
    "clip_fraction",
    "clipped_surrogate_loss",
    "collect_rollout",
    "compute_gae",
    "episode_outcome",
    "explained_variance",
    "minibatch_step",
    "normalize_advantages",
    "ppo_update",
    "update_stats",
    "value_loss",
]
