"""Simulator configuration: one dataclass, every option documented."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from mapless.runtime.clearance import ClearanceCap
from mapless.runtime.contract import Contract
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.history import check_history
from mapless.runtime.memory import check_recurrent
from mapless.sim.errors import SimError
from mapless.sim.randomization import Randomization
from mapless.sim.rewards import REWARDS
from mapless.sim.scenarios import SCENARIOS
from mapless.sim.sensors import SensorConfig, get_sensor

#: Per-scenario defaults for options left at None.
SCENARIO_DEFAULTS: dict[str, dict[str, Any]] = {
    "paper": {"max_steps": 300, "min_goal_distance_m": 1.0, "max_goal_distance_m": 5.0},
    "easy": {"max_steps": 100, "min_goal_distance_m": 0.8, "max_goal_distance_m": 2.0},
    "procedural": {"max_steps": 300, "min_goal_distance_m": 1.0, "max_goal_distance_m": 5.0},
    "map": {"max_steps": 300, "min_goal_distance_m": 1.0, "max_goal_distance_m": 5.0},
}


@dataclass(frozen=True)
class SimConfig:
    """Everything that defines a simulated task.

    Attributes:
        scenario: "paper", "easy", "procedural" or "map".
        split: procedural layouts: "train" draws from TRAIN_SEEDS, "test" from TEST_SEEDS.
        layout_seed: procedural: use this one layout for every episode.
        episodes_per_layout: procedural: each env keeps its layout for this many consecutive
            episodes (new start and goal each time) before drawing a new one. 1 (default):
            a new layout every episode; 4 makes procedural resets about 4× cheaper.
        map_yaml: scenario "map": path of a map_server YAML.
        fixed_start_goal: paper: always the same start and goal (PAPER_FIXED_*).
        start: fix the start pose (x, y, yaw) for every episode (checked for clearance).
        goal: fix the goal (x, y).
        robot: robot profile name or TOML path (nominal: the contract is built from it).
        sensor: sensor profile name ("lds01", "lds01_frontal", "generic_180"), a dict of
            SensorConfig fields, or a SensorConfig.
        reward: "shaped" (default), "paper", "geodesic", ... (mapless.sim.rewards.REWARDS).
        max_steps: time limit in control steps (truncation).
        goal_tolerance_m: the goal is reached within this distance (paper: d_g = 0.2 m).
        min_goal_distance_m, max_goal_distance_m: straight-line start-goal distance range.
        max_path_ratio: goals need a collision-free path ≤ this × the straight line.
        hard_goal_fraction: training option: this fraction of the episodes draws its start
            and goal from the hard class of :mod:`mapless.sim.hardgoals` (goal out of line of
            sight, path ratio ≥ ``hard_min_path_ratio``); 0 (default): uniform sampling.
        hard_min_path_ratio: the hard class's smallest geodesic / straight-line ratio.
        randomization: domain randomization ("off", "training", dict or Randomization).
        moving_obstacles: number of moving pillars per episode (0 = none).
        moving_obstacle_speed_mps, moving_obstacle_radius_m: their speed and size.
        substeps: kinematic integration substeps per control period (collision checks).
        control_period_s: None = the contract's (0.2 s, one step per LDS-01 scan).
        clearance_cap: contract variant: (d_stop_m, d_slow_m) of the clearance safety cap
            applied to every action (``mapless.runtime.clearance``); None: no cap.
        history: contract variant: observations are the last ``history`` states stacked,
            oldest first (``mapless.runtime.history``); 1: the paper's 14-value state.
        recurrent: contract variant: the policy is recurrent with this hidden size
            (``mapless.runtime.memory``; the simulator's observations do not change); 0: off.
    """

    scenario: str = "paper"
    split: str = "train"
    layout_seed: int | None = None
    episodes_per_layout: int = 1
    map_yaml: str | None = None
    fixed_start_goal: bool = False
    start: tuple[float, float, float] | None = None
    goal: tuple[float, float] | None = None
    robot: str = "turtlebot3_burger"
    sensor: Any = "lds01"
    reward: str = "shaped"
    max_steps: int | None = None
    goal_tolerance_m: float = 0.2
    min_goal_distance_m: float | None = None
    max_goal_distance_m: float | None = None
    max_path_ratio: float = 1.5
    hard_goal_fraction: float = 0.0
    hard_min_path_ratio: float = 1.2
    randomization: Any = None
    moving_obstacles: int = 0
    moving_obstacle_speed_mps: float = 0.2
    moving_obstacle_radius_m: float = 0.15
    substeps: int = 4
    clearance_cap: tuple[float, float] | None = None
    history: int = 1
    recurrent: int = 0

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise SimError(f"unknown scenario {self.scenario!r}; available: {list(SCENARIOS)}")
        if self.scenario == "map" and not self.map_yaml:
            raise SimError("scenario 'map' needs map_yaml=PATH (a map_server YAML)")
        if self.reward not in REWARDS:
            raise SimError(f"unknown reward {self.reward!r}; available: {sorted(REWARDS)}")
        if self.split not in ("train", "test"):
            raise SimError(f"split must be 'train' or 'test', got {self.split!r}")
        if self.episodes_per_layout < 1:
            raise SimError(f"episodes_per_layout must be >= 1, got {self.episodes_per_layout}")
        if self.substeps < 1:
            raise SimError(f"substeps must be >= 1, got {self.substeps}")
        if not 0.0 <= self.hard_goal_fraction <= 1.0:
            raise SimError(f"hard_goal_fraction must be in [0, 1], got {self.hard_goal_fraction}")
        if not 1.0 <= self.hard_min_path_ratio <= self.max_path_ratio:
            raise SimError(
                "hard_min_path_ratio must be in [1, max_path_ratio "
                f"{self.max_path_ratio}], got {self.hard_min_path_ratio}"
            )
        defaults = SCENARIO_DEFAULTS[self.scenario]
        for key, value in defaults.items():
            if getattr(self, key) is None:
                object.__setattr__(self, key, value)
        object.__setattr__(self, "sensor", get_sensor(self.sensor))
        object.__setattr__(self, "randomization", Randomization.from_any(self.randomization))
        if self.max_steps is not None and self.max_steps < 1:
            raise SimError(f"max_steps must be >= 1, got {self.max_steps}")
        try:
            self.contract_options()
        except MaplessRuntimeError as exc:
            raise SimError(str(exc)) from None

    def contract_options(self) -> dict[str, Any]:
        """The contract variants of this config as ``Contract`` keyword arguments."""
        out: dict[str, Any] = {}
        if self.clearance_cap is not None:
            d_stop, d_slow = self.clearance_cap
            out["clearance"] = ClearanceCap(d_stop, d_slow)
        if self.history != 1:
            out["history"] = check_history(self.history)
        if self.recurrent != 0:
            out["recurrent"] = check_recurrent(self.recurrent)
        return out

    @property
    def sensor_config(self) -> SensorConfig:
        s: SensorConfig = self.sensor
        return s

    @property
    def rand(self) -> Randomization:
        r: Randomization = self.randomization
        return r

    @classmethod
    def from_kwargs(cls, scenario: str = "paper", **config: Any) -> SimConfig:
        """Build from keyword options, naming any unknown one."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(config) - known)
        if unknown:
            raise SimError(f"unknown simulator options {unknown}; known: {sorted(known)}")
        return cls(scenario=scenario, **config)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serializable form (for checkpoints and logs)."""
        d = dataclasses.asdict(self)
        d["sensor"] = dataclasses.asdict(self.sensor_config)
        d["randomization"] = dataclasses.asdict(self.rand)
        return d


def contract_variant_options(contract: Contract) -> dict[str, Any]:
    """The :class:`SimConfig` options that make the simulator run ``contract``'s variants
    (clearance cap, history, recurrent); empty for the default contract."""
    out: dict[str, Any] = {}
    if contract.clearance is not None:
        out["clearance_cap"] = (contract.clearance.d_stop_m, contract.clearance.d_slow_m)
    if contract.history != 1:
        out["history"] = contract.history
    if contract.recurrent:
        out["recurrent"] = contract.recurrent
    return out
