"""Training logs: CSV files (always) and TensorBoard scalars (optional), resumable.

``metrics.csv`` has one row per PPO update, ``episodes.csv`` one per finished training episode,
``evals.csv`` one per test evaluation. On resume each CSV is cut back to the rows recorded in
the checkpoint, so a run killed mid-segment does not log that segment twice.
"""

from __future__ import annotations

import csv
import logging
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

CSV_FILES = ("metrics", "episodes", "evals")


class CsvLog:
    """An append-only CSV with a fixed header (taken from the first row written)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.rows = 0
        self.header: list[str] | None = None
        if path.exists():
            with path.open(newline="") as fh:
                reader = csv.reader(fh)
                self.header = next(reader, None)
                self.rows = sum(1 for _ in reader)

    def truncate(self, rows: int) -> None:
        """Keep only the header and the first ``rows`` rows."""
        if not self.path.exists():
            self.rows = 0
            return
        with self.path.open(newline="") as fh:
            lines = list(csv.reader(fh))
        keep = lines[: 1 + rows] if lines else []
        with self.path.open("w", newline="") as fh:
            csv.writer(fh).writerows(keep)
        self.header = keep[0] if keep else None
        self.rows = max(len(keep) - 1, 0)

    def write(self, row: dict[str, Any]) -> None:
        if self.header is None:
            self.header = list(row)
            with self.path.open("w", newline="") as fh:
                csv.writer(fh).writerow(self.header)
        with self.path.open("a", newline="") as fh:
            csv.writer(fh).writerow([row.get(k, "") for k in self.header])
        self.rows += 1


class TrainLogger:
    """CSV + TensorBoard logging for one run directory."""

    def __init__(self, run_dir: Path, tensorboard: bool = True) -> None:
        run_dir.mkdir(parents=True, exist_ok=True)
        self.csv = {name: CsvLog(run_dir / f"{name}.csv") for name in CSV_FILES}
        self.writer: Any = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.writer = SummaryWriter(str(run_dir / "tb"))
            except ImportError:  # tensorboard is optional
                log.warning("tensorboard is not installed; writing CSV logs only")

    def row_counts(self) -> dict[str, int]:
        return {name: c.rows for name, c in self.csv.items()}

    def truncate(self, counts: dict[str, int]) -> None:
        for name, c in self.csv.items():
            c.truncate(int(counts.get(name, 0)))

    def scalars(self, prefix: str, values: dict[str, float], step: int) -> None:
        if self.writer is None:
            return
        for key, value in values.items():
            if isinstance(value, int | float):
                self.writer.add_scalar(f"{prefix}/{key}", value, step)

    def metrics(self, row: dict[str, Any]) -> None:
        self.csv["metrics"].write(row)
        self.scalars(
            "train", {k: v for k, v in row.items() if k != "global_step"}, int(row["global_step"])
        )

    def episode(self, row: dict[str, Any]) -> None:
        self.csv["episodes"].write(row)

    def evaluation(self, row: dict[str, Any]) -> None:
        self.csv["evals"].write(row)
        self.scalars(
            "eval", {k: v for k, v in row.items() if k != "global_step"}, int(row["global_step"])
        )

    def close(self) -> None:
        if self.writer is not None:
            self.writer.flush()
            self.writer.close()


__all__ = ["CsvLog", "TrainLogger"]
