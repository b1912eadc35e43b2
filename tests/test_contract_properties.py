"""Property tests (hypothesis) for the contract: sectors, state, commands, fingerprint, profiles."""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import numpy as np
import pytest
from contract_reference import reference_sectors
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from mapless.runtime import (
    MaplessRuntimeError,
    RobotProfile,
    Scan,
    SectorSpec,
    actions_to_commands,
    build_state,
    build_states,
    compute_sectors,
    compute_sectors_batch,
    load_profile,
)
from mapless.runtime.contract import (
    CONTRACT_VERSION,
    STATE_LAYOUT,
    Contract,
    goal_in_robot_frame,
)

PROPS = settings(max_examples=100, deadline=None)
BURGER = load_profile("turtlebot3_burger")
WAFFLE = load_profile("turtlebot3_waffle_pi")

# ----------------------------------------------------------------------------- strategies

# Readings as a LaserScan carries them (float32): any float32 incl. ±inf, NaN, 0 and negatives,
# weighted towards the interesting region around the sensor limits.
readings = st.one_of(
    st.floats(-1.0, 12.0, width=32),
    st.sampled_from([math.inf, -math.inf, math.nan, 0.0, -0.0]),
    st.floats(width=32),
)


@st.composite
def scans(draw: st.DrawFn, min_beams: int = 1, max_beams: int = 400) -> tuple[Scan, SectorSpec]:
    n = draw(st.integers(min_beams, max_beams))
    angle_min = float(np.float32(draw(st.floats(-2 * math.pi, 2 * math.pi))))
    magnitude = float(np.float32(draw(st.floats(1e-3, 2 * math.pi / max(n - 1, 1) + 0.05))))
    increment = magnitude if draw(st.booleans()) else -magnitude
    range_min = float(np.float32(draw(st.floats(0.0, 1.0))))
    range_max = float(np.float32(draw(st.floats(0.5, 30.0))))
    ranges = np.asarray(draw(st.lists(readings, min_size=n, max_size=n)), dtype=np.float32)
    spec = SectorSpec(
        max_range_m=float(np.float32(draw(st.floats(0.5, 10.0)))),
        mount_yaw_rad=draw(st.floats(-math.pi, math.pi)),
    )
    return Scan(angle_min, increment, range_min, range_max, ranges), spec


def reference(scan: Scan, spec: SectorSpec, ranges: Any = None) -> tuple[Any, Any, bool]:
    return reference_sectors(
        scan.angle_min,
        scan.angle_increment,
        scan.range_min,
        scan.range_max,
        scan.ranges if ranges is None else ranges,
        spec.max_range_m,
        spec.mount_yaw_rad,
    )


def same(a: Any, b: Any) -> None:
    np.testing.assert_array_equal(a.distances, b.distances)
    np.testing.assert_array_equal(a.blind, b.blind)
    assert bool(np.all(a.fault == b.fault))


# ----------------------------------------------------------------------------- sectors


@PROPS
@given(scans())
def test_sectors_finite_float32_in_range(case: tuple[Scan, SectorSpec]) -> None:
    scan, spec = case
    out = compute_sectors(scan, spec)
    d = out.distances
    assert d.dtype == np.float32 and d.shape == (9,)
    assert np.isfinite(d).all()
    assert (d >= 0).all() and (d <= np.float32(spec.max_range_m)).all()
    assert (d[out.blind] == np.float32(spec.max_range_m)).all()
    assert out.fault == bool(out.blind.all())


@PROPS
@given(scans())
def test_sectors_match_per_beam_reference(case: tuple[Scan, SectorSpec]) -> None:
    scan, spec = case
    out = compute_sectors(scan, spec)
    distances, blind, fault = reference(scan, spec)
    np.testing.assert_array_equal(out.distances, np.asarray(distances, dtype=np.float32))
    assert out.blind.tolist() == blind
    assert out.fault == fault


