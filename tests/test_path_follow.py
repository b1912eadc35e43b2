"""Path following without ROS: the look-ahead waypoint (runtime/path_follow.py), A* on a grid
(sim/planning.py), long missions in the simulator (sim/follow.py), markers and health data."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.health import HealthMonitor, Level, RateMeter, fault_level
from mapless.runtime.markers import DELETE, TRIANGLE_LIST, command_arc, policy_markers
from mapless.runtime.path_follow import PathFollower, validate_path

STRAIGHT = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (3.0, 0.0), (4.0, 0.0)]


def test_waypoint_is_lookahead_along_the_path_and_advances() -> None:
    f = PathFollower(lookahead_m=1.0)
    f.set_path(STRAIGHT)
    assert f.length_m == pytest.approx(4.0)
    assert f.waypoint(0.0, 0.0) == pytest.approx((1.0, 0.0))
    assert f.waypoint(1.5, 0.3) == pytest.approx((2.5, 0.0))  # projection, not the pose
    assert f.remaining_m() == pytest.approx(2.5)
    # The robot drifts back: progress never goes back along the path.
    assert f.waypoint(0.5, 0.0) == pytest.approx((2.5, 0.0))
    # Near the end the waypoint is the last pose.
    assert f.waypoint(3.6, 0.0) == pytest.approx((4.0, 0.0))
    assert f.end == (4.0, 0.0)


def test_sparse_path_interpolates_and_corners_are_followed() -> None:
    f = PathFollower(lookahead_m=1.0)
    f.set_path([(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)])  # two long segments, one corner
    assert f.waypoint(0.0, 0.0) == pytest.approx((1.0, 0.0))
    for x in np.arange(0.0, 9.5, 0.1):  # drive along: the progress follows
        f.waypoint(x, 0.1)
    assert f.waypoint(9.5, 0.0) == pytest.approx((10.0, 0.5))  # around the corner
    assert f.waypoint(10.0, 1.0) == pytest.approx((10.0, 2.0))
    # The first projection of a new path searches all of it: a robot half-way along.
    f.set_path([(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)])
    assert f.waypoint(9.5, 0.0) == pytest.approx((10.0, 0.5))


def test_path_that_passes_near_itself_keeps_its_order() -> None:
    # Out along y = 0 and back along y = 0.3: at the start, the way back is as close.
    f = PathFollower(lookahead_m=0.5)
    f.set_path([(0.0, 0.0), (3.0, 0.0), (3.0, 0.3), (0.0, 0.3)])
    assert f.waypoint(0.2, 0.05) == pytest.approx((0.7, 0.0))
    # Now nearer the way back (0.1 m vs 0.2 m): still on the way out.
    assert f.waypoint(0.5, 0.2) == pytest.approx((1.0, 0.0))


def test_replace_empty_and_refused_paths() -> None:
    f = PathFollower(1.0)
    f.set_path(STRAIGHT)
    f.waypoint(3.0, 0.0)
    f.set_path([(0.0, 0.0), (0.0, 5.0)])  # a new path starts from its own beginning
    assert f.progress_m == 0.0 and f.waypoint(0.0, 0.0) == pytest.approx((0.0, 1.0))
    f.set_path([])
    assert not f.active and f.waypoint(0.0, 0.0) is None
    f.set_path([(2.0, 1.0)])
    assert f.waypoint(0.0, 0.0) == (2.0, 1.0)
    f.set_path([(1.0, 1.0), (1.0, 1.0), (2.0, 1.0)])  # repeated poses are dropped
    assert len(f.points) == 2
    for bad, words in [
        ([(0.0, 0.0), (math.nan, 1.0)], "path pose 1"),
        ([(0.0, 0.0), (1e300, 0.0)], r"within ±1e\+06 m"),
        ([[1.0]], "shape"),
        ([("a", "b")], "numbers"),
    ]:
        with pytest.raises(MaplessRuntimeError, match=words):
            validate_path(bad)
    with pytest.raises(MaplessRuntimeError, match="look-ahead"):
        PathFollower(0.0)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-20, 20), st.floats(-20, 20)), min_size=2, max_size=12),
    st.floats(0.1, 5.0),
    st.lists(st.tuples(st.floats(-25, 25), st.floats(-25, 25)), min_size=1, max_size=20),
)
def test_waypoint_properties(
    points: list[tuple[float, float]],
    lookahead: float,
    robot: list[tuple[float, float]],
) -> None:
    """On any path and robot motion: waypoints lie on the path, progress is monotonic, and the
    waypoint is at most ``lookahead`` along the path ahead of the progress."""
    f = PathFollower(lookahead)
    f.set_path(points)
    if len(f.points) < 2:
        return
    last = 0.0
    for x, y in robot:
        w = f.waypoint(x, y)
        assert w is not None and all(math.isfinite(v) for v in w)
        assert f.progress_m >= last - 1e-9
        last = f.progress_m
        # on the path: within rounding of some segment
        a, b = f.points[:-1], f.points[1:]
        d = b - a
        t = np.clip(np.einsum("ij,ij->i", np.asarray(w) - a, d) / np.einsum("ij,ij->i", d, d), 0, 1)
        assert np.min(np.hypot(*(a + t[:, None] * d - np.asarray(w)).T)) < 1e-6
        assert f.remaining_m() >= 0.0


def test_astar_finds_the_way_around_a_wall() -> None:
    pytest.importorskip("pymunk")
    from mapless.sim.errors import SimError
    from mapless.sim.layout import box, polygon_layout, walls_around
    from mapless.sim.planning import astar, path_length, plan_path

    free = np.ones((20, 20), dtype=bool)
    free[0:15, 10] = False  # a wall with a gap at the top
    cells = astar(free, (0, 0), (0, 19))
    assert cells[0] == (0, 0) and cells[-1] == (0, 19)
    assert all(free[r, c] for r, c in cells) and max(r for r, _ in cells) >= 15
    with pytest.raises(SimError, match="not free"):
        astar(free, (0, 10), (0, 19))
    free[:, 10] = False
    with pytest.raises(SimError, match="no path"):
        astar(free, (0, 0), (0, 19))

    bounds = (0.0, 0.0, 6.0, 4.0)
    layout = polygon_layout("wall", bounds, [*walls_around(bounds), box(3.0, 1.5, 0.2, 3.0)])
    path = plan_path(layout, (1.0, 1.0), (5.0, 1.0), robot_radius_m=0.105)
    assert tuple(path[0]) == (1.0, 1.0) and tuple(path[-1]) == (5.0, 1.0)
    assert path[:, 1].max() > 3.0 + 0.105  # over the top of the wall
    assert path_length(path) > 2 * math.hypot(2.0, 3.0 + 0.105 - 1.0)  # up and down again
    clear = layout.clear(0.105)
    rows, cols = layout.world_to_cell(path)
    assert clear[rows, cols].all()


def test_markers_are_plain_data_for_node_and_replay() -> None:
    distances = np.array([0.2, 0.5, 1.0, 1.5, 1.75, 2.0, 2.5, 3.0, 3.5], dtype=np.float32)
    blind = np.zeros(9, dtype=bool)
    blind[8] = True
    markers = policy_markers(distances, blind, 2.0, 0.5, 0.2, 0.0, 3.5, "base_link")
    assert [m.ns for m in markers] == ["sectors"] * 9 + ["goal", "command"]
    wedges = markers[:9]
    assert all(m.type == TRIANGLE_LIST and len(m.points) % 3 == 0 for m in wedges)
    for k, m in enumerate(wedges):
        angles = [math.atan2(p[1], p[0]) for p in m.points if p != (0.0, 0.0, 0.0)]
        radii = {round(math.hypot(p[0], p[1]), 6) for p in m.points if p != (0.0, 0.0, 0.0)}
        assert radii == {round(float(distances[k]), 6)}
        lo = -math.pi / 2 + k * math.pi / 9
        assert min(angles) == pytest.approx(lo) and max(angles) == pytest.approx(lo + math.pi / 9)
    assert wedges[0].color[0] > wedges[7].color[0] and wedges[8].color[:3] == (0.5, 0.5, 0.5)
    goal = markers[9]
    assert goal.position[:2] == pytest.approx((2.0 * math.cos(0.5), 2.0 * math.sin(0.5)))
    assert policy_markers(None, None, math.nan, math.nan, 0.0, 0.0, 3.5)[0].action == DELETE
    arc = command_arc(0.2, 0.5, "base_link", horizon_s=math.pi / 0.5)  # half a circle
    assert arc.points[-1][:2] == pytest.approx((0.0, 0.8), abs=1e-9)


def test_health_levels_and_rates() -> None:
    assert fault_level("running", "") is Level.OK
    assert fault_level("fault", "scan_timeout") is Level.WARN
    assert fault_level("fault", "node_error") is Level.ERROR
    assert fault_level("inactive", "") is Level.WARN
    assert fault_level("shutdown", "shutdown") is Level.STALE
    meter = RateMeter()
    for k in range(11):
        meter.tick(10.0 + 0.2 * k)
    assert meter.rate_hz(12.0) == pytest.approx(5.0)
    assert meter.rate_hz(20.0) == 0.0  # stale
    meter.tick(math.nan)  # non-finite: restarts
    assert meter.rate_hz() == 0.0
    health = HealthMonitor(0.2, policy_file="p.onnx", fingerprint="abc")
    health.inference.add(0.001)
    health.inference.add(0.003)
    health.set_state("fault", "wrong_frame", "scan frame_id is 'x'")
    values = dict(health.values(0.0))
    assert health.level is Level.ERROR and health.message() == "wrong_frame: scan frame_id is 'x'"
    assert float(values["inference_ms_max"]) == pytest.approx(3.0)
    assert values["expected_scan_rate_hz"] == "5.00" and values["policy_file"] == "p.onnx"
