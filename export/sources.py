"""The three sources of states for the export parity check.

* ``sim``: observations of the simulator's batched vector env under random actions;
* ``random``: uniform random states within :meth:`Contract.state_bounds` (plus its corners);
* ``bags``: sectors of the real LiDAR scans in ``../shared/data/bags`` (read with rosbags and
  reduced by the contract's own :func:`compute_sectors`), combined with synthetic goals and
  previous actions by the contract's :func:`build_states`.

Each function returns a :class:`StateSource`; a source that cannot be produced here (no
simulator installed, no bags on this machine) comes back ``skipped`` with the reason, so the
export report says exactly what was and was not checked.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.export.errors import ExportError
from mapless.runtime.contract import (
    ACTION_DIM,
    N_SECTORS,
    STATE_DIM,
    Contract,
    Scan,
    build_states,
    compute_sectors,
)
from mapless.runtime.data import shared_data_root
from mapless.runtime.errors import MaplessError

logger = logging.getLogger(__name__)

SOURCES = ("sim", "random", "bags")
#: Simulator scenarios the ``sim`` source rolls out (states split evenly).
SIM_SCENARIOS = ("paper", "procedural")
LASERSCAN = "sensor_msgs/msg/LaserScan"


@dataclass(frozen=True)
class StateSource:
    """States (N, 14) float32 from one source, or the reason the source was skipped."""

    name: str
    states: npt.NDArray[np.float32]
    detail: str
    skipped: str = ""

    @property
    def n(self) -> int:
        return int(self.states.shape[0])


def _skipped(name: str, reason: str) -> StateSource:
    logger.warning("parity source %r skipped: %s", name, reason)
    return StateSource(name, np.zeros((0, STATE_DIM), dtype=np.float32), "", skipped=reason)


# --------------------------------------------------------------------------- (b) random


def random_states(contract: Contract, n: int, seed: int = 0) -> StateSource:
    """``n`` states uniform within the contract's state bounds, the first ones its corners.

    The corners (all-low, all-high, and alternating) make sure the extremes of every input
    (an obstacle at 0 m, the goal at the robot, full reverse) are in the set.
    """
    rng = np.random.default_rng(seed)
    low, high = contract.state_bounds()
    states = rng.uniform(low, high, size=(n, low.size)).astype(np.float32)
    corners = np.stack(
        [low, high, np.where(np.arange(low.size) % 2 == 0, low, high), (low + high) / 2]
    ).astype(np.float32)
    k = min(n, len(corners))
    states[:k] = corners[:k]
    return StateSource("random", states, f"uniform in state_bounds(), seed {seed}")


# --------------------------------------------------------------------------- (c) bags


def default_bags_dir() -> Path:
    """``bags`` in the shared data folder (:func:`~mapless.runtime.data.shared_data_root`)."""
    return shared_data_root() / "bags"


def find_bags(root: Path) -> list[Path]:
    """Every rosbag under ``root``: ROS 2 bag folders (with metadata.yaml) and ROS 1 .bag files."""
    if root.is_file():
        return [root]
    if (root / "metadata.yaml").is_file():
        return [root]
    found = {p.parent for p in root.rglob("metadata.yaml")}
    found |= {p for p in root.rglob("*.bag") if p.is_file()}
    return sorted(found)


def read_scans(bag: Path, topic: str | None = None) -> list[Scan]:
    """The LaserScan messages of one bag (ROS 1 or ROS 2) as :class:`Scan` records.

    Reads ``topic`` if given, else ``/scan`` if the bag has it, else its first LaserScan
    topic. Connections of message types rosbags does not know are ignored.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    scans: list[Scan] = []
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if c.msgtype == LASERSCAN]
        if topic is not None:
            conns = [c for c in conns if c.topic == topic]
        elif any(c.topic == "/scan" for c in conns):
            conns = [c for c in conns if c.topic == "/scan"]
        elif conns:
            conns = [c for c in conns if c.topic == conns[0].topic]
        for conn, _stamp, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)  # a sensor_msgs/LaserScan
            scans.append(
                Scan(
                    angle_min=float(msg.angle_min),
                    angle_increment=float(msg.angle_increment),
                    range_min=float(msg.range_min),
                    range_max=float(msg.range_max),
                    ranges=np.asarray(msg.ranges, dtype=np.float32),
                    angle_max=float(msg.angle_max),
                    frame_id=str(msg.header.frame_id),
                )
            )
    return scans


def synthetic_goal_states(
    sectors: npt.NDArray[np.float32], contract: Contract, n: int, rng: np.random.Generator
) -> npt.NDArray[np.float32]:
    """``n`` states from rows of ``sectors`` (cycled) with random goals and previous actions.

    The robot sits at the origin facing +x; goals are uniform in distance (0 to 1.2× the goal
    scale, so clipping at 1 is exercised) and bearing (−π to π); previous actions uniform in
    [−1, 1]². Everything goes through :func:`build_states`, the path the robot uses. Under
    the history variant each observation is its state stacked k times (a restarted history).
    """
    rows = sectors[np.arange(n) % sectors.shape[0]]
    distance = rng.uniform(0.0, 1.2 * contract.goal_distance_scale_m, size=n)
    bearing = rng.uniform(-math.pi, math.pi, size=n)
    goals = np.stack([distance * np.cos(bearing), distance * np.sin(bearing)], axis=1)
    poses = np.zeros((n, 3))
    prev = rng.uniform(-1.0, 1.0, size=(n, ACTION_DIM))
    states = build_states(rows, poses, goals, prev, contract)
    return np.tile(states, (1, contract.history)) if contract.history > 1 else states


