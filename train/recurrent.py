"""The recurrent actor-critic (GRU) and its PPO: the contract's ``recurrent`` memory variant.

``mapless train --recurrent H`` trains :class:`RecurrentActorCritic`: the observation
normalizer (buffers inside the model, as in :mod:`mapless.train.models`), an encoder
(``Linear(14, width)`` and ``depth`` residual blocks), a ``GRUCell(width, H)`` and two heads
(actor: Gaussian mean; critic: value) that see the encoder's features and the new hidden
state side by side. The GRU is shared by actor and critic. The deployable policy
(:meth:`RecurrentActorCritic.policy_module`) maps ``(obs, h_in)`` to ``(action, h_out)``: that
is what export puts into ONNX and what the runtime runs, carrying ``h_out`` into the next
step (:mod:`mapless.runtime.memory`).

PPO follows CleanRL's ``ppo_*_lstm``: the rollout keeps each env's hidden state, stores the
hidden state at the start of the rollout and where each episode starts (the hidden state is
zeroed there); the update minibatches by *environments* (whole sequences) and recomputes the
hidden states over each sequence with the same resets, so that the gradient flows through time
(:func:`recurrent_ppo_update`). The loss of each minibatch is :func:`mapless.train.ppo.
minibatch_step`, the one the feed-forward update uses.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from mapless.train.errors import TrainError
from mapless.train.models import (
    _HALF_LOG_2PI,
    ACTIVATIONS,
    ActorCritic,
    ModelConfig,
    ObsNormalizer,
    ResidualBlock,
    _layer,
    gaussian_entropy,
    gaussian_log_prob,
)
from mapless.train.ppo import (
    SAME_STEP,
    PPOConfig,
    RolloutBuffer,
    minibatch_step,
    update_stats,
)


def _gru(in_dim: int, hidden: int) -> nn.GRUCell:
    """A GRU cell with orthogonal weights and zero biases (CleanRL's LSTM initialization)."""
    cell = nn.GRUCell(in_dim, hidden)
    for name, param in cell.named_parameters():
        if "bias" in name:
            nn.init.zeros_(param)
        else:
            nn.init.orthogonal_(param, 1.0)
    return cell


def _head(in_dim: int, width: int, out_dim: int, act: type[nn.Module], gain: float) -> nn.Module:
    return nn.Sequential(_layer(in_dim, width, math.sqrt(2)), act(), _layer(width, out_dim, gain))


class RecurrentDeterministicPolicy(nn.Module):
    """``(obs (B, 14), h_in (B, H)) -> (action (B, 2) in [−1, 1], h_out (B, H))``.

    It shares (does not copy) the modules of the :class:`RecurrentActorCritic` it came from.
    This is what export puts in ONNX and what evaluation runs.
    """

    def __init__(
        self, obs_normalizer: ObsNormalizer, encoder: nn.Module, gru: nn.GRUCell, actor: nn.Module
    ) -> None:
        super().__init__()
        self.obs_normalizer = obs_normalizer
        self.encoder = encoder
        self.gru = gru
        self.actor = actor

    def forward(self, obs: torch.Tensor, h_in: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        e = self.encoder(self.obs_normalizer(obs))
        h_out = self.gru(e, h_in)
        action = torch.clamp(self.actor(torch.cat([e, h_out], dim=-1)), -1.0, 1.0)
        return action, h_out


class RecurrentActorCritic(nn.Module):
    """GRU actor-critic (see the module docstring); ``config.recurrent`` is the hidden size."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if config.recurrent < 1:
            raise TrainError(f"a recurrent model needs recurrent >= 1, got {config.recurrent}")
        self.config = config
        width, hidden = config.width, config.recurrent
        act = ACTIVATIONS[config.activation]
        self.obs_normalizer = ObsNormalizer(config.obs_dim, clip=config.obs_clip)
        layers: list[nn.Module] = [_layer(config.obs_dim, width, math.sqrt(2))]
        layers += [ResidualBlock(width, act) for _ in range(config.depth)]
        self.encoder = nn.Sequential(*layers, act())
        self.gru = _gru(width, hidden)
        self.actor = _head(width + hidden, width, config.action_dim, act, 0.01)
        self.critic = _head(width + hidden, width, 1, act, 1.0)
        self.actor_logstd = nn.Parameter(torch.full((1, config.action_dim), config.init_log_std))

    @property
    def arch(self) -> str:
        return f"gru{self.config.recurrent}"

    @property
    def hidden_size(self) -> int:
        return int(self.config.recurrent)

    def initial_hidden(self, n: int) -> torch.Tensor:
        """The hidden state of ``n`` episodes that start now: zeros (n, H)."""
        return torch.zeros(n, self.hidden_size)

    def step(self, obs: torch.Tensor, hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One time step: (head features (B, width + H), new hidden (B, H))."""
        e = self.encoder(self.obs_normalizer(obs))
        h = self.gru(e, hidden)
        return torch.cat([e, h], dim=-1), h

    def sequence(
        self, obs: torch.Tensor, hidden: torch.Tensor, starts: torch.Tensor
    ) -> torch.Tensor:
        """Head features (T, B, width + H) of a (T, B, obs) sequence from hidden (B, H), with
        the hidden state zeroed before every step where ``starts`` (T, B) is true."""
        steps, batch = obs.shape[0], obs.shape[1]
        e = self.encoder(self.obs_normalizer(obs.reshape(steps * batch, -1)))
        e = e.reshape(steps, batch, -1)
        keep = (~starts).to(e.dtype).unsqueeze(-1)
        h = hidden
        out = []
        for t in range(steps):
            h = self.gru(e[t], h * keep[t])
            out.append(h)
        return torch.cat([e, torch.stack(out)], dim=-1)

    def value(self, features: torch.Tensor) -> torch.Tensor:
        v: torch.Tensor = self.critic(features)
        return v.squeeze(-1)

    @torch.no_grad()
    def sample_action_and_value(
        self, obs: torch.Tensor, hidden: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Rollout step: (raw action sample, logprob, value, new hidden)."""
        features, h = self.step(obs, hidden)
        mean = self.actor(features)
        noise = torch.randn_like(mean)
        action = mean + self.actor_logstd.exp() * noise
        logprob = -0.5 * noise.square().sum(-1) - (self.actor_logstd + _HALF_LOG_2PI).sum()
        return action, logprob, self.value(features), h

    @torch.no_grad()
    def get_value(self, obs: torch.Tensor, hidden: torch.Tensor) -> torch.Tensor:
        """V(obs) given the hidden state before it (the hidden state is not advanced)."""
        features, _ = self.step(obs, hidden)
        return self.value(features)

    def evaluate_actions(
        self, features: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(logprob, entropy, value) of ``action`` at head ``features`` (any leading shape)."""
        mean: torch.Tensor = self.actor(features)
        logstd = self.actor_logstd.expand_as(mean)
        return (
            gaussian_log_prob(action, mean, logstd),
            gaussian_entropy(logstd),
            self.value(features),
        )

    def policy_module(self) -> RecurrentDeterministicPolicy:
        """The deployable deterministic policy (shares this model's parameters and buffers)."""
        return RecurrentDeterministicPolicy(self.obs_normalizer, self.encoder, self.gru, self.actor)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


class RolloutMemory:
    """The hidden states of a recurrent rollout (what :func:`mapless.train.ppo.collect_rollout`
    calls instead of the feed-forward model when it is given one).

    Attributes:
        model: the recurrent actor-critic the rollout runs.
        hidden: each env's current hidden state (N, H).
        next_start: per env, whether its next step begins an episode (hidden zeroed first).
        starts: (T, N) where each step of the last rollout began an episode.
        initial_hidden: (N, H) the hidden states before the last rollout's first step.
    """

    def __init__(self, model: RecurrentActorCritic, num_steps: int, num_envs: int) -> None:
        self.model = model
        self.num_envs = num_envs
        self.starts = np.zeros((num_steps, num_envs), bool)
        self.initial_hidden = np.zeros((num_envs, model.hidden_size), np.float32)
        self.restart()

    def restart(self) -> None:
        """Every env starts a new episode (the envs were reset)."""
        self.hidden = self.model.initial_hidden(self.num_envs)
        self.next_start = np.ones(self.num_envs, bool)

    def _masked(self) -> torch.Tensor:
        keep = torch.as_tensor(~self.next_start, dtype=self.hidden.dtype).unsqueeze(-1)
        return self.hidden * keep

    def sample(
        self, obs: torch.Tensor, step: int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(action, logprob, value) of rollout step ``step``; advances the hidden states."""
        if step == 0:
            self.initial_hidden = self.hidden.numpy().copy()
        self.starts[step] = self.next_start
        action, logprob, value, self.hidden = self.model.sample_action_and_value(
            obs, self._masked()
        )
        return action, logprob, value

    def end_step(
        self, done: npt.NDArray[np.bool_], valid: npt.NDArray[np.bool_], mode: str
    ) -> None:
        """After a step: which envs begin an episode at the next one (SAME_STEP: those that
        ended one; NEXT_STEP: those whose step was an autoreset step)."""
        self.next_start = done.copy() if mode == SAME_STEP else ~valid

    def final_value(self, obs: torch.Tensor, rows: npt.NDArray[np.bool_]) -> torch.Tensor:
        """V of the final observations of the envs in ``rows`` (their episodes continue the
        hidden state of the step that ended them)."""
        return self.model.get_value(obs, self.hidden[torch.as_tensor(rows)])

    def last_value(self, obs: torch.Tensor) -> torch.Tensor:
        """V of the observations after the rollout (bootstrap of unfinished episodes)."""
        return self.model.get_value(obs, self._masked())


def recurrent_ppo_update(
    memory: RolloutMemory,
    optimizer: torch.optim.Optimizer,
    buffer: RolloutBuffer,
    advantages: npt.NDArray[np.float32],
    returns: npt.NDArray[np.float32],
    config: PPOConfig,
    rng: np.random.Generator,
) -> dict[str, float]:
    """PPO epochs on one recurrent rollout, minibatched by environments (whole sequences).

    Each minibatch's hidden states are recomputed from the rollout's initial hidden state,
    zeroed where episodes started; only ``buffer.valid`` steps enter the loss. The normalizer
    absorbs the rollout's observations afterwards, as in :func:`mapless.train.ppo.ppo_update`.
    """
    model = memory.model
    num_envs = buffer.rewards.shape[1]
    if config.num_minibatches > num_envs:
        raise TrainError(
            f"a recurrent update minibatches by environments: num_minibatches "
            f"{config.num_minibatches} > num_envs {num_envs}"
        )
    obs = torch.as_tensor(buffer.obs)
    actions = torch.as_tensor(buffer.actions)
    logprobs = torch.as_tensor(buffer.logprobs)
    values = torch.as_tensor(buffer.values)
    adv = torch.as_tensor(advantages)
    ret = torch.as_tensor(returns)
    valid = torch.as_tensor(buffer.valid)
    starts = torch.as_tensor(memory.starts)
    h0 = torch.as_tensor(memory.initial_hidden)
    if not bool(valid.any()):
        raise TrainError("rollout holds no valid transitions to learn from")

    clipfracs: list[float] = []
    losses: tuple[torch.Tensor, ...] = (torch.zeros(()),) * 5
    epochs_done = 0
    for _epoch in range(config.update_epochs):
        for envs_np in np.array_split(rng.permutation(num_envs), config.num_minibatches):
            envs = torch.as_tensor(envs_np)
            mask = valid[:, envs]
            features = model.sequence(obs[:, envs], h0[envs], starts[:, envs])
            newlogprob, entropy, newvalue = model.evaluate_actions(features, actions[:, envs])
            losses = minibatch_step(
                model,
                optimizer,
                config,
                newlogprob[mask],
                entropy.expand_as(newlogprob)[mask],
                newvalue[mask],
                logprobs[:, envs][mask],
                adv[:, envs][mask],
                values[:, envs][mask],
                ret[:, envs][mask],
                clipfracs,
            )
        epochs_done += 1
        if config.target_kl is not None and float(losses[3]) > config.target_kl:
            break

    flat_valid = valid.reshape(-1)
    model.obs_normalizer.update(obs.reshape(-1, obs.shape[-1])[flat_valid])
    return update_stats(
        model,
        optimizer,
        losses,
        clipfracs,
        epochs_done,
        values.reshape(-1)[flat_valid],
        ret.reshape(-1)[flat_valid],
    )


class RecurrentTorchPolicy:
    """A recurrent model's deterministic policy as a numpy callable that carries the hidden
    state per row: ``policy(obs (N, 14)) -> actions (N, 2)``; :meth:`reset_hidden` zeroes it
    (all rows, or the given ones) when episodes start."""

    def __init__(self, model: RecurrentActorCritic) -> None:
        self.module = model.policy_module()
        self.hidden_size = model.hidden_size
        self._h: torch.Tensor | None = None

    def reset_hidden(self, rows: npt.ArrayLike | None = None) -> None:
        """Zero the hidden state of ``rows`` (None: every row; the next call starts fresh)."""
        if rows is None or self._h is None:
            self._h = None
            return
        self._h[torch.as_tensor(np.asarray(rows, dtype=bool))] = 0.0

    def __call__(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        single = x.ndim == 1
        x = x.reshape(1, -1) if single else x
        if self._h is None or self._h.shape[0] != x.shape[0]:
            self._h = torch.zeros(x.shape[0], self.hidden_size)
        with torch.no_grad():
            action, self._h = self.module(x, self._h)
        result: npt.NDArray[np.float32] = action.numpy()
        return result[0] if single else result

    def act(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        return self(obs)


def recurrent_of(model: Any) -> RecurrentActorCritic | None:
    """``model`` if it is a recurrent actor-critic, else None."""
    return model if isinstance(model, RecurrentActorCritic) else None


#: Either actor-critic (what checkpoints hold and the trainer trains).
AnyActorCritic = ActorCritic | RecurrentActorCritic


def make_model(config: ModelConfig) -> AnyActorCritic:
    """The actor-critic of ``config``: recurrent when ``config.recurrent`` is set."""
    return RecurrentActorCritic(config) if config.recurrent else ActorCritic(config)


__all__ = [
    "AnyActorCritic",
    "RecurrentActorCritic",
    "RecurrentDeterministicPolicy",
    "RecurrentTorchPolicy",
    "RolloutMemory",
    "make_model",
    "recurrent_of",
    "recurrent_ppo_update",
]
