"""What the policy sees, as plain drawing primitives (no ROS): sectors, goal, commanded arc.

:func:`policy_markers` turns one controller step into a list of :class:`MarkerData`, each the
ROS-free image of one ``visualization_msgs/Marker`` (same type numbers, same fields). The ROS
node converts them to a ``MarkerArray`` on ``~/sectors``; bag replay writes the same markers
into its output MCAP, so RViz and Foxglove show the same picture live and offline.

Everything is drawn in the robot's base frame (REP 103: x forward, y left), the frame the
sectors are defined in (the LiDAR's mount yaw is already applied):

* ``sectors`` (ids 0..8): one filled wedge per sector, from the robot to the sector's
  distance, coloured red (near) → yellow → green (at ``max_range``); blind sectors are grey.
* ``goal`` (id 0): a sphere at the goal (or the path's look-ahead waypoint) seen from the robot.
* ``command`` (id 0): the arc the commanded twist drives in ``horizon_s`` seconds.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import FRONTAL_FOV_RAD, N_SECTORS

#: visualization_msgs/Marker type numbers.
SPHERE = 2
LINE_STRIP = 4
TRIANGLE_LIST = 11
#: visualization_msgs/Marker actions.
ADD = 0
DELETE = 2

Point = tuple[float, float, float]
Color = tuple[float, float, float, float]

#: Colour of a sector without any valid beam.
BLIND_COLOR: Color = (0.5, 0.5, 0.5, 0.35)
GOAL_COLOR: Color = (0.1, 0.4, 1.0, 0.9)
COMMAND_COLOR: Color = (1.0, 1.0, 1.0, 0.9)


@dataclass(frozen=True)
class MarkerData:
    """One ``visualization_msgs/Marker``, without ROS.

    Attributes:
        ns, id: the marker's namespace and id (a new marker with the same pair replaces it).
        type: SPHERE, LINE_STRIP or TRIANGLE_LIST.
        action: ADD, or DELETE (hide a marker that has nothing to show, e.g. no goal).
        frame_id: header.frame_id.
        position: pose.position (the orientation is the identity).
        scale: marker scale (x, y, z); for a line strip only x, the line width, matters.
        color: RGBA in 0..1 of the whole marker.
        points, colors: the vertices (and per-vertex colours) of line strips and triangle lists.
    """

    ns: str
    id: int
    type: int
    frame_id: str
    position: Point = (0.0, 0.0, 0.0)
    scale: Point = (1.0, 1.0, 1.0)
    color: Color = (1.0, 1.0, 1.0, 1.0)
    points: tuple[Point, ...] = ()
    colors: tuple[Color, ...] = field(default=())
    action: int = ADD


def distance_color(distance_m: float, max_range_m: float, alpha: float = 0.6) -> Color:
    """Red at 0, yellow at half the range, green at ``max_range_m``."""
    t = min(max(distance_m / max_range_m, 0.0), 1.0) if max_range_m > 0 else 0.0
    red = 1.0 if t < 0.5 else 2.0 * (1.0 - t)
    green = 2.0 * t if t < 0.5 else 1.0
    return (red, green, 0.0, alpha)


@functools.cache
def _unit_fans(arc_points: int) -> npt.NDArray[np.float64]:
    """(9, 3 * (arc_points - 1), 3): each sector's triangle fan for a radius of 1 m."""
    width = FRONTAL_FOV_RAD / N_SECTORS
    starts = -FRONTAL_FOV_RAD / 2.0 + width * np.arange(N_SECTORS)
    angles = starts[:, None] + np.linspace(0.0, width, arc_points)[None, :]
    arc = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=-1)
    fans = np.zeros((N_SECTORS, arc_points - 1, 3, 3))
    fans[:, :, 1] = arc[:, :-1]  # vertex 0 of each triangle is the robot
    fans[:, :, 2] = arc[:, 1:]
    fans.setflags(write=False)
    return fans.reshape(N_SECTORS, -1, 3)


