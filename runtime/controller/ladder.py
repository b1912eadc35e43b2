"""The fault ladder: the checks between a readable scan and the policy, written once.

:func:`fault_ladder` is what both the one-scan path (:meth:`Controller.on_scan`) and the
batched path (:func:`mapless.runtime.controller.batch.on_scan_batch`, row by row) apply, so the
two cannot disagree. The number checks that guard every input (stamps, odometry, goals) live
here too: anything that is not a finite float becomes a named fault, never an exception.
"""

from __future__ import annotations

import math
from typing import Any

from mapless.runtime.contract import finite_float
from mapless.runtime.controller.types import ControllerConfig, ControllerState, Fault
from mapless.runtime.errors import MaplessRuntimeError

Verdict = tuple[ControllerState, Fault, str]
RUN: Verdict = (ControllerState.RUNNING, Fault.NONE, "")
_SCAN_FAULT: Verdict = (
    ControllerState.FAULT,
    Fault.SCAN_FAULT,
    "no valid beam in the frontal 180°",
)
_NO_GOAL: Verdict = (ControllerState.NO_GOAL, Fault.NONE, "waiting for a goal")
_NO_ODOM: Verdict = (ControllerState.FAULT, Fault.NO_ODOM, "no odometry received yet")


def fault_ladder(
    config: ControllerConfig,
    *,
    geometry_error: str | None,
    scan_fault: bool,
    goal_set: bool,
    goal_error: str | None,
    pose_known: bool,
    odom_error: str | None,
    odom_age_s: float,
    goal_distance_m: float,
) -> Verdict:
    """The checks between a readable scan and the policy, in order; the first that fails wins.

    The one definition that :meth:`Controller.on_scan` and :meth:`Controller.on_scan_batch`
    (row by row) both apply, so the two paths cannot disagree. Returns (state, fault, detail);
    ``state`` is RUNNING when the policy may run. The checks before it (shutdown, the stamp,
    the frame, an unreadable scan) need no sectors and are made by the callers.
    """
    if geometry_error is not None:
        return ControllerState.FAULT, Fault.SCAN_GEOMETRY, geometry_error
    if scan_fault:
        return _SCAN_FAULT
    if goal_error is not None:
        return ControllerState.FAULT, Fault.GOAL_INVALID, goal_error
    if not goal_set:
        return _NO_GOAL
    if odom_error is not None:
        return ControllerState.FAULT, Fault.ODOM_INVALID, odom_error
    if not pose_known:
        return _NO_ODOM
    timeout = config.odom_timeout_s
    if odom_age_s > timeout:
        detail = f"latest odometry is {odom_age_s:.2f} s old (limit {timeout} s)"
        return ControllerState.FAULT, Fault.ODOM_STALE, detail
    if odom_age_s < -timeout:
        detail = (
            f"latest odometry is stamped {-odom_age_s:.3g} s after the scan (limit {timeout} s):"
            " the odometry and scan clocks disagree"
        )
        return ControllerState.FAULT, Fault.ODOM_STALE, detail
    if goal_distance_m <= config.goal_tolerance_m:
        return ControllerState.GOAL_REACHED, Fault.NONE, f"goal reached ({goal_distance_m:.3f} m)"
    return RUN


def finite_or_none(value: Any) -> float | None:
    """``value`` as a finite float, or None (NaN, ±inf, huge ints, non-numbers)."""
    if type(value) is float:
        number: float = value
        return number if math.isfinite(number) else None
    try:
        checked: float = finite_float(value, "value")
    except MaplessRuntimeError:
        return None
    return checked


def invalid_detail(what: str, value: Any) -> str:
    try:
        finite_float(value, what)
    except MaplessRuntimeError as exc:
        return str(exc)
    return f"{what} is invalid"  # pragma: no cover - only called for invalid values


def result_stamp(value: Any) -> float:
    number = finite_or_none(value)
    return math.nan if number is None else number
