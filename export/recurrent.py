"""Parity of a recurrent policy: the PyTorch module vs the exported file over sequences.

The recurrent variant's graph maps ``(obs, h_in)`` to ``(action, h_out)``
(:mod:`mapless.runtime.memory`). Each source's states are run as sequences ("episodes" of
:data:`SEQUENCE_STEPS` states, the hidden state zeroed at the start of each) one state at a
time, PyTorch carrying its hidden state and the runtime's
:class:`~mapless.runtime.recurrent_policy.RecurrentOnnxPolicy` carrying its own; then in
batches of ``large_batch`` states with the hidden states PyTorch had before each of them.
Both the actions and the hidden states must agree within the tolerance.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import onnxruntime as ort
import torch
from torch import nn

from mapless.export.sources import StateSource
from mapless.runtime.onnx_policy import max_abs_diff
from mapless.runtime.parity_record import ParityReport, SourceParity
from mapless.runtime.recurrent_policy import RecurrentOnnxPolicy

#: States per sequence in the parity check (the hidden state is zeroed before each).
SEQUENCE_STEPS = 500

FloatArray = npt.NDArray[np.float32]


def torch_sequence(
    module: nn.Module, states: FloatArray, hidden_size: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(actions (n, 2), hidden before each step (n, H), hidden after each step (n, H)) of the
    module run one state at a time over ``states``, zeroed every :data:`SEQUENCE_STEPS`."""
    n = states.shape[0]
    actions = np.empty((n, 2), np.float32)
    h_in = np.zeros((n, hidden_size), np.float32)
    h_out = np.zeros((n, hidden_size), np.float32)
    x = torch.from_numpy(np.ascontiguousarray(states, dtype=np.float32))
    h = torch.zeros(1, hidden_size)
    with torch.inference_mode():
        for i in range(n):
            if i % SEQUENCE_STEPS == 0:
                h = torch.zeros(1, hidden_size)
            h_in[i] = h[0].numpy()
            a, h = module(x[i : i + 1], h)
            actions[i], h_out[i] = a[0].numpy(), h[0].numpy()
    return actions, h_in, h_out


def onnx_sequence(policy: RecurrentOnnxPolicy, states: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(actions, hidden after each step) of the runtime policy carrying its own hidden state
    over ``states`` one at a time, reset every :data:`SEQUENCE_STEPS`."""
    n = states.shape[0]
    actions = np.empty((n, 2), np.float32)
    h_out = np.empty((n, policy.hidden_size), np.float32)
    for i in range(n):
        if i % SEQUENCE_STEPS == 0:
            policy.reset_hidden()
        policy.act(states[i], out=actions[i])
        assert policy.hidden is not None
        h_out[i] = policy.hidden[0]
    policy.reset_hidden()
    return actions, h_out


def check_recurrent_parity(
    module: nn.Module,
    policy: RecurrentOnnxPolicy,
    sources: Sequence[StateSource],
    tolerance: float,
    large_batch: int,
    min_states: int,
) -> ParityReport:
    """Compare ``module`` and ``policy`` over each source's states as sequences (see the module
    docstring); the differences cover the actions and the hidden states."""
    module.eval()
    results: list[SourceParity] = []
    for source in sources:
        if source.skipped:
            results.append(SourceParity(source.name, 0, source.detail, skipped=source.skipped))
            continue
        states = source.states
        t_actions, t_h_in, t_h_out = torch_sequence(module, states, policy.hidden_size)
        o_actions, o_h_out = onnx_sequence(policy, states)
        b1 = max(max_abs_diff(t_actions, o_actions), max_abs_diff(t_h_out, o_h_out))
        bn = 0.0
        for start in range(0, states.shape[0], large_batch):
            rows = slice(start, start + large_batch)
            actions, h_out = policy.step(states[rows], t_h_in[rows])
            bn = max(bn, max_abs_diff(t_actions[rows], actions), max_abs_diff(t_h_out[rows], h_out))
        results.append(SourceParity(source.name, source.n, source.detail, b1, bn))
    versions = {
        "torch": str(torch.__version__),
        "onnxruntime": str(ort.__version__),
        "intra_op_threads": str(policy.intra_op_threads),
        "sequence_steps": str(SEQUENCE_STEPS),
    }
    return ParityReport(tolerance, large_batch, min_states, results, versions)


__all__ = ["SEQUENCE_STEPS", "check_recurrent_parity", "onnx_sequence", "torch_sequence"]
