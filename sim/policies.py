"""Policies for rollouts: random, a heuristic, or a policy file (.pt checkpoint, .onnx export)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import Contract
from mapless.runtime.policy_loader import load_policy
from mapless.sim.errors import SimError

Policy = Callable[[npt.NDArray[np.float32]], npt.NDArray[np.float32]]


def random_policy(seed: int = 0) -> Policy:
    """Uniform random wheel fractions, forward-biased so episodes go somewhere."""
    rng = np.random.default_rng(seed)

    def act(obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        shape = (*np.shape(obs)[:-1], 2)
        return rng.uniform(-0.3, 1.0, size=shape).astype(np.float32)

    return act


def goal_seeking_policy() -> Policy:
    """A simple reactive heuristic (turn towards the goal, slow down near obstacles).

    Not a trained policy: it gives rollouts that look like navigation, for examples and
    recorded bags, with no training artifact needed.
    """

    def act(obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        o = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        sectors = o[:, :9]
        bearing = np.arctan2(o[:, 10], o[:, 11])
        front = sectors[:, 3:6].min(axis=1)
        left = sectors[:, 5:9].min(axis=1)
        right = sectors[:, 0:4].min(axis=1)
        turn = np.clip(1.5 * bearing, -1.0, 1.0)
        avoid = np.where(front < 0.15, np.where(left > right, 1.0, -1.0), 0.0)
        turn = np.where(front < 0.15, avoid, turn + 0.6 * (right - left))
        speed = np.clip((front - 0.06) * 4.0, 0.0, 1.0) * np.clip(
            1.0 - np.abs(bearing) / 2.0, 0.2, 1.0
        )
        actions = np.stack([speed - 0.5 * turn, speed + 0.5 * turn], axis=1)
        out: npt.NDArray[np.float32] = np.clip(actions, -1.0, 1.0).astype(np.float32)
        return out if np.ndim(obs) > 1 else out.reshape(-1)

    return act


def policy_from_spec(spec: str, seed: int = 0, contract: Contract | None = None) -> Policy:
    """A rollout policy from a CLI-style spec: ``random``, ``heuristic``, or a policy file
    (``.onnx``, or a ``.pt`` checkpoint with mapless[train]) opened by the one loader,
    :func:`mapless.runtime.policy_loader.load_policy`, for ``contract`` (default
    ``Contract()``: pass the contract of the env the policy will drive)."""
    if spec == "random":
        return random_policy(seed)
    if spec == "heuristic":
        return goal_seeking_policy()
    path = Path(spec)
    if path.suffix not in (".pt", ".onnx"):
        raise SimError(
            f"policy must be random, heuristic, a checkpoint .pt or an .onnx file; got {spec!r}"
        )
    if not path.is_file():
        raise SimError(f"policy file {str(path)!r} does not exist")
    return load_policy(path, contract if contract is not None else Contract()).act
