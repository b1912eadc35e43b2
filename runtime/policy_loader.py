"""The one policy loader: :func:`load_policy` turns a file (or an object) into a policy for
the environment or robot that runs under a given contract.

- ``*.onnx``: :class:`~mapless.runtime.onnx_policy.OnnxPolicy`, what the robot runs (for a
  contract with the recurrent variant: :class:`~mapless.runtime.recurrent_policy.
  RecurrentOnnxPolicy`, which carries the hidden state);
- any other suffix (``*.pt`` training checkpoints): the loader that an installed higher layer
  offers for it through the entry-point group :data:`POLICY_LOADERS` (``mapless.train``
  offers ``.pt``; see pyproject.toml). The runtime names no other package: without that
  layer (a robot's ``mapless[runtime]`` install) the error names the extra to install;
- an object with ``act(state)``: returned as it is (tests, custom policies).

Every path refuses a policy made under another contract than the one it will drive, with a
message that names each differing parameter.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from mapless.runtime.contract import Contract
from mapless.runtime.controller import Policy
from mapless.runtime.errors import MaplessRuntimeError

#: Entry-point group: file suffix (".pt") -> ``loader(path, contract) -> policy``.
POLICY_LOADERS = "mapless.policy_loaders"
#: The suffix the runtime loads itself.
ONNX_SUFFIX = ".onnx"

PolicyLoader = Callable[[Path, Contract], Policy]


def policy_loader(suffix: str) -> PolicyLoader | None:
    """The loader registered in :data:`POLICY_LOADERS` for ``suffix``, or None when none is
    registered or its package cannot be imported here (e.g. torch is not installed)."""
    for entry in entry_points(group=POLICY_LOADERS, name=suffix):
        try:
            loader: PolicyLoader = entry.load()
        except ImportError:
            return None
        return loader
    return None


def load_policy(
    source: str | os.PathLike[str] | Policy, contract: Contract, *, threads: int = 1
) -> Policy:
    """A policy for what runs under ``contract``, from a file or an object.

    Args:
        source: an ``.onnx`` file, a file another layer loads (``.pt``: a checkpoint, with
            mapless[train]), or an object with ``act(state)``.
        contract: the contract of the env or robot the policy will drive; a file (or object)
            made under another contract is refused.
        threads: onnxruntime intra-op threads (ONNX files only).

    Returns:
        An object with ``act(state) -> action`` for one state (14,) or a batch (N, 14); the
        loaded files' policies are also callable and have ``describe()``.

    Raises:
        MaplessRuntimeError: a missing file, an unknown kind of file, a missing extra, or a
            contract mismatch (naming the differences).
    """
    if not isinstance(source, str | os.PathLike):
        return _checked_object(source, contract)
    path = Path(source)
    if path.suffix == ONNX_SUFFIX:
        if contract.recurrent:  # the recurrent variant (docs/contract.md)
            from mapless.runtime.recurrent_policy import RecurrentOnnxPolicy

            return RecurrentOnnxPolicy(path, contract, intra_op_threads=threads)
        from mapless.runtime.onnx_policy import OnnxPolicy

        return OnnxPolicy(path, contract=contract, intra_op_threads=threads)
    loader = policy_loader(path.suffix)
    if loader is not None:
        if not path.is_file():
            raise MaplessRuntimeError(f"policy file {str(path)!r} does not exist")
        return loader(path, contract)
    if path.suffix == ".pt":
        raise MaplessRuntimeError(
            f"{path}: a training checkpoint needs mapless[train] (torch) to run; install it, "
            "or export the checkpoint to ONNX with `mapless export`"
        )
    raise MaplessRuntimeError(
        f"{path}: not a policy file: expected an exported .onnx policy or a .pt checkpoint"
    )


def _checked_object(policy: Any, contract: Contract) -> Policy:
    if not callable(getattr(policy, "act", None)):
        raise MaplessRuntimeError(
            "a policy must be a path to an .onnx (or .pt) file or an object with act(state); "
            f"got {type(policy).__name__}"
        )
    own = getattr(policy, "contract", None)
    if isinstance(own, Contract) and own.fingerprint != contract.fingerprint:
        contract.check_matches(own.to_dict(), own.fingerprint, type(policy).__name__)
    checked: Policy = policy
    return checked


__all__ = ["ONNX_SUFFIX", "POLICY_LOADERS", "PolicyLoader", "load_policy", "policy_loader"]
