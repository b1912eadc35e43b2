"""An independent, deliberately plain per-beam reference of the sector rules in docs/contract.md.

Written from the documented definition, one beam at a time with the ``math`` module, to check
the vectorized implementation in mapless.runtime.contract against. Not used by the product.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

N = 9
WIDTH = math.pi / N
TOL = 1e-5  # docs/contract.md: boundary tolerance


def bearing(angle_min: float, angle_increment: float, i: int, mount_yaw: float) -> float:
    """θ_i = angle_min + i·increment + mount_yaw in float64, wrapped into [−π, π)."""
    theta = float(angle_min) + i * float(angle_increment) + float(mount_yaw)
    wrapped = math.fmod(theta + math.pi, 2.0 * math.pi)
    if wrapped < 0.0:
        wrapped += 2.0 * math.pi
    return wrapped - math.pi


def sector_of(theta: float) -> int | None:
    """Sector k covers [−π/2 + kπ/9, −π/2 + (k+1)π/9) (within TOL); +π/2 is in sector 8."""
    if theta < -math.pi / 2 - TOL or theta > math.pi / 2 + TOL:
        return None
    for k in range(N):
        upper = -math.pi / 2 + (k + 1) * WIDTH
        if theta < upper - TOL:
            return k
    return N - 1  # the closed end, up to +π/2 + TOL


def distance_of(r: float, range_min: float, range_max: float, max_range: float) -> float | None:
    """A reading's distance, or None if it is invalid. Compared in float32 like LaserScan."""
    r32 = np.float32(r)
    lo = max(float(np.float32(range_min)), 0.0)
    hi = float(np.float32(range_max))
    m = float(np.float32(max_range))
    value = float(r32)
    if math.isnan(value):
        return None
    if value == math.inf:
        return m
    if value == -math.inf:
        return min(lo, m)
    if lo <= value <= hi:
        return min(value, m)
    return None


def reference_sectors(
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    ranges: Sequence[float] | np.ndarray,
    max_range: float = 3.5,
    mount_yaw: float = 0.0,
) -> tuple[list[float], list[bool], bool]:
    """(distances, blind, fault) for one scan, beam by beam."""
    best: list[float | None] = [None] * N
    for i, r in enumerate(ranges):
        k = sector_of(bearing(angle_min, angle_increment, i, mount_yaw))
        if k is None:
            continue
        d = distance_of(float(r), range_min, range_max, max_range)
        if d is None:
            continue
        current = best[k]
        best[k] = d if current is None else min(current, d)
    m = float(np.float32(max_range))
    blind = [b is None for b in best]
    distances = [m if b is None else b for b in best]
    return distances, blind, all(blind)
