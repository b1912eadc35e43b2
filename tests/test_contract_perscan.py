"""The controller's per-scan shortcuts give the contract's numbers, exactly.

``OneScanSectors`` (the cached (9, K) beam index with preallocated masks), ``state_from_floats``
(the state from Python floats), ``command_from_pair`` (the command from two floats) and
``new_step_result`` (a StepResult filled in one dict update) each replace a general function on
the robot's per-scan path. Each is compared here with the general function on the same machine:
on hypothesis scans with every kind of reading (NaN, ±inf, 0, out of range) and on every scan
of the real recordings in ../shared/data/bags.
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
from mapless.runtime.controller.types import ControllerState, Fault, StepResult, new_step_result

PROPS = settings(max_examples=150, deadline=None)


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
