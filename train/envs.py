"""Environment factories for training and evaluation.

``scenario="toy"`` is :class:`~mapless.train.toy_envs.PointGoalEnv` in a ``SyncVectorEnv``
(NEXT_STEP autoreset), used by tests. Any other name is a :mod:`mapless.sim` scenario, built by
``mapless.sim.make_vec_env`` (natively batched, SAME_STEP autoreset). A map_server YAML can be
given instead of a scenario.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from mapless.train.errors import TrainError

log = logging.getLogger(__name__)

TOY = "toy"


def make_vec_env(
    scenario: str,
    num_envs: int,
    seed: int,
    map_yaml: str | Path | None = None,
    **env_kwargs: Any,
) -> Any:
    """A Gymnasium vector env for ``scenario`` (or for a map YAML) with ``num_envs`` envs."""
    if scenario == TOY and map_yaml is None:
        from gymnasium.vector import SyncVectorEnv

        from mapless.train.toy_envs import PointGoalEnv

        max_steps = int(env_kwargs.pop("max_steps", 40))
        if env_kwargs:
            log.debug("toy env ignores %s", sorted(env_kwargs))
        return SyncVectorEnv([lambda: PointGoalEnv(max_steps=max_steps) for _ in range(num_envs)])
    try:
        from mapless.sim.env import make_vec_env as sim_make_vec_env
    except ImportError as exc:
        raise TrainError(
            f"scenario {scenario!r} needs mapless.sim.make_vec_env, which is not available "
            f"({exc}); use scenario 'toy' or install mapless[sim]"
        ) from exc
    if map_yaml is not None:
        env_kwargs = {**env_kwargs, "map_yaml": str(map_yaml)}
        scenario = "map"
    # The simulator is seeded through reset(seed=...) (env i gets seed + i); ``seed`` is
    # applied by the callers' resets, not here.
    return sim_make_vec_env(scenario=scenario, num_envs=num_envs, **env_kwargs)


def heldout_env_kwargs(scenario: str) -> dict[str, Any]:
    """Extra env arguments selecting the held-out (test) split of a scenario (procedural)."""
    return {"split": "test"} if scenario == "procedural" else {}


__all__ = ["TOY", "heldout_env_kwargs", "make_vec_env"]
