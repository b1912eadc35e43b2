"""Report statistics, one home: percentile summaries (every latency and timing figure) and the
Wilson score interval of a rate (every success and collision rate).

numpy only, so the runtime (replay summaries), the simulator, training and the benchmarks share
it::

    percentiles(samples_ns, (50, 99, 99.9), scale=1e-3)
    # {"n": 3, "mean": ..., "p50": ..., "p99": ..., "p99_9": ..., "max": ...}
    wilson_interval(19, 20)  # (0.764..., 0.991...)

Percentiles use numpy's default (linear interpolation between closest ranks).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from mapless.runtime.errors import MaplessRuntimeError

#: p50, p90 and p99: what latency reports show unless they ask for more.
DEFAULT_QUANTILES: tuple[float, ...] = (50.0, 90.0, 99.0)


def percentile_key(q: float) -> str:
    """The summary key of percentile ``q``: ``p50``, ``p99``, ``p99_9`` (for 99.9)."""
    if not 0.0 <= q <= 100.0:
        raise ValueError(f"a percentile is in [0, 100], got {q}")
    text = f"{q:g}"
    if "e" in text:  # a tiny q such as 1e-05 would not make a usable key
        raise ValueError(f"percentile {q} has too many digits for a key")
    return "p" + text.replace(".", "_")


def percentiles(
    values: npt.ArrayLike,
    quantiles: Sequence[float] = DEFAULT_QUANTILES,
    *,
    scale: float = 1.0,
    digits: int | None = None,
) -> dict[str, float]:
    """``n``, ``mean``, the percentiles ``quantiles`` (keys from :func:`percentile_key`) and
    ``max`` of ``values * scale``; ``digits`` rounds the figures (not ``n``).

    Non-finite values are kept (a NaN makes the figures NaN: a bad sample is not hidden).
    No values raise :class:`MaplessRuntimeError`; :func:`empty_percentiles` is the same
    summary with None figures, for reports that show an empty series.
    """
    keys = [percentile_key(float(q)) for q in quantiles]
    x = np.asarray(values, dtype=np.float64).reshape(-1) * scale
    if x.size == 0:
        raise MaplessRuntimeError("no samples to summarize (an empty series has no percentiles)")
    qs = np.percentile(x, list(quantiles)) if keys else np.empty(0)
    figures = [float(x.mean()), *(float(v) for v in qs), float(x.max())]
    if digits is not None:
        figures = [round(v, digits) for v in figures]
    mean, *at_q, top = figures
    return {"n": int(x.size), "mean": mean, **dict(zip(keys, at_q, strict=True)), "max": top}


def empty_percentiles(quantiles: Sequence[float] = DEFAULT_QUANTILES) -> dict[str, int | None]:
    """What :func:`percentiles` reports for no values: ``n`` 0 and every figure None."""
    keys = [percentile_key(float(q)) for q in quantiles]
    return {"n": 0, "mean": None, **dict.fromkeys(keys), "max": None}


#: Two-sided 95% normal quantile (``scipy.stats.norm.ppf(0.975)``).
Z_95 = 1.959963984540054


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval ``(low, high)`` of a binomial rate ``successes / trials``.

    Unlike the normal approximation it stays inside [0, 1] and is not degenerate at 0 or
    ``trials`` successes (20 of 20 gives about (0.839, 1.0)). ``z`` = 1.96 gives 95%.
    """
    if trials < 1:
        raise ValueError(f"a rate needs at least one trial, got {trials}")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must be in [0, {trials}], got {successes}")
    p = successes / trials
    z2 = z * z
    denom = 1.0 + z2 / trials
    center = (p + z2 / (2 * trials)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / trials + z2 / (4 * trials * trials))
    # Exact at the ends (0 successes: low is 0; all: high is 1), not rounding residue.
    low = 0.0 if successes == 0 else max(0.0, center - half)
    high = 1.0 if successes == trials else min(1.0, center + half)
    return low, high


__all__ = [
    "DEFAULT_QUANTILES",
    "Z_95",
    "empty_percentiles",
    "percentile_key",
    "percentiles",
    "wilson_interval",
]
