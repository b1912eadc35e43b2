"""Checkpoints: atomic to write, safe to load, tied to the contract they were trained under.

A checkpoint is a ``torch.save`` of a dict holding only tensors and primitive containers, so it
loads with ``torch.load(weights_only=True)`` and is never unpickled as arbitrary code:

=======================  ==========================================================
key                      content
=======================  ==========================================================
``format``               ``"mapless.train.checkpoint"``
``format_version``       :data:`FORMAT_VERSION`
``model_config``         :class:`~mapless.train.models.ModelConfig` as a dict
``model_state``          the ActorCritic state dict (includes the obs normalizer)
``optimizer_state``      the optimizer state dict, or ``None``
``config``               the resolved training config (dict), or ``{}``
``contract``             ``Contract().to_dict()`` of the training run
``contract_fingerprint`` ``Contract().fingerprint``
``versions``             python, torch, numpy, gymnasium, mapless versions
``git_commit``           :func:`mapless.runtime.version.git_commit`
``global_step``          environment steps done
``extra``                anything else the trainer needs to resume (RNG states, counters)
=======================  ==========================================================

Writes go to a temporary file in the same directory, are fsynced and then ``os.replace``-d over
the target, so a crash or kill never leaves a half-written checkpoint under the final name.
"""

from __future__ import annotations

import hashlib
import os
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mapless.runtime.atomic import atomic_write
from mapless.runtime.contract import Contract
from mapless.runtime.version import __version__, git_commit
from mapless.train.errors import TrainError
from mapless.train.models import ModelConfig
from mapless.train.recurrent import AnyActorCritic, make_model

FORMAT = "mapless.train.checkpoint"
FORMAT_VERSION = 1
REQUIRED_KEYS = ("format", "format_version", "model_config", "model_state", "contract")


def package_versions() -> dict[str, str]:
    """Versions of what produced an artifact (python, torch, numpy, gymnasium, mapless)."""
    versions = {
        "python": platform.python_version(),
        "torch": str(torch.__version__),
        "numpy": str(np.__version__),
        "mapless": str(__version__),
    }
    try:
        versions["gymnasium"] = metadata.version("gymnasium")
    except metadata.PackageNotFoundError:
        versions["gymnasium"] = "not installed"
    return versions


#: Key of the SHA-256 over every tensor of the checkpoint (weights and optimizer state).
DIGEST_KEY = "tensor_sha256"


