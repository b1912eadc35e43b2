"""The contract: what a trained policy depends on, its fingerprint, and the one import point.

The scan → state → wheel-command contract is the one path shared by simulator and robot
(``docs/contract.md``). This module holds its version, the :class:`Contract` (parameters,
fingerprint, the check that refuses an artifact made under another contract) and
:func:`contract_summary`. The three steps live in their own modules and are re-exported here,
so ``from mapless.runtime.contract import ...`` reaches all of it:

* :mod:`mapless.runtime.sectors`: scan → 9 sector distances (blind and fault flags);
* :mod:`mapless.runtime.state`: sectors, pose, goal, previous action → the policy's state;
* :mod:`mapless.runtime.commands`: the policy's action → wheel and body commands.

Numpy only: importing this module never imports torch, pymunk, gymnasium or rclpy.
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mapless.runtime.clearance import ClearanceCap
from mapless.runtime.commands import (
    ACTION_DIM,
    WheelCommands,
    action_to_command,
    actions_to_commands,
    command_from_pair,
    contract_actions_to_commands,
    sanitize_actions,
    sanitize_pair,
    wheel_radps_to_actions,
    zero_command,
)
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.history import check_history
from mapless.runtime.memory import check_recurrent
from mapless.runtime.profiles import DEFAULT_PROFILE, RobotProfile, load_profile
from mapless.runtime.sectors import BOUNDARY_TOLERANCE_RAD as BOUNDARY_TOLERANCE_RAD
from mapless.runtime.sectors import FRONTAL_FOV_RAD as FRONTAL_FOV_RAD
from mapless.runtime.sectors import (
    N_SECTORS,
    FloatArray,
    LaserScanLike,
    OneScanSectors,
    Scan,
    SectorLayout,
    Sectors,
    SectorSpec,
    beam_bearings,
    check_range_limits,
    check_scan_geometry,
    compute_sectors,
    compute_sectors_batch,
    finite_float,
    padded_sector_index,
    reading_limits,
    scan_to_sectors,
    sector_layout,
    sectors_from_ranges,
    sectors_one_scan,
    wrap_angle,
)
from mapless.runtime.state import (
    STATE_DIM,
    STATE_LAYOUT,
    build_state,
    build_states,
    goal_in_robot_frame,
    state_from_floats,
)
from mapless.runtime.variants import variant_of

CONTRACT_VERSION = "1.0"


def _round(x: float) -> float:
    return float(f"{x:.12g}")


@dataclass(frozen=True)
class Contract:
    """Everything a trained policy depends on; its fingerprint goes into every artifact.

    The sensor's mount yaw is deliberately not part of it: it is a property of one robot's
    installation, applied before sectors are computed, and the same policy must run on robots
    whose LiDARs are mounted differently. It lives in :class:`SectorSpec`.

    Attributes:
        max_range_m: sector distances are capped here and normalized by it.
        goal_distance_scale_m: goal distance is divided by this and clipped to [0, 1].
        control_period_s: one policy step per scan at this period (5 Hz = TurtleBot3 LDS-01).
        robot: the differential-drive profile actions are converted with.
        clearance: opt-in variant: the clearance safety cap applied to every action before it
            becomes a command (:mod:`mapless.runtime.clearance`); None (default): no cap.
        history: opt-in variant: the observation is the last ``history`` states stacked,
            oldest first (:mod:`mapless.runtime.history`); 1 (default): the paper's state.
        recurrent: opt-in variant: the policy is a recurrent actor with a hidden state of this
            many values that the runtime carries (:mod:`mapless.runtime.memory`); 0 (default):
            a feed-forward policy.

    The variants enter :meth:`to_dict` (and so the fingerprint) only when they are on:
    the default contract's parameters and fingerprint are those of the paper's 14-value state.
    """

    max_range_m: float = 3.5
    goal_distance_scale_m: float = 5.0
    control_period_s: float = 0.2
    robot: RobotProfile = field(default_factory=lambda: load_profile(DEFAULT_PROFILE))
    clearance: ClearanceCap | None = None
    history: int = 1
    recurrent: int = 0

    def __post_init__(self) -> None:
        for name in ("max_range_m", "goal_distance_scale_m", "control_period_s"):
            value = getattr(self, name)
            if finite_float(value, f"contract {name}") <= 0:
                raise MaplessRuntimeError(f"contract {name} must be finite and > 0, got {value!r}")
        if self.clearance is not None and not isinstance(self.clearance, ClearanceCap):
            raise MaplessRuntimeError(
                "contract clearance must be a ClearanceCap or None, got "
                f"{type(self.clearance).__name__} {self.clearance!r}"
            )
        object.__setattr__(self, "history", check_history(self.history))
        object.__setattr__(self, "recurrent", check_recurrent(self.recurrent))

    @property
    def obs_dim(self) -> int:
        """Size of the policy's observation: 14, or 14·history for the memory variant."""
        return STATE_DIM * self.history

    @property
    def is_variant(self) -> bool:
        """True when an opt-in variant (clearance cap, history or recurrent) is on."""
        return self.clearance is not None or self.history != 1 or self.recurrent != 0

    @classmethod
    def for_profile(cls, profile: str | RobotProfile, **kwargs: Any) -> Contract:
        """A contract for a robot profile given by name, path or object."""
        robot = profile if isinstance(profile, RobotProfile) else load_profile(profile)
        return cls(robot=robot, **kwargs)

    def sector_spec(self, mount_yaw_rad: float = 0.0) -> SectorSpec:
        """The :class:`SectorSpec` for this contract and a given LiDAR mount yaw."""
        return SectorSpec(max_range_m=self.max_range_m, mount_yaw_rad=mount_yaw_rad)

    def to_dict(self) -> dict[str, Any]:
        """Every contract parameter, JSON-serializable. This is what gets fingerprinted."""
        return {
            "contract_version": CONTRACT_VERSION,
            "n_sectors": N_SECTORS,
            "fov_rad": _round(FRONTAL_FOV_RAD),
            "max_range_m": _round(self.max_range_m),
            "goal_encoding": "distance/scale clipped to [0,1], sin(bearing), cos(bearing)",
            "goal_distance_scale_m": _round(self.goal_distance_scale_m),
            "state_layout": list(STATE_LAYOUT),
            "action": "left,right wheel rim speed as a fraction of max_wheel_speed, in [-1,1]",
            "control_period_s": _round(self.control_period_s),
            "robot": {
                k: (_round(float(v)) if isinstance(v, int | float) else v)
                for k, v in self.robot.to_dict().items()
            },
            **self._variant_dict(),
        }

    def _variant_dict(self) -> dict[str, Any]:
        """The variants' fingerprinted parameters (read back by ``variants.variant_of``)."""
        out: dict[str, Any] = {}
        if self.clearance is not None:
            out["clearance_cap"] = self.clearance.to_dict()
        if self.history != 1:
            out["history"] = self.history
            out["observation"] = (
                f"the last {self.history} states stacked, oldest first ({self.obs_dim} values); "
                "restarted (every slot = the current state) at reset, new goal or zero command"
            )
        if self.recurrent:
            out["recurrent"] = self.recurrent
            out["memory"] = (
                f"recurrent actor: hidden state h_in/h_out of {self.recurrent} float32 values "
                "carried by the runtime; zeroed at reset, new goal or zero command"
            )
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Contract:
        """Rebuild a contract from :meth:`to_dict` output (e.g. read from an artifact)."""
        version = data.get("contract_version")
        if version != CONTRACT_VERSION:
            raise MaplessRuntimeError(
                f"artifact was made under contract version {version!r}; this runtime "
                f"implements {CONTRACT_VERSION!r}"
            )
        return cls(
            max_range_m=float(data["max_range_m"]),
            goal_distance_scale_m=float(data["goal_distance_scale_m"]),
            control_period_s=float(data["control_period_s"]),
            robot=RobotProfile.from_dict(dict(data["robot"])),
            **variant_of(data),
        )

    @functools.cached_property
    def fingerprint(self) -> str:
        """sha256 (first 16 hex digits) of the canonical JSON of :meth:`to_dict`.

        Computed once per (immutable) contract: the node puts it in every status message.
        """
        return fingerprint_of(self.to_dict())

    def diff(self, other: dict[str, Any]) -> list[str]:
        """Human-readable differences between this contract and another's parameters."""
        return _diff_dicts(other, self.to_dict(), "")

    def check_matches(self, params: dict[str, Any], fingerprint: str, what: str) -> None:
        """Refuse an artifact made under another contract, naming each differing parameter.

        Args:
            params: the contract parameters stored in the artifact.
            fingerprint: the fingerprint stored in the artifact.
            what: the artifact, for the message (e.g. ``"policy.onnx"``).
        """
        if fingerprint == self.fingerprint and fingerprint_of(params) == fingerprint:
            return
        differences = self.diff(params) or [
            "parameters are equal but the stored fingerprint does not match them "
            "(the artifact was edited or is corrupt)"
        ]
        raise MaplessRuntimeError(
            f"{what} was made for contract {fingerprint}, but this runtime is configured for "
            f"contract {self.fingerprint}. Differences (artifact vs runtime): "
            + "; ".join(differences)
        )

    # -- state

    def state_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Elementwise (low, high) of every state the builder can produce."""
        low = np.zeros(STATE_DIM, dtype=np.float32)
        high = np.ones(STATE_DIM, dtype=np.float32)
        low[N_SECTORS + 1 :] = -1.0
        if self.history != 1:
            return np.tile(low, self.history), np.tile(high, self.history)
        return low, high


def fingerprint_of(params: dict[str, Any]) -> str:
    """Fingerprint of a contract-parameter dict (canonical JSON, sha256, 16 hex digits)."""
    canonical = json.dumps(params, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()[:16]


def _diff_dicts(a: Any, b: Any, prefix: str) -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out: list[str] = []
        for key in sorted(set(a) | set(b)):
            name = f"{prefix}{key}"
            if key not in a:
                out.append(f"{name}: missing vs {b[key]!r}")
            elif key not in b:
                out.append(f"{name}: {a[key]!r} vs missing")
            else:
                out.extend(_diff_dicts(a[key], b[key], name + "."))
        return out
    if a != b:
        return [f"{prefix.rstrip('.')}: {a!r} vs {b!r}"]
    return []


def contract_summary(contract: Contract) -> dict[str, Any]:
    """Short description for logs and reports."""
    return {
        "fingerprint": contract.fingerprint,
        "version": CONTRACT_VERSION,
        "robot": contract.robot.name,
        "max_range_m": contract.max_range_m,
        "control_period_s": contract.control_period_s,
        "state_dim": contract.obs_dim,
    }


__all__ = [
    "ACTION_DIM",
    "CONTRACT_VERSION",
    "N_SECTORS",
    "STATE_DIM",
    "STATE_LAYOUT",
    "Contract",
    "LaserScanLike",
    "OneScanSectors",
    "Scan",
    "SectorLayout",
    "SectorSpec",
    "Sectors",
    "WheelCommands",
    "action_to_command",
    "actions_to_commands",
    "beam_bearings",
    "build_state",
    "build_states",
    "check_range_limits",
    "check_scan_geometry",
    "command_from_pair",
    "compute_sectors",
    "compute_sectors_batch",
    "contract_actions_to_commands",
    "contract_summary",
    "fingerprint_of",
    "finite_float",
    "goal_in_robot_frame",
    "padded_sector_index",
    "reading_limits",
    "sanitize_actions",
    "sanitize_pair",
    "scan_to_sectors",
    "sector_layout",
    "sectors_from_ranges",
    "sectors_one_scan",
    "state_from_floats",
    "wheel_radps_to_actions",
    "wrap_angle",
    "zero_command",
]
