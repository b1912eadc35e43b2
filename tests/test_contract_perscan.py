"""The controller's per-scan shortcuts give the contract's numbers, exactly.

``OneScanSectors`` (the cached (9, K) beam index with preallocated masks), ``state_from_floats``
(the state from Python floats), ``OneStateWriter`` (the state written into the policy's bound
onnxruntime input), ``command_from_pair`` (the command from two floats) and
``new_step_result`` (a StepResult filled in one dict update) each replace a general function on
the robot's per-scan path; the controller running ``OnnxPolicy`` through its bound buffers
(``single_step_io``) gives what it gives through ``OnnxPolicy.act``. Each is compared here
with the general function on the same machine: on hypothesis scans with every kind of reading
(NaN, ±inf, 0, out of range) and on every scan of the real recordings in ../shared/data/bags.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from conftest import BAGS, require_shared
from hypothesis import given, settings
from hypothesis import strategies as st
from test_contract_properties import same, scans
from test_contract_real_bags import read_scans

from mapless.runtime.assets import POLICY_NAME, asset
from mapless.runtime.contract import (
    Contract,
    OneScanSectors,
    Scan,
    SectorSpec,
    actions_to_commands,
    build_states,
    command_from_pair,
    compute_sectors,
    padded_sector_index,
    reading_limits,
    sector_layout,
    sectors_from_ranges,
    state_from_floats,
)
from mapless.runtime.controller import Controller, ControllerConfig
from mapless.runtime.controller.types import ControllerState, Fault, StepResult, new_step_result
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.onnx_policy import OnnxPolicy
from mapless.runtime.state import OneStateWriter

PROPS = settings(max_examples=100, deadline=None)


def reducer_for(scan: Any, spec: SectorSpec) -> OneScanSectors | None:
    n = len(scan.ranges)
    layout = sector_layout(
        float(scan.angle_min), float(scan.angle_increment), n, float(spec.mount_yaw_rad)
    )
    index = padded_sector_index(layout)
    if index is None:
        return None
    lo, hi, max_r = reading_limits(
        float(scan.range_min), float(scan.range_max), float(spec.max_range_m)
    )
    return OneScanSectors(index, lo, hi, max_r)


@PROPS
@given(scans(min_beams=9))
def test_one_scan_sectors_equal_the_general_path(case: tuple[Scan, SectorSpec]) -> None:
    scan, spec = case
    reduce = reducer_for(scan, spec)
    layout = sector_layout(
        scan.angle_min, scan.angle_increment, len(scan.ranges), spec.mount_yaw_rad
    )
    if reduce is None:
        assert not layout.covered.all()
        return
    r = np.asarray(scan.ranges, dtype=np.float32)
    expected = sectors_from_ranges(r, layout, scan.range_min, scan.range_max, spec.max_range_m)
    got = reduce(r)
    same(got, expected)
    assert type(got.fault) is bool and got.distances.dtype == np.float32
    same(reduce(r), got)  # the reused buffers carry nothing over from one call to the next


@pytest.mark.parametrize("special", [math.nan, math.inf, -math.inf, 0.0, 100.0, 0.05], ids=repr)
def test_one_scan_sectors_on_sectors_of_one_kind(special: float) -> None:
    """Whole sectors of one special reading, mixed with valid ones elsewhere."""
    n, angle_min, inc = 360, 0.0, 2 * math.pi / 360
    spec = SectorSpec(max_range_m=3.5)
    rng = np.random.default_rng(3)
    for range_min, range_max in [(0.12, 3.5), (0.12, 30.0), (4.0, 3.0), (5.0, 8.0)]:
        r = rng.uniform(0.0, 6.0, n).astype(np.float32)
        layout = sector_layout(angle_min, inc, n)
        for k in (0, 4, 8):
            r[layout.sector_of_beam == k] = special
        scan = Scan(angle_min, inc, range_min, range_max, r)
        reduce = reducer_for(scan, spec)
        assert reduce is not None
        same(reduce(r), compute_sectors(scan, spec))


def test_padded_index_rows_are_the_sectors_beams() -> None:
    layout = sector_layout(-math.pi, math.pi / 180, 361)
    index = padded_sector_index(layout)
    assert index is not None and index.shape[0] == 9 and not index.flags.writeable
    for k in range(9):
        assert set(index[k].tolist()) == set(np.flatnonzero(layout.sector_of_beam == k).tolist())
    narrow = sector_layout(0.0, 0.01, 20)  # 11° of scan: most sectors have no beam
    assert padded_sector_index(narrow) is None


@pytest.fixture(params=sorted(BAGS))
def bag_scans(request: pytest.FixtureRequest) -> list[Any]:
    require_shared(BAGS[request.param])
    scans: list[Any] = read_scans(request.param)
    return scans


def test_one_scan_sectors_on_every_real_scan(bag_scans: list[Any]) -> None:
    for spec in (SectorSpec(), SectorSpec(max_range_m=8.0, mount_yaw_rad=0.3)):
        reducers: dict[tuple[float, ...], OneScanSectors | None] = {}
        checked = 0
        for msg in bag_scans:
            key = (msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max)
            if key not in reducers:
                reducers[key] = reducer_for(msg, spec)
            reduce = reducers[key]
            if reduce is None:
                continue
            same(reduce(np.asarray(msg.ranges, dtype=np.float32)), compute_sectors(msg, spec))
            checked += 1
        assert checked == len(bag_scans)  # every recording covers the frontal 180°


finite = st.floats(-50.0, 50.0)


@PROPS
@given(
    st.lists(st.floats(0.0, 10.0, width=32), min_size=9, max_size=9),
    st.tuples(finite, finite, st.floats(-10.0, 10.0)),
    st.tuples(finite, finite),
    st.tuples(st.floats(-1.5, 1.5) | st.just(math.nan), st.floats(-1.5, 1.5)),
)
def test_state_from_floats_equals_build_states(
    sectors: list[float],
    pose: tuple[float, float, float],
    goal: tuple[float, float],
    prev: tuple[float, float],
) -> None:
    contract = Contract()
    s32 = np.asarray(sectors, dtype=np.float32)
    expected = build_states(s32[None], [pose], [goal], [prev], contract)[0]
    got = state_from_floats(s32.tolist(), *pose, *goal, *prev, contract)
    np.testing.assert_array_equal(got, expected)  # the same machine: the same operations
    distance = float(np.hypot(goal[0] - pose[0], goal[1] - pose[1]))
    again = state_from_floats(s32.tolist(), *pose, *goal, *prev, contract, distance=distance)
    np.testing.assert_array_equal(again, expected)


@PROPS
@given(
    st.lists(st.floats(0.0, 10.0, width=32), min_size=9, max_size=9),
    st.tuples(finite, finite, st.floats(-10.0, 10.0)),
    st.tuples(finite, finite),
    st.tuples(st.floats(-1.5, 1.5) | st.just(math.nan), st.floats(-1.5, 1.5)),
    st.sampled_from([3.5, 3.3, 8.0]),  # 3.3 is not a float32 number: the Python loop
)
def test_one_state_writer_equals_build_states(
    sectors: list[float],
    pose: tuple[float, float, float],
    goal: tuple[float, float],
    prev: tuple[float, float],
    max_range: float,
) -> None:
    contract = Contract(max_range_m=max_range)
    # sector distances lie in [0, max_range] (float32), as compute_sectors gives them
    s32 = np.minimum(np.asarray(sectors, dtype=np.float32), np.float32(max_range))
    expected = build_states(s32[None], [pose], [goal], [prev], contract)[0]
    row = np.full(14, np.nan, dtype=np.float32)
    distance = float(np.hypot(goal[0] - pose[0], goal[1] - pose[1]))
    OneStateWriter(contract, row).write(s32, *pose, *goal, *prev, distance)
    np.testing.assert_array_equal(row, expected)


def test_one_state_writer_refuses_what_state_from_floats_refuses() -> None:
    row = np.zeros(14, dtype=np.float32)
    writer = OneStateWriter(Contract(), row)
    s32 = np.ones(9, dtype=np.float32)
    with pytest.raises(MaplessRuntimeError, match="state is not finite"):
        writer.write(s32, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, math.nan)
    with pytest.raises(MaplessRuntimeError, match="state is not finite"):
        state_from_floats(s32.tolist(), 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, Contract(), math.nan)
    with pytest.raises(MaplessRuntimeError, match=r"\(14,\) float32"):
        OneStateWriter(Contract(), np.zeros(14, dtype=np.float64))


class ActOnly:
    """The same policy seen only through ``act`` (no ``single_step_io``)."""

    def __init__(self, policy: OnnxPolicy) -> None:
        self.policy = policy

    def act(self, state: np.ndarray) -> np.ndarray:
        return self.policy.act(state)


def test_controller_bound_onnx_path_equals_act() -> None:
    """The controller running OnnxPolicy on its bound buffers gives, field by field and bit
    for bit, what the same policy gives through act(); every result keeps its own arrays."""
    from mapless.bench.latency_measure import make_scans

    policy = OnnxPolicy(asset(POLICY_NAME))
    fast, slow = Controller(policy, ControllerConfig()), Controller(ActOnly(policy))
    scans = make_scans(360, count=16)
    results = []
    for ctrl in (fast, slow):
        ctrl.set_goal(3.0, 2.0)
        got = []
        for j in range(48):
            stamp = 0.2 * (j + 1)
            ctrl.update_odom(0.05 * (j % 7), -0.03 * (j % 5), 0.2 * (j % 11), stamp)
            got.append(ctrl.on_scan(scans[j % len(scans)], stamp))
        results.append(got)
    assert fast._bound_run is not None and slow._bound_run is None
    for a, b in zip(*results, strict=True):
        assert a.state is b.state is ControllerState.RUNNING and a.fault is b.fault
        for name in ("obs", "raw_action"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        for name in ("action", "wheel_mps", "wheel_radps", "linear_x", "angular_z"):
            np.testing.assert_array_equal(getattr(a.command, name), getattr(b.command, name))
    first = results[0]
    assert len({id(r.obs) for r in first}) == len({id(r.raw_action) for r in first}) == 48
    assert not np.array_equal(first[0].obs, first[1].obs)  # not views of one buffer


@PROPS
@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True))
def test_command_from_pair_equals_the_array_path(left: float, right: float) -> None:
    robot = Contract().robot
    got = command_from_pair(left, right, robot)
    batch = actions_to_commands(np.array([[left, right], [0.0, 0.0]]), robot)
    for name in ("action", "wheel_mps", "wheel_radps", "linear_x", "angular_z"):
        np.testing.assert_array_equal(getattr(got, name), getattr(batch, name)[0])
    assert type(got.linear_x) is np.float64 and got.action.shape == (2,)


def test_new_step_result_is_the_dataclass() -> None:
    command = command_from_pair(0.5, -0.25, Contract().robot)
    args = (command, ControllerState.RUNNING, Fault.NONE, "", 1.5)
    extra = {"obs": np.zeros(14, np.float32), "goal_distance_m": 2.0, "inference_s": 1e-5}
    fast, slow = new_step_result(*args, **extra), StepResult(*args, **extra)  # type: ignore[arg-type]
    assert type(fast) is StepResult
    for field in dataclasses.fields(StepResult):
        assert getattr(fast, field.name) is getattr(slow, field.name), field.name
    assert set(vars(fast)) == {f.name for f in dataclasses.fields(StepResult)}
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.detail = "changed"  # type: ignore[misc]
    defaults = new_step_result(*args)
    assert defaults.sectors is None and math.isnan(defaults.goal_distance_m)
