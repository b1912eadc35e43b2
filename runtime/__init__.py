"""mapless.runtime: what runs on the robot. numpy and onnxruntime only.

The scan → state → wheel-command contract (:mod:`mapless.runtime.contract`), robot profiles,
the ONNX policy, the safety controller, bag replay and latency benchmarks. Importing this
package never imports torch, pymunk, gymnasium or rclpy; only :mod:`mapless.runtime.ros_node`
imports rclpy.
"""

from mapless.runtime.contract import (
    ACTION_DIM,
    CONTRACT_VERSION,
    N_SECTORS,
    STATE_DIM,
    STATE_LAYOUT,
    Contract,
    Scan,
    Sectors,
    SectorSpec,
    WheelCommands,
    action_to_command,
    actions_to_commands,
    build_state,
    build_states,
    check_scan_geometry,
    compute_sectors,
    compute_sectors_batch,
    fingerprint_of,
    scan_to_sectors,
    zero_command,
)
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.profiles import RobotProfile, available_profiles, load_profile
from mapless.runtime.version import __version__

# Heavier pieces load on first use, so `import mapless.runtime` stays cheap.
_LAZY = {
    "OnnxPolicy": "mapless.runtime.onnx_policy",
    "Controller": "mapless.runtime.controller",
    "ControllerConfig": "mapless.runtime.controller",
    "StepResult": "mapless.runtime.controller",
    "ControllerState": "mapless.runtime.controller",
    "Fault": "mapless.runtime.controller",
}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'mapless.runtime' has no attribute {name!r}")


__all__ = [
    "ACTION_DIM",
    "CONTRACT_VERSION",
    "N_SECTORS",
    "STATE_DIM",
    "STATE_LAYOUT",
    "Contract",
    "MaplessRuntimeError",
    "RobotProfile",
    "Scan",
    "SectorSpec",
    "Sectors",
    "WheelCommands",
    "__version__",
    "action_to_command",
    "actions_to_commands",
    "available_profiles",
    "build_state",
    "build_states",
    "check_scan_geometry",
    "compute_sectors",
    "compute_sectors_batch",
    "fingerprint_of",
    "load_profile",
    "scan_to_sectors",
    "zero_command",
]
