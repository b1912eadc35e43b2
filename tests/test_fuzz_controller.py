"""The controller's safety properties over its whole input space (hypothesis).

Scan fields, range containers (list, tuple, numpy, array.array, memoryview, None, nested,
huge ints, strings), odometry and goal streams and stamps (NaN, ±inf, huge, backwards) are
drawn by hypothesis; the properties are those of tests/fuzz_controller.py, which ``make fuzz``
runs for 10^6 cases on mutated real scans. Budget: under a minute on two loaded cores.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from conftest import BAGS, require_shared
from fuzz_controller import (
    BAD_NUMBERS,
    CONTAINERS,
    HUGE,
    ODD_NUMBERS,
    READINGS,
    Violation,
    check_batch,
    check_recovery,
    fuzz,
    run_events,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mapless.runtime import Scan

# Geometries of real scanners: LDS-01 (0..2π), Neato (−π..π), Hokuyo 180°, and a narrow one
# that cannot cover the frontal field.
GEOMETRIES = [
    (0.0, 2 * math.pi / 360, 360, 0.12, 3.5),
    (-math.pi, math.pi / 180, 361, 0.02, 5.0),
    (-1.5708, 0.0061359, 512, 0.02, 5.6),
    (-0.5, 0.01, 100, 0.1, 4.0),
]
SETTINGS = dict(
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

bad_number = st.sampled_from(BAD_NUMBERS)
any_number = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-HUGE, max_value=HUGE),
    st.sampled_from(ODD_NUMBERS),
    bad_number,
)


def mostly(good: st.SearchStrategy[Any]) -> st.SearchStrategy[Any]:
    """Valid values most of the time, anything else sometimes."""
    return st.one_of(good, good, good, any_number)


@st.composite
def ranges_for(draw: st.DrawFn, n: int) -> np.ndarray:
    base = np.full(n, draw(st.floats(0.0625, 6.0, width=32)), dtype=np.float32)
    edits = draw(
        st.lists(
            st.tuples(
                st.integers(0, n - 1),
                st.one_of(st.sampled_from(READINGS.tolist()), st.floats(width=32)),
            ),
            max_size=30,
        )
    )
    for i, v in edits:
        base[i] = v
    if draw(st.booleans()):
        base[draw(st.integers(0, n - 1)) :] = draw(st.sampled_from(READINGS.tolist()))
    return base


@st.composite
def scans(draw: st.DrawFn) -> Scan:
    angle_min, inc, n, rmin, rmax = draw(st.sampled_from(GEOMETRIES))
    ranges = draw(ranges_for(n))
    container = CONTAINERS[draw(st.integers(0, len(CONTAINERS) - 1))]
    return Scan(
        draw(mostly(st.just(angle_min))),
        draw(mostly(st.just(inc))),
        draw(mostly(st.just(rmin))),
        draw(mostly(st.just(rmax))),
        container(ranges),
    )


stamp = mostly(st.floats(0.0, 1e4))
coordinate = mostly(st.floats(-10.0, 10.0))
events = st.lists(
    st.one_of(
        st.tuples(st.just("scan"), scans(), stamp),
        st.tuples(st.just("odom"), coordinate, coordinate, coordinate, stamp),
        st.tuples(st.just("goal"), coordinate, coordinate),
        st.tuples(st.just("clear")),
        st.tuples(st.just("watchdog"), stamp),
    ),
    max_size=25,
)


@settings(max_examples=200, **SETTINGS)  # type: ignore[arg-type]
@given(events)
def test_any_input_stream_keeps_the_safety_properties(stream: list[tuple[Any, ...]]) -> None:
    """Never an exception; commands finite, within limits, zero while faulted; bad stamps,
    fields and ranges named; no running command after an invalid goal or odometry; then a
    valid goal, odometry and scan make it run again."""
    ctrl = run_events(stream)
    check_recovery(ctrl, Scan(*GEOMETRIES[0][:2], 0.12, 3.5, np.ones(360, np.float32)))


@st.composite
def batches(draw: st.DrawFn) -> dict[str, Any]:
    angle_min, inc, beams, rmin, rmax = draw(st.sampled_from(GEOMETRIES))
    n = draw(st.integers(1, 12))
    ranges = np.stack([draw(ranges_for(beams)) for _ in range(n)])
    t = np.cumsum(draw(st.lists(st.floats(0.0, 0.4), min_size=n, max_size=n)))
    stamps = [draw(st.one_of(st.just(float(v)), st.just(float(v)), any_number)) for v in t]
    lag = st.sampled_from([0.0, 0.05, 0.7, -0.7, -1e9])
    odom = [draw(st.one_of(st.just(float(v) - draw(lag)), any_number)) for v in t]
    poses = np.array(
        [
            draw(
                st.one_of(
                    st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-4, 4)),
                    st.just((math.nan, math.nan, math.nan)),
                    st.tuples(st.floats(), st.floats(), st.floats()),
                )
            )
            for _ in range(n)
        ],
        dtype=np.float64,
    )
    geometry = tuple(draw(mostly(st.just(g))) for g in (angle_min, inc, rmin, rmax))
    goal = draw(st.one_of(st.none(), st.tuples(st.floats(-3, 3), st.floats(-3, 3))))
    cuts = sorted(set(draw(st.lists(st.integers(1, max(1, n - 1)), max_size=3))))
    return {
        "ranges": ranges,
        "geometry": geometry,
        "stamps": stamps,
        "poses": poses,
        "odom_stamps": odom,
        "goal": goal,
        "cuts": [c for c in cuts if c < n],
    }


@settings(max_examples=80, **SETTINGS)  # type: ignore[arg-type]
@given(batches())
def test_batch_equals_one_scan_at_a_time_on_any_input(args: dict[str, Any]) -> None:
    check_batch(**args)


def test_the_properties_can_fail() -> None:
    """The checks catch what they are meant to catch (a test that can't fail is a defect)."""

    class Reckless:
        def act(self, state: np.ndarray) -> np.ndarray:
            return np.array([1.0, 1.0], dtype=np.float32)

    from fuzz_controller import check_command

    from mapless.runtime.controller import Controller, ControllerConfig, ControllerState

    ctrl = Controller(Reckless(), ControllerConfig())
    ctrl.set_goal(2.0, 0.0)
    ctrl.update_odom(0.0, 0.0, 0.0, 0.0)
    result = ctrl.on_scan(Scan(*GEOMETRIES[0][:2], 0.12, 3.5, np.ones(360, np.float32)), 0.1)
    assert result.state is ControllerState.RUNNING
    faulted = type(result)(result.command, ControllerState.FAULT, result.fault, "x", 0.1)
    with pytest.raises(Violation, match="non-zero command"):
        check_command(faulted, "test")


def test_mutated_real_scans() -> None:
    """A short run of make fuzz's driver: mutated scans of the three real recordings."""
    bags = require_shared(BAGS["tb3"]).parent.parent
    tally = fuzz(cases=1500, seed=1, bags_root=bags, stream_len=20)
    assert not tally.violations, tally.violations[:3]
    assert tally.counts["cases"] >= 1500 and tally.counts["recoveries"] > 0
    assert tally.outcomes["running"] > 0 and tally.outcomes["scan_invalid"] > 0