def sector_wedges(
    distances: npt.ArrayLike,
    blind: npt.ArrayLike,
    max_range_m: float,
    frame_id: str,
    arc_points: int = 6,
) -> list[MarkerData]:
    """One filled wedge per sector (a fan of triangles from the robot to the sector's arc)."""
    d = np.asarray(distances, dtype=np.float64).reshape(-1)[:N_SECTORS]
    b = np.asarray(blind, dtype=bool).reshape(-1)
    radii = np.where(np.isfinite(d), d, max_range_m)
    fans = (_unit_fans(arc_points) * radii[:, None, None]).tolist()
    return [
        MarkerData(
            ns="sectors",
            id=k,
            type=TRIANGLE_LIST,
            frame_id=frame_id,
            color=BLIND_COLOR if b[k] else distance_color(float(radii[k]), max_range_m),
            points=tuple(map(tuple, fans[k])),
        )
        for k in range(N_SECTORS)
    ]


def goal_marker(
    goal_distance_m: float, goal_bearing_rad: float, frame_id: str, diameter_m: float = 0.15
) -> MarkerData:
    """A sphere at the goal seen from the robot (deleted when there is no goal)."""
    if not (math.isfinite(goal_distance_m) and math.isfinite(goal_bearing_rad)):
        return MarkerData(ns="goal", id=0, type=SPHERE, frame_id=frame_id, action=DELETE)
    x = goal_distance_m * math.cos(goal_bearing_rad)
    y = goal_distance_m * math.sin(goal_bearing_rad)
    return MarkerData(
        ns="goal",
        id=0,
        type=SPHERE,
        frame_id=frame_id,
        position=(x, y, 0.0),
        scale=(diameter_m, diameter_m, diameter_m),
        color=GOAL_COLOR,
    )


def command_arc(
    linear_x: float,
    angular_z: float,
    frame_id: str,
    horizon_s: float = 2.0,
    n_points: int = 21,
    width_m: float = 0.03,
) -> MarkerData:
    """The path the commanded twist (unicycle model) drives in ``horizon_s`` seconds."""
    t = np.linspace(0.0, horizon_s, n_points)
    if abs(angular_z) < 1e-9:
        xs, ys = linear_x * t, np.zeros_like(t)
    else:
        radius = linear_x / angular_z
        xs = radius * np.sin(angular_z * t)
        ys = radius * (1.0 - np.cos(angular_z * t))
    points = tuple(map(tuple, np.stack([xs, ys, np.zeros_like(t)], axis=-1).tolist()))
    return MarkerData(
        ns="command",
        id=0,
        type=LINE_STRIP,
        frame_id=frame_id,
        scale=(width_m, 0.0, 0.0),
        color=COMMAND_COLOR,
        points=points,
    )


def policy_markers(
    distances: npt.ArrayLike | None,
    blind: npt.ArrayLike | None,
    goal_distance_m: float,
    goal_bearing_rad: float,
    linear_x: float,
    angular_z: float,
    max_range_m: float,
    frame_id: str = "base_link",
) -> list[MarkerData]:
    """All markers of one step: 9 sector wedges (when the scan was readable), goal, arc."""
    markers: list[MarkerData] = []
    if distances is not None and blind is not None:
        markers += sector_wedges(distances, blind, max_range_m, frame_id)
    markers.append(goal_marker(goal_distance_m, goal_bearing_rad, frame_id))
    markers.append(command_arc(linear_x, angular_z, frame_id))
    return markers


def goal_polar(pose: Sequence[float] | None, goal: Sequence[float] | None) -> tuple[float, float]:
    """Distance and bearing (robot frame) of ``goal`` from ``pose``; NaN, NaN without either."""
    if pose is None or goal is None:
        return math.nan, math.nan
    dx, dy = float(goal[0]) - float(pose[0]), float(goal[1]) - float(pose[1])
    bearing = math.atan2(dy, dx) - float(pose[2])
    return math.hypot(dx, dy), math.atan2(math.sin(bearing), math.cos(bearing))


__all__ = [
    "ADD",
    "DELETE",
    "LINE_STRIP",
    "SPHERE",
    "TRIANGLE_LIST",
    "MarkerData",
    "command_arc",
    "distance_color",
    "goal_marker",
    "goal_polar",
    "policy_markers",
    "sector_wedges",
]
