"""The deployable policy: an ONNX file exported by ``mapless export``, run with onnxruntime.

numpy and onnxruntime only (no torch, no onnx package), so it runs on the robot.

The file carries its contract in ``metadata_props`` (keys below, documented in
``docs/export.md``). :class:`OnnxPolicy` refuses a file made for another contract, naming the
parameters that differ, and refuses files that are missing, corrupt, not ours, or whose graph
does not map ``obs`` [batch, 14] to ``action`` [batch, 2].

Session settings are chosen for a small robot computer: CPU execution provider, one intra-op
thread by default, one inter-op thread, thread spinning off (an idle policy must not keep a core
of a 2-core robot busy), sequential execution, and a warm-up run at load so the first scan does
not pay for lazy initialization.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import onnxruntime as ort

from mapless.runtime.contract import ACTION_DIM, STATE_DIM, Contract
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.integrity import model_digest

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float32]

#: Name of the graph input: the contract's state vector, float32 [batch, 14].
INPUT_NAME = "obs"
#: Name of the graph output: the deterministic action, float32 [batch, 2] in [−1, 1].
OUTPUT_NAME = "action"

#: Value of :data:`KEY_FORMAT` written by this version of ``mapless export``.
FORMAT = "mapless.onnx_policy"
#: Version of the metadata layout; a reader refuses files with a newer major version.
FORMAT_VERSION = "1"

# metadata_props keys (every one is documented in docs/export.md)
KEY_FORMAT = "mapless.format"
KEY_FORMAT_VERSION = "mapless.format_version"
KEY_CONTRACT_VERSION = "mapless.contract_version"
KEY_CONTRACT_FINGERPRINT = "mapless.contract_fingerprint"
KEY_CONTRACT = "mapless.contract"
KEY_OBS_DIM = "mapless.obs_dim"
KEY_ACTION_DIM = "mapless.action_dim"
KEY_INPUT = "mapless.input"
KEY_OUTPUT = "mapless.output"
KEY_GRAPH = "mapless.graph"
KEY_ARCHITECTURE = "mapless.architecture"
KEY_PARAMETER_COUNT = "mapless.parameter_count"
KEY_TRAIN_CONFIG_SHA256 = "mapless.train_config_sha256"
KEY_CHECKPOINT = "mapless.checkpoint"
KEY_CHECKPOINT_SHA256 = "mapless.checkpoint_sha256"
KEY_TRAIN_GIT_COMMIT = "mapless.train_git_commit"
KEY_TRAIN_GLOBAL_STEP = "mapless.train_global_step"
KEY_VERSIONS = "mapless.versions"
KEY_PROJECT_VERSION = "mapless.project_version"
KEY_GIT_COMMIT = "mapless.git_commit"
KEY_EXPORT_DATE = "mapless.export_date"
KEY_EXPORTER = "mapless.exporter"
KEY_OPSET = "mapless.opset"
KEY_PARITY = "mapless.parity"
#: ``sha256:<hex>`` of the file without this entry (:func:`mapless.runtime.integrity.model_digest`).
KEY_INTEGRITY = "mapless.integrity"

#: Keys a file must carry for :class:`OnnxPolicy` to load it.
REQUIRED_KEYS: tuple[str, ...] = (
    KEY_FORMAT,
    KEY_FORMAT_VERSION,
    KEY_CONTRACT_VERSION,
    KEY_CONTRACT_FINGERPRINT,
    KEY_CONTRACT,
    KEY_OBS_DIM,
    KEY_ACTION_DIM,
)


def session_options(intra_op_threads: int = 1) -> ort.SessionOptions:
    """The onnxruntime session options every mapless policy runs with.

    Args:
        intra_op_threads: threads for one operator (default 1: the robot has 2 cores and also
            runs the LiDAR driver, odometry and DDS).
    """
    if isinstance(intra_op_threads, bool) or not isinstance(intra_op_threads, int):
        raise MaplessRuntimeError(
            f"intra_op_threads must be an integer >= 1, got {intra_op_threads!r}"
        )
    if intra_op_threads < 1:
        raise MaplessRuntimeError(f"intra_op_threads must be >= 1, got {intra_op_threads}")
    options = ort.SessionOptions()
    options.intra_op_num_threads = intra_op_threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    options.add_session_config_entry("session.inter_op.allow_spinning", "0")
    options.log_severity_level = 3  # errors only: warnings go through our own messages
    return options


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    line = text.splitlines()[-1] if text else type(exc).__name__
    return line if len(line) <= 300 else line[:297] + "..."


def _read_model_bytes(path: Path) -> bytes:
    what = str(path)
    if not path.exists():
        raise MaplessRuntimeError(
            f"{what}: no such file (expected an ONNX policy written by `mapless export`)"
        )
    if not path.is_file():
        raise MaplessRuntimeError(f"{what}: is not a regular file (expected an ONNX policy)")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MaplessRuntimeError(f"{what}: cannot be read: {exc.strerror or exc}") from None
    if not data:
        raise MaplessRuntimeError(f"{what}: is empty (0 bytes); expected an ONNX policy")
    return data


def create_session(model: bytes, what: str, intra_op_threads: int = 1) -> ort.InferenceSession:
    """An onnxruntime CPU session for serialized ONNX ``model`` with :func:`session_options`.

    Raises:
        MaplessRuntimeError: naming ``what`` when onnxruntime cannot parse or load the model
            (truncated, corrupt, or not ONNX), without onnxruntime's traceback.
    """
    options = session_options(intra_op_threads)
    try:
        return ort.InferenceSession(model, sess_options=options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own pybind11 types (InvalidProtobuf, Fail)
        size = len(model)
        raise MaplessRuntimeError(
            f"{what}: is not a loadable ONNX model ({size} bytes; truncated, corrupt or not "
            f"ONNX). onnxruntime said: {_first_line(exc)}"
        ) from None


def read_metadata(session: ort.InferenceSession) -> dict[str, str]:
    """The model's ``metadata_props`` as a plain dict (all keys, not only ours)."""
    return dict(session.get_modelmeta().custom_metadata_map)


