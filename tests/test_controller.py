"""The shared per-scan controller: safety states and command limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapless.runtime import Contract, Scan
from mapless.runtime.controller import (
    Controller,
    ControllerConfig,
    ControllerState,
    Fault,
    yaw_from_quaternion,
)


class ConstantPolicy:
    def __init__(self, action: tuple[float, float]) -> None:
        self.action = np.asarray(action, dtype=np.float32)
        self.calls = 0

    def act(self, state: np.ndarray) -> np.ndarray:
        assert state.shape == (14,) and state.dtype == np.float32
        self.calls += 1
        return self.action


class BrokenPolicy:
    def act(self, state: np.ndarray) -> np.ndarray:
        raise RuntimeError("session died")


def lds_scan(value: float = 2.0, n: int = 360) -> Scan:
    return Scan(0.0, 2 * math.pi / n, 0.12, 3.5, np.full(n, value, dtype=np.float32))


def running_controller(policy: object, **config: object) -> Controller:
    ctrl = Controller(policy, ControllerConfig(**config))  # type: ignore[arg-type]
    ctrl.set_goal(2.0, 0.0)
    ctrl.update_odom(0.0, 0.0, 0.0, stamp_s=0.0)
    return ctrl


def test_runs_policy_and_converts_action() -> None:
    policy = ConstantPolicy((1.0, 1.0))
    ctrl = running_controller(policy)
    result = ctrl.on_scan(lds_scan(), stamp_s=0.1)
    assert result.state is ControllerState.RUNNING and result.fault is Fault.NONE
    assert policy.calls == 1
    assert result.command.linear_x == pytest.approx(0.22)
    assert result.command.angular_z == pytest.approx(0.0)
    assert result.goal_distance_m == pytest.approx(2.0)
    # The previous action enters the next state.
    second = ctrl.on_scan(lds_scan(), stamp_s=0.2)
    assert second.obs is not None and second.obs[12:].tolist() == [1.0, 1.0]


def test_no_goal_and_goal_reached_stop() -> None:
    ctrl = Controller(ConstantPolicy((1.0, 1.0)))
    ctrl.update_odom(0.0, 0.0, 0.0, 0.0)
    assert ctrl.on_scan(lds_scan(), 0.1).state is ControllerState.NO_GOAL
    ctrl.set_goal(0.1, 0.1)
    result = ctrl.on_scan(lds_scan(), 0.2)
    assert result.state is ControllerState.GOAL_REACHED
    assert float(result.command.linear_x) == 0.0


@pytest.mark.parametrize(
    ("scan", "fault"),
    [
        (Scan(0.0, 0.0175, 0.12, 3.5, []), Fault.SCAN_INVALID),
        (Scan(0.0, 0.0, 0.12, 3.5, [1.0] * 360), Fault.SCAN_INVALID),
        (Scan(0.0, 2 * math.pi / 360, 0.12, 3.5, [math.nan] * 360), Fault.SCAN_FAULT),
        (Scan(-0.5, 0.01, 0.12, 3.5, [1.0] * 100), Fault.SCAN_GEOMETRY),
    ],
)
def test_bad_scans_command_zero(scan: Scan, fault: Fault) -> None:
    ctrl = running_controller(ConstantPolicy((1.0, 1.0)))
    result = ctrl.on_scan(scan, 0.1)
    assert result.state is ControllerState.FAULT and result.fault is fault
    assert float(result.command.linear_x) == 0.0 and float(result.command.angular_z) == 0.0
    assert result.detail


def test_stale_or_missing_odometry_stops() -> None:
    ctrl = Controller(ConstantPolicy((1.0, 1.0)), ControllerConfig(odom_timeout_s=0.5))
    ctrl.set_goal(2.0, 0.0)
    assert ctrl.on_scan(lds_scan(), 0.1).fault is Fault.NO_ODOM
    ctrl.update_odom(0.0, 0.0, 0.0, 0.2)
    assert ctrl.on_scan(lds_scan(), 0.6).state is ControllerState.RUNNING
    assert ctrl.on_scan(lds_scan(), 0.8).fault is Fault.ODOM_STALE


def test_policy_errors_and_nan_actions_stop() -> None:
    assert running_controller(BrokenPolicy()).on_scan(lds_scan(), 0.1).fault is Fault.POLICY_ERROR
    nan = running_controller(ConstantPolicy((math.nan, 0.5))).on_scan(lds_scan(), 0.1)
    assert nan.fault is Fault.POLICY_ERROR and float(nan.command.linear_x) == 0.0


def test_watchdog_and_shutdown() -> None:
    ctrl = running_controller(ConstantPolicy((1.0, 1.0)), scan_timeout_s=0.5)
    assert ctrl.watchdog(0.0) is not None  # no scan yet
    ctrl.on_scan(lds_scan(), 1.0)
    assert ctrl.watchdog(1.4) is None
    stale = ctrl.watchdog(1.6)
    assert stale is not None and stale.fault is Fault.SCAN_TIMEOUT
    # After a stop the previous action is zero again.
    assert ctrl.prev_action.tolist() == [0.0, 0.0]
    final = ctrl.shutdown(2.0)
    assert final.state is ControllerState.SHUTDOWN and float(final.command.linear_x) == 0.0
    assert ctrl.on_scan(lds_scan(), 2.1).state is ControllerState.SHUTDOWN


def test_wrong_frame_refused() -> None:
    ctrl = running_controller(ConstantPolicy((1.0, 1.0)), expected_frame="base_scan")
    scan = lds_scan()
    scan.frame_id = "laser"
    assert ctrl.on_scan(scan, 0.1).fault is Fault.WRONG_FRAME


def test_acceleration_limit() -> None:
    ctrl = running_controller(ConstantPolicy((1.0, -1.0)), accel_limit=True)
    result = ctrl.on_scan(lds_scan(), 0.2)
    robot = Contract().robot
    step = robot.max_wheel_accel_mps2 * 0.2
    assert np.allclose(result.command.wheel_mps, [step, -step])


def test_rate_warning() -> None:
    ctrl = running_controller(ConstantPolicy((0.0, 0.0)))
    for i in range(25):
        ctrl.update_odom(0.0, 0.0, 0.0, i * 0.05)
        ctrl.on_scan(lds_scan(), i * 0.05)  # 20 Hz vs a 5 Hz contract
    assert ctrl.rate_warning is not None and "20.0 Hz" in ctrl.rate_warning


def test_yaw_from_quaternion() -> None:
    assert yaw_from_quaternion(0, 0, math.sin(0.4), math.cos(0.4)) == pytest.approx(0.8)
    assert yaw_from_quaternion(0, 0, 0, 1) == 0.0
