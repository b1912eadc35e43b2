"""Rewards, selectable by name: ``shaped`` (default), ``paper``, ``geodesic``, ...

All are computed from the same per-step quantities (:class:`RewardInputs`), batched.
See docs/sim.md for the reasoning behind every term. The ``geodesic*`` rewards measure
progress along the shortest collision-free path instead of the straight line (training-only
privileged information, :mod:`mapless.sim.geodesic`); the simulator computes that distance
only for the rewards in :data:`GEODESIC_REWARDS`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mapless.sim.errors import SimError

F64 = npt.NDArray[np.float64]
Bool = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class RewardInputs:
    """Per-env quantities of the step just taken (all shape (N,)).

    Attributes:
        prev_distance: goal distance before the step (m).
        distance: goal distance after the step (m).
        reached, collided, timed_out: how the step ended.
        steps: steps taken in the episode, including this one.
        max_steps: the time limit in steps.
        min_range: closest sector distance after the step (m).
        step_length: the largest possible progress per step (m): max speed × period.
        prev_geodesic, geodesic: shortest collision-free path length to the goal before and
            after the step (m; NaN where unknown), only for :data:`GEODESIC_REWARDS`.
    """

    prev_distance: F64
    distance: F64
    reached: Bool
    collided: Bool
    timed_out: Bool
    steps: npt.NDArray[np.int64]
    max_steps: int
    min_range: F64
    step_length: float
    prev_geodesic: F64 | None = None
    geodesic: F64 | None = None


def paper_reward(x: RewardInputs) -> F64:
    """The paper's reward, reconstructed (constants from the paper, choices in docs/sim.md).

    goal: +500 + 500·(1 − steps/max_steps); collision: −200 − 10·d; timeout: −400 − 10·d;
    every other step: 10·(d_prev − d) (progress towards the goal, in metres × 10).
    """
    progress = 10.0 * (x.prev_distance - x.distance)
    r = progress.copy()
    bonus = 500.0 * (1.0 - x.steps / float(x.max_steps))
    r = np.where(x.reached, 500.0 + bonus, r)
    r = np.where(x.collided & ~x.reached, -200.0 - 10.0 * x.distance, r)
    r = np.where(x.timed_out & ~x.reached & ~x.collided, -400.0 - 10.0 * x.distance, r)
    return np.asarray(r, dtype=np.float64)


@dataclass(frozen=True)
class ShapedWeights:
    """Weights of :func:`shaped_reward` (see docs/sim.md for how they were chosen)."""

    progress: float = 0.1
    time: float = 0.005
    proximity: float = 0.02
    proximity_range_m: float = 0.3
    goal: float = 10.0
    collision: float = 10.0


#: The weights :func:`shaped_reward` uses.
SHAPED_WEIGHTS = ShapedWeights()


def shaped_reward(x: RewardInputs, weights: ShapedWeights | None = None) -> F64:
    """Dense shaped reward (weights: ``weights`` or :data:`SHAPED_WEIGHTS`).

    progress·(d_prev − d)/step_length − time − proximity·max(0, 1 − min_range/0.3 m) per step;
    +goal on reaching the goal, −collision on a collision.
    """
    return _shaped(x, x.prev_distance - x.distance, weights or SHAPED_WEIGHTS)


def _shaped(x: RewardInputs, progress_m: F64, w: ShapedWeights) -> F64:
    """The shaped reward's terms with the per-step progress ``progress_m`` (m)."""
    progress = progress_m / x.step_length
    near = np.minimum(np.maximum(1.0 - x.min_range / w.proximity_range_m, 0.0), 1.0)
    r = w.progress * progress - w.time - w.proximity * near
    r = np.where(x.reached, w.goal, r)
    r = np.where(x.collided & ~x.reached, -w.collision, r)
    return np.asarray(r, dtype=np.float64)


#: The first shaped weights (progress ±1 per step): learns fast at first but plateaus lower on
#: the paper scenario; kept under the name "shaped_dense" to reproduce earlier runs.
DENSE_WEIGHTS = ShapedWeights(progress=1.0, time=0.01, proximity=0.1)


def shaped_dense_reward(x: RewardInputs) -> F64:
    """:func:`shaped_reward` with :data:`DENSE_WEIGHTS`."""
    return shaped_reward(x, DENSE_WEIGHTS)


def geodesic_progress(x: RewardInputs) -> F64:
    """Per-step decrease of the geodesic distance (m), the straight-line one where unknown."""
    if x.prev_geodesic is None or x.geodesic is None:
        return np.asarray(x.prev_distance - x.distance, dtype=np.float64)
    geo = x.prev_geodesic - x.geodesic
    ok = np.isfinite(geo)
    return np.where(ok, geo, x.prev_distance - x.distance)


def geodesic_reward(x: RewardInputs, weights: ShapedWeights | None = None) -> F64:
    """:func:`shaped_reward` with progress along the shortest path instead of the straight
    line: driving away from a goal behind a wall, towards the door, is progress."""
    return _shaped(x, geodesic_progress(x), weights or SHAPED_WEIGHTS)


#: :func:`geodesic_reward` with a stronger, wider clearance penalty (collisions lever).
SAFE_WEIGHTS = ShapedWeights(proximity=0.05, proximity_range_m=0.4)


def geodesic_safe_reward(x: RewardInputs) -> F64:
    """:func:`geodesic_reward` with :data:`SAFE_WEIGHTS`."""
    return geodesic_reward(x, SAFE_WEIGHTS)


REWARDS: dict[str, Callable[[RewardInputs], F64]] = {
    "shaped": shaped_reward,
    "paper": paper_reward,
    "shaped_dense": shaped_dense_reward,
    "geodesic": geodesic_reward,
    "geodesic_safe": geodesic_safe_reward,
}

#: Rewards that need the geodesic distance (the simulator computes it only for these).
GEODESIC_REWARDS = frozenset({"geodesic", "geodesic_safe"})


def get_reward(name: str) -> Callable[[RewardInputs], F64]:
    """A reward function by name."""
    if name not in REWARDS:
        raise SimError(f"unknown reward {name!r}; available: {sorted(REWARDS)}")
    return REWARDS[name]