def parse_json_key(metadata: Mapping[str, str], key: str, what: str) -> Any:
    """A JSON-valued metadata entry, or MaplessRuntimeError naming the file and the key."""
    raw = metadata.get(key)
    if raw is None:
        raise MaplessRuntimeError(f"{what}: metadata key {key!r} is missing")
    try:
        return json.loads(raw)
    except json.JSONDecodeError as exc:
        raise MaplessRuntimeError(
            f"{what}: metadata key {key!r} is not valid JSON ({exc.msg} at char {exc.pos})"
        ) from None


def check_metadata(metadata: Mapping[str, str], contract: Contract, what: str) -> None:
    """Check that ``metadata`` is a mapless policy's and matches ``contract``.

    Raises:
        MaplessRuntimeError: not ours (no mapless metadata), a newer format, a different
            state/action size, or another contract (naming each differing parameter).
    """
    ours = [k for k in metadata if k.startswith("mapless.")]
    if not ours:
        found = ", ".join(sorted(metadata)) or "none"
        raise MaplessRuntimeError(
            f"{what}: is an ONNX model but not a mapless policy: it has no mapless metadata "
            f"(metadata keys found: {found}). Export policies with `mapless export CHECKPOINT "
            "-o FILE.onnx`"
        )
    missing = [k for k in REQUIRED_KEYS if k not in metadata]
    if missing:
        raise MaplessRuntimeError(
            f"{what}: mapless metadata is incomplete, missing {missing}; re-export it with "
            "`mapless export`"
        )
    if metadata[KEY_FORMAT] != FORMAT:
        raise MaplessRuntimeError(
            f"{what}: metadata format is {metadata[KEY_FORMAT]!r}, expected {FORMAT!r}"
        )
    major = metadata[KEY_FORMAT_VERSION].split(".")[0]
    if major != FORMAT_VERSION.split(".")[0]:
        raise MaplessRuntimeError(
            f"{what}: metadata format version {metadata[KEY_FORMAT_VERSION]!r} is not "
            f"supported by this runtime (it reads version {FORMAT_VERSION}); upgrade mapless"
        )
    params = parse_json_key(metadata, KEY_CONTRACT, what)
    if not isinstance(params, dict):
        raise MaplessRuntimeError(
            f"{what}: metadata key {KEY_CONTRACT!r} must hold a JSON object, got "
            f"{type(params).__name__}"
        )
    # the contract first: a variant mismatch (clearance cap, history) is named as such
    contract.check_matches(params, metadata[KEY_CONTRACT_FINGERPRINT], what)
    for key, expected in ((KEY_OBS_DIM, contract.obs_dim), (KEY_ACTION_DIM, ACTION_DIM)):
        if metadata[key] != str(expected):
            raise MaplessRuntimeError(
                f"{what}: {key} is {metadata[key]!r}, but this runtime's contract has {expected}"
            )


