"""The ``metadata_props`` of an exported policy: what it is, for which contract, from where.

The keys are defined next to their reader, :mod:`mapless.runtime.onnx_policy`, and every one
is documented in ``docs/export.md``. Values are strings (ONNX metadata is string → string);
structured values are canonical JSON.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import os
import platform
from collections.abc import Mapping
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import onnx

from mapless.runtime import onnx_policy as op
from mapless.runtime.contract import ACTION_DIM, CONTRACT_VERSION, Contract
from mapless.runtime.integrity import model_digest
from mapless.runtime.version import __version__, git_commit


def canonical_json(value: Any) -> str:
    """Sorted-key, compact JSON (non-JSON values are written with ``str``)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)


def sha256_json(value: Any) -> str:
    """sha256 hex digest of :func:`canonical_json` of ``value``."""
    return hashlib.sha256(canonical_json(value).encode("utf-8")).hexdigest()


def sha256_file(path: str | os.PathLike[str]) -> str:
    """sha256 hex digest of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _version_of(package: str) -> str:
    try:
        return importlib_metadata.version(package)
    except importlib_metadata.PackageNotFoundError:
        return "not installed"


def export_versions() -> dict[str, str]:
    """Versions of the tools that wrote (and verified) the file."""
    return {
        "python": platform.python_version(),
        "mapless": str(__version__),
        **{p: _version_of(p) for p in ("torch", "onnx", "onnxscript", "onnxruntime", "numpy")},
    }


def utc_now() -> str:
    """The current UTC time, ISO 8601 to the second (``2026-12-14T10:32:14Z``)."""
    return dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def _hidden_note(contract: Contract, name: str, what: str) -> str:
    """The recurrent variant's second input/output, for the ``mapless.input/output`` text."""
    if not contract.recurrent:
        return ""
    return f"; {name}: float32 [batch, {contract.recurrent}], {what}"


def build_metadata(
    *,
    contract: Contract,
    graph: str,
    architecture: Mapping[str, Any],
    parameter_count: int,
    train_config: Any,
    checkpoint_name: str,
    checkpoint_sha256: str,
    train_git_commit: str,
    train_global_step: int,
    train_versions: Mapping[str, Any],
    exporter: str,
    opset: int,
    export_date: str | None = None,
) -> dict[str, str]:
    """Every mapless metadata entry except :data:`~op.KEY_PARITY` (added after the check)."""
    return {
        op.KEY_FORMAT: op.FORMAT,
        op.KEY_FORMAT_VERSION: op.FORMAT_VERSION,
        op.KEY_CONTRACT_VERSION: CONTRACT_VERSION,
        op.KEY_CONTRACT_FINGERPRINT: contract.fingerprint,
        op.KEY_CONTRACT: canonical_json(contract.to_dict()),
        op.KEY_OBS_DIM: str(contract.obs_dim),
        op.KEY_ACTION_DIM: str(ACTION_DIM),
        op.KEY_INPUT: f"{op.INPUT_NAME}: float32 [batch, {contract.obs_dim}], "
        + (
            "the contract's state"
            if contract.history == 1
            else f"the contract's last {contract.history} states, oldest first"
        )
        + _hidden_note(contract, "h_in", "the hidden state (zeros at the start of a run)"),
        op.KEY_OUTPUT: f"{op.OUTPUT_NAME}: float32 [batch, {ACTION_DIM}] in [-1, 1], (left, right)"
        + _hidden_note(contract, "h_out", "the next step's h_in"),
        op.KEY_GRAPH: graph,
        op.KEY_ARCHITECTURE: canonical_json(dict(architecture)),
        op.KEY_PARAMETER_COUNT: str(int(parameter_count)),
        op.KEY_TRAIN_CONFIG_SHA256: sha256_json(train_config),
        op.KEY_CHECKPOINT: checkpoint_name,
        op.KEY_CHECKPOINT_SHA256: checkpoint_sha256,
        op.KEY_TRAIN_GIT_COMMIT: train_git_commit,
        op.KEY_TRAIN_GLOBAL_STEP: str(int(train_global_step)),
        op.KEY_VERSIONS: canonical_json(
            {"train": dict(train_versions), "export": export_versions()}
        ),
        op.KEY_PROJECT_VERSION: str(__version__),
        op.KEY_GIT_COMMIT: git_commit(),
        op.KEY_EXPORT_DATE: export_date or utc_now(),
        op.KEY_EXPORTER: exporter,
        op.KEY_OPSET: str(int(opset)),
    }


def set_metadata(model: onnx.ModelProto, entries: Mapping[str, str]) -> None:
    """Write ``entries`` into ``model.metadata_props``, replacing any entry with the same key."""
    keep = [(p.key, p.value) for p in model.metadata_props if p.key not in entries]
    del model.metadata_props[:]
    for key, value in [*keep, *sorted(entries.items())]:
        prop = model.metadata_props.add()
        prop.key = key
        prop.value = str(value)


def stamp_integrity(model: onnx.ModelProto) -> bytes:
    """Record the integrity hash in ``model`` and return its final serialized bytes.

    The hash (:func:`mapless.runtime.integrity.model_digest`) covers the serialized model
    without the hash's own entry, so this must be the last change before writing: any later
    edit of the graph, weights or metadata makes the loader refuse the file.
    """
    stale = [i for i, p in enumerate(model.metadata_props) if p.key == op.KEY_INTEGRITY]
    for i in reversed(stale):
        del model.metadata_props[i]
    digest = model_digest(model.SerializeToString(), op.KEY_INTEGRITY)
    set_metadata(model, {op.KEY_INTEGRITY: digest})
    data: bytes = model.SerializeToString()
    if model_digest(data, op.KEY_INTEGRITY) != digest:  # the entry must be removable as bytes
        raise RuntimeError("integrity hash does not survive serialization")
    return data


def get_metadata(model: onnx.ModelProto) -> dict[str, str]:
    """``model.metadata_props`` as a dict."""
    return {p.key: p.value for p in model.metadata_props}


def describe_path(path: str | os.PathLike[str]) -> str:
    """The file name recorded for a checkpoint (not its machine-specific directory)."""
    return Path(path).name