def bag_states(
    contract: Contract,
    n: int,
    seed: int = 0,
    bags: Sequence[Path] | None = None,
    mount_yaw_rad: float = 0.0,
) -> StateSource:
    """``n`` states from the real scans in ``bags`` (default: every bag in the shared data).

    Skipped (with the reason) when there are no bags or rosbags is not installed.
    """
    if bags is None:
        try:
            root = default_bags_dir()
        except MaplessError as exc:
            return _skipped("bags", f"no recorded bags on this machine ({exc})")
        if not root.exists():
            return _skipped("bags", f"no recorded bags on this machine ({root} does not exist)")
        bags = find_bags(root)
    if not bags:
        return _skipped("bags", "no rosbag files found")
    try:
        import rosbags  # noqa: F401
    except ImportError:
        return _skipped("bags", "the rosbags package is not installed (pip install rosbags)")
    spec = contract.sector_spec(mount_yaw_rad)
    rows: list[npt.NDArray[np.float32]] = []
    parts: list[str] = []
    for bag in bags:
        bag = Path(bag)
        if not bag.exists():
            return _skipped("bags", f"bag {bag} does not exist")
        scans = read_scans(bag)
        usable = [compute_sectors(s, spec) for s in scans]
        kept = [s.distances for s in usable if not s.fault]
        rows.extend(kept)
        parts.append(f"{bag.name}: {len(kept)}/{len(scans)} scans")
    if not rows:
        return _skipped("bags", "the bags hold no LaserScan with a valid frontal beam")
    sectors = np.stack(rows).astype(np.float32).reshape(-1, N_SECTORS)
    states = synthetic_goal_states(sectors, contract, n, np.random.default_rng(seed))
    detail = (
        f"{sectors.shape[0]} real scans ({'; '.join(parts)}) with synthetic goals and "
        f"previous actions, seed {seed}"
    )
    return StateSource("bags", states, detail)


# --------------------------------------------------------------------------- (a) simulator


def _sim_factory() -> Any:
    try:
        from mapless.sim import make_vec_env

        return make_vec_env
    except ImportError:
        pass
    from mapless.sim.env import make_vec_env as factory

    return factory


def sim_states(
    contract: Contract,
    n: int,
    seed: int = 0,
    num_envs: int = 16,
    scenarios: Sequence[str] = SIM_SCENARIOS,
) -> StateSource:
    """``n`` observations of the simulator's vector envs driven by uniform random actions.

    The states are split evenly over ``scenarios`` (by default the paper's room and the
    procedural layouts); every observation the envs return is kept, including the first
    observations of auto-reset episodes. Skipped (with the reason) when :mod:`mapless.sim` is
    not available or its contract differs from ``contract``.
    """
    try:
        factory = _sim_factory()
        from mapless.sim.config import contract_variant_options
    except ImportError as exc:
        return _skipped("sim", f"the simulator is not available ({exc})")
    rng = np.random.default_rng(seed)
    chunks: list[npt.NDArray[np.float32]] = []
    parts: list[str] = []
    per = -(-n // len(scenarios))
    for k, scenario in enumerate(scenarios):
        try:
            envs = factory(
                scenario=scenario,
                num_envs=num_envs,
                robot=contract.robot.name,
                **contract_variant_options(contract),
            )
        except MaplessError as exc:
            return _skipped("sim", f"the simulator cannot run scenario {scenario!r}: {exc}")
        try:
            sim_contract = getattr(envs, "contract", None)
            if sim_contract is not None and sim_contract.fingerprint != contract.fingerprint:
                return _skipped(
                    "sim",
                    f"the simulator runs contract {sim_contract.fingerprint}, the policy "
                    f"{contract.fingerprint}",
                )
            obs, _ = envs.reset(seed=seed + k)
            got = [np.asarray(obs, dtype=np.float32).reshape(-1, contract.obs_dim)]
            total, steps = got[0].shape[0], 0
            while total < per:
                actions = rng.uniform(-1.0, 1.0, size=(num_envs, ACTION_DIM))
                obs, *_ = envs.step(actions.astype(np.float32))
                got.append(np.asarray(obs, dtype=np.float32).reshape(-1, contract.obs_dim))
                total += got[-1].shape[0]
                steps += 1
        finally:
            envs.close()
        chunks.append(np.concatenate(got)[:per])
        parts.append(f"{scenario}: {num_envs} envs x {steps} steps")
    states = np.ascontiguousarray(np.concatenate(chunks)[:n], dtype=np.float32)
    detail = f"random actions ({'; '.join(parts)}), seed {seed}"
    return StateSource("sim", states, detail)


def collect_sources(
    contract: Contract,
    n: int,
    seed: int = 0,
    names: Iterable[str] = SOURCES,
    bags: Sequence[Path] | None = None,
) -> list[StateSource]:
    """Every requested source with ``n`` states each (skipped ones carry their reason)."""
    out: list[StateSource] = []
    for name in names:
        if name == "sim":
            out.append(sim_states(contract, n, seed))
        elif name == "random":
            out.append(random_states(contract, n, seed))
        elif name == "bags":
            out.append(bag_states(contract, n, seed, bags))
        else:
            raise ExportError(f"unknown state source {name!r}; expected some of {SOURCES}")
    return out