def check_integrity(model: bytes, metadata: Mapping[str, str], what: str) -> None:
    """Refuse a file whose bytes changed after export (graph, weights or metadata).

    A file without the hash (exported before it existed, or built by hand) loads with a
    warning that says how to re-export it; see docs/reliability.md for why it is not refused.
    """
    stored = metadata.get(KEY_INTEGRITY)
    name = Path(what).name
    if stored is None:
        logger.warning(
            "%s: carries no integrity hash (%s; exported before mapless recorded one): its "
            "weights cannot be verified. Re-export it with `mapless export CHECKPOINT -o %s`",
            what,
            KEY_INTEGRITY,
            name,
        )
        return
    try:
        found = model_digest(model, KEY_INTEGRITY)
    except MaplessRuntimeError as exc:
        raise MaplessRuntimeError(f"{what}: {exc}") from None
    if found != stored:
        raise MaplessRuntimeError(
            f"{what}: refusing a modified policy file: its graph, weights or metadata changed "
            f"after export (expected {stored}, found {found}); restore the original or "
            f"re-export it with `mapless export CHECKPOINT -o {name}`"
        )


def _dims(shape: Any) -> list[Any]:
    return list(shape) if isinstance(shape, list | tuple) else []


def check_io(session: ort.InferenceSession, what: str, obs_dim: int = STATE_DIM) -> None:
    """Check the graph maps ``obs`` float [batch, obs_dim] (the contract's 14, or 14·k for
    the history variant) to ``action`` float [batch, 2]."""
    inputs = session.get_inputs()
    outputs = session.get_outputs()
    expected = (
        f"one input {INPUT_NAME!r} tensor(float) [batch, {obs_dim}] and an output "
        f"{OUTPUT_NAME!r} tensor(float) [batch, {ACTION_DIM}]"
    )
    got = (
        "inputs "
        + ", ".join(f"{i.name!r} {i.type} {_dims(i.shape)}" for i in inputs)
        + "; outputs "
        + ", ".join(f"{o.name!r} {o.type} {_dims(o.shape)}" for o in outputs)
    )
    ok = len(inputs) == 1 and inputs[0].name == INPUT_NAME and inputs[0].type == "tensor(float)"
    ok = ok and _dims(inputs[0].shape)[1:] == [obs_dim] and len(_dims(inputs[0].shape)) == 2
    out = [o for o in outputs if o.name == OUTPUT_NAME]
    ok = ok and len(out) == 1 and out[0].type == "tensor(float)"
    ok = ok and len(_dims(out[0].shape)) == 2 and _dims(out[0].shape)[1] == ACTION_DIM
    if not ok:
        raise MaplessRuntimeError(f"{what}: graph has {got}; expected {expected}")
    batch = _dims(inputs[0].shape)[0]
    if isinstance(batch, int):
        raise MaplessRuntimeError(
            f"{what}: input {INPUT_NAME!r} has a fixed batch size {batch}; expected a dynamic "
            "batch dimension (re-export with `mapless export`)"
        )