def tensor_digest(obj: Any) -> str:
    """SHA-256 over every tensor in ``obj`` (nested dicts/lists; keys in sorted order), with
    each tensor's dtype and shape: torch's zip container does not check its data, so garbled
    bytes in a weight would otherwise load as different weights."""
    h = hashlib.sha256()

    def walk(x: Any) -> None:
        if isinstance(x, torch.Tensor):
            t = x.detach().cpu().contiguous()
            h.update(f"{t.dtype}{tuple(t.shape)}".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
        elif isinstance(x, dict):
            for k in sorted(x, key=str):
                h.update(str(k).encode())
                walk(x[k])
        elif isinstance(x, list | tuple):
            for v in x:
                walk(v)

    walk(obj)
    return h.hexdigest()


def _tensors(checkpoint: dict[str, Any]) -> dict[str, Any]:
    return {k: checkpoint.get(k) for k in ("model_state", "optimizer_state")}


def build_checkpoint(
    model: AnyActorCritic,
    optimizer: torch.optim.Optimizer | None = None,
    config: dict[str, Any] | None = None,
    global_step: int = 0,
    contract: Contract | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The checkpoint dict for a model (see the module docstring for its keys)."""
    contract = contract or Contract()
    checkpoint: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model_config": model.config.to_dict(),
        "model_state": {k: v.detach().clone() for k, v in model.state_dict().items()},
        "optimizer_state": optimizer.state_dict() if optimizer is not None else None,
        "config": dict(config or {}),
        "contract": contract.to_dict(),
        "contract_fingerprint": contract.fingerprint,
        "versions": package_versions(),
        "git_commit": git_commit(),
        "global_step": int(global_step),
        "extra": dict(extra or {}),
    }
    checkpoint[DIGEST_KEY] = tensor_digest(_tensors(checkpoint))
    return checkpoint


def atomic_torch_save(obj: Any, path: str | os.PathLike[str]) -> Path:
    """``torch.save`` to a temp file beside ``path``, fsync, then atomically replace ``path``."""
    target = Path(path)
    with atomic_write(target) as fh:
        torch.save(obj, fh)
    return target


def save_checkpoint(
    path: str | os.PathLike[str],
    model: AnyActorCritic,
    optimizer: torch.optim.Optimizer | None = None,
    config: dict[str, Any] | None = None,
    global_step: int = 0,
    contract: Contract | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write a checkpoint atomically; returns its path."""
    checkpoint = build_checkpoint(model, optimizer, config, global_step, contract, extra)
    return atomic_torch_save(checkpoint, path)


def read_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Load a checkpoint dict safely (``weights_only=True``) and check its structure."""
    p = Path(path)
    if not p.is_file():
        raise TrainError(
            f"checkpoint {p} does not exist (expected a .pt file written by `mapless train`)"
        )
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for truncated/garbage/unsafe files
        raise TrainError(
            f"checkpoint {p} could not be read as a safe torch checkpoint "
            f"(truncated, corrupt, or containing pickled code): {type(exc).__name__}: "
            f"{str(exc).splitlines()[0] if str(exc) else ''}"
        ) from exc
    if not isinstance(data, dict):
        raise TrainError(f"checkpoint {p} holds a {type(data).__name__}, expected a dict")
    if data.get("format") != FORMAT:
        raise TrainError(
            f"{p} is not a mapless checkpoint: format is {data.get('format')!r}, expected "
            f"{FORMAT!r}"
        )
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise TrainError(f"checkpoint {p} lacks keys {missing}")
    if data["format_version"] > FORMAT_VERSION:
        raise TrainError(
            f"checkpoint {p} has format version {data['format_version']}, newer than this "
            f"mapless ({FORMAT_VERSION}); upgrade mapless"
        )
    recorded = data.get(DIGEST_KEY)  # checkpoints written before the digest have none
    if recorded is not None and tensor_digest(_tensors(data)) != recorded:
        raise TrainError(
            f"checkpoint {p} is corrupt: the SHA-256 of its tensors differs from the one "
            f"recorded when it was saved ({str(recorded)[:16]}...): garbled bytes"
        )
    return data


def check_contract(checkpoint: dict[str, Any], contract: Contract, what: str) -> None:
    """Refuse a checkpoint made under another contract (raises ``MaplessRuntimeError``)."""
    params = checkpoint.get("contract")
    fingerprint = checkpoint.get("contract_fingerprint", "")
    if not isinstance(params, dict):
        raise TrainError(f"{what} has no contract parameters; cannot check it against the runtime")
    contract.check_matches(params, str(fingerprint), what)


def model_from_checkpoint(checkpoint: dict[str, Any], what: str = "checkpoint") -> AnyActorCritic:
    """Rebuild the actor-critic (feed-forward or recurrent) stored in a checkpoint dict (in
    eval mode)."""
    try:
        config = ModelConfig.from_dict(dict(checkpoint["model_config"]))
        model = make_model(config)
        model.load_state_dict(checkpoint["model_state"])
    except (RuntimeError, TypeError, KeyError) as exc:
        raise TrainError(f"{what}: model state does not fit its model config: {exc}") from exc
    model.eval()
    return model


def load_checkpoint(
    path: str | os.PathLike[str], contract: Contract | None = None
) -> tuple[AnyActorCritic, dict[str, Any]]:
    """Load a checkpoint: (model in eval mode, checkpoint dict).

    Args:
        path: the ``.pt`` file.
        contract: the contract the caller runs under (default ``Contract()``); a checkpoint
            made under another contract is refused with a message naming the differences.

    Raises:
        TrainError: missing, corrupt or foreign file, or state that does not fit the model.
        MaplessRuntimeError: contract mismatch (from ``Contract.check_matches``).
    """
    checkpoint = read_checkpoint(path)
    check_contract(checkpoint, contract or Contract(), str(path))
    return model_from_checkpoint(checkpoint, str(path)), checkpoint


__all__ = [
    "DIGEST_KEY",
    "FORMAT",
    "FORMAT_VERSION",
    "atomic_torch_save",
    "build_checkpoint",
    "check_contract",
    "load_checkpoint",
    "model_from_checkpoint",
    "package_versions",
    "read_checkpoint",
    "save_checkpoint",
    "tensor_digest",
]
