"""Policies for rollouts: random, or a file (checkpoint ``.pt`` / ONNX ``.onnx``), loaded lazily."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import Contract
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


def load_policy(spec: str, seed: int = 0, contract: Contract | None = None) -> Policy:
    """random, heuristic, a checkpoint .pt (needs mapless.train) or an .onnx file."""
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
    loader = checkpoint_loader(path.suffix)
    if loader is not None:
        policy, _meta = loader(path, contract=contract)
        return policy
    if path.suffix == ".onnx":
        try:
            from mapless.runtime.onnx_policy import OnnxPolicy
        except ImportError as exc:
            raise SimError(
                f"cannot run {path}: mapless.runtime.onnx_policy is not available ({exc})"
            ) from exc
        onnx = OnnxPolicy(path, contract=contract)
        return lambda obs: np.asarray(onnx.act(np.asarray(obs, np.float32)), np.float32)
    raise SimError(
        f"cannot run checkpoint {path}: loading a .pt needs mapless[train] (torch); install it "
        "or export the checkpoint to ONNX"
    )


#: Entry-point group through which a higher layer offers policy loaders by file suffix.
#: mapless.train registers ``.pt`` and ``.onnx`` (pyproject.toml); sim never imports train.
POLICY_LOADERS = "mapless.policy_loaders"


def checkpoint_loader(
    suffix: str,
) -> Callable[..., tuple[Policy, dict[str, object]]] | None:
    """The loader registered for ``suffix`` (e.g. ``.pt``), or None if none is installed or
    its package cannot be imported here (e.g. torch is missing)."""
    from importlib.metadata import entry_points

    for entry in entry_points(group=POLICY_LOADERS, name=suffix):
        try:
            loaded: Callable[..., tuple[Policy, dict[str, object]]] = entry.load()
        except ImportError:
            return None
        return loaded
    return None
