"""Numeric parity: the PyTorch policy module vs the exported file run by onnxruntime.

The ONNX side is :class:`mapless.runtime.onnx_policy.OnnxPolicy` itself (same session settings
as on the robot, same io_binding single-state path), so what is checked is what runs. Every
state is compared at batch 1 (one ``act`` call per state, against one torch call per state) and
in batches of ``large_batch``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import onnxruntime as ort
import torch
from torch import nn

from mapless.export.sources import StateSource
from mapless.runtime.onnx_policy import OnnxPolicy, max_abs_diff
from mapless.runtime.parity_record import (
    LARGE_BATCH,
    MIN_STATES,
    PARITY_TOLERANCE,
    ParityReport,
    SourceParity,
    parity_from_dict,
)

__all__ = [
    "LARGE_BATCH",
    "MIN_STATES",
    "PARITY_TOLERANCE",
    "ParityReport",
    "SourceParity",
    "check_parity",
    "onnx_actions",
    "parity_from_dict",
    "torch_actions",
]


def torch_actions(module: nn.Module, states: npt.NDArray[np.float32], batch: int) -> np.ndarray:
    """The module's actions for ``states``, computed ``batch`` states per call."""
    out = np.empty((states.shape[0], 2), dtype=np.float32)
    x = torch.from_numpy(np.ascontiguousarray(states, dtype=np.float32))
    with torch.inference_mode():
        for start in range(0, states.shape[0], batch):
            out[start : start + batch] = module(x[start : start + batch]).numpy()
    return out


def onnx_actions(policy: OnnxPolicy, states: npt.NDArray[np.float32], batch: int) -> np.ndarray:
    """The ONNX policy's actions for ``states``: per-state ``act`` when ``batch`` is 1."""
    out = np.empty((states.shape[0], 2), dtype=np.float32)
    if batch == 1:
        for i in range(states.shape[0]):
            policy.act(states[i], out=out[i])
        return out
    for start in range(0, states.shape[0], batch):
        out[start : start + batch] = policy.act(states[start : start + batch])
    return out


def check_parity(
    module: nn.Module,
    policy: OnnxPolicy,
    sources: Sequence[StateSource],
    tolerance: float = PARITY_TOLERANCE,
    large_batch: int = LARGE_BATCH,
    min_states: int = MIN_STATES,
) -> ParityReport:
    """Compare ``module`` (PyTorch, eval mode) and ``policy`` on every source's states."""
    module.eval()
    results: list[SourceParity] = []
    for source in sources:
        if source.skipped:
            results.append(SourceParity(source.name, 0, source.detail, skipped=source.skipped))
            continue
        states = source.states
        b1 = max_abs_diff(torch_actions(module, states, 1), onnx_actions(policy, states, 1))
        bn = max_abs_diff(
            torch_actions(module, states, large_batch),
            onnx_actions(policy, states, large_batch),
        )
        results.append(SourceParity(source.name, source.n, source.detail, b1, bn))
    versions = {
        "torch": str(torch.__version__),
        "onnxruntime": str(ort.__version__),
        "intra_op_threads": str(policy.intra_op_threads),
    }
    return ParityReport(tolerance, large_batch, min_states, results, versions)
