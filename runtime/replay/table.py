"""The step table: the controller's per-scan results, column-wise, and ``steps.csv``."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import N_SECTORS, STATE_LAYOUT
from mapless.runtime.controller import BatchResult, ControllerState, Fault

STATES = list(ControllerState)
FAULTS = list(Fault)
_STATE_VALUES = [x.value for x in STATES]
_FAULT_VALUES = [x.value for x in FAULTS]
_STATE_INDEX = {x: k for k, x in enumerate(STATES)}
_FAULT_INDEX = {x: k for k, x in enumerate(FAULTS)}


@dataclass
class StepTable:
    """Per-scan results, column-wise (numpy arrays, grown as scans arrive)."""

    capacity: int = 1024
    n: int = 0
    cols: dict[str, npt.NDArray[Any]] = field(default_factory=dict)
    goal: tuple[float, float] | None = None

    #: column -> (dtype, width, fill)
    SCHEMA: ClassVar[tuple[tuple[str, Any, int, Any], ...]] = (
        ("bag_time_ns", np.int64, 1, 0),
        ("header_stamp_s", np.float64, 1, np.nan),
        ("n_beams", np.int64, 1, 0),
        ("sectors", np.float32, N_SECTORS, np.nan),
        ("blind", np.bool_, N_SECTORS, False),
        ("scan_fault", np.bool_, 1, False),
        ("obs", np.float32, len(STATE_LAYOUT), np.nan),
        ("raw_action", np.float32, 2, np.nan),
        ("action", np.float64, 2, 0.0),
        ("wheel_mps", np.float64, 2, 0.0),
        ("wheel_radps", np.float64, 2, 0.0),
        ("linear_x", np.float64, 1, 0.0),
        ("angular_z", np.float64, 1, 0.0),
        ("state", np.int8, 1, 0),
        ("fault", np.int8, 1, 0),
        ("pose", np.float64, 3, np.nan),
        ("goal_distance_m", np.float64, 1, np.nan),
        ("recorded", np.float64, 2, np.nan),
        ("inference_s", np.float64, 1, 0.0),
    )

    def __post_init__(self) -> None:
        self.details: list[str] = []
        for name, dtype, width, fill in self.SCHEMA:
            shape = (self.capacity,) if width == 1 else (self.capacity, width)
            self.cols[name] = np.full(shape, fill, dtype=dtype)

    def _grow(self) -> None:
        new = self.capacity * 2
        for name, dtype, width, fill in self.SCHEMA:
            shape = (new,) if width == 1 else (new, width)
            grown = np.full(shape, fill, dtype=dtype)
            grown[: self.n] = self.cols[name][: self.n]
            self.cols[name] = grown
        self.capacity = new

    def append_batch(
        self,
        bag_time_ns: Sequence[int],
        header_stamp_s: Sequence[float],
        n_beams: int,
        batch: BatchResult,
        poses: npt.NDArray[np.float64],
    ) -> None:
        """Add the controller's results for consecutive scans (``poses``: (N, 3), NaN: none)."""
        k = len(batch)
        while self.n + k > self.capacity:
            self._grow()
        rows = slice(self.n, self.n + k)
        c = self.cols
        c["bag_time_ns"][rows] = bag_time_ns
        c["header_stamp_s"][rows] = header_stamp_s
        c["n_beams"][rows] = n_beams
        c["sectors"][rows] = batch.sectors
        c["blind"][rows] = batch.blind
        c["scan_fault"][rows] = batch.scan_fault
        # the current state (a history policy's newest slot, docs/contract.md)
        c["obs"][rows] = batch.obs[:, -len(STATE_LAYOUT) :]
        c["raw_action"][rows] = batch.raw_action
        cmd = batch.command
        c["action"][rows] = cmd.action
        c["wheel_mps"][rows] = cmd.wheel_mps
        c["wheel_radps"][rows] = cmd.wheel_radps
        c["linear_x"][rows] = cmd.linear_x
        c["angular_z"][rows] = cmd.angular_z
        c["state"][rows] = [_STATE_INDEX[x] for x in batch.states]
        c["fault"][rows] = [_FAULT_INDEX[x] for x in batch.faults]
        c["pose"][rows] = poses
        c["goal_distance_m"][rows] = batch.goal_distance_m
        c["inference_s"][rows] = batch.inference_s
        self.details.extend(batch.details)
        self.n += k

    def column(self, name: str) -> npt.NDArray[Any]:
        """The first ``n`` rows of a column."""
        return self.cols[name][: self.n]

    def states(self) -> list[str]:
        """Controller state per step, as its string value."""
        return [_STATE_VALUES[k] for k in self.column("state").tolist()]

    def faults(self) -> list[str]:
        """Fault reason per step ("" when none)."""
        return [_FAULT_VALUES[k] for k in self.column("fault").tolist()]


def csv_columns() -> list[str]:
    """The header of ``steps.csv``, in order (documented in docs/replay.md): the numbers
    first, then the flags and the controller state and fault."""
    return [
        "step",
        "bag_time_ns",
        "t_s",
        "header_stamp_s",
        "n_beams",
        *(f"sector_{k}" for k in range(N_SECTORS)),
        *(f"obs_{name}" for name in STATE_LAYOUT),
        "raw_action_left",
        "raw_action_right",
        "action_left",
        "action_right",
        "wheel_left_mps",
        "wheel_right_mps",
        "wheel_left_radps",
        "wheel_right_radps",
        "linear_x",
        "angular_z",
        "pose_x",
        "pose_y",
        "pose_yaw",
        "goal_distance_m",
        "recorded_linear_x",
        "recorded_angular_z",
        "inference_us",
        *(f"blind_{k}" for k in range(N_SECTORS)),
        "scan_fault",
        "state",
        "fault",
    ]


