"""Following a global planner's path with a local policy (no ROS): the look-ahead waypoint.

The policy was trained for goals a few metres away. A long mission comes as a path (a
``nav_msgs/Path`` from a global planner); :class:`PathFollower` turns it into a sequence of
near goals. On every step it projects the robot onto the path: onto the whole path on the
first step (a path need not start at the robot), afterwards only up to two look-ahead
distances past the progress. The progress is monotonic: the robot never "goes back" along the
path, even where the path passes near itself. The waypoint is the point ``lookahead_m``
further along the path; near the end it is the path's last pose, so the controller's goal
tolerance decides when the path is done.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from mapless.runtime.errors import MaplessRuntimeError

#: How far ahead of the current progress the projection may jump in one step (× look-ahead).
SEARCH_WINDOW = 2.0
#: Poses closer than this to the previous one are dropped (m).
MIN_SPACING_M = 1e-6
#: Bound on path coordinates (m): the same bound as a goal's.
MAX_COORDINATE_M = 1.0e6


def validate_path(points: Sequence[Sequence[float]] | npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The path as an (N, 2) float64 array; refuses non-finite or absurd coordinates."""
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise MaplessRuntimeError(f"path poses must be numbers: {exc}") from None
    if p.size == 0:
        return np.zeros((0, 2), dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 2:
        raise MaplessRuntimeError(f"path must be (N, 2) x, y positions, got shape {p.shape}")
    p = p[:, :2]
    bad = ~np.isfinite(p).all(axis=1) | (np.abs(p) > MAX_COORDINATE_M).any(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise MaplessRuntimeError(
            f"path pose {k} is ({p[k, 0]}, {p[k, 1]}); expected finite coordinates within "
            f"±{MAX_COORDINATE_M:g} m"
        )
    return np.ascontiguousarray(p)


class PathFollower:
    """Look-ahead waypoints along one path (replace it with :meth:`set_path`).

    Args:
        lookahead_m: distance along the path from the robot's projection to the waypoint.
    """

    def __init__(self, lookahead_m: float = 1.0) -> None:
        if not (math.isfinite(lookahead_m) and lookahead_m > 0):
            raise MaplessRuntimeError(f"look-ahead must be finite and > 0, got {lookahead_m}")
        self.lookahead_m = float(lookahead_m)
        self.points = np.zeros((0, 2), dtype=np.float64)
        self._arc = np.zeros(0, dtype=np.float64)
        self.progress_m = 0.0
        self._located = False

    @property
    def active(self) -> bool:
        """True while a path is set."""
        return len(self.points) > 0

    @property
    def length_m(self) -> float:
        """Length of the path along its poses."""
        return float(self._arc[-1]) if self._arc.size else 0.0

    @property
    def end(self) -> tuple[float, float] | None:
        """The last pose of the path (None without a path)."""
        return (float(self.points[-1, 0]), float(self.points[-1, 1])) if self.active else None

    def set_path(self, points: Sequence[Sequence[float]] | npt.ArrayLike) -> None:
        """Replace the path (an empty one clears it); progress starts again from its start."""
        p = validate_path(points)
        if len(p) > 1:  # drop repeated poses (under 1 µm apart): no direction to follow
            keep = [0]
            for k in range(1, len(p)):
                if math.hypot(*(p[k] - p[keep[-1]])) > MIN_SPACING_M:
                    keep.append(k)
            p = p[keep]
        self.points = p
        seg = np.hypot(*np.diff(p, axis=0).T) if len(p) > 1 else np.zeros(0)
        self._arc = np.concatenate(([0.0], np.cumsum(seg))) if len(p) else np.zeros(0)
        self.progress_m = 0.0
        self._located = False

    def clear(self) -> None:
        """Forget the path."""
        self.set_path([])

    def _project(self, xy: npt.NDArray[np.float64]) -> float:
        """Arc length of the closest path point to ``xy`` within the search window."""
        a, b = self.points[:-1], self.points[1:]
        d = b - a
        length2 = np.einsum("ij,ij->i", d, d)
        t = np.clip(np.einsum("ij,ij->i", xy - a, d) / length2, 0.0, 1.0)
        closest = a + t[:, None] * d
        dist = np.hypot(*(closest - xy).T)
        s = self._arc[:-1] + t * np.sqrt(length2)
        reach = (
            self.progress_m + SEARCH_WINDOW * self.lookahead_m if self._located else self.length_m
        )
        candidates = np.flatnonzero((self._arc[1:] >= self.progress_m) & (self._arc[:-1] <= reach))
        if candidates.size == 0:
            return self.progress_m
        k = candidates[int(np.argmin(dist[candidates]))]
        return float(min(s[k], reach))

    def point_at(self, s: float) -> tuple[float, float]:
        """The path point at arc length ``s`` (clamped to the path)."""
        s = min(max(s, 0.0), self.length_m)
        k = int(np.searchsorted(self._arc, s, side="right")) - 1
        k = min(max(k, 0), len(self.points) - 2)
        seg = self._arc[k + 1] - self._arc[k]
        t = 0.0 if seg <= 0 else (s - self._arc[k]) / seg
        p = self.points[k] + t * (self.points[k + 1] - self.points[k])
        return float(p[0]), float(p[1])

    def waypoint(self, x: float, y: float) -> tuple[float, float] | None:
        """Advance the progress to the robot at (x, y) and return the look-ahead waypoint.

        The waypoint is the farthest point within ``lookahead_m`` along the path ahead of the
        robot's projection onto it; None without a path.
        """
        if not self.active:
            return None
        if len(self.points) == 1:
            return self.end
        s = self._project(np.array([x, y], dtype=np.float64))
        self.progress_m = max(self.progress_m, s)
        self._located = True
        return self.point_at(self.progress_m + self.lookahead_m)

    def remaining_m(self) -> float:
        """Path length left after the current progress."""
        return max(0.0, self.length_m - self.progress_m)


__all__ = ["MAX_COORDINATE_M", "PathFollower", "validate_path"]
