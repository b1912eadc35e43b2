"""The node's health report (no ROS): fault levels, input rates, latency percentiles.

:class:`HealthMonitor` collects what ``/diagnostics`` publishes once per second: the controller
state, fault and detail; the scan and odometry rates against the contract's control period;
inference and callback latency percentiles; and the policy file with its contract fingerprint
and integrity check. :func:`fault_level` maps every fault to the diagnostic level of the fault
table in ``docs/deploy.md``.
"""

from __future__ import annotations

import collections
import enum
import math
from collections.abc import Iterable
from dataclasses import dataclass, field

from mapless.runtime.stats import percentiles


class Level(enum.IntEnum):
    """diagnostic_msgs/DiagnosticStatus levels."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


#: Faults that clear by themselves when the inputs recover (a sensor hiccup, a stale pose).
TRANSIENT_FAULTS = frozenset(
    {
        "scan_timeout",
        "stamp_invalid",
        "no_odometry",
        "odometry_invalid",
        "odometry_stale",
        "scan_invalid",
        "no_valid_frontal_beam",
    }
)
#: Faults that need a person: wrong wiring, a broken policy, an exception in the node.
PERSISTENT_FAULTS = frozenset(
    {
        "goal_invalid",
        "scan_geometry",
        "wrong_frame",
        "policy_error",
        "internal_error",
        "model_rejected",
        "node_error",
        "plan_rejected",
    }
)


def fault_level(state: str, fault: str) -> Level:
    """OK while running, waiting or at the goal; WARN for transient faults and while
    inactive; ERROR for faults that need a person; STALE after shutdown."""
    if state == "shutdown" or fault == "shutdown":
        return Level.STALE
    if fault in PERSISTENT_FAULTS:
        return Level.ERROR
    if fault in TRANSIENT_FAULTS or fault:
        return Level.WARN
    if state == "inactive":
        return Level.WARN
    return Level.OK


class RateMeter:
    """Message rate over a sliding window of arrival times (in the caller's clock)."""

    def __init__(self, window: int = 50) -> None:
        self._times: collections.deque[float] = collections.deque(maxlen=window)

    def tick(self, now_s: float) -> None:
        """Record one arrival (out-of-order or non-finite times restart the window)."""
        if not math.isfinite(now_s) or (self._times and now_s < self._times[-1]):
            self._times.clear()
        if math.isfinite(now_s):
            self._times.append(now_s)

    def rate_hz(self, now_s: float | None = None, stale_after_s: float = 2.0) -> float:
        """Arrivals per second; 0 with fewer than two, or when the last is ``stale_after_s`` old."""
        if len(self._times) < 2:
            return 0.0
        if now_s is not None and now_s - self._times[-1] > stale_after_s:
            return 0.0
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) / span if span > 0 else 0.0


class LatencyWindow:
    """The last ``size`` durations (s), summarized as p50/p99/max in milliseconds."""

    def __init__(self, size: int = 200) -> None:
        self._values: collections.deque[float] = collections.deque(maxlen=size)

    def add(self, seconds: float) -> None:
        if math.isfinite(seconds):
            self._values.append(seconds)

    def summary_ms(self) -> dict[str, float]:
        if not self._values:
            return {}
        summary = percentiles(list(self._values), (50, 99), scale=1000.0)
        return {key: summary[key] for key in ("p50", "p99", "max")}


@dataclass
class HealthMonitor:
    """Everything the node reports on ``/diagnostics``.

    Attributes:
        control_period_s: the contract's control period (the expected scan period).
        policy_file, fingerprint, integrity: what the policy is and whether it checked out.
    """

    control_period_s: float
    policy_file: str = ""
    fingerprint: str = ""
    integrity: str = "not checked"
    state: str = "starting"
    fault: str = ""
    detail: str = ""
    scans: RateMeter = field(default_factory=RateMeter)
    odoms: RateMeter = field(default_factory=RateMeter)
    inference: LatencyWindow = field(default_factory=LatencyWindow)
    callback: LatencyWindow = field(default_factory=LatencyWindow)
    node_errors: int = 0

    def set_state(self, state: str, fault: str, detail: str) -> None:
        self.state, self.fault, self.detail = state, fault, detail

    @property
    def level(self) -> Level:
        return fault_level(self.state, self.fault)

    def message(self) -> str:
        """The status line: the state, and the fault with its detail when there is one."""
        if self.fault:
            return f"{self.fault}: {self.detail}" if self.detail else self.fault
        return self.state

    def values(self, now_s: float) -> list[tuple[str, str]]:
        """Key/value pairs of the report, in a fixed order."""
        expected = 1.0 / self.control_period_s
        rows = [
            ("state", self.state),
            ("fault", self.fault),
            ("detail", self.detail),
            ("scan_rate_hz", f"{self.scans.rate_hz(now_s):.2f}"),
            ("odom_rate_hz", f"{self.odoms.rate_hz(now_s):.2f}"),
            ("expected_scan_rate_hz", f"{expected:.2f}"),
            ("control_period_s", f"{self.control_period_s:g}"),
        ]
        rows += _latency_rows("inference_ms", self.inference.summary_ms().items())
        rows += _latency_rows("callback_ms", self.callback.summary_ms().items())
        rows += [
            ("node_errors", str(self.node_errors)),
            ("policy_file", self.policy_file),
            ("contract_fingerprint", self.fingerprint),
            ("integrity", self.integrity),
        ]
        return rows


def _latency_rows(prefix: str, items: Iterable[tuple[str, float]]) -> list[tuple[str, str]]:
    return [(f"{prefix}_{key}", f"{value:.3f}") for key, value in items]


__all__ = [
    "PERSISTENT_FAULTS",
    "TRANSIENT_FAULTS",
    "HealthMonitor",
    "LatencyWindow",
    "Level",
    "RateMeter",
    "fault_level",
]
