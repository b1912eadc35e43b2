"""Message translation for the node: status JSON, commands, markers, diagnostics, paths, scans.

Everything here turns plain :mod:`mapless.runtime` data into ROS messages or back; no decision
is made here.
"""

from __future__ import annotations

import json
import math
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from mapless.runtime.contract import Contract
from mapless.runtime.controller import StepResult
from mapless.runtime.health import HealthMonitor
from mapless.runtime.markers import MarkerData


def stamp_to_s(stamp: Any) -> float:
    """builtin_interfaces/Time as float seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def status_json(
    result: StepResult,
    trigger: str,
    *,
    contract: Contract,
    goal: tuple[float, float] | None,
    scan_count: int,
    latency_s: float | None = None,
    scan_stamp: float | None = None,
    rate_warning: str | None = None,
    fault: str | None = None,
    detail: str | None = None,
    state: str | None = None,
    path: dict[str, Any] | None = None,
) -> str:
    """The status topic's JSON for one published command (keys in the node's docstring)."""
    command = result.command
    return json.dumps(
        {
            "trigger": trigger,
            "state": result.state.value if state is None else state,
            "fault": str(result.fault) if fault is None else fault,
            "detail": result.detail if detail is None else detail,
            "goal": list(goal) if goal is not None else None,
            "goal_distance_m": _finite_or_none(result.goal_distance_m),
            "inference_ms": 1000.0 * result.inference_s,
            "latency_ms": None if latency_s is None else 1000.0 * latency_s,
            "scan_stamp": scan_stamp,
            "scan_count": scan_count,
            "linear_x": float(command.linear_x),
            "angular_z": float(command.angular_z),
            "wheel_radps": [float(v) for v in command.wheel_radps],
            "obs": None if result.obs is None else [float(v) for v in result.obs],
            "rate_warning": rate_warning,
            "contract": contract.fingerprint,
            "path": path,
        }
    )


def marker_array(markers: list[MarkerData], stamp: Any) -> MarkerArray:
    """visualization_msgs/MarkerArray from :mod:`mapless.runtime.markers` data."""
    out = MarkerArray()
    for m in markers:
        msg = Marker()
        msg.header.frame_id = m.frame_id
        msg.header.stamp = stamp
        msg.ns, msg.id, msg.type, msg.action = m.ns, m.id, m.type, m.action
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = m.position
        msg.pose.orientation.w = 1.0
        msg.scale.x, msg.scale.y, msg.scale.z = m.scale
        msg.color = ColorRGBA(r=m.color[0], g=m.color[1], b=m.color[2], a=m.color[3])
        msg.points = [Point(x=p[0], y=p[1], z=p[2]) for p in m.points]
        msg.colors = [ColorRGBA(r=c[0], g=c[1], b=c[2], a=c[3]) for c in m.colors]
        msg.frame_locked = True
        out.markers.append(msg)
    return out


def diagnostic_array(
    health: HealthMonitor, name: str, hardware_id: str, now_s: float, stamp: Any
) -> DiagnosticArray:
    """diagnostic_msgs/DiagnosticArray with the node's one status."""
    status = DiagnosticStatus()
    status.level = bytes([int(health.level)])
    status.name = name
    status.hardware_id = hardware_id
    status.message = health.message()
    status.values = [KeyValue(key=k, value=v) for k, v in health.values(now_s)]
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = [status]
    return msg


def path_points(msg: Any) -> list[tuple[float, float]]:
    """The (x, y) of every pose of a nav_msgs/Path."""
    return [(p.pose.position.x, p.pose.position.y) for p in msg.poses]


__all__ = [
    "diagnostic_array",
    "marker_array",
    "path_points",
    "stamp_to_s",
    "status_json",
]