#: steps.csv is formatted this many rows at a time (bounded memory for long bags).
CSV_CHUNK = 8192


def write_steps_csv(table: StepTable, path: Path) -> None:
    """Write ``steps.csv``: one row per scan, columns :func:`csv_columns`.

    Floats derived from float32 values (sectors, state, raw action) keep 6-7 significant
    digits; commands and poses 9; missing values are ``nan``.
    """
    n = table.n
    c = table.column
    t0 = int(c("bag_time_ns")[0]) if n else 0
    # (format, column) in csv_columns() order between bag_time_ns and the flags.
    numbers: list[tuple[str, npt.NDArray[Any]]] = [
        ("%.6f", ((c("bag_time_ns") - t0) * 1e-9)[:, None]),
        ("%.6f", c("header_stamp_s")[:, None]),
        ("%d", c("n_beams")[:, None]),
        ("%.6g", c("sectors")),
        ("%.7g", c("obs")),
        ("%.7g", c("raw_action")),
        ("%.9g", c("action")),
        ("%.9g", c("wheel_mps")),
        ("%.9g", c("wheel_radps")),
        ("%.9g", c("linear_x")[:, None]),
        ("%.9g", c("angular_z")[:, None]),
        ("%.9g", c("pose")),
        ("%.6g", c("goal_distance_m")[:, None]),
        ("%.9g", c("recorded")),
        ("%.3f", (c("inference_s") * 1e6)[:, None]),
    ]
    formats = [f for f, a in numbers for _ in range(a.shape[1])]
    # step and bag time (ns, beyond float64's exact integers) are formatted from ints; the 9
    # blind flags and scan_fault as one of 1024 precomputed strings.
    flag_bits = c("blind").astype(np.int64) @ (1 << np.arange(N_SECTORS)) + (
        c("scan_fault").astype(np.int64) << N_SECTORS
    )
    states = table.states()
    faults = table.faults()
    with path.open("w", encoding="utf-8", newline="") as f:
        f.write(",".join(csv_columns()) + "\n")
        for a in range(0, n, CSV_CHUNK):
            b = min(a + CSV_CHUNK, n)
            block = np.hstack([x[a:b].astype(np.float64) for _, x in numbers])
            numbers_text = _number_text(block, formats)
            times = c("bag_time_ns")[a:b].tolist()
            flags = [_FLAG_TEXT[k] for k in flag_bits[a:b].tolist()]
            f.write(
                "".join(
                    f"{a + k},{times[k]},{numbers_text[k]},{flags[k]},"
                    f"{states[a + k]},{faults[a + k]}\n"
                    for k in range(b - a)
                )
            )


#: A column of a chunk is formatted once per distinct value when a sample of it has at most
#: this fraction of distinct values (recordings repeat values: quantized ranges, blind
#: sectors at max range, held commands, a pose that does not change, missing values).
DISTINCT_FRACTION = 0.25
_SAMPLE = 256


def _number_text(block: npt.NDArray[np.float64], formats: list[str]) -> list[str]:
    """A chunk's numbers, one comma-joined string per row, exactly as one ``%`` per row with
    ``formats`` would write them, but faster on recorded data.

    Columns with few distinct values (told apart by bit pattern, so -0.0 and 0.0 stay apart)
    are formatted once per value. When most columns are like that, every column becomes text
    and the rows are joined; otherwise the rest stay floats for one ``%`` per row (Python's
    ``%`` formats a float in about 0.6x the time of a separate ``fmt % v``, a ``%s`` costs
    about twice a join: the measured costs behind the 2.3 below)."""
    k, m = block.shape
    texts: dict[int, npt.NDArray[Any]] = {}
    bits = block.view(np.int64)
    step = max(1, k // _SAMPLE)
    for j in range(m):
        if np.unique(bits[::step, j]).size > DISTINCT_FRACTION * min(k, _SAMPLE):
            continue
        distinct, where = np.unique(bits[:, j], return_inverse=True)
        text = np.array([formats[j] % v for v in distinct.view(np.float64).tolist()], dtype=object)
        texts[j] = text[where.reshape(-1)]
    values = np.empty((k, m), dtype=object)
    if len(texts) > 2.3 * (m - len(texts)):
        for j in range(m):
            values[:, j] = (
                texts[j] if j in texts else [formats[j] % v for v in block[:, j].tolist()]
            )
        return [",".join(r) for r in values.tolist()]
    row_formats = list(formats)
    for j in range(m):
        if j in texts:
            values[:, j] = texts[j]
            row_formats[j] = "%s"
        else:
            values[:, j] = block[:, j].tolist()
    row_format = ",".join(row_formats)
    return [row_format % tuple(r) for r in values.tolist()]


#: "b0,...,b8,scan_fault" for each 10-bit pattern of the blind flags and scan_fault.
_FLAG_TEXT = [",".join(str((k >> j) & 1) for j in range(N_SECTORS + 1)) for k in range(1024)]
