"""Hard-case start/goal sampling: goals whose shortest path bends (a training option).

The uniform sampler (:class:`~mapless.sim.sampling.StartGoalSampler`) draws most goals in
line of sight of the start, where the straight line is the way. The failures of a trained
policy are the others: the goal is in the next room and the way leads through a door that
the frontal LiDAR may not see. With ``SimConfig.hard_goal_fraction = p`` a fraction ``p`` of
the training episodes draws its pair from the **hard class** instead:

* the goal is *not* in line of sight of the start (for the robot's inflated disk), and
* its **path ratio** (the geodesic goal distance of :mod:`mapless.sim.geodesic` divided by
  the straight-line distance) is at least ``hard_min_path_ratio``, and
* it meets every rule of the uniform sampler: the same straight-line distance range and the
  same reachability test (:meth:`StartGoalSampler.path_bound_ok`: a path no longer than
  ``max_path_ratio`` times the straight line exists).

So hard pairs are a subset of what the uniform sampler can draw, re-weighted: the task and
its limits stay the same, only their frequency changes. Evaluation never sets the option:
``mapless.train`` passes it to the training envs only, and the held-out split's episodes are
drawn exactly as before (tested).
"""

from __future__ import annotations

import math
import weakref

import numpy as np
import numpy.typing as npt

from mapless.sim.geodesic import GoalField, distance_at, goal_field
from mapless.sim.sampling import StartGoalSampler, line_of_sight

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

#: Starts tried per hard draw before the episode falls back to the uniform sampler.
START_TRIES = 6
#: Goal candidates checked exactly per start.
GOAL_TRIES = 8


def path_ratio(field: GoalField, start: F64, goal: F64) -> float:
    """Geodesic distance (from ``field``, a field around ``goal`` or ``start``) over the
    straight-line distance of the pair; NaN where the field does not reach."""
    d = float(math.hypot(goal[0] - start[0], goal[1] - start[1]))
    if d <= 0.0:
        return math.nan
    return distance_at(field, float(start[0]), float(start[1])) / d


#: per sampler: the field-grid cell (row, col) of each clear cell centre and its offset (m)
_CELLS: weakref.WeakKeyDictionary[StartGoalSampler, tuple[I64, I64, F64]] = (
    weakref.WeakKeyDictionary()
)


def _field_cells(sampler: StartGoalSampler, field: GoalField) -> tuple[I64, I64, F64]:
    cached = _CELLS.get(sampler)
    if cached is None or cached[0].size != sampler.centers.shape[0]:
        pts = sampler.centers
        ox, oy = field.origin
        res = field.res
        h, w = field.lengths.shape
        r = np.clip(np.floor((pts[:, 1] - oy) / res).astype(np.int64), 0, h - 1)
        c = np.clip(np.floor((pts[:, 0] - ox) / res).astype(np.int64), 0, w - 1)
        off = np.hypot(pts[:, 0] - (ox + (c + 0.5) * res), pts[:, 1] - (oy + (r + 0.5) * res))
        cached = (r, c, np.asarray(off, dtype=np.float64))
        _CELLS[sampler] = cached
    return cached


def _candidates(sampler: StartGoalSampler, field: GoalField, s_xy: F64, min_ratio: float) -> I64:
    """Indices of the sampler's clear cell centres in the distance range whose approximate
    path ratio from the start (the field's cell length plus the offset to the cell centre,
    over the straight line) is in [min_ratio, 1.02 × max_path_ratio]; the exact tests of
    :func:`sample_hard` decide."""
    g = sampler.goals
    pts = sampler.centers
    eucl = np.hypot(pts[:, 0] - s_xy[0], pts[:, 1] - s_xy[1])
    near = np.flatnonzero((eucl >= g.min_distance_m + 0.05) & (eucl <= g.max_distance_m - 0.05))
    r, c, off = _field_cells(sampler, field)
    geo = field.lengths[r[near], c[near]] * field.res + off[near]
    ratio = geo / eucl[near]
    keep = (ratio >= min_ratio) & (ratio <= g.max_path_ratio * 1.02)
    return np.asarray(near[keep], dtype=np.int64)


def sample_hard(
    sampler: StartGoalSampler, rng: np.random.Generator, min_path_ratio: float
) -> tuple[F64, F64] | None:
    """A (start pose, goal) pair of the hard class (module docstring), or None when the
    layout offers none within a few tries (an open room: the caller then samples uniformly).

    The start is uniform over the clear cells (like the uniform sampler's); the goal is
    uniform over the cells of the hard class seen from that start.
    """
    g = sampler.goals
    lo, hi = g.min_distance_m + 0.05, g.max_distance_m - 0.05
    for _ in range(START_TRIES):
        s_xy = sampler._jitter(sampler.centers[rng.integers(sampler.centers.shape[0])], rng)
        yaw = float(rng.uniform(-math.pi, math.pi))
        field = goal_field(sampler.layout, s_xy, sampler.radius)
        if field is None:
            continue
        pick = _candidates(sampler, field, s_xy, min_path_ratio)
        if pick.size == 0:
            continue
        for k in rng.choice(pick, size=min(GOAL_TRIES, pick.size), replace=False):
            gxy = sampler._jitter(sampler.centers[k], rng)
            d = float(math.hypot(gxy[0] - s_xy[0], gxy[1] - s_xy[1]))
            if not lo <= d <= hi or line_of_sight(sampler.clear, sampler.layout, s_xy, gxy):
                continue
            if distance_at(field, float(gxy[0]), float(gxy[1])) / d < min_path_ratio:
                continue
            if sampler.path_bound_ok(s_xy, gxy):
                return np.array([s_xy[0], s_xy[1], yaw]), gxy
    return None


__all__ = ["GOAL_TRIES", "START_TRIES", "path_ratio", "sample_hard"]