class OnnxPolicy:
    """A mapless ONNX policy: ``act(state) -> action`` on the CPU with onnxruntime.

    Args:
        path: the ``.onnx`` file written by ``mapless export``.
        contract: the contract this runtime is configured for (default ``Contract()``); a file
            exported under another contract is refused, naming the differing parameters.
        intra_op_threads: onnxruntime intra-op threads (default 1).

    Attributes:
        path: the file.
        contract: the contract the policy was checked against (equal to the file's).
        metadata: every ``metadata_props`` entry of the file (keys in ``docs/export.md``).
        obs_dim: observation size (the contract's ``obs_dim``: 14, or 14·k with history).
        action_dim: action size (2).
        intra_op_threads: the session's intra-op thread count.

    The single-state path of :meth:`act` reuses one preallocated input and output buffer
    bound to the session (io_binding), so one call allocates nothing but onnxruntime's own
    bookkeeping and the returned (2,) array (pass ``out=`` to avoid even that). Because of the
    shared buffers an instance must not be called from several threads at once.

    Raises:
        MaplessRuntimeError: missing, empty, truncated or corrupt file; an ONNX model without
            mapless metadata; another contract; a file modified after export (integrity
            hash); a graph with the wrong inputs or outputs.
    """

    #: ``act`` on an (N, 14) batch returns, row for row, bit for bit what ``act`` returns for
    #: each row alone (onnxruntime's CPU kernels reduce each row in the same order whatever
    #: the batch size): bag replay may then run many states in one call
    #: (:mod:`mapless.runtime.controller.batch`, which also checks it once per policy).
    rows_independent = True

    def __init__(
        self,
        path: str | os.PathLike[str],
        contract: Contract | None = None,
        intra_op_threads: int = 1,
    ) -> None:
        self.path = Path(path)
        self.contract = contract if contract is not None else Contract()
        self.intra_op_threads = intra_op_threads
        self.obs_dim = self.contract.obs_dim
        self.action_dim = ACTION_DIM
        what = str(self.path)
        model = _read_model_bytes(self.path)
        self._session = create_session(model, what, intra_op_threads)
        self.metadata: dict[str, str] = read_metadata(self._session)
        check_metadata(self.metadata, self.contract, what)
        check_integrity(model, self.metadata, what)
        check_io(self._session, what, self.obs_dim)
        # One preallocated input and output buffer, bound once, for the single-state path.
        self._obs1: FloatArray = np.zeros((1, self.obs_dim), dtype=np.float32)
        self._action1: FloatArray = np.zeros((1, self.action_dim), dtype=np.float32)
        self._binding = self._session.io_binding()
        self._binding.bind_input(
            INPUT_NAME, "cpu", 0, np.float32, list(self._obs1.shape), self._obs1.ctypes.data
        )
        self._binding.bind_output(
            OUTPUT_NAME, "cpu", 0, np.float32, list(self._action1.shape), self._action1.ctypes.data
        )
        self._obs_row = self._obs1[0]
        self._action_row = self._action1[0]
        self._run_bound = self._bound_runner()
        self._warm_up()
        logger.info(
            "loaded ONNX policy %s (contract %s, %d intra-op thread%s)",
            what,
            self.contract.fingerprint,
            intra_op_threads,
            "" if intra_op_threads == 1 else "s",
        )

    @property
    def fingerprint(self) -> str:
        """The contract fingerprint stored in the file."""
        return self.metadata[KEY_CONTRACT_FINGERPRINT]

    @property
    def parity(self) -> dict[str, Any] | None:
        """The export-time parity result stored in the file (``None`` if absent)."""
        if KEY_PARITY not in self.metadata:
            return None
        value = parse_json_key(self.metadata, KEY_PARITY, str(self.path))
        return value if isinstance(value, dict) else None

    def single_step_io(self) -> tuple[FloatArray, FloatArray, Callable[[], None]]:
        """The single-state path without :meth:`act` around it: (input row, output row, run).

        The input row (``obs_dim``,) and the output row (2,) are float32 views of the buffers
        bound to the session; ``run()`` runs the policy on what the input row holds and
        writes the action into the output row, which stays valid until the next run. The
        controller writes its state straight into the input row (one numpy call instead of
        building an array and copying it in) and copies the rows it keeps. Not thread-safe,
        like :meth:`act`.
        """
        return self._obs_row, self._action_row, self._run_bound

    def _bound_runner(self) -> Callable[[], None]:
        """``session.run_with_iobinding(binding)`` as one call of onnxruntime's C++ binding.

        The public wrapper re-checks on every call that the binding belongs to the session and
        whether WebGPU graph capture is on (about 1 µs on a slow core, see docs/benchmarks.md,
        "The per-scan step"); both are fixed here, so they are checked once. An onnxruntime
        without the ``_sess``/``_iobinding`` attributes gets the public wrapper.
        """
        session, binding = self._session, self._binding
        c_session = getattr(session, "_sess", None)
        c_binding = getattr(binding, "_iobinding", None)
        capture = getattr(c_session, "is_webgpu_graph_capture_enabled", None)
        run = getattr(c_session, "run_with_iobinding", None)
        if run is None or c_binding is None or (capture is not None and capture()):
            return functools.partial(session.run_with_iobinding, binding)
        return functools.partial(run, c_binding, None)

    def _warm_up(self) -> None:
        what = str(self.path)
        try:
            for _ in range(3):
                self._session.run_with_iobinding(self._binding)
            batch = self._session.run(
                [OUTPUT_NAME], {INPUT_NAME: np.zeros((2, self.obs_dim), dtype=np.float32)}
            )[0]
        except Exception as exc:
            raise MaplessRuntimeError(
                f"{what}: the model failed its warm-up run on a zero state: {_first_line(exc)}"
            ) from None
        if np.shape(batch) != (2, self.action_dim):
            raise MaplessRuntimeError(
                f"{what}: the model returned shape {np.shape(batch)} for a batch of 2 states; "
                f"expected (2, {self.action_dim})"
            )
        self._action1.fill(0.0)

    def _bad_input(self, problem: str) -> MaplessRuntimeError:
        return MaplessRuntimeError(
            f"{self.path}: act() expects a state of shape ({self.obs_dim},) or a batch "
            f"(N, {self.obs_dim}) of float32 (the contract's state layout); {problem}"
        )

    def act(self, state: npt.ArrayLike, out: FloatArray | None = None) -> FloatArray:
        """Deterministic action(s) for state (14,) → (2,) or batch (N, 14) → (N, 2), float32.

        Args:
            state: the contract's state vector, or a batch of them.
            out: for a single state, an optional (2,) float32 array to write the action into
                (then returned); for a batch it is ignored.

        Raises:
            MaplessRuntimeError: for input of the wrong size, rank or type.
        """
        x = state if isinstance(state, np.ndarray) else np.asarray(state)
        if x.shape == (self.obs_dim,):
            try:
                np.copyto(self._obs_row, x, casting="same_kind")
            except TypeError:
                raise self._bad_input(f"got dtype {x.dtype}") from None
            try:
                self._run_bound()
            except Exception as exc:
                raise MaplessRuntimeError(
                    f"{self.path}: inference failed: {_first_line(exc)}"
                ) from None
            if out is None:
                single: FloatArray = self._action_row.copy()
                return single
            out[...] = self._action_row
            return out
        if x.ndim == 2 and x.shape[1] == self.obs_dim:
            if x.dtype.kind not in "fiub":
                raise self._bad_input(f"got dtype {x.dtype}")
            batch = np.ascontiguousarray(x, dtype=np.float32)
            if batch.shape[0] == 0:
                return np.zeros((0, self.action_dim), dtype=np.float32)
            try:
                result = self._session.run([OUTPUT_NAME], {INPUT_NAME: batch})[0]
            except Exception as exc:
                raise MaplessRuntimeError(
                    f"{self.path}: inference failed on a batch of {batch.shape[0]}: "
                    f"{_first_line(exc)}"
                ) from None
            actions: FloatArray = np.asarray(result, dtype=np.float32)
            return actions
        raise self._bad_input(f"got shape {tuple(x.shape)}")

    def __call__(self, state: npt.ArrayLike) -> FloatArray:
        return self.act(state)

    def describe(self) -> dict[str, Any]:
        """Short description for logs and reports."""
        return {
            "path": str(self.path),
            "contract_fingerprint": self.fingerprint,
            "architecture": self.metadata.get(KEY_ARCHITECTURE, ""),
            "exported": self.metadata.get(KEY_EXPORT_DATE, ""),
            "intra_op_threads": self.intra_op_threads,
        }

    def __repr__(self) -> str:
        return f"OnnxPolicy({str(self.path)!r}, contract={self.contract.fingerprint})"