@PROPS
@given(scans(min_beams=2))
def test_reversed_scan_gives_same_sectors(case: tuple[Scan, SectorSpec]) -> None:
    """The same beams listed in reverse order (a clockwise scan from the last beam)."""
    scan, spec = case
    n = len(scan.ranges)
    last = scan.angle_min + (n - 1) * scan.angle_increment
    reversed_scan = dataclasses.replace(
        scan, angle_min=last, angle_increment=-scan.angle_increment, ranges=scan.ranges[::-1]
    )
    same(compute_sectors(scan, spec), compute_sectors(reversed_scan, spec))


@PROPS
@given(scans(), st.integers(-3, 3))
def test_full_turns_do_not_matter(case: tuple[Scan, SectorSpec], turns: int) -> None:
    scan, spec = case
    turned = dataclasses.replace(scan, angle_min=scan.angle_min + turns * 2 * math.pi)
    same(compute_sectors(scan, spec), compute_sectors(turned, spec))


@PROPS
@given(st.integers(8, 720), st.data())
def test_rotating_a_full_circle_scan_gives_same_sectors(n: int, data: st.DataObject) -> None:
    """A 360° scan started at another beam (ranges rolled, angle_min shifted to match)."""
    increment = 2 * math.pi / n
    angle_min = data.draw(st.floats(-math.pi, math.pi))
    shift = data.draw(st.integers(0, n - 1))
    ranges = np.asarray(data.draw(st.lists(readings, min_size=n, max_size=n)), np.float32)
    scan = Scan(angle_min, increment, 0.05, 8.0, ranges)
    rolled = Scan(angle_min + shift * increment, increment, 0.05, 8.0, np.roll(ranges, -shift))
    same(compute_sectors(scan), compute_sectors(rolled))


@PROPS
@given(scans(), st.integers(1, 6))
def test_batch_equals_single_row_by_row(case: tuple[Scan, SectorSpec], rows: int) -> None:
    scan, spec = case
    rng = np.random.default_rng(rows)
    batch = np.stack([rng.permutation(scan.ranges) for _ in range(rows)])
    out = compute_sectors_batch(
        batch, scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max, spec
    )
    assert out.distances.shape == (rows, 9) and out.distances.dtype == np.float32
    for i in range(rows):
        single = compute_sectors(dataclasses.replace(scan, ranges=batch[i]), spec)
        np.testing.assert_array_equal(out.distances[i], single.distances)
        np.testing.assert_array_equal(out.blind[i], single.blind)
        assert bool(out.fault[i]) == single.fault


@st.composite
def invalid_reading(draw: st.DrawFn, range_min: float, range_max: float) -> float:
    big = float(np.float32(1e30))
    options = [st.just(math.nan), st.floats(-big, float(np.float32(-1e-6)), width=32)]
    if range_min > 0:
        options.append(st.just(0.0))
        options.append(st.floats(0.0, range_min, exclude_max=True, width=32))
    options.append(st.floats(range_max, big, exclude_min=True, width=32))
    options.append(st.just(1e39))  # does not fit float32: still invalid, not "no return"
    return draw(st.one_of(options))


@PROPS
@given(scans(), st.data())
def test_adding_an_invalid_beam_changes_nothing(
    case: tuple[Scan, SectorSpec], data: st.DataObject
) -> None:
    scan, spec = case
    bad = data.draw(invalid_reading(scan.range_min, scan.range_max))
    at_end = data.draw(st.booleans())
    if at_end:
        ranges = np.append(scan.ranges.astype(np.float64), bad)
        longer = dataclasses.replace(scan, ranges=ranges)
    else:  # prepend: the new beam sits one step before angle_min
        ranges = np.insert(scan.ranges.astype(np.float64), 0, bad)
        longer = dataclasses.replace(
            scan, angle_min=scan.angle_min - scan.angle_increment, ranges=ranges
        )
    same(compute_sectors(scan, spec), compute_sectors(longer, spec))


