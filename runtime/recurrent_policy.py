"""The recurrent ONNX policy: ``(obs, h_in) -> (action, h_out)``, with the hidden state carried.

A file exported from a ``mapless train --recurrent H`` checkpoint has two graph inputs,
``obs`` float32 [batch, 14] and ``h_in`` float32 [batch, H], and two outputs, ``action``
float32 [batch, 2] and ``h_out`` float32 [batch, H]; its contract carries ``recurrent: H``
(:mod:`mapless.runtime.memory`). :class:`RecurrentOnnxPolicy` keeps the hidden state between
calls: ``act(state)`` feeds the stored ``h_in`` and stores ``h_out``, one row per state of the
call (1 for the controller, N for a batched evaluation), and :meth:`RecurrentOnnxPolicy.
reset_hidden` zeroes it. The controller calls ``reset_hidden()`` on the history variant's
restart events (start-up, new goal, any zero-command step), so a fault never leaves a stale
memory behind.

numpy and onnxruntime only.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import onnxruntime as ort

from mapless.runtime import onnx_policy as op
from mapless.runtime.contract import ACTION_DIM, Contract
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.memory import HIDDEN_INPUT_NAME, HIDDEN_OUTPUT_NAME

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float32]


def check_recurrent_io(session: ort.InferenceSession, what: str, obs_dim: int, hidden: int) -> None:
    """Check the graph maps ``obs`` [batch, obs_dim] and ``h_in`` [batch, hidden] (float) to
    ``action`` [batch, 2] and ``h_out`` [batch, hidden] (float), with a dynamic batch."""
    want_in = {op.INPUT_NAME: obs_dim, HIDDEN_INPUT_NAME: hidden}
    want_out = {op.OUTPUT_NAME: ACTION_DIM, HIDDEN_OUTPUT_NAME: hidden}

    def fits(args: list[Any], want: dict[str, int]) -> bool:
        shapes = {a.name: (a.type, list(a.shape)) for a in args}
        return len(args) == len(want) and all(
            name in shapes
            and shapes[name][0] == "tensor(float)"
            and len(shapes[name][1]) == 2
            and not isinstance(shapes[name][1][0], int)
            and shapes[name][1][1] == size
            for name, size in want.items()
        )

    inputs, outputs = session.get_inputs(), session.get_outputs()
    if not (fits(inputs, want_in) and fits(outputs, want_out)):
        got = ", ".join(f"{a.name!r} {a.type} {list(a.shape)}" for a in [*inputs, *outputs])
        raise MaplessRuntimeError(
            f"{what}: graph has {got}; expected inputs {op.INPUT_NAME!r} [batch, {obs_dim}] and "
            f"{HIDDEN_INPUT_NAME!r} [batch, {hidden}], outputs {op.OUTPUT_NAME!r} [batch, "
            f"{ACTION_DIM}] and {HIDDEN_OUTPUT_NAME!r} [batch, {hidden}] (float, dynamic batch)"
        )


class RecurrentOnnxPolicy:
    """A recurrent mapless ONNX policy that carries its hidden state between calls.

    Args:
        path: the ``.onnx`` file written by ``mapless export`` from a recurrent checkpoint.
        contract: the runtime's contract; it must have ``recurrent`` set, and a file made for
            another contract (another hidden size, or a feed-forward policy) is refused,
            naming the differing parameters.
        intra_op_threads: onnxruntime intra-op threads (default 1).

    Attributes:
        hidden_size: H, the size of the hidden state.
        hidden: the carried hidden state (rows, H), or None right after a reset.

    Raises:
        MaplessRuntimeError: as :class:`~mapless.runtime.onnx_policy.OnnxPolicy`, and for a
            graph without the hidden-state input and output.
    """

    #: The action of a row depends on that row's earlier calls (its hidden state), so bag
    #: replay must run it one scan at a time.
    rows_independent = False

    def __init__(
        self,
        path: str | os.PathLike[str],
        contract: Contract,
        intra_op_threads: int = 1,
    ) -> None:
        self.path = Path(path)
        self.contract = contract
        what = str(self.path)
        if not contract.recurrent:
            raise MaplessRuntimeError(
                f"{what}: a recurrent policy needs a contract with recurrent (hidden size) set"
            )
        self.intra_op_threads = intra_op_threads
        self.obs_dim = contract.obs_dim
        self.action_dim = ACTION_DIM
        self.hidden_size = contract.recurrent
        model = op._read_model_bytes(self.path)
        self._session = op.create_session(model, what, intra_op_threads)
        self.metadata: dict[str, str] = op.read_metadata(self._session)
        op.check_metadata(self.metadata, contract, what)
        op.check_integrity(model, self.metadata, what)
        check_recurrent_io(self._session, what, self.obs_dim, self.hidden_size)
        self._outputs = [op.OUTPUT_NAME, HIDDEN_OUTPUT_NAME]
        self.hidden: FloatArray | None = None
        try:
            self.step(np.zeros((2, self.obs_dim), np.float32), self.initial_hidden(2))
        except MaplessRuntimeError as exc:
            raise MaplessRuntimeError(f"{what}: the model failed its warm-up run: {exc}") from None
        logger.info(
            "loaded recurrent ONNX policy %s (contract %s, hidden %d)",
            what,
            contract.fingerprint,
            self.hidden_size,
        )

    @property
    def fingerprint(self) -> str:
        """The contract fingerprint stored in the file."""
        return self.metadata[op.KEY_CONTRACT_FINGERPRINT]

    def initial_hidden(self, rows: int) -> FloatArray:
        """The hidden state of ``rows`` sequences that start now: zeros (rows, H)."""
        return np.zeros((rows, self.hidden_size), dtype=np.float32)

    def reset_hidden(self, rows: npt.ArrayLike | None = None) -> None:
        """Zero the carried hidden state: every row (None; the next call starts fresh) or the
        rows selected by ``rows`` (a boolean mask or indices)."""
        if rows is None or self.hidden is None:
            self.hidden = None
            return
        index = np.asarray(rows)
        self.hidden[index.astype(bool) if index.dtype == bool else index] = 0.0

    def step(self, states: npt.ArrayLike, hidden: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """One stateless step: (actions (N, 2), next hidden (N, H)) for states (N, 14) and
        hidden (N, H); nothing is stored.

        Raises:
            MaplessRuntimeError: wrong shapes or dtype, inference failure, or a non-finite
                hidden state out of the graph.
        """
        x = np.asarray(states)
        h = np.asarray(hidden)
        if x.ndim != 2 or x.shape[1] != self.obs_dim or x.dtype.kind not in "fiub":
            raise MaplessRuntimeError(
                f"{self.path}: expects states (N, {self.obs_dim}) of float32; got "
                f"{x.shape} {x.dtype}"
            )
        if h.shape != (x.shape[0], self.hidden_size):
            raise MaplessRuntimeError(
                f"{self.path}: expects a hidden state ({x.shape[0]}, {self.hidden_size}); got "
                f"{h.shape}"
            )
        feeds = {
            op.INPUT_NAME: np.ascontiguousarray(x, dtype=np.float32),
            HIDDEN_INPUT_NAME: np.ascontiguousarray(h, dtype=np.float32),
        }
        try:
            action, h_out = self._session.run(self._outputs, feeds)
        except Exception as exc:
            raise MaplessRuntimeError(
                f"{self.path}: inference failed: {op._first_line(exc)}"
            ) from None
        h_next: FloatArray = np.asarray(h_out, dtype=np.float32)
        if not np.isfinite(h_next).all():
            raise MaplessRuntimeError(f"{self.path}: the model returned a non-finite hidden state")
        actions: FloatArray = np.asarray(action, dtype=np.float32)
        return actions, h_next

    def act(self, state: npt.ArrayLike, out: FloatArray | None = None) -> FloatArray:
        """Deterministic action(s) for state (14,) → (2,) or batch (N, 14) → (N, 2), carrying
        the hidden state of each row from the previous call (zeros after a reset or when the
        number of rows changes). A failure resets the hidden state before it raises."""
        x = np.asarray(state)
        single = x.ndim == 1
        batch = x.reshape(1, -1) if single else x
        if self.hidden is None or self.hidden.shape[0] != batch.shape[0]:
            self.hidden = self.initial_hidden(batch.shape[0])
        try:
            actions, self.hidden = self.step(batch, self.hidden)
        except MaplessRuntimeError:
            self.hidden = None
            raise
        if not single:
            return actions
        if out is None:
            one: FloatArray = actions[0]
            return one
        out[...] = actions[0]
        return out

    def __call__(self, state: npt.ArrayLike) -> FloatArray:
        return self.act(state)

    def describe(self) -> dict[str, Any]:
        """Short description for logs and reports."""
        return {
            "path": str(self.path),
            "contract_fingerprint": self.fingerprint,
            "architecture": self.metadata.get(op.KEY_ARCHITECTURE, ""),
            "exported": self.metadata.get(op.KEY_EXPORT_DATE, ""),
            "intra_op_threads": self.intra_op_threads,
            "recurrent": self.hidden_size,
        }

    def __repr__(self) -> str:
        return f"RecurrentOnnxPolicy({str(self.path)!r}, contract={self.contract.fingerprint})"


__all__ = ["RecurrentOnnxPolicy", "check_recurrent_io"]
