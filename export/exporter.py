"""Checkpoint → ONNX: the deterministic policy graph, its metadata, verification, atomic write.

The graph is exactly :meth:`mapless.train.models.ActorCritic.policy_module`: observation
normalization, the actor, and ``clamp(mean, -1, 1)``. It is exported with the torch.export-based
exporter (``torch.onnx.export(..., dynamo=True)``) at a pinned opset, as one self-contained file.
See ``docs/export.md`` for the reasons.

Every export is verified before the file appears under its final name: ``onnx.checker``
(full check), then parity between PyTorch and onnxruntime (through the runtime's own
:class:`~mapless.runtime.onnx_policy.OnnxPolicy`) on states from the simulator, the contract's
bounds and real bags. A file that fails is never written.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import onnx
import torch
from torch import nn

from mapless.export import metadata as md
from mapless.export.errors import ExportError
from mapless.export.parity import (
    LARGE_BATCH,
    MIN_STATES,
    PARITY_TOLERANCE,
    ParityReport,
    check_parity,
)
from mapless.export.recurrent import check_recurrent_parity
from mapless.export.sources import SOURCES, collect_sources
from mapless.runtime import onnx_policy as op
from mapless.runtime.atomic import atomic_write
from mapless.runtime.contract import STATE_DIM, Contract
from mapless.runtime.errors import MaplessError
from mapless.runtime.memory import HIDDEN_INPUT_NAME, HIDDEN_OUTPUT_NAME
from mapless.runtime.recurrent_policy import RecurrentOnnxPolicy

logger = logging.getLogger(__name__)

#: The ONNX opset every mapless policy is exported at (the dynamo exporter's minimum, 18, is
#: supported by onnxruntime >= 1.14).
OPSET = 18
EXPORTER = "torch.onnx.export(dynamo=True, external_data=False, optimize=True)"
#: States drawn from each source by default (each source alone meets the 10,000 minimum).
DEFAULT_STATES_PER_SOURCE = 10_000


@dataclass(frozen=True)
class ExportReport:
    """What ``export_checkpoint`` / ``check_export`` did."""

    path: Path
    checkpoint: Path
    metadata: dict[str, str]
    parity: ParityReport
    size_bytes: int
    seconds: float
    notes: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        out = [
            f"{self.path}: {self.size_bytes / 1024:.1f} KiB, contract "
            f"{self.metadata.get(op.KEY_CONTRACT_FINGERPRINT, '?')}, opset "
            f"{self.metadata.get(op.KEY_OPSET, '?')}, from {self.checkpoint} "
            f"({self.seconds:.1f} s)",
            *self.parity.lines(),
        ]
        out.extend(f"note: {n}" for n in self.notes)
        return out


@contextlib.contextmanager
def _quiet_torch_export() -> Iterator[None]:
    """Silence the exporter's deprecation chatter and its torchvision registration warnings."""
    names = ("torch.onnx", "torch.export", "torch._dynamo", "onnxscript", "onnx_ir")
    loggers = [logging.getLogger(n) for n in names]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", category=FutureWarning)
            warnings.simplefilter("ignore", category=DeprecationWarning)
            warnings.simplefilter("ignore", category=UserWarning)
            yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def module_to_onnx(
    module: nn.Module, opset: int = OPSET, obs_dim: int = STATE_DIM, hidden: int = 0
) -> onnx.ModelProto:
    """Export ``module`` (obs (B, obs_dim) → action (B, 2)) to an in-memory ONNX model.

    ``obs_dim`` is the contract's :attr:`~mapless.runtime.contract.Contract.obs_dim` (14, or
    14·k for the history variant). With ``hidden`` (the contract's ``recurrent`` variant) the
    module maps (obs, h_in (B, hidden)) → (action, h_out (B, hidden)) and the graph has those
    two inputs and outputs.

    Raises:
        ExportError: the exporter failed, the opset is not the pinned one, the graph has
            external data, or its inputs/outputs are not ``obs`` [batch, 14] → ``action``.
    """
    module = module.eval()
    example: tuple[torch.Tensor, ...] = (torch.zeros(2, obs_dim, dtype=torch.float32),)
    batch = torch.export.Dim("batch", min=1)
    inputs, outputs = [op.INPUT_NAME], [op.OUTPUT_NAME]
    if hidden:
        example += (torch.zeros(2, hidden, dtype=torch.float32),)
        inputs.append(HIDDEN_INPUT_NAME)
        outputs.append(HIDDEN_OUTPUT_NAME)
    try:
        with _quiet_torch_export(), torch.no_grad():
            program = torch.onnx.export(
                module,
                example,
                input_names=inputs,
                output_names=outputs,
                dynamic_shapes=tuple({0: batch} for _ in example),
                opset_version=opset,
                dynamo=True,
                external_data=False,
                optimize=True,
                verbose=False,
            )
    except Exception as exc:
        raise ExportError(
            f"torch.onnx.export failed for {type(module).__name__}: "
            f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        ) from exc
    if program is None:
        raise ExportError("torch.onnx.export returned no program")
    model: onnx.ModelProto = program.model_proto
    versions = {o.domain or "ai.onnx": o.version for o in model.opset_import}
    if versions.get("ai.onnx") != opset:
        raise ExportError(f"exported graph has opset {versions}, expected ai.onnx {opset}")
    external = [
        t.name
        for t in model.graph.initializer
        if t.data_location == onnx.TensorProto.EXTERNAL or t.external_data
    ]
    if external:
        raise ExportError(f"exported graph keeps tensors in external data: {external}")
    return model


