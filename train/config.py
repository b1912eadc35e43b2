"""Typed training configuration and its command line.

:class:`TrainConfig` nests :class:`~mapless.train.models.ModelConfig` (``model``) and
:class:`~mapless.train.ppo.PPOConfig` (``ppo``). Every field is a ``mapless train`` option:
``--arch`` / ``--width`` / ... for the model, ``--num-envs`` / ``--learning-rate`` / ... for
PPO, and the run fields below; help texts come from the dataclasses' docstrings. The resolved
config is written to ``<run_dir>/config.json`` and stored in every checkpoint.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import types
import typing
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mapless.train.errors import TrainError
from mapless.train.models import ModelConfig
from mapless.train.ppo import PPOConfig


@dataclass
class TrainConfig:
    """A training run.

    Attributes:
        scenario: simulator scenario to train on (``paper``, ``procedural``, ``easy``, ...),
            or ``toy`` for the 1-D test env.
        seed: seeds torch, the minibatch order and the training envs.
        total_steps: environment-step budget.
        time_budget_s: wall-clock budget in seconds (0: none).
        eval_every: run the test episodes every this many PPO updates (one segment).
        eval_episodes: deterministic test episodes per evaluation (the paper's 20).
        eval_seed: first seed of the fixed test episodes (episode i uses eval_seed + i).
        target_success: stop when test accuracy reaches this fraction (the paper's 0.8).
        stop_at_target: stop at target_success (otherwise run the whole budget).
        domain_randomization: train with the simulator's ``training`` randomization preset
            (sensor noise, dropout, latency, wheel noise, slip, robot scale); tests never are.
        reward: simulator reward, ``shaped``, ``paper`` or ``geodesic`` (progress along the
            shortest path; the transfer recipe's), see mapless.sim.rewards.
        sensor: simulated LiDAR profile; ``lds01_frontal`` (the LDS-01's 181 frontal beams)
            gives the same sectors as ``lds01`` (360 beams) at about twice the speed.
        episodes_per_layout: procedural training envs keep their layout for this many
            episodes (new start and goal each time): fewer layout builds per step.
        hard_goal_fraction: hard-case sampling (training envs only): this fraction of the
            training episodes has its goal out of line of sight with a path ratio (geodesic /
            straight line) of at least hard_min_path_ratio (mapless.sim.hardgoals); 0: uniform.
        hard_min_path_ratio: smallest path ratio of a hard-case episode.
        sim_workers: training env worker processes (2: half the worlds on the second core;
            identical results).
        final_eval_episodes: held-out episodes evaluated at the end (0: skip).
        final_eval_maps: also evaluate the final policy in the shared maps (if present).
        final_eval_map_episodes: episodes per shared map in the final evaluation.
        run_dir: where checkpoints, config.json, CSVs and TensorBoard logs go.
        init_from: start from this checkpoint's weights and normalizer (fine-tuning or a
            curriculum; the architecture must match); empty: fresh initialization.
        clearance_stop_m: contract variant, clearance safety cap: no forward motion at or
            below this frontal clearance (0 with clearance_slow_m 0: no cap; docs/contract.md).
        clearance_slow_m: contract variant, clearance safety cap: full forward speed allowed at
            or above this frontal clearance, linear in between.
        history: contract variant: observe the last this many states stacked (1: the paper's
            14-value state; docs/contract.md).
        torch_threads: torch intra-op threads (1 keeps runs bit-reproducible).
        progress: show a tqdm progress bar.
        tensorboard: write TensorBoard scalars.
    """

    scenario: str = "paper"
    seed: int = 1
    total_steps: int = 3_000_000
    time_budget_s: float = 0.0
    eval_every: int = 5
    eval_episodes: int = 20
    eval_seed: int = 500_000
    target_success: float = 0.8
    stop_at_target: bool = True
    domain_randomization: bool = False
    reward: str = "shaped"
    sensor: str = "lds01"
    episodes_per_layout: int = 1
    hard_goal_fraction: float = 0.0
    hard_min_path_ratio: float = 1.2
    sim_workers: int = 1
    final_eval_episodes: int = 200
    final_eval_maps: bool = False
    final_eval_map_episodes: int = 20
    run_dir: str = "runs/train"
    init_from: str = ""
    clearance_stop_m: float = 0.0
    clearance_slow_m: float = 0.0
    history: int = 1
    torch_threads: int = 1
    progress: bool = True
    tensorboard: bool = True
    model: ModelConfig = field(default_factory=ModelConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)

    def __post_init__(self) -> None:
        if self.eval_every < 1 or self.eval_episodes < 1:
            raise TrainError("eval_every and eval_episodes must be >= 1")
        if not 0.0 < self.target_success <= 1.0:
            raise TrainError(f"target_success must be in (0, 1], got {self.target_success}")
        if self.total_steps < 1:
            raise TrainError(f"total_steps must be >= 1, got {self.total_steps}")
        if self.history < 1:
            raise TrainError(f"history must be >= 1, got {self.history}")

    def contract_variant(self) -> dict[str, Any]:
        """The simulator options of the contract variants this run trains under."""
        out: dict[str, Any] = {}
        if self.clearance_stop_m or self.clearance_slow_m:
            out["clearance_cap"] = (self.clearance_stop_m, self.clearance_slow_m)
        if self.history != 1:
            out["history"] = self.history
        if self.model.recurrent:
            out["recurrent"] = self.model.recurrent
        return out

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["model"] = self.model.to_dict()  # ``recurrent`` only when set
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        data = dict(data)
        model = ModelConfig.from_dict(dict(data.pop("model", {})))
        ppo_data = dict(data.pop("ppo", {}))
        _check_keys(PPOConfig, ppo_data, "ppo")
        _check_keys(cls, data, "train")
        return cls(model=model, ppo=PPOConfig(**ppo_data), **data)

    def save(self, path: str | Path) -> Path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n")
        return p

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        try:
            return cls.from_dict(json.loads(Path(path).read_text()))
        except (OSError, json.JSONDecodeError) as exc:
            raise TrainError(f"cannot read training config {path}: {exc}") from exc


def _check_keys(cls: type, data: dict[str, Any], what: str) -> None:
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise TrainError(f"unknown {what} config keys {unknown}; expected some of {sorted(known)}")


# --------------------------------------------------------------------------- CLI


def field_docs(cls: type) -> dict[str, str]:
    """Field descriptions from a dataclass docstring's ``Attributes:`` section."""
    doc = cls.__doc__ or ""
    _, _, section = doc.partition("Attributes:")
    docs: dict[str, str] = {}
    current: list[str] = []
    for line in section.splitlines():
        match = re.match(r"\s{4,8}([\w, ]+):\s+(.*)", line)
        if match and not line.startswith(" " * 12):
            current = [n.strip() for n in match.group(1).split(",")]
            for name in current:
                docs[name] = match.group(2).strip()
        elif line.strip() and current:
            for name in current:
                docs[name] += " " + line.strip()
    return docs


def _option(name: str) -> str:
    return "--" + name.replace("_", "-")


def _base_type(annotation: Any) -> tuple[type, bool]:
    """(scalar type, optional) of a field annotation like ``float | None``."""
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        return args[0], True
    return annotation, False


def _parse_optional(kind: type) -> Any:
    def parse(text: str) -> Any:
        return None if text.lower() in ("none", "null", "") else kind(text)

    return parse


SKIP_MODEL_FIELDS = ("obs_dim", "action_dim")


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one option per field of TrainConfig, ModelConfig and PPOConfig (defaults: None)."""
    groups = (
        ("run", TrainConfig, ("model", "ppo")),
        ("model", ModelConfig, SKIP_MODEL_FIELDS),
        ("ppo", PPOConfig, ()),
    )
    for title, cls, skip in groups:
        group = parser.add_argument_group(f"{title} options")
        docs = field_docs(cls)
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.name in skip:
                continue
            kind, optional = _base_type(hints[f.name])
            default = f.default if f.default is not dataclasses.MISSING else None
            help_text = f"{docs.get(f.name, '')} (default: {default})"
            if kind is bool:
                group.add_argument(
                    _option(f.name),
                    dest=f.name,
                    action=argparse.BooleanOptionalAction,
                    default=None,
                    help=help_text,
                )
            else:
                group.add_argument(
                    _option(f.name),
                    dest=f.name,
                    type=_parse_optional(kind) if optional else kind,
                    default=None,
                    metavar=kind.__name__.upper(),
                    help=help_text,
                )


def config_from_args(args: argparse.Namespace, base: TrainConfig | None = None) -> TrainConfig:
    """Apply the options the user gave (non-None) on top of ``base`` (default: defaults)."""
    data = (base or TrainConfig()).to_dict()
    given = {k: v for k, v in vars(args).items() if v is not None}
    model_fields = {f.name for f in dataclasses.fields(ModelConfig)}
    for key in list(given):
        if key in model_fields and key not in SKIP_MODEL_FIELDS:
            data["model"][key] = given[key]
        elif key in data["ppo"]:
            data["ppo"][key] = given[key]
        elif key in data and key not in ("model", "ppo"):
            data[key] = given[key]
    return TrainConfig.from_dict(data)


__all__ = ["TrainConfig", "add_config_arguments", "config_from_args", "field_docs"]
