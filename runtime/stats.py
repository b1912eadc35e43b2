"""Small statistics shared by reports: the Wilson score interval of a rate.

numpy-free and stdlib only, so the runtime, the simulator, training and the benchmarks can all
use it. (Percentile summaries belong here too: one home for report statistics.)
"""

from __future__ import annotations

import math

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


__all__ = ["Z_95", "wilson_interval"]
