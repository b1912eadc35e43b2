"""The safety controller (see :mod:`mapless.runtime.controller.core`).

- :mod:`~mapless.runtime.controller.types`: states, faults, the config (the one home of the
  controller's defaults) and the step result;
- :mod:`~mapless.runtime.controller.ladder`: the fault checks, written once;
- :mod:`~mapless.runtime.controller.core`: :class:`Controller`, one scan at a time (the robot);
- :mod:`~mapless.runtime.controller.batch`: the batched path that bag replay uses.
"""

from mapless.runtime.controller.batch import BatchResult
from mapless.runtime.controller.core import Controller
from mapless.runtime.controller.ladder import fault_ladder
from mapless.runtime.controller.types import (
    CONTROLLER_DEFAULTS,
    ControllerConfig,
    ControllerState,
    Fault,
    Policy,
    StepResult,
    yaw_from_quaternion,
)

__all__ = [
    "CONTROLLER_DEFAULTS",
    "BatchResult",
    "Controller",
    "ControllerConfig",
    "ControllerState",
    "Fault",
    "Policy",
    "StepResult",
    "fault_ladder",
    "yaw_from_quaternion",
]