def check_model(model: onnx.ModelProto, what: str) -> None:
    """``onnx.checker.check_model(full_check=True)``, as an ExportError naming ``what``."""
    try:
        onnx.checker.check_model(model, full_check=True)
    except (onnx.checker.ValidationError, onnx.shape_inference.InferenceError) as exc:
        raise ExportError(f"{what}: onnx.checker rejected the model: {exc}") from None


def count_parameters(module: nn.Module) -> int:
    """Trainable parameters of the exported module (the normalizer's buffers excluded)."""
    return sum(p.numel() for p in module.parameters())


def verify_file(
    path: Path,
    module: nn.Module,
    contract: Contract,
    *,
    n_states: int = DEFAULT_STATES_PER_SOURCE,
    seed: int = 0,
    sources: Sequence[str] = SOURCES,
    bags: Sequence[Path] | None = None,
    tolerance: float = PARITY_TOLERANCE,
    large_batch: int = LARGE_BATCH,
    min_states: int = MIN_STATES,
    intra_op_threads: int = 1,
) -> ParityReport:
    """Load ``path`` as the runtime does and compare it with ``module`` on every source (a
    recurrent policy over sequences, :mod:`mapless.export.recurrent`)."""
    states = collect_sources(contract, n_states, seed, sources, bags)
    if contract.recurrent:
        recurrent = RecurrentOnnxPolicy(path, contract, intra_op_threads=intra_op_threads)
        return check_recurrent_parity(module, recurrent, states, tolerance, large_batch, min_states)
    policy = op.OnnxPolicy(path, contract=contract, intra_op_threads=intra_op_threads)
    return check_parity(module, policy, states, tolerance, large_batch, min_states)


