"""What an ONNX policy is, for which contract, and is it sound: ``mapless inspect``'s report.

Torch-free (onnx and onnxruntime only), so it runs on the robot. Reports the file's metadata
(contract, architecture, provenance), input/output shapes, operator and parameter counts, the
parity result recorded at export, and runs fresh checks: ``onnx.checker`` (full), loading with
the runtime's :class:`OnnxPolicy` under the file's own contract, an onnxruntime self-check
(batch 1 vs batched on random in-bounds states, actions in [−1, 1]), and whether the file
matches this runtime's default contract. The command itself is :mod:`mapless.export.inspect`
(its ``--checkpoint`` re-check needs torch).
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import onnx  # in the runtime extra

from mapless.runtime import onnx_policy as op
from mapless.runtime.contract import Contract
from mapless.runtime.errors import MaplessError, MaplessRuntimeError
from mapless.runtime.parity_record import parity_from_dict
from mapless.runtime.recurrent_policy import RecurrentOnnxPolicy


def _sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


JSON_KEYS = (
    op.KEY_CONTRACT,
    op.KEY_ARCHITECTURE,
    op.KEY_VERSIONS,
    op.KEY_PARITY,
)


@dataclass
class Inspection:
    """Everything ``mapless inspect`` reports about one file."""

    path: Path
    size_bytes: int
    sha256: str
    ir_version: int
    opsets: dict[str, int]
    producer: str
    checker: str
    inputs: list[tuple[str, str, list[str]]]
    outputs: list[tuple[str, str, list[str]]]
    operators: dict[str, int]
    initializer_values: int
    metadata: dict[str, str]
    is_mapless: bool
    load_error: str = ""
    runtime_contract: str = ""
    runtime_contract_match: str = ""
    self_check: dict[str, Any] = field(default_factory=dict)

    @property
    def problems(self) -> list[str]:
        out = []
        if self.checker != "passed":
            out.append(f"onnx.checker: {self.checker}")
        if self.load_error:
            out.append(self.load_error)
        if self.self_check and not self.self_check.get("passed", False):
            out.append(f"onnxruntime self-check failed: {self.self_check}")
        return out

    def to_dict(self) -> dict[str, Any]:
        meta: dict[str, Any] = {}
        for k, v in self.metadata.items():
            try:
                meta[k] = json.loads(v) if k in JSON_KEYS else v
            except json.JSONDecodeError:
                meta[k] = v
        return {
            "path": str(self.path),
            "size_bytes": self.size_bytes,
            "sha256": self.sha256,
            "ir_version": self.ir_version,
            "opsets": self.opsets,
            "producer": self.producer,
            "checker": self.checker,
            "inputs": [{"name": n, "type": t, "shape": s} for n, t, s in self.inputs],
            "outputs": [{"name": n, "type": t, "shape": s} for n, t, s in self.outputs],
            "operators": self.operators,
            "initializer_values": self.initializer_values,
            "is_mapless": self.is_mapless,
            "load_error": self.load_error,
            "runtime_contract": self.runtime_contract,
            "runtime_contract_match": self.runtime_contract_match,
            "self_check": self.self_check,
            "metadata": meta,
        }


def _value_infos(values: Any) -> list[tuple[str, str, list[str]]]:
    out = []
    for v in values:
        t = v.type.tensor_type
        dtype = onnx.helper.tensor_dtype_to_np_dtype(t.elem_type).name if t.elem_type else "?"
        dims = [d.dim_param if d.dim_param else str(d.dim_value) for d in t.shape.dim]
        out.append((v.name, dtype, dims))
    return out


def _self_check(
    policy: op.OnnxPolicy | RecurrentOnnxPolicy, n: int = 1000, seed: int = 0
) -> dict[str, Any]:
    """Batch-1 vs batched agreement and action range on random states (onnxruntime only); a
    recurrent policy from a zero hidden state for every state."""
    low, high = policy.contract.state_bounds()
    states = np.random.default_rng(seed).uniform(low, high, size=(n, policy.obs_dim))
    states = states.astype(np.float32)
    recurrent = policy if isinstance(policy, RecurrentOnnxPolicy) else None
    if recurrent is not None:
        recurrent.reset_hidden()
    batched = policy.act(states)

    def one(state: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        if recurrent is not None:
            recurrent.reset_hidden()
        return policy.act(state)

    single = np.stack([one(s) for s in states])
    diff = op.max_abs_diff(single, batched)
    in_range = bool(np.isfinite(batched).all() and (np.abs(batched) <= 1.0).all())
    return {
        "n_states": n,
        "batch1_vs_batched_max_abs_diff": diff,
        "actions_in_range": in_range,
        "passed": in_range and diff <= 1e-5,
    }


def inspect_file(path: str | Path, contract: Contract | None = None) -> Inspection:
    """Inspect ``path``; ``contract`` is the runtime contract to compare with (default)."""
    p = Path(path)
    if not p.is_file():
        raise MaplessRuntimeError(f"{p}: no such file (expected an ONNX policy)")
    try:
        model = onnx.load(str(p))
    except Exception as exc:
        raise MaplessRuntimeError(
            f"{p}: is not a readable ONNX file ({p.stat().st_size} bytes; truncated or "
            f"corrupt): {type(exc).__name__}"
        ) from None
    try:
        onnx.checker.check_model(model, full_check=True)
        checker = "passed"
    except (onnx.checker.ValidationError, onnx.shape_inference.InferenceError) as exc:
        checker = f"FAILED: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
    metadata = {prop.key: prop.value for prop in model.metadata_props}
    graph = model.graph
    info = Inspection(
        path=p,
        size_bytes=p.stat().st_size,
        sha256=_sha256_file(p),
        ir_version=int(model.ir_version),
        opsets={o.domain or "ai.onnx": int(o.version) for o in model.opset_import},
        producer=f"{model.producer_name} {model.producer_version}".strip(),
        checker=checker,
        inputs=_value_infos(graph.input),
        outputs=_value_infos(graph.output),
        operators=dict(sorted(Counter(n.op_type for n in graph.node).items())),
        initializer_values=sum(int(np.prod(t.dims)) for t in graph.initializer),
        metadata=metadata,
        is_mapless=op.KEY_FORMAT in metadata,
    )
    runtime = contract or Contract()
    info.runtime_contract = runtime.fingerprint
    params: Any = None
    try:
        if op.KEY_CONTRACT in metadata:  # load under the file's own contract
            params = op.parse_json_key(metadata, op.KEY_CONTRACT, str(p))
        own = Contract.from_dict(params) if isinstance(params, dict) else runtime
        policy: op.OnnxPolicy | RecurrentOnnxPolicy = (
            RecurrentOnnxPolicy(p, own) if own.recurrent else op.OnnxPolicy(p, contract=own)
        )
    except MaplessError as exc:
        info.load_error = str(exc)
        return info
    try:
        runtime.check_matches(params, metadata[op.KEY_CONTRACT_FINGERPRINT], str(p))
        info.runtime_contract_match = "yes"
    except MaplessError as exc:
        info.runtime_contract_match = f"no: {exc}"
    info.self_check = _self_check(policy)
    return info


def _fmt_contract(params: dict[str, Any]) -> list[str]:
    lines = []
    for key in sorted(params):
        value = params[key]
        if key == "robot" and isinstance(value, dict):
            lines.append("    robot:")
            lines += [f"      {k}: {value[k]}" for k in sorted(value)]
        elif key == "state_layout":
            lines.append(f"    state_layout: {', '.join(map(str, value))}")
        else:
            lines.append(f"    {key}: {value}")
    return lines


def format_inspection(info: Inspection) -> list[str]:
    """The human-readable report of :func:`inspect_file`."""
    m = info.metadata
    lines = [
        f"{info.path}  ({info.size_bytes / 1024:.1f} KiB, sha256 {info.sha256[:16]})",
        f"  onnx: ir_version {info.ir_version}, opsets {info.opsets}, producer {info.producer}",
        f"  onnx.checker (full): {info.checker}",
    ]
    lines += [f"  input  {n}: {t} [{', '.join(s)}]" for n, t, s in info.inputs]
    lines += [f"  output {n}: {t} [{', '.join(s)}]" for n, t, s in info.outputs]
    ops = ", ".join(f"{k}×{v}" for k, v in info.operators.items())
    lines.append(f"  operators: {ops}")
    params = m.get(op.KEY_PARAMETER_COUNT, "?")
    lines.append(
        f"  parameters: {params} trainable (metadata), {info.initializer_values} "
        "initializer values in the graph (incl. normalizer statistics)"
    )
    if not info.is_mapless:
        lines.append("  NOT a mapless policy: no mapless.* metadata")
        lines += [f"  metadata {k}: {v}" for k, v in sorted(m.items())]
        if info.load_error:
            lines.append(f"  load: {info.load_error}")
        return lines
    lines.append(
        f"  contract {m.get(op.KEY_CONTRACT_FINGERPRINT)} (version "
        f"{m.get(op.KEY_CONTRACT_VERSION)}):"
    )
    try:
        lines += _fmt_contract(json.loads(m.get(op.KEY_CONTRACT, "{}")))
    except json.JSONDecodeError:
        lines.append(f"    (unreadable) {m.get(op.KEY_CONTRACT)!r}")
    match = info.runtime_contract_match or "not checked (file did not load)"
    lines.append(f"  matches this runtime's default contract {info.runtime_contract}: {match}")
    lines.append(f"  graph: {m.get(op.KEY_GRAPH, '?')}")
    lines.append(f"  architecture: {m.get(op.KEY_ARCHITECTURE, '?')}")
    for key in (
        op.KEY_CHECKPOINT,
        op.KEY_CHECKPOINT_SHA256,
        op.KEY_TRAIN_CONFIG_SHA256,
        op.KEY_TRAIN_GIT_COMMIT,
        op.KEY_TRAIN_GLOBAL_STEP,
        op.KEY_PROJECT_VERSION,
        op.KEY_GIT_COMMIT,
        op.KEY_EXPORT_DATE,
        op.KEY_EXPORTER,
        op.KEY_OPSET,
        op.KEY_VERSIONS,
    ):
        lines.append(f"  {key.removeprefix('mapless.')}: {m.get(key, '(missing)')}")
    if op.KEY_PARITY in m:
        try:
            report = parity_from_dict(json.loads(m[op.KEY_PARITY]))
            lines += ["  recorded at export: " + report.lines()[0]]
            lines += ["  " + line for line in report.lines()[1:]]
        except (json.JSONDecodeError, TypeError, ValueError):
            lines.append(f"  parity (unreadable): {m[op.KEY_PARITY]!r}")
    else:
        lines.append("  parity: (not recorded)")
    if info.load_error:
        lines.append(f"  runtime load: FAILED: {info.load_error}")
    else:
        sc = info.self_check
        lines.append(
            f"  runtime load (OnnxPolicy, 1 thread): ok; self-check on {sc.get('n_states')} "
            f"random states: batch 1 vs batched max diff "
            f"{sc.get('batch1_vs_batched_max_abs_diff', float('nan')):.3g}, actions in [-1, 1]: "
            f"{sc.get('actions_in_range')} -> {'passed' if sc.get('passed') else 'FAILED'}"
        )
    return lines
