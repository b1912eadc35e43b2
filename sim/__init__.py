"""mapless.sim: a fast, randomizable 2D LiDAR navigation simulator (numpy + pymunk + Gymnasium).

API (stable; see docs/sim.md for the model and every option):

* ``make_env(scenario="paper", render_mode=None, **config) -> NavEnv`` (gymnasium.Env)
* ``make_vec_env(scenario="paper", num_envs=16, render_mode=None, num_workers=1, **config)
  -> NavVecEnv`` (gymnasium.vector.VectorEnv, natively batched: N worlds in one numpy call;
  ``num_workers=2`` steps half of them in a worker process, identical results; ``close()``).
* Training tip: ``sensor="lds01_frontal"`` gives the same sectors as the full 360-beam LDS-01
  (the contract only uses the frontal 180°) with half the raycasting work.
* ``config`` = fields of :class:`SimConfig`: ``split="train"|"test"``, ``layout_seed`` and
  ``episodes_per_layout`` (procedural), ``map_yaml=PATH`` (scenario "map"),
  ``fixed_start_goal``, ``start``, ``goal``, ``robot``, ``sensor`` ("lds01" 360 beams,
  "lds01_frontal" its 181 frontal beams = same sectors, faster; "generic_180"; or a dict),
  ``reward`` ("shaped" default, "paper", "shaped_dense" = the first shaped weights),
  ``max_steps``, ``goal_tolerance_m`` (0.2), ``min/max_goal_distance_m``,
  ``max_path_ratio`` (1.5), ``randomization`` ("off", "training", dict of
  :class:`Randomization` fields), ``moving_obstacles``.
* Scenarios: "paper", "easy" (learnability tests), "procedural" (:data:`TRAIN_SEEDS` /
  :data:`TEST_SEEDS`, disjoint), "map" (map_server YAML; :func:`load_map_yaml`).
* Observation: the contract's 14-dim state (``mapless.runtime.contract.build_states``);
  action: Box(−1, 1, (2,)) wheel fractions (``actions_to_commands``).
* ``terminated`` = goal or collision, ``truncated`` = time limit. Info (scalars in NavEnv,
  (N,) arrays in NavVecEnv, describing the step just completed, before any autoreset):
  ``episode_outcome`` (0 running, 1 goal, 2 collision, 3 timeout), ``episode_return``,
  ``episode_length``, ``goal_distance``, ``is_success``, ``collision``.
* Vector autoreset is SAME_STEP: the final observation of a finished env is in
  ``infos["final_obs"]`` (mask ``infos["_final_obs"]``).
* Seeding: only ``reset(seed=...)``. ``NavVecEnv.reset(seed=s)`` seeds env i with ``s + i``;
  env i then follows exactly the trajectory of ``make_env(...).reset(seed=s + i)`` under the
  same actions (autoresets continue its generator like ``reset()`` without a seed).
* Registered ids: ``mapless/Nav-v0`` (kwargs as above), ``mapless/NavPaper-v0``,
  ``mapless/NavEasy-v0``, ``mapless/NavProcedural-v0``.
* ``mapless.sim.record.rollout(scenario="paper", policy="heuristic", steps=200, seed=0,
  **config)`` -> list of per-step dicts ``{t, scan: Scan, pose: (x, y, yaw), odom: (x, y,
  yaw), twist: (v, w), cmd: {linear_x, angular_z, wheel_mps, wheel_radps}, action, goal,
  state, outcome}`` for writing example bags (``policy``: "heuristic", "random", a .pt/.onnx
  path or a callable obs -> action).
* ``mapless.sim.policies``: ``random_policy``, ``goal_seeking_policy`` (a reactive heuristic,
  no training needed), ``policy_from_spec(spec)``.
* Docs: docs/sim.md.
"""

from __future__ import annotations

from typing import Any

from mapless.sim.config import SimConfig
from mapless.sim.errors import SimError
from mapless.sim.maps import OccupancyMap, load_map_yaml, map_layout
from mapless.sim.randomization import Randomization
from mapless.sim.scenarios import SCENARIOS, TEST_SEEDS, TRAIN_SEEDS
from mapless.sim.sensors import GENERIC_180, LDS01, LDS01_FRONTAL, SENSOR_PROFILES, SensorConfig

_LAZY = {
    "make_env": "mapless.sim.env",
    "make_vec_env": "mapless.sim.env",
    "NavEnv": "mapless.sim.env",
    "NavVecEnv": "mapless.sim.env",
    "BatchSim": "mapless.sim.core",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'mapless.sim' has no attribute {name!r}")


def _register() -> None:
    import gymnasium as gym

    for env_id, kwargs in (
        ("mapless/Nav-v0", {}),
        ("mapless/NavPaper-v0", {"scenario": "paper"}),
        ("mapless/NavEasy-v0", {"scenario": "easy"}),
        ("mapless/NavProcedural-v0", {"scenario": "procedural"}),
    ):
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="mapless.sim.env:NavEnv",
                vector_entry_point="mapless.sim.env:NavVecEnv",
                kwargs=kwargs,
            )


_register()

__all__ = [
    "GENERIC_180",
    "LDS01",
    "LDS01_FRONTAL",
    "SCENARIOS",
    "SENSOR_PROFILES",
    "TEST_SEEDS",
    "TRAIN_SEEDS",
    "BatchSim",
    "NavEnv",
    "NavVecEnv",
    "OccupancyMap",
    "Randomization",
    "SensorConfig",
    "SimConfig",
    "SimError",
    "load_map_yaml",
    "make_env",
    "make_vec_env",
    "map_layout",
]
