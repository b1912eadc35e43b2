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
    # step and bag time (ns, beyond float64's exact integers) are formatted from ints; the 9
    # blind flags and scan_fault as one of 1024 precomputed strings.
    flag_bits = c("blind").astype(np.int64) @ (1 << np.arange(N_SECTORS)) + (
        c("scan_fault").astype(np.int64) << N_SECTORS
    )
    states = table.states()
    faults = table.faults()
    times = c("bag_time_ns").tolist()
    with path.open("w", encoding="utf-8", newline="") as f:
        f.write(",".join(csv_columns()) + "\n")
        for a in range(0, n, CSV_CHUNK):
            b = min(a + CSV_CHUNK, n)
            # the chunk's text column by column, then joined row by row
            columns: list[list[str]] = [list(map(str, range(a, b))), list(map(str, times[a:b]))]
            for fmt, x in numbers:
                block = x[a:b].astype(np.float64)
                columns.extend(_column_text(block[:, j], fmt) for j in range(block.shape[1]))
            columns.append([_FLAG_TEXT[k] for k in flag_bits[a:b].tolist()])
            columns.append(states[a:b])
            columns.append(faults[a:b])
            f.write("\n".join(map(",".join, zip(*columns, strict=True))))
            f.write("\n")


#: A column of a chunk is formatted once per distinct value unless a sample of it has more
#: than this fraction of distinct values (recordings repeat values: quantized ranges, blind
#: sectors at max range, held commands, a pose that does not change, missing values). Finding
#: the distinct values (``np.unique``) costs about a sixth of formatting a value with ``%``,
#: so it pays off unless nearly every value differs; a small sample of a column shows more
#: distinct values than the whole chunk has.
DISTINCT_FRACTION = 0.9
_SAMPLE = 256


def _number_text(block: npt.NDArray[np.float64], formats: list[str]) -> list[str]:
    """Rows of numbers (one format per column) as comma-joined text, exactly as one ``%``
    per row with ``formats`` would write them (what write_steps_csv does, column-wise)."""
    columns = [_column_text(block[:, j], fmt) for j, fmt in enumerate(formats)]
    return list(map(",".join, zip(*columns, strict=True)))


def _column_text(values: npt.NDArray[np.float64], fmt: str) -> list[str]:
    """``fmt % v`` for each value of a column, formatting each distinct value (told apart by
    bit pattern, so -0.0 and 0.0 stay apart) once when a sample shows few distinct values.

    The rows are then joined column-wise (``zip`` of the column lists): building the rows
    from a 2-D object array costs 2.7x as much (measured, 40,000 rows of 62 columns)."""
    k = values.size
    bits = values.view(np.int64)
    step = max(1, k // _SAMPLE)
    if np.unique(bits[::step]).size <= DISTINCT_FRACTION * min(k, _SAMPLE):
        distinct, where = np.unique(bits, return_inverse=True)
        text = np.array([fmt % v for v in distinct.view(np.float64).tolist()], dtype=object)
        column: list[str] = text[where.reshape(-1)].tolist()
        return column
    return list(map(fmt.__mod__, values.tolist()))


#: "b0,...,b8,scan_fault" for each 10-bit pattern of the blind flags and scan_fault.
_FLAG_TEXT = [",".join(str((k >> j) & 1) for j in range(N_SECTORS + 1)) for k in range(1024)]