def export_module(
    module: nn.Module,
    contract: Contract,
    output: str | os.PathLike[str],
    provenance: Mapping[str, Any],
    **verify: Any,
) -> tuple[dict[str, str], ParityReport, int]:
    """Export, stamp, verify and atomically write ``module``; returns (metadata, parity, size).

    Args:
        module: obs (B, 14) → action (B, 2) in [−1, 1], in eval mode.
        contract: the contract the module was trained under (stamped into the file).
        output: the ``.onnx`` path; written only if every check passes.
        provenance: keyword arguments of :func:`mapless.export.metadata.build_metadata`
            other than ``contract``, ``exporter``, ``opset`` and ``parameter_count``.
        verify: keyword arguments of :func:`verify_file` (n_states, seed, sources, ...).

    Raises:
        ExportError: export, checker or parity failure (nothing is written).
    """
    target = Path(output)
    if target.suffix != ".onnx":
        raise ExportError(f"output {target} must end in .onnx")
    if target.is_dir():
        raise ExportError(f"output {target} is a directory; expected a .onnx file path")
    target.parent.mkdir(parents=True, exist_ok=True)
    memory = {"hidden": contract.recurrent} if contract.recurrent else {}
    model = module_to_onnx(module, obs_dim=contract.obs_dim, **memory)
    entries = md.build_metadata(
        contract=contract,
        exporter=EXPORTER,
        opset=OPSET,
        parameter_count=count_parameters(module),
        **provenance,
    )
    md.set_metadata(model, entries)
    model.producer_name = "mapless"
    model.producer_version = entries[op.KEY_PROJECT_VERSION]
    model.doc_string = (
        "mapless navigation policy: obs (contract state) -> action (left, right) in [-1, 1]. "
        "See metadata_props (mapless.*) and docs/export.md."
    )
    check_model(model, str(target))
    with atomic_write(target) as fh:
        fh.write(md.stamp_integrity(model))
        fh.flush()  # verify_file reads the temporary file back by name
        try:
            parity = verify_file(Path(fh.name), module, contract, **verify)
        except MaplessError as exc:
            raise ExportError(f"{target}: the exported file failed to load: {exc}") from None
        if not parity.passed:
            raise ExportError(
                f"{target}: not written, parity check failed: " + "; ".join(parity.failures())
            )
        md.set_metadata(model, {op.KEY_PARITY: md.canonical_json(parity.to_dict())})
        data = md.stamp_integrity(model)  # last: covers the parity entry too
        fh.seek(0)
        fh.truncate()
        fh.write(data)
    return md.get_metadata(model), parity, len(data)