@PROPS
@given(scans(), st.data())
def test_decreasing_a_reading_never_increases_a_sector(
    case: tuple[Scan, SectorSpec], data: st.DataObject
) -> None:
    scan, spec = case
    r = scan.ranges
    lo, hi = np.float32(scan.range_min), np.float32(scan.range_max)
    valid = np.flatnonzero(((r >= lo) & (r <= hi)) | np.isposinf(r))
    assume(valid.size > 0)
    j = int(data.draw(st.sampled_from(valid.tolist())))
    top = min(float(r[j]), float(hi)) + 0.0  # -0.0 -> 0.0
    assume(top >= float(lo))
    new = data.draw(st.one_of(st.floats(float(lo), top, width=32), st.just(-math.inf)))
    ranges = r.copy()
    ranges[j] = new
    before = compute_sectors(scan, spec)
    after = compute_sectors(dataclasses.replace(scan, ranges=ranges), spec)
    assert (after.distances <= before.distances).all()
    assert (after.blind <= before.blind).all()  # a valid beam can only remove blindness


# ----------------------------------------------------------------------------- commands

positive = st.floats(0.01, 5.0)


@st.composite
def profiles(draw: st.DrawFn) -> RobotProfile:
    if draw(st.booleans()):
        return draw(st.sampled_from([BURGER, WAFFLE]))
    return RobotProfile(
        name="random",
        wheel_radius_m=draw(positive),
        wheel_separation_m=draw(positive),
        max_linear_mps=draw(positive),
        max_angular_radps=draw(positive),
        max_wheel_speed_mps=draw(positive),
        max_wheel_accel_mps2=draw(positive),
        footprint_radius_m=draw(positive),
    )


any_action = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1.5, 1.5),
    st.sampled_from([math.nan, math.inf, -math.inf, 1.0, -1.0, 0.0]),
)


@PROPS
@given(profiles(), st.lists(st.tuples(any_action, any_action), min_size=1, max_size=16))
@example(  # hypothesis found it: a denormal action whose speeds round to -0.0 vs -5e-324
    RobotProfile(
        name="random",
        wheel_radius_m=1.0,
        wheel_separation_m=0.921875,
        max_linear_mps=1.0,
        max_angular_radps=1.0,
        max_wheel_speed_mps=2.5,
        max_wheel_accel_mps2=1.0,
        footprint_radius_m=1.0,
        footprint=(),
    ),
    [(0.0, 2.2250738585e-313)],
)
def test_commands_finite_limited_consistent(robot: RobotProfile, actions: list[Any]) -> None:
    a = np.asarray(actions, dtype=np.float64)
    cmd = actions_to_commands(a, robot)
    eps = 1e-9
    for arr in (cmd.action, cmd.wheel_mps, cmd.wheel_radps, cmd.linear_x, cmd.angular_z):
        assert np.isfinite(arr).all()
    assert cmd.wheel_mps.shape == a.shape and cmd.linear_x.shape == a.shape[:1]
    assert (np.abs(cmd.action) <= 1 + eps).all()
    assert (np.abs(cmd.wheel_mps) <= robot.max_wheel_speed_mps * (1 + eps)).all()
    assert (np.abs(cmd.linear_x) <= robot.max_linear_mps * (1 + eps)).all()
    assert (np.abs(cmd.angular_z) <= robot.max_angular_radps * (1 + eps)).all()
    # Kinematic consistency: every field describes the same motion.
    # atol: a denormal action (hypothesis found 2.2e-313) may come out as -0.0 instead of
    # -5e-324; 1e-12 m/s is far below any speed a wheel can be commanded.
    np.testing.assert_allclose(cmd.wheel_radps, cmd.wheel_mps / robot.wheel_radius_m, atol=1e-12)
    np.testing.assert_allclose(cmd.linear_x, cmd.wheel_mps.mean(axis=-1), atol=1e-12)
    np.testing.assert_allclose(
        cmd.angular_z,
        (cmd.wheel_mps[:, 1] - cmd.wheel_mps[:, 0]) / robot.wheel_separation_m,
        atol=1e-12,
    )
    np.testing.assert_allclose(cmd.action * robot.max_wheel_speed_mps, cmd.wheel_mps, atol=1e-12)
    # NaN means stop for that wheel: it is commanded like 0.
    zeroed = np.where(np.isnan(a), 0.0, a)
    np.testing.assert_array_equal(actions_to_commands(zeroed, robot).wheel_mps, cmd.wheel_mps)


