"""The parity record an export stores in its metadata (``mapless.parity``), torch-free.

:mod:`mapless.export.parity` computes it (PyTorch vs onnxruntime); readers such as
``mapless inspect`` on a robot rebuild and print it from the metadata with
:func:`parity_from_dict`, without torch.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

#: Largest allowed |torch − onnxruntime| over every action component.
PARITY_TOLERANCE = 1e-5
#: Batch size of the batched comparison.
LARGE_BATCH = 4096
#: Fewest states (over all sources) a passing check must have compared.
MIN_STATES = 10_000


@dataclass(frozen=True)
class SourceParity:
    """Parity on one state source."""

    name: str
    n: int
    detail: str
    batch1_max_abs_diff: float = 0.0
    batch_max_abs_diff: float = 0.0
    skipped: str = ""

    @property
    def max_abs_diff(self) -> float:
        return max(self.batch1_max_abs_diff, self.batch_max_abs_diff)


@dataclass(frozen=True)
class ParityReport:
    """Parity over all sources; ``passed`` is the verdict the export acts on."""

    tolerance: float
    large_batch: int
    min_states: int
    sources: list[SourceParity]
    versions: dict[str, str] = field(default_factory=dict)

    @property
    def checked(self) -> list[SourceParity]:
        return [s for s in self.sources if not s.skipped]

    @property
    def n_states(self) -> int:
        return sum(s.n for s in self.checked)

    @property
    def max_abs_diff(self) -> float:
        return max((s.max_abs_diff for s in self.checked), default=math.inf)

    @property
    def passed(self) -> bool:
        return (
            bool(self.checked)
            and self.n_states >= self.min_states
            and all(s.max_abs_diff <= self.tolerance for s in self.checked)
        )

    def failures(self) -> list[str]:
        """Why the check failed, one line per problem (empty when it passed)."""
        out = [
            f"source {s.name!r}: max |torch - onnxruntime| = {s.max_abs_diff:.3g} "
            f"(batch 1: {s.batch1_max_abs_diff:.3g}, batch {self.large_batch}: "
            f"{s.batch_max_abs_diff:.3g}) > tolerance {self.tolerance:g}"
            for s in self.checked
            if not s.max_abs_diff <= self.tolerance
        ]
        if self.n_states < self.min_states:
            skipped = "; ".join(f"{s.name}: {s.skipped}" for s in self.sources if s.skipped)
            out.append(
                f"only {self.n_states} states compared, fewer than the required "
                f"{self.min_states}" + (f" (skipped {skipped})" if skipped else "")
            )
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form, stored under the ``mapless.parity`` metadata key."""
        return {
            "passed": self.passed,
            "tolerance": self.tolerance,
            "max_abs_diff": self.max_abs_diff if self.checked else None,
            "n_states": self.n_states,
            "large_batch": self.large_batch,
            "min_states": self.min_states,
            "sources": {
                s.name: {k: v for k, v in asdict(s).items() if k != "name"} for s in self.sources
            },
            "versions": dict(self.versions),
        }

    def lines(self) -> list[str]:
        """Human-readable summary, one line per source."""
        verdict = "PASSED" if self.passed else "FAILED"
        out = [
            f"parity {verdict}: max |torch - onnxruntime| = {self.max_abs_diff:.3g} over "
            f"{self.n_states} states (tolerance {self.tolerance:g}; batch 1 and batch "
            f"{self.large_batch})"
        ]
        for s in self.sources:
            if s.skipped:
                out.append(f"  {s.name:<7} skipped: {s.skipped}")
            else:
                out.append(
                    f"  {s.name:<7} n={s.n:<6} batch1 {s.batch1_max_abs_diff:.3g}  "
                    f"batch{self.large_batch} {s.batch_max_abs_diff:.3g}  ({s.detail})"
                )
        return out


def parity_from_dict(data: dict[str, Any]) -> ParityReport:
    """Rebuild a :class:`ParityReport` from :meth:`ParityReport.to_dict` (stored metadata)."""
    sources = [
        SourceParity(
            name=name,
            n=int(s.get("n", 0)),
            detail=str(s.get("detail", "")),
            batch1_max_abs_diff=float(s.get("batch1_max_abs_diff", 0.0)),
            batch_max_abs_diff=float(s.get("batch_max_abs_diff", 0.0)),
            skipped=str(s.get("skipped", "")),
        )
        for name, s in dict(data.get("sources", {})).items()
    ]
    return ParityReport(
        tolerance=float(data.get("tolerance", PARITY_TOLERANCE)),
        large_batch=int(data.get("large_batch", LARGE_BATCH)),
        min_states=int(data.get("min_states", MIN_STATES)),
        sources=sources,
        versions={str(k): str(v) for k, v in dict(data.get("versions", {})).items()},
    )
