"""The shared per-scan controller: safety states and command limits."""

from __future__ import annotations

import itertools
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


# --------------------------------------------------------------------------- on_scan_batch
# Bag replay feeds scans in batches; the batch path must give exactly what on_scan gives.


class WobblyPolicy:
    """Deterministic: tanh of a fixed linear map of the state; NaN near obstacles, raises
    in a band of goal bearings, saturates (actions beyond ±1) elsewhere."""

    def __init__(self, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.w = rng.normal(0.0, 2.0, size=(14, 2)).astype(np.float32)
        self.calls = 0

    def act(self, state: np.ndarray) -> np.ndarray:
        self.calls += 1
        if state[4] < 0.05:
            return np.array([np.nan, 0.0], dtype=np.float32)
        if 0.30 < state[10] < 0.33:
            raise RuntimeError("session died")
        return np.asarray(1.2 * np.tanh(state @ self.w), dtype=np.float32)


def batch_scenario(seed: int, n: int = 300, beams: int = 360) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    stamps = np.cumsum(rng.uniform(0.15, 0.25, n))
    ranges = rng.uniform(0.05, 4.0, (n, beams)).astype(np.float32)
    ranges[rng.random((n, beams)) < 0.2] = np.inf
    ranges[rng.random((n, beams)) < 0.05] = np.nan
    ranges[rng.random(n) < 0.04] = np.nan  # whole scans without a valid beam
    poses = np.column_stack(
        [
            np.cumsum(rng.normal(0.0, 0.05, n)) + 0.5,
            np.cumsum(rng.normal(0.0, 0.05, n)),
            rng.uniform(-math.pi, math.pi, n),
        ]
    )
    near = rng.random(n) < 0.05
    poses[near, :2] = [1.05, 0.45]  # within the goal tolerance of (1.0, 0.5)
    odom_stamps = stamps - rng.uniform(0.0, 0.1, n)
    odom_stamps[rng.random(n) < 0.05] -= 1.0  # stale
    poses[rng.random(n) < 0.3] = np.nan  # no new odometry before this scan
    poses[:4] = np.nan  # none at all yet
    return {"stamps": stamps, "ranges": ranges, "poses": poses, "odom_stamps": odom_stamps}


def run_one_by_one(ctrl: Controller, sc: dict[str, np.ndarray]) -> list:
    results = []
    for i in range(sc["stamps"].size):
        if np.isfinite(sc["poses"][i]).all():
            ctrl.update_odom(*sc["poses"][i], sc["odom_stamps"][i])
        results.append(
            ctrl.on_scan(
                Scan(0.0, 2 * math.pi / 360, 0.12, 3.5, sc["ranges"][i]), float(sc["stamps"][i])
            )
        )
    return results


def run_batches(ctrl: Controller, sc: dict[str, np.ndarray], cuts: list[int]) -> list:
    results = []
    bounds = [0, *cuts, sc["stamps"].size]
    for a, b in itertools.pairwise(bounds):
        batch = ctrl.on_scan_batch(
            sc["ranges"][a:b],
            0.0,
            2 * math.pi / 360,
            0.12,
            3.5,
            sc["stamps"][a:b],
            sc["poses"][a:b],
            sc["odom_stamps"][a:b],
            frame_id="base_scan",
        )
        assert len(batch) == b - a
        results.extend(batch.step(i) for i in range(len(batch)))
    return results


def assert_same_steps(seq: list, bat: list) -> None:
    assert len(seq) == len(bat)
    for i, (s, b) in enumerate(zip(seq, bat, strict=True)):
        where = f"step {i}: {s.state} {s.fault} {s.detail!r} vs {b.state} {b.fault} {b.detail!r}"
        assert (s.state, s.fault, s.detail) == (b.state, b.fault, b.detail), where
        assert np.array_equal(s.stamp_s, b.stamp_s, equal_nan=True), where
        for name in ("action", "wheel_mps", "wheel_radps", "linear_x", "angular_z"):
            assert np.array_equal(getattr(s.command, name), getattr(b.command, name)), where
        assert (s.sectors is None) == (b.sectors is None), where
        if s.sectors is not None:
            assert np.array_equal(s.sectors.distances, b.sectors.distances), where
            assert np.array_equal(s.sectors.blind, b.sectors.blind), where
            assert bool(s.sectors.fault) == bool(b.sectors.fault), where
        for name in ("obs", "raw_action"):
            x, y = getattr(s, name), getattr(b, name)
            assert (x is None) == (y is None), f"{where}: {name}"
            if x is not None:
                assert np.array_equal(x, y), f"{where}: {name} {x} vs {y}"
        assert np.array_equal(s.goal_distance_m, b.goal_distance_m, equal_nan=True), where
        assert (s.inference_s > 0) == (b.inference_s > 0), where


def assert_same_controller_state(a: Controller, b: Controller) -> None:
    assert np.array_equal(a.prev_action, b.prev_action)
    assert (a.pose, a.odom_stamp_s, a.last_scan_s) == (b.pose, b.odom_stamp_s, b.last_scan_s)
    assert (a.rate_warning, a._periods) == (b.rate_warning, b._periods)
    assert a.last_result is not None and b.last_result is not None
    assert_same_steps([a.last_result], [b.last_result])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batch_equals_one_scan_at_a_time(seed: int) -> None:
    sc = batch_scenario(seed)
    seq_ctrl = Controller(WobblyPolicy(seed))
    bat_ctrl = Controller(WobblyPolicy(seed))
    for ctrl in (seq_ctrl, bat_ctrl):
        ctrl.set_goal(1.0, 0.5)
    seq = run_one_by_one(seq_ctrl, sc)
    bat = run_batches(bat_ctrl, sc, cuts=[1, 37, 38, 150, 151 + seed])
    assert_same_steps(seq, bat)
    assert_same_controller_state(seq_ctrl, bat_ctrl)
    kinds = {(s.state, s.fault) for s in seq}  # the scenario reaches every branch
    assert kinds >= {
        (ControllerState.RUNNING, Fault.NONE),
        (ControllerState.GOAL_REACHED, Fault.NONE),
        (ControllerState.FAULT, Fault.NO_ODOM),
        (ControllerState.FAULT, Fault.ODOM_STALE),
        (ControllerState.FAULT, Fault.SCAN_FAULT),
        (ControllerState.FAULT, Fault.POLICY_ERROR),
    }


def test_batch_when_twist_limits_bind() -> None:
    """A profile whose twist limits bind: the previous-action prediction is wrong at times
    and the batch redoes those steps; results stay identical."""
    import dataclasses

    robot = dataclasses.replace(Contract().robot, max_linear_mps=0.1, max_angular_radps=1.0)
    contract = Contract(robot=robot)
    sc = batch_scenario(5)
    seq_ctrl = Controller(WobblyPolicy(5), ControllerConfig(contract=contract))
    bat_policy = WobblyPolicy(5)
    bat_ctrl = Controller(bat_policy, ControllerConfig(contract=contract))
    for ctrl in (seq_ctrl, bat_ctrl):
        ctrl.set_goal(1.0, 0.5)
    seq = run_one_by_one(seq_ctrl, sc)
    bat = run_batches(bat_ctrl, sc, cuts=[100])
    assert_same_steps(seq, bat)
    assert_same_controller_state(seq_ctrl, bat_ctrl)
    assert bat_policy.calls > seq_ctrl.policy.calls  # type: ignore[attr-defined]


def test_batch_falls_back_to_one_by_one() -> None:
    sc = batch_scenario(3, n=40)
    cases: list[dict[str, object]] = [
        {"accel_limit": True},
        {"expected_frame": "laser"},
    ]
    for config in cases:
        seq_ctrl = Controller(WobblyPolicy(3), ControllerConfig(**config))  # type: ignore[arg-type]
        bat_ctrl = Controller(WobblyPolicy(3), ControllerConfig(**config))  # type: ignore[arg-type]
        for ctrl in (seq_ctrl, bat_ctrl):
            ctrl.set_goal(1.0, 0.5)
        seq = run_one_by_one(seq_ctrl, sc)
        bat = run_batches(bat_ctrl, sc, cuts=[20])
        assert_same_steps(seq, bat)
    # Geometry the contract refuses, NaN limits, no beams, no goal: same as one by one.
    ctrl = Controller(WobblyPolicy(0))
    ctrl.set_goal(1.0, 0.0)
    narrow = ctrl.on_scan_batch(
        np.ones((3, 90)),
        -0.4,
        math.radians(0.5),
        0.1,
        3.5,
        [0.0, 0.2, 0.4],
        np.zeros((3, 3)),
        [0.0, 0.2, 0.4],
    )
    assert narrow.faults == [Fault.SCAN_GEOMETRY] * 3 and "no beam falls in" in narrow.details[0]
    invalid = ctrl.on_scan_batch(np.ones((2, 360)), 0.0, 0.0175, math.nan, 3.5, [0.6, 0.8])
    assert invalid.faults == [Fault.SCAN_INVALID] * 2 and not invalid.has_sectors.any()
    empty = ctrl.on_scan_batch(np.ones((2, 0)), 0.0, 0.0175, 0.1, 3.5, [1.0, 1.2])
    assert empty.faults == [Fault.SCAN_INVALID] * 2
    ctrl.clear_goal()
    idle = ctrl.on_scan_batch(np.ones((2, 360)), 0.0, 2 * math.pi / 360, 0.1, 3.5, [1.4, 1.6])
    assert idle.states == [ControllerState.NO_GOAL] * 2
    assert not idle.command.linear_x.any()
    assert len(ctrl.on_scan_batch(np.ones((0, 360)), 0.0, 0.0175, 0.1, 3.5, [])) == 0


# --------------------------------------------------------------------------- the input rule
# Any non-finite or out-of-range number in any field of any input (scan, odometry, goal,
# stamp, parameter) gives a zero command with a named fault: never a running command, never
# an exception. Valid input afterwards resumes normal operation. (Issue 14, defects 1-4.)

HUGE = 10**400  # a Python int beyond the float range: float(HUGE) raises OverflowError
NON_FINITE = [
    pytest.param(v, id=i)
    for v, i in [
        (math.nan, "nan"),
        (math.inf, "inf"),
        (-math.inf, "-inf"),
        (HUGE, "huge"),
        (-HUGE, "-huge"),
    ]
]


def assert_stopped(result: object, fault: Fault) -> None:
    assert result is not None
    assert result.state is ControllerState.FAULT, result  # type: ignore[attr-defined]
    assert result.fault is fault, (result.fault, result.detail)  # type: ignore[attr-defined]
    assert result.detail  # type: ignore[attr-defined]
    command = result.command  # type: ignore[attr-defined]
    assert not np.any(command.wheel_mps) and float(command.linear_x) == 0.0
    assert float(command.angular_z) == 0.0


def assert_resumes(ctrl: Controller, stamp_s: float) -> None:
    ctrl.update_odom(0.0, 0.0, 0.0, stamp_s)
    ok = ctrl.on_scan(lds_scan(), stamp_s)
    assert ok.state is ControllerState.RUNNING and ok.fault is Fault.NONE, (ok.fault, ok.detail)
    assert float(ok.command.linear_x) > 0.0


@pytest.mark.parametrize("range_min", NON_FINITE)
def test_non_finite_range_min_stops(range_min: float) -> None:
    """Defect 1: range_min=+inf was read as 0 and the policy drove at 0.22 m/s."""
    ctrl = running_controller(ConstantPolicy((1.0, 1.0)))
    ranges = np.full(360, 2.0, dtype=np.float32)
    ranges[::7] = -np.inf
    result = ctrl.on_scan(Scan(0.0, 2 * math.pi / 360, range_min, 3.5, ranges), 0.1)
    assert_stopped(result, Fault.SCAN_INVALID)
    assert "range_min" in result.detail
    assert_resumes(ctrl, 0.2)


@pytest.mark.parametrize("field", ["angle_min", "angle_increment", "range_max"])
@pytest.mark.parametrize("value", NON_FINITE)
def test_non_finite_scan_fields_stop(field: str, value: float) -> None:
    ctrl = running_controller(ConstantPolicy((1.0, 1.0)))
    scan = lds_scan()
    setattr(scan, field, value)
    result = ctrl.on_scan(scan, 0.1)
    assert_stopped(result, Fault.SCAN_INVALID)
    assert field in result.detail
    assert_resumes(ctrl, 0.2)


@pytest.mark.parametrize(
    "ranges",
    [
        [None] * 360,  # defect 4: was "no valid frontal beam"
        [1.0] * 359 + [None],
        [HUGE] * 360,  # defect 3: OverflowError
        [1.0] * 359 + [HUGE],
        ["1.0"] * 360,
        np.ones(360, dtype=np.bool_),
        np.ones(360, dtype=np.complex64),
    ],
    ids=["none", "one_none", "huge_int", "one_huge_int", "strings", "bool", "complex"],
)
def test_ranges_that_are_not_numbers_are_scan_invalid(ranges: object) -> None:
    ctrl = running_controller(ConstantPolicy((1.0, 1.0)))
    result = ctrl.on_scan(Scan(0.0, 2 * math.pi / 360, 0.12, 3.5, ranges), 0.1)
    assert_stopped(result, Fault.SCAN_INVALID)
    assert "ranges" in result.detail
    assert_resumes(ctrl, 0.2)


@pytest.mark.parametrize("stamp", NON_FINITE)
def test_non_finite_scan_stamp_faults_and_keeps_the_watchdog(stamp: float) -> None:
    """Defect 2: a NaN/±inf scan stamp skipped the stale-odometry check and, once stored,
    switched the watchdog off for good."""
    ctrl = running_controller(ConstantPolicy((1.0, 1.0)), scan_timeout_s=0.5)
    assert ctrl.on_scan(lds_scan(), 0.1).state is ControllerState.RUNNING
    assert_stopped(ctrl.on_scan(lds_scan(), stamp), Fault.STAMP_INVALID)
    # The watchdog still measures from the last scan with a valid stamp.
    assert ctrl.watchdog(0.3) is None
    assert_stopped(ctrl.watchdog(0.7), Fault.SCAN_TIMEOUT)
    assert_resumes(ctrl, 0.8)


@pytest.mark.parametrize("now", NON_FINITE)
def test_non_finite_watchdog_time_stops(now: float) -> None:
    ctrl = running_controller(ConstantPolicy((1.0, 1.0)))
    ctrl.on_scan(lds_scan(), 0.1)
    assert_stopped(ctrl.watchdog(now), Fault.STAMP_INVALID)
    assert ctrl.watchdog(0.2) is None


def test_scan_stamp_far_in_the_future_cannot_silence_the_watchdog() -> None:
    ctrl = running_controller(ConstantPolicy((1.0, 1.0)), scan_timeout_s=0.5)
    ctrl.on_scan(lds_scan(), 1e300)
    assert_stopped(ctrl.watchdog(1.0), Fault.SCAN_TIMEOUT)


@pytest.mark.parametrize("field", ["x", "y", "yaw", "stamp_s"])
@pytest.mark.parametrize("value", NON_FINITE)
def test_invalid_odometry_stops_until_valid_odometry(field: str, value: float) -> None:
    """Defect 2: update_odom accepted any stamp; NaN/+inf made the odometry never stale."""
    ctrl = running_controller(ConstantPolicy((1.0, 1.0)))
    odom = {"x": 0.0, "y": 0.0, "yaw": 0.0, "stamp_s": 0.1}
    odom[field] = value
    ctrl.update_odom(**odom)  # never raises
    result = ctrl.on_scan(lds_scan(), 0.15)
    assert_stopped(result, Fault.ODOM_INVALID)
    assert field in result.detail
    assert_resumes(ctrl, 0.2)


def test_odometry_stamp_far_ahead_of_the_scan_is_stale() -> None:
    ctrl = running_controller(ConstantPolicy((1.0, 1.0)))
    ctrl.update_odom(0.0, 0.0, 0.0, 1e300)
    assert_stopped(ctrl.on_scan(lds_scan(), 0.1), Fault.ODOM_STALE)


@pytest.mark.parametrize("value", NON_FINITE)
def test_invalid_goal_stops_until_a_valid_goal(value: float) -> None:
    ctrl = running_controller(ConstantPolicy((1.0, 1.0)))
    ctrl.set_goal(value, 0.0)  # never raises
    assert_stopped(ctrl.on_scan(lds_scan(), 0.1), Fault.GOAL_INVALID)
    ctrl.set_goal(2.0, 0.0)
    assert_resumes(ctrl, 0.2)


@pytest.mark.parametrize(
    "config",
    [
        {"goal_tolerance_m": HUGE},
        {"scan_timeout_s": -HUGE},
        {"odom_timeout_s": math.inf},
        {"rate_tolerance": math.nan},
        {"mount_yaw_rad": HUGE},
        {"mount_yaw_rad": math.nan},
        {"goal_tolerance_m": "0.2"},
        {"accel_limit": "yes"},
        {"expected_frame": 3},
    ],
)
def test_bad_parameters_are_named_errors_at_configuration(config: dict[str, object]) -> None:
    """Parameters are checked when the controller is configured: a MaplessRuntimeError naming
    the parameter (never an OverflowError or TypeError), so the node can refuse the change."""
    from mapless.runtime.errors import MaplessRuntimeError

    (name,) = config
    with pytest.raises(MaplessRuntimeError, match=name):
        Controller(ConstantPolicy((1.0, 1.0)), ControllerConfig(**config))  # type: ignore[arg-type]


def test_broken_scan_object_is_scan_invalid_not_an_exception() -> None:
    class Exploding:
        angle_min = 0.0
        angle_increment = 2 * math.pi / 360
        range_min = 0.12
        range_max = 3.5

        @property
        def ranges(self) -> object:
            raise KeyError("driver bug")

    ctrl = running_controller(ConstantPolicy((1.0, 1.0)))
    result = ctrl.on_scan(Exploding(), 0.1)
    assert result.state is ControllerState.FAULT and float(result.command.linear_x) == 0.0
    assert_resumes(ctrl, 0.2)


def test_batch_with_bad_stamps_equals_one_by_one() -> None:
    sc = batch_scenario(7, n=60)
    sc["stamps"][10] = math.nan
    sc["stamps"][20] = math.inf
    sc["odom_stamps"][30] = math.nan
    sc["poses"][30] = [0.5, 0.0, 0.0]
    sc["odom_stamps"][40] = 1e300
    sc["poses"][40] = [0.5, 0.0, 0.0]
    seq_ctrl, bat_ctrl = Controller(WobblyPolicy(7)), Controller(WobblyPolicy(7))
    for ctrl in (seq_ctrl, bat_ctrl):
        ctrl.set_goal(1.0, 0.5)
    seq = run_one_by_one(seq_ctrl, sc)
    bat = run_batches(bat_ctrl, sc, cuts=[15, 35])
    assert_same_steps(seq, bat)
    assert_same_controller_state(seq_ctrl, bat_ctrl)
    faults = {s.fault for s in seq}
    assert {Fault.STAMP_INVALID, Fault.ODOM_INVALID, Fault.ODOM_STALE} <= faults


# --------------------------------------------------------------------------- per-scan path
# on_scan caches everything that depends only on the scan geometry for float32 ranges (numpy,
# rclpy's array.array('f')); every other form takes compute_sectors' general path. Same results.


@pytest.mark.parametrize(
    "geometry",
    [(0.0, 2 * math.pi / 360, 360), (-math.pi, math.pi / 180, 361), (-1.5708, 0.0061359, 512)],
)
def test_cached_per_scan_path_equals_the_general_path(geometry: tuple[float, float, int]) -> None:
    import array

    from mapless.runtime.contract import compute_sectors

    angle_min, inc, n = geometry
    rng = np.random.default_rng(n)
    fast, general = Controller(WobblyPolicy(1)), Controller(WobblyPolicy(1))
    for ctrl in (fast, general):
        ctrl.set_goal(2.0, 1.0)
    for i in range(60):
        r = rng.uniform(0.0, 6.0, n).astype(np.float32)
        r[rng.random(n) < 0.2] = rng.choice([np.nan, np.inf, -np.inf, 0.0, 100.0])
        if i % 10 == 9:
            r[:] = np.nan
        range_min, range_max = [(0.12, 3.5), (0.02, 5.0), (-1.0, 2.0), (4.0, 3.0)][i % 4]
        stamp = 0.2 * (i + 1)
        for ctrl in (fast, general):
            ctrl.update_odom(0.1 * (i % 3), -0.1, 0.3 * i, stamp)
        ranges = r if i % 2 else array.array("f", r.tolist())
        a = fast.on_scan(Scan(angle_min, inc, range_min, range_max, ranges), stamp)
        b = general.on_scan(Scan(angle_min, inc, range_min, range_max, r.tolist()), stamp)
        assert_same_steps([b], [a])
        reference = compute_sectors(Scan(angle_min, inc, range_min, range_max, r.tolist()))
        assert a.sectors is not None
        np.testing.assert_array_equal(a.sectors.distances, reference.distances)
    assert fast._fast is not None  # the cached path was taken