@PROPS
@given(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_burger_commands_within_limits_are_exact(left: float, right: float) -> None:
    """Burger: full wheel speed = max linear 0.22 m/s and 0.44/0.16 = 2.75 < 2.84 rad/s, so
    nothing is ever clipped: wheels = action · 0.22 m/s exactly."""
    cmd = actions_to_commands([left, right], BURGER)
    np.testing.assert_allclose(cmd.wheel_mps, [0.22 * left, 0.22 * right], atol=1e-15)
    np.testing.assert_allclose(
        cmd.wheel_radps, [0.22 * left / 0.033, 0.22 * right / 0.033], atol=1e-12
    )
    np.testing.assert_allclose(cmd.linear_x, 0.11 * (left + right), atol=1e-15)
    np.testing.assert_allclose(cmd.angular_z, 0.22 * (right - left) / 0.160, atol=1e-12)


def test_command_golden_values() -> None:
    forward = actions_to_commands([1.0, 1.0], BURGER)
    assert forward.linear_x == pytest.approx(0.22) and forward.angular_z == pytest.approx(0.0)
    assert forward.wheel_radps.tolist() == pytest.approx([0.22 / 0.033] * 2)  # 6.667 rad/s
    spin_left = actions_to_commands([-1.0, 1.0], BURGER)  # right wheel forward: CCW, ω > 0
    assert spin_left.angular_z == pytest.approx(2.75) and spin_left.linear_x == pytest.approx(0)
    # Waffle Pi: spinning at full wheel speed would be 0.52/0.287 = 1.812 rad/s (< 1.82).
    assert actions_to_commands([1.0, -1.0], WAFFLE).angular_z == pytest.approx(-0.52 / 0.287)
    # A profile whose twist limits bind: the twist is clipped and the wheels recomputed.
    slow = dataclasses.replace(BURGER, max_linear_mps=0.1, max_angular_radps=1.0)
    cmd = actions_to_commands([1.0, 0.5], slow)  # v = 0.165 -> 0.1; ω = 0.6875 -> 0.6875
    assert cmd.linear_x == pytest.approx(0.1)
    assert cmd.angular_z == pytest.approx(-0.6875)
    assert cmd.wheel_mps.tolist() == pytest.approx([0.1 + 0.055, 0.1 - 0.055])


def test_command_errors() -> None:
    with pytest.raises(MaplessRuntimeError, match="last dimension 2"):
        actions_to_commands([1.0, 2.0, 3.0], BURGER)
    with pytest.raises(MaplessRuntimeError, match="actions must be numbers"):
        actions_to_commands(["left", "right"], BURGER)


# ----------------------------------------------------------------------------- state

finite = st.floats(-50.0, 50.0)


@PROPS
@given(
    st.lists(st.one_of(st.floats(0.0, 100.0), st.just(math.inf)), min_size=9, max_size=9),
    st.tuples(finite, finite, st.floats(-20.0, 20.0)),
    st.tuples(finite, finite),
    st.tuples(any_action, any_action),
    st.sampled_from([BURGER, WAFFLE]),
)
def test_state_within_bounds(
    sectors: list[float], pose: Any, goal: Any, prev: Any, robot: RobotProfile
) -> None:
    contract = Contract(robot=robot)
    state = build_state(sectors, pose, goal, prev, contract)
    low, high = contract.state_bounds()
    assert state.dtype == np.float32 and state.shape == (len(STATE_LAYOUT),) == (14,)
    assert np.isfinite(state).all()
    assert (state >= low).all() and (state <= high).all()
    expected = np.clip(np.asarray(sectors) / contract.max_range_m, 0, 1)
    np.testing.assert_allclose(state[:9], expected, rtol=1e-6, atol=1e-30)
    distance = math.hypot(goal[0] - pose[0], goal[1] - pose[1])
    assert state[9] == pytest.approx(min(distance / 5.0, 1.0), abs=1e-6)
    assert state[10] ** 2 + state[11] ** 2 == pytest.approx(1.0, abs=1e-5)


@PROPS
@given(
    st.tuples(finite, finite, st.floats(-10.0, 10.0)),
    st.floats(0.05, 20.0),
    st.floats(-math.pi + 1e-3, math.pi - 1e-3),
)
def test_goal_bearing_sign_convention(pose: Any, distance: float, rel: float) -> None:
    """A goal placed at relative bearing rel (CCW > 0, REP 103) is reported at rel."""
    x, y, yaw = pose
    goal = (x + distance * math.cos(yaw + rel), y + distance * math.sin(yaw + rel))
    d, b = goal_in_robot_frame(pose, goal)
    assert float(d) == pytest.approx(distance, rel=1e-6, abs=1e-9)
    assert float(b) == pytest.approx(rel, abs=1e-6)
    state = build_state(np.ones(9), pose, goal, (0.0, 0.0), Contract())
    if abs(rel) > 1e-3:
        assert np.sign(state[10]) == np.sign(rel)  # left of the robot => sin(bearing) > 0
    assert state[11] == pytest.approx(math.cos(rel), abs=1e-5)


@pytest.mark.parametrize(
    ("pose", "goal", "bearing"),
    [
        ((0, 0, 0), (0, 1), math.pi / 2),  # facing +x, goal on +y: left
        ((0, 0, 0), (0, -1), -math.pi / 2),  # right
        ((0, 0, 0), (2, 0), 0.0),  # ahead
        ((0, 0, math.pi / 2), (-1, 0), math.pi / 2),  # facing +y, goal on -x: left
        ((1, 1, math.pi), (2, 1), -math.pi),  # behind wraps to -π ([-π, π))
    ],
)
def test_goal_bearing_examples(pose: Any, goal: Any, bearing: float) -> None:
    _, b = goal_in_robot_frame(pose, goal)
    assert float(b) == pytest.approx(bearing, abs=1e-12)


def test_state_errors() -> None:
    contract = Contract()
    with pytest.raises(MaplessRuntimeError, match="sectors must be"):
        build_states(
            np.ones((1, 8)), np.zeros((1, 3)), np.zeros((1, 2)), np.zeros((1, 2)), contract
        )
    with pytest.raises(MaplessRuntimeError, match="prev_actions"):
        build_states(
            np.ones((2, 9)), np.zeros((2, 3)), np.zeros((2, 2)), np.zeros((1, 2)), contract
        )
    with pytest.raises(MaplessRuntimeError, match="not finite"):
        build_state(np.ones(9), (math.nan, 0, 0), (1, 1), (0, 0), contract)


# ----------------------------------------------------------------------------- fingerprint

CONTRACT_FIELDS = ["max_range_m", "goal_distance_scale_m", "control_period_s"]
ROBOT_FLOATS = [
    "wheel_radius_m",
    "wheel_separation_m",
    "max_linear_mps",
    "max_angular_radps",
    "max_wheel_speed_mps",
    "max_wheel_accel_mps2",
    "footprint_radius_m",
]


def _changed(contract: Contract, field: str, factor: float) -> tuple[Contract, str]:
    if field in CONTRACT_FIELDS:
        value = getattr(contract, field) * factor
        return dataclasses.replace(contract, **{field: value}), field
    if field == "name":
        robot = dataclasses.replace(contract.robot, name=contract.robot.name + "_x")
    elif field == "footprint":
        footprint = tuple((x * factor, y) for x, y in contract.robot.footprint)
        robot = dataclasses.replace(contract.robot, footprint=footprint)
    else:
        robot = dataclasses.replace(
            contract.robot, **{field: getattr(contract.robot, field) * factor}
        )
    return dataclasses.replace(contract, robot=robot), f"robot.{field}"


@PROPS
@given(
    st.sampled_from([BURGER, WAFFLE]),
    st.sampled_from([*CONTRACT_FIELDS, *ROBOT_FLOATS, "name", "footprint"]),
    st.floats(0.5, 2.0).filter(lambda f: abs(f - 1.0) > 1e-6),
)
def test_fingerprint_changes_with_every_parameter(
    robot: RobotProfile, field: str, factor: float
) -> None:
    base = Contract(robot=robot)
    other, name = _changed(base, field, factor)
    assert other.fingerprint != base.fingerprint
    with pytest.raises(MaplessRuntimeError) as info:
        base.check_matches(other.to_dict(), other.fingerprint, "policy.onnx")
    message = str(info.value)
    assert "policy.onnx" in message and name in message
    assert other.fingerprint in message and base.fingerprint in message
    # Only the changed parameter is named.
    differences = message.split("Differences (artifact vs runtime): ")[1].split("; ")
    assert len(differences) == 1 and differences[0].startswith(name + ":")


def test_every_parameter_is_covered_by_the_fingerprint_test() -> None:
    robot_fields = {f.name for f in dataclasses.fields(RobotProfile)}
    assert robot_fields == {*ROBOT_FLOATS, "name", "footprint"}
    contract_fields = {f.name for f in dataclasses.fields(Contract)}
    # the opt-in variants' fingerprints are tested in tests/test_contract_variants.py
    assert contract_fields == {*CONTRACT_FIELDS, "robot", "clearance", "history", "recurrent"}


@PROPS
@given(
    st.sampled_from([BURGER, WAFFLE]),
    st.floats(0.5, 20.0),
    st.floats(0.5, 20.0),
    st.floats(0.01, 1.0),
    st.floats(-math.pi, math.pi),
)
def test_fingerprint_round_trips_and_ignores_mount_yaw(
    robot: RobotProfile, max_range: float, scale: float, period: float, yaw: float
) -> None:
    contract = Contract(max_range, scale, period, robot)
    stored = json.loads(json.dumps(contract.to_dict()))  # as an artifact stores it
    again = Contract.from_dict(stored)
    assert again.fingerprint == contract.fingerprint
    contract.check_matches(stored, contract.fingerprint, "checkpoint")  # no error
    spec = contract.sector_spec(mount_yaw_rad=yaw)
    assert spec.mount_yaw_rad == yaw and spec.max_range_m == max_range
    assert "mount_yaw" not in json.dumps(contract.to_dict())


def test_fingerprint_is_stable_and_int_equals_float() -> None:
    base = Contract()
    assert base.fingerprint == Contract().fingerprint and len(base.fingerprint) == 16
    as_int = dataclasses.replace(base, robot=dataclasses.replace(BURGER, footprint_radius_m=1))
    as_float = dataclasses.replace(base, robot=dataclasses.replace(BURGER, footprint_radius_m=1.0))
    assert as_int.fingerprint == as_float.fingerprint
    assert Contract.from_dict(as_int.to_dict()).fingerprint == as_int.fingerprint


def test_tampered_fingerprint_and_version_are_refused() -> None:
    base = Contract()
    with pytest.raises(MaplessRuntimeError, match="edited or is corrupt"):
        base.check_matches(base.to_dict(), "0" * 16, "policy.onnx")
    old = {**base.to_dict(), "contract_version": "0.9"}
    with pytest.raises(MaplessRuntimeError, match=f"version '0.9'.*{CONTRACT_VERSION}"):
        Contract.from_dict(old)


# ----------------------------------------------------------------------------- profiles


def test_shipped_profiles_match_published_turtlebot3_numbers() -> None:
    assert BURGER.name == "turtlebot3_burger"
    assert BURGER.wheel_radius_m == 0.033
    assert BURGER.wheel_separation_m == 0.160
    assert BURGER.max_linear_mps == 0.22
    assert BURGER.max_angular_radps == 2.84
    assert WAFFLE.name == "turtlebot3_waffle_pi"
    assert WAFFLE.wheel_radius_m == 0.033
    assert WAFFLE.wheel_separation_m == 0.287
    assert WAFFLE.max_linear_mps == 0.26
    assert WAFFLE.max_angular_radps == 1.82
    for robot in (BURGER, WAFFLE):
        # Full wheel speed is the published top speed, and spinning in place at full wheel
        # speed stays within the published yaw-rate limit.
        assert robot.max_wheel_speed_mps == robot.max_linear_mps
        assert 2 * robot.max_wheel_speed_mps / robot.wheel_separation_m <= robot.max_angular_radps
        assert len(robot.footprint) >= 3
    assert Contract.for_profile("turtlebot3_waffle_pi").robot == WAFFLE
    assert Contract().robot == BURGER


def test_profile_from_path_and_errors(tmp_path: Any) -> None:
    good = tmp_path / "mine.toml"
    text = "\n".join(
        f"{k} = {json.dumps(v)}" for k, v in {**BURGER.to_dict(), "name": "mine"}.items()
    )
    good.write_text(text)
    assert load_profile(good) == dataclasses.replace(BURGER, name="mine")
    assert load_profile(str(good)).name == "mine"
    with pytest.raises(MaplessRuntimeError, match="unknown robot profile 'nope'"):
        load_profile("nope")
    with pytest.raises(MaplessRuntimeError, match="does not exist"):
        load_profile(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("name = 'x'\nwheel_radius_m = 0.03\n")
    with pytest.raises(MaplessRuntimeError, match=r"missing fields.*wheel_separation_m"):
        load_profile(broken)
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("wheel_radius_m = 0.033", "wheel_radius_m = -1.0"))
    with pytest.raises(MaplessRuntimeError, match="wheel_radius_m must be a finite number > 0"):
        load_profile(bad)


def test_scaled_profile() -> None:
    half = BURGER.scaled(0.5)
    assert half.wheel_radius_m == pytest.approx(0.0165)
    assert half.max_linear_mps == pytest.approx(0.11)
    assert half.max_angular_radps == BURGER.max_angular_radps
    assert Contract(robot=half).fingerprint != Contract().fingerprint


# ----------------------------------------------------------------------------- one == many


@PROPS
@given(profiles(), st.lists(st.tuples(any_action, any_action), min_size=1, max_size=8))
def test_one_action_equals_its_batch_row(robot: RobotProfile, actions: list[Any]) -> None:
    """The per-scan one-action path gives exactly the batched result (the same motion)."""
    batch = actions_to_commands(np.asarray(actions, dtype=np.float64), robot)
    for i, action in enumerate(actions):
        one = actions_to_commands(np.asarray(action, dtype=np.float64), robot)
        for name in ("action", "wheel_mps", "wheel_radps", "linear_x", "angular_z"):
            np.testing.assert_array_equal(getattr(one, name), getattr(batch, name)[i], name)
        assert one.wheel_mps.shape == (2,) and np.shape(one.linear_x) == ()


@PROPS
@given(
    st.lists(
        st.lists(st.one_of(st.floats(0.0, 100.0), st.just(math.inf)), min_size=9, max_size=9),
        min_size=1,
        max_size=5,
    ),
    st.data(),
)
def test_one_state_equals_its_batch_row(sectors: list[list[float]], data: st.DataObject) -> None:
    n = len(sectors)
    pose = st.tuples(finite, finite, st.floats(-20.0, 20.0))
    poses = data.draw(st.lists(pose, min_size=n, max_size=n))
    goals = data.draw(st.lists(st.tuples(finite, finite), min_size=n, max_size=n))
    prevs = data.draw(st.lists(st.tuples(any_action, any_action), min_size=n, max_size=n))
    contract = Contract()
    batch = build_states(sectors, poses, goals, prevs, contract)
    for i in range(n):
        one = build_state(np.asarray(sectors[i]), poses[i], goals[i], prevs[i], contract)
        np.testing.assert_array_equal(one, batch[i])


@given(
    st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=2, max_size=2),
    st.sampled_from(["turtlebot3_burger", "turtlebot3_waffle_pi"]),
)
def test_wheel_radps_inverts_the_commands_wheels(action: list[float], name: str) -> None:
    from mapless.runtime.contract import wheel_radps_to_actions

    robot = load_profile(name)
    command = actions_to_commands(np.asarray(action), robot)
    back = wheel_radps_to_actions(command.wheel_radps, robot)
    np.testing.assert_allclose(back, command.action, atol=1e-12)