def max_abs_diff(a: npt.ArrayLike, b: npt.ArrayLike) -> float:
    """Largest absolute elementwise difference (``inf`` if shapes differ or NaN appears)."""
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        return math.inf
    if x.size == 0:
        return 0.0
    d = np.abs(x - y)
    return math.inf if np.isnan(d).any() else float(d.max())


__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "INPUT_NAME",
    "KEY_ACTION_DIM",
    "KEY_ARCHITECTURE",
    "KEY_CHECKPOINT",
    "KEY_CHECKPOINT_SHA256",
    "KEY_CONTRACT",
    "KEY_CONTRACT_FINGERPRINT",
    "KEY_CONTRACT_VERSION",
    "KEY_EXPORTER",
    "KEY_EXPORT_DATE",
    "KEY_FORMAT",
    "KEY_FORMAT_VERSION",
    "KEY_GIT_COMMIT",
    "KEY_GRAPH",
    "KEY_INPUT",
    "KEY_INTEGRITY",
    "KEY_OBS_DIM",
    "KEY_OPSET",
    "KEY_OUTPUT",
    "KEY_PARAMETER_COUNT",
    "KEY_PARITY",
    "KEY_PROJECT_VERSION",
    "KEY_TRAIN_CONFIG_SHA256",
    "KEY_TRAIN_GIT_COMMIT",
    "KEY_TRAIN_GLOBAL_STEP",
    "KEY_VERSIONS",
    "OUTPUT_NAME",
    "REQUIRED_KEYS",
    "OnnxPolicy",
    "check_integrity",
    "check_io",
    "check_metadata",
    "create_session",
    "max_abs_diff",
    "read_metadata",
    "session_options",
]