# --------------------------------------------------------------------------- checkpoints


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A checkpoint ready for export: its deployable module, contract and provenance."""

    path: Path
    module: nn.Module
    contract: Contract
    checkpoint: dict[str, Any]

    def provenance(self) -> dict[str, Any]:
        ckpt = self.checkpoint
        model_config = dict(ckpt.get("model_config", {}))
        hidden = model_config.get("recurrent", 0)
        actor = (
            f"encoder -> GRUCell(h_in, {hidden}) = h_out -> actor([encoder, h_out])"
            if hidden
            else f"actor ({model_config.get('arch', '?')})"
        )
        return {
            "graph": (
                "obs -> ObsNormalizer clip((obs - mean) / sqrt(var + eps), "
                f"+-{model_config.get('obs_clip', '?')}) -> {actor} -> clamp(mean, -1, 1) "
                "-> action"
            ),
            "architecture": {
                "module": type(self.module).__name__,
                "model_config": model_config,
            },
            "train_config": ckpt.get("config", {}),
            "checkpoint_name": md.describe_path(self.path),
            "checkpoint_sha256": md.sha256_file(self.path),
            "train_git_commit": str(ckpt.get("git_commit", "unknown")),
            "train_global_step": int(ckpt.get("global_step", 0)),
            "train_versions": dict(ckpt.get("versions", {})),
        }


def load_for_export(checkpoint: str | os.PathLike[str]) -> LoadedCheckpoint:
    """Load a training checkpoint under its own contract and take its ``policy_module()``.

    The contract is rebuilt from the checkpoint's stored parameters and checked against its
    stored fingerprint, so a checkpoint trained for another robot profile exports as such.

    Raises:
        MaplessError: (TrainError / MaplessRuntimeError) missing, corrupt or foreign file, or
            contract parameters that do not match their fingerprint.
    """
    from mapless.train.checkpoint import check_contract, model_from_checkpoint, read_checkpoint

    path = Path(checkpoint)
    ckpt = read_checkpoint(path)
    params = ckpt.get("contract")
    if not isinstance(params, dict):
        raise ExportError(f"checkpoint {path} has no contract parameters; cannot stamp the export")
    contract = Contract.from_dict(params)
    check_contract(ckpt, contract, str(path))
    model = model_from_checkpoint(ckpt, str(path))
    module = model.policy_module().eval()
    if contract.fingerprint != Contract().fingerprint:
        logger.info(
            "checkpoint %s was trained for contract %s (robot %s), not this runtime's default",
            path,
            contract.fingerprint,
            contract.robot.name,
        )
    return LoadedCheckpoint(path, module, contract, ckpt)


def export_checkpoint(
    checkpoint: str | os.PathLike[str],
    output: str | os.PathLike[str],
    **verify: Any,
) -> ExportReport:
    """``mapless export CHECKPOINT -o OUTPUT``: export, verify, write atomically.

    Args:
        checkpoint: a ``.pt`` written by ``mapless train``.
        output: the ``.onnx`` to write (only if every check passes).
        verify: keyword arguments of :func:`verify_file` (n_states, seed, sources, bags,
            tolerance, large_batch, min_states, intra_op_threads).

    Raises:
        ExportError / MaplessError: unreadable checkpoint, export or verification failure.
    """
    start = time.perf_counter()
    loaded = load_for_export(checkpoint)
    entries, parity, size = export_module(
        loaded.module, loaded.contract, output, loaded.provenance(), **verify
    )
    notes = [f"{s.name} states skipped: {s.skipped}" for s in parity.sources if s.skipped]
    report = ExportReport(
        Path(output), loaded.path, entries, parity, size, time.perf_counter() - start, notes
    )
    logger.info("exported %s -> %s (max parity diff %.3g)", checkpoint, output, parity.max_abs_diff)
    return report


def check_export(
    onnx_path: str | os.PathLike[str],
    checkpoint: str | os.PathLike[str],
    **verify: Any,
) -> ExportReport:
    """``mapless export CHECKPOINT -o FILE --check``: verify an existing file, write nothing.

    Runs ``onnx.checker`` on the file, loads it with :class:`OnnxPolicy` under the
    checkpoint's contract, and checks parity against the checkpoint's policy module.

    Raises:
        ExportError: checker or parity failure, or a file that does not load.
    """
    start = time.perf_counter()
    path = Path(onnx_path)
    loaded = load_for_export(checkpoint)
    if not path.is_file():
        raise ExportError(f"{path}: no such file to check (export it first without --check)")
    try:
        model = onnx.load(str(path))
    except Exception as exc:
        raise ExportError(f"{path}: is not a readable ONNX file: {exc}") from None
    check_model(model, str(path))
    try:
        parity = verify_file(path, loaded.module, loaded.contract, **verify)
    except MaplessError as exc:
        raise ExportError(f"{path}: does not load as a mapless policy: {exc}") from None
    entries = md.get_metadata(model)
    notes = [f"{s.name} states skipped: {s.skipped}" for s in parity.sources if s.skipped]
    stored = entries.get(op.KEY_CHECKPOINT_SHA256)
    actual = md.sha256_file(loaded.path)
    if stored != actual:
        notes.append(
            f"the file records checkpoint sha256 {str(stored)[:12]}..., but {loaded.path} has "
            f"{actual[:12]}...: it was exported from another checkpoint file"
        )
    report = ExportReport(
        path, loaded.path, entries, parity, path.stat().st_size, time.perf_counter() - start, notes
    )
    if not parity.passed:
        raise ExportError(
            f"{path}: parity check against {loaded.path} failed: " + "; ".join(parity.failures())
        )
    return report
