"""Actor-critic networks for PPO: the paper's residual architecture and its vanilla baseline.

Design (see ``docs/training.md``):

* **Observation normalization** lives inside the model (:class:`ObsNormalizer`): running mean
  and variance buffers, saved in the state dict and exported into the ONNX graph. Its statistics
  change only when :meth:`ObsNormalizer.update` is called *and* the module is in training mode;
  ``forward`` never changes them.
* **Actor and critic are separate networks** of identical architecture (no shared trunk).
* ``residual`` (the paper's contribution): ``Linear(14, width)`` → ``depth`` pre-activation
  residual blocks ``x + Linear(act(Linear(act(x))))`` → ``act`` → linear head. Defaults:
  width 64, depth 2, ReLU.
* ``vanilla`` (the paper's baseline): two fully connected tanh layers of 64 units → head.
* ``plain`` (an ablation, not in the paper): the residual network with the skip connections
  removed — same layers, widths, activation and initialization — to separate the effect of
  the skips from that of the extra depth.
* **Gaussian policy** with a state-independent, learned log-std. Actions are **clipped** to
  [−1, 1] (not tanh-squashed): PPO's log-probabilities are those of the unclipped Gaussian sample
  and the environment receives ``clamp(sample, -1, 1)``. The deterministic deployment action is
  ``clamp(mean, -1, 1)``: :meth:`ActorCritic.policy_module` is exactly that, and it is the one
  module that evaluation runs and export puts into ONNX.
* No BatchNorm, no Dropout: the policy computes the same function in rollout, update and
  deployment.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.distributions import Normal

from mapless.runtime.contract import ACTION_DIM, STATE_DIM
from mapless.train.errors import TrainError

ARCHS = ("residual", "vanilla", "plain")
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}


@dataclass
class ModelConfig:
    """Architecture of the actor-critic.

    Attributes:
        arch: ``residual`` (the paper's), ``vanilla`` (2×64 tanh MLP, the paper's baseline) or
            ``plain`` (the residual network without its skip connections; an ablation).
        width: hidden units per layer of the residual network (vanilla is always 64).
        depth: number of residual blocks (each block is two linear layers and a skip).
        activation: ``relu``, ``tanh`` or ``elu`` for the residual network (vanilla uses tanh).
        init_log_std: initial value of the state-independent log standard deviation.
        obs_clip: normalized observations are clipped to ±obs_clip (0 disables clipping).
        obs_dim: observation size (the contract's state, 14).
        action_dim: action size (left, right wheel, 2).
        recurrent: hidden size of a recurrent (GRU) actor-critic, the contract's recurrent
            memory variant (mapless.train.recurrent; docs/contract.md); 0: feed-forward.
    """

    arch: str = "residual"
    width: int = 64
    depth: int = 2
    activation: str = "relu"
    init_log_std: float = -0.5
    obs_clip: float = 5.0
    obs_dim: int = STATE_DIM
    action_dim: int = ACTION_DIM
    recurrent: int = 0

    def __post_init__(self) -> None:
        if self.arch not in ARCHS:
            raise TrainError(f"model arch must be one of {ARCHS}, got {self.arch!r}")
        if self.activation not in ACTIVATIONS:
            raise TrainError(
                f"model activation must be one of {tuple(ACTIVATIONS)}, got {self.activation!r}"
            )
        if self.width < 1 or self.depth < 0:
            raise TrainError(
                f"model width must be >= 1 and depth >= 0, got width={self.width}, "
                f"depth={self.depth}"
            )
        if self.obs_dim < 1 or self.action_dim < 1:
            raise TrainError(
                f"obs_dim and action_dim must be >= 1, got {self.obs_dim}, {self.action_dim}"
            )

        if self.recurrent < 0:
            raise TrainError(f"model recurrent (hidden size) must be >= 0, got {self.recurrent}")

    def to_dict(self) -> dict[str, Any]:
        """The fields; ``recurrent`` only when set (a feed-forward config's dict, and so the
        train config's hash in exported files, are those from before the variant existed)."""
        out = asdict(self)
        if not self.recurrent:
            del out["recurrent"]
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise TrainError(
                f"unknown model config keys {unknown}; expected some of {sorted(known)}"
            )
        return cls(**data)


class ObsNormalizer(nn.Module):
    """Running mean/variance observation normalizer: ``clip((x − mean) / sqrt(var + eps))``.

    Statistics are float64 buffers (``mean``, ``var``, ``count``) merged with the parallel
    (Chan et al.) algorithm; they are part of the state dict and of the exported graph.
    :meth:`update` changes them only in training mode; :meth:`forward` never does.
    """

    mean: torch.Tensor
    var: torch.Tensor
    count: torch.Tensor

    def __init__(self, dim: int, clip: float = 5.0, eps: float = 1e-8) -> None:
        super().__init__()
        self.dim = dim
        self.clip = float(clip)
        self.eps = float(eps)
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        # A tiny prior count keeps the first merge well defined (CleanRL/SB3 use 1e-4).
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor | np.ndarray) -> bool:
        """Merge a batch (N, dim) into the statistics; returns whether it did (training mode)."""
        if not self.training:
            return False
        batch = torch.as_tensor(x, dtype=torch.float64).reshape(-1, self.dim)
        if batch.shape[0] == 0:
            return False
        if not torch.isfinite(batch).all():
            raise TrainError("ObsNormalizer.update got non-finite observations (NaN or inf)")
        batch_mean = batch.mean(dim=0)
        batch_var = batch.var(dim=0, unbiased=False)
        batch_count = float(batch.shape[0])
        delta = batch_mean - self.mean
        total = self.count + batch_count
        new_mean = self.mean + delta * (batch_count / total)
        m2 = self.var * self.count + batch_var * batch_count
        m2 = m2 + delta.square() * self.count * batch_count / total
        self.mean.copy_(new_mean)
        self.var.copy_(m2 / total)
        self.count.copy_(total)
        return True

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mean = self.mean.to(x.dtype)
        std = torch.sqrt(self.var + self.eps).to(x.dtype)
        y = (x - mean) / std
        if self.clip > 0:
            y = torch.clamp(y, -self.clip, self.clip)
        return y

    def extra_repr(self) -> str:
        return f"dim={self.dim}, clip={self.clip}"


def _layer(in_dim: int, out_dim: int, gain: float) -> nn.Linear:
    """Orthogonally initialized linear layer with zero bias (CleanRL's ``layer_init``)."""
    layer = nn.Linear(in_dim, out_dim)
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class ResidualBlock(nn.Module):
    """Pre-activation residual block: ``x + fc2(act(fc1(act(x))))`` (``skip=False``: without
    the ``x +``, for the ``plain`` ablation)."""

    def __init__(self, width: int, activation: type[nn.Module], skip: bool = True) -> None:
        super().__init__()
        self.skip = skip
        self.act1 = activation()
        self.fc1 = _layer(width, width, math.sqrt(2))
        self.act2 = activation()
        # A small gain on the block's last layer starts each block close to the identity.
        self.fc2 = _layer(width, width, 0.1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y: torch.Tensor = self.fc2(self.act2(self.fc1(self.act1(x))))
        return x + y if self.skip else y


def build_network(config: ModelConfig, out_dim: int, head_gain: float) -> nn.Sequential:
    """One actor or critic network for ``config`` (without the observation normalizer)."""
    if config.arch == "vanilla":
        return nn.Sequential(
            _layer(config.obs_dim, 64, math.sqrt(2)),
            nn.Tanh(),
            _layer(64, 64, math.sqrt(2)),
            nn.Tanh(),
            _layer(64, out_dim, head_gain),
        )
    act = ACTIVATIONS[config.activation]
    layers: list[nn.Module] = [_layer(config.obs_dim, config.width, math.sqrt(2))]
    skip = config.arch == "residual"
    layers += [ResidualBlock(config.width, act, skip) for _ in range(config.depth)]
    layers += [act(), _layer(config.width, out_dim, head_gain)]
    return nn.Sequential(*layers)


class DeterministicPolicy(nn.Module):
    """Raw observation (B, 14) float32 → deterministic action (B, 2) in [−1, 1].

    ``clamp(actor(normalizer(obs)), -1, 1)``. It shares (does not copy) the modules of the
    :class:`ActorCritic` it came from. This is what export puts in ONNX and what eval runs.
    """

    def __init__(self, obs_normalizer: ObsNormalizer, actor: nn.Module) -> None:
        super().__init__()
        self.obs_normalizer = obs_normalizer
        self.actor = actor

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.clamp(self.actor(self.obs_normalizer(obs)), -1.0, 1.0)


class ActorCritic(nn.Module):
    """Separate actor and critic of identical architecture, with a shared obs normalizer."""

    def __init__(self, config: ModelConfig | None = None, **kwargs: Any) -> None:
        super().__init__()
        if config is None:
            config = ModelConfig(**kwargs)
        elif kwargs:
            raise TrainError("pass either a ModelConfig or keyword arguments, not both")
        self.config = config
        self.obs_normalizer = ObsNormalizer(config.obs_dim, clip=config.obs_clip)
        self.actor = build_network(config, config.action_dim, head_gain=0.01)
        self.critic = build_network(config, 1, head_gain=1.0)
        self.actor_logstd = nn.Parameter(torch.full((1, config.action_dim), config.init_log_std))

    @property
    def arch(self) -> str:
        return self.config.arch

    def get_value(self, obs: torch.Tensor) -> torch.Tensor:
        """State value V(obs), shape (B,)."""
        value: torch.Tensor = self.critic(self.obs_normalizer(obs))
        return value.squeeze(-1)

    def action_mean(self, obs: torch.Tensor) -> torch.Tensor:
        """Mean of the (unclipped) Gaussian, shape (B, action_dim)."""
        mean: torch.Tensor = self.actor(self.obs_normalizer(obs))
        return mean

    def distribution(self, obs: torch.Tensor) -> Normal:
        """The policy's Gaussian at ``obs`` as a ``torch.distributions.Normal`` (for analysis;
        training uses the closed forms :func:`gaussian_log_prob` and :func:`gaussian_entropy`,
        which compute the same values with a fraction of the tensor operations)."""
        mean = self.action_mean(obs)
        std = torch.exp(self.actor_logstd.expand_as(mean))
        return Normal(mean, std)

    def get_action_and_value(
        self, obs: torch.Tensor, action: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sample (or score) an action: (action, logprob, entropy, value).

        ``action`` is the raw Gaussian sample (not clipped); the environment gets
        :func:`clip_action` of it. logprob and entropy are summed over action dimensions.
        One normalizer pass feeds both networks.
        """
        x = self.obs_normalizer(obs)
        mean: torch.Tensor = self.actor(x)
        logstd = self.actor_logstd.expand_as(mean)
        if action is None:
            action = mean + logstd.exp() * torch.randn_like(mean)
        logprob = gaussian_log_prob(action, mean, logstd)
        entropy = gaussian_entropy(logstd)
        return action, logprob, entropy, self.critic(x).squeeze(-1)

    @torch.no_grad()
    def sample_action_and_value(
        self, obs: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Rollout fast path: (raw action sample, logprob, value) without the entropy.

        Same distribution and log-probability as :meth:`get_action_and_value`.
        """
        x = self.obs_normalizer(obs)
        mean = self.actor(x)
        noise = torch.randn_like(mean)
        action = mean + self.actor_logstd.exp() * noise
        # log N(action; mean, σ) with (action − mean)/σ = noise: fewer operations than
        # gaussian_log_prob (equal up to rounding, tested)
        logprob = -0.5 * noise.square().sum(-1) - (self.actor_logstd + _HALF_LOG_2PI).sum()
        return action, logprob, self.critic(x).squeeze(-1)

    def policy_module(self) -> DeterministicPolicy:
        """The deployable deterministic policy (shares this model's parameters and buffers)."""
        return DeterministicPolicy(self.obs_normalizer, self.actor)

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic action for numpy obs (14,) or (N, 14) → (2,) or (N, 2) float32."""
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        single = x.ndim == 1
        out = self.policy_module()(x.reshape(1, -1) if single else x)
        result: np.ndarray = out.numpy().astype(np.float32)
        return result[0] if single else result

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def gaussian_log_prob(
    action: torch.Tensor, mean: torch.Tensor, logstd: torch.Tensor
) -> torch.Tensor:
    """log N(action; mean, exp(logstd)) summed over the last (action) dimension.

    ``−½·((a − μ)/σ)² − log σ − ½·log 2π`` per dimension: the same value as
    ``Normal(mean, std).log_prob(action).sum(-1)`` (tested) in five tensor operations.
    """
    z = (action - mean) / logstd.exp()
    return (-0.5 * z.square() - logstd - _HALF_LOG_2PI).sum(-1)


def gaussian_entropy(logstd: torch.Tensor) -> torch.Tensor:
    """Entropy of a diagonal Gaussian summed over the last dimension: ``Σ (½ + ½·log 2π + log σ)``
    (``Normal(mean, std).entropy().sum(-1)``; it does not depend on the mean)."""
    return (logstd + (0.5 + _HALF_LOG_2PI)).sum(-1)


def clip_action(action: torch.Tensor | np.ndarray) -> np.ndarray:
    """What the environment receives for a raw Gaussian sample: clip to [−1, 1], float32."""
    a = action.detach().cpu().numpy() if isinstance(action, torch.Tensor) else np.asarray(action)
    clipped: np.ndarray = np.clip(a, -1.0, 1.0).astype(np.float32)
    return clipped


__all__ = [
    "ARCHS",
    "ActorCritic",
    "DeterministicPolicy",
    "ModelConfig",
    "ObsNormalizer",
    "ResidualBlock",
    "build_network",
    "clip_action",
    "gaussian_entropy",
    "gaussian_log_prob",
]
