"""The state builder: sector distances, pose, goal and previous action -> the policy's input.

The 14-value state of ``docs/contract.md`` (layout in :data:`STATE_LAYOUT`): the goal in the
robot's frame, the batched builder (simulator, training) and the one-state builder the
controller runs every scan, which gives the same numbers from Python floats.
:mod:`mapless.runtime.contract` re-exports every public name.

Numpy only: importing this module never imports torch, pymunk, gymnasium or rclpy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from mapless.runtime.commands import ACTION_DIM, _sanitize_one
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.sectors import N_SECTORS, FloatArray, wrap_angle

if TYPE_CHECKING:
    from mapless.runtime.contract import Contract

#: Names of the state vector's entries, in order.
STATE_LAYOUT: tuple[str, ...] = (
    *(f"sector_{k}" for k in range(N_SECTORS)),
    "goal_distance",
    "goal_bearing_sin",
    "goal_bearing_cos",
    "prev_action_left",
    "prev_action_right",
)
STATE_DIM = len(STATE_LAYOUT)


def goal_in_robot_frame(
    poses: npt.ArrayLike, goals: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Distance (m) and bearing (rad, wrapped, CCW > 0) of goals seen from robot poses.

    Args:
        poses: (..., 3) robot x, y, yaw in the odometry frame.
        goals: (..., 2) goal x, y in the same frame.
    """
    p = np.asarray(poses, dtype=np.float64)
    g = np.asarray(goals, dtype=np.float64)
    dx = g[..., 0] - p[..., 0]
    dy = g[..., 1] - p[..., 1]
    distance = np.hypot(dx, dy)
    bearing = wrap_angle(np.arctan2(dy, dx) - p[..., 2])
    return distance, bearing


def build_states(
    sectors: npt.ArrayLike,
    poses: npt.ArrayLike,
    goals: npt.ArrayLike,
    prev_actions: npt.ArrayLike,
    contract: Contract,
) -> FloatArray:
    """The policy input for a batch: (N, 14) float32. Layout in :data:`STATE_LAYOUT`.

    Args:
        sectors: (N, 9) sector distances in metres (from :func:`compute_sectors`).
        poses: (N, 3) robot x, y, yaw in the odometry frame.
        goals: (N, 2) goal x, y in the odometry frame.
        prev_actions: (N, 2) the previous action sent (left, right, in [−1, 1]).
    """
    s = np.asarray(sectors, dtype=np.float64)
    prev = np.asarray(prev_actions, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != N_SECTORS:
        raise MaplessRuntimeError(f"sectors must be (N, {N_SECTORS}), got shape {s.shape}")
    if prev.shape != (s.shape[0], ACTION_DIM):
        raise MaplessRuntimeError(
            f"prev_actions must be ({s.shape[0]}, {ACTION_DIM}), got shape {prev.shape}"
        )
    distance, bearing = goal_in_robot_frame(poses, goals)
    if distance.shape != (s.shape[0],):
        raise MaplessRuntimeError(
            f"poses (N, 3) and goals (N, 2) must match {s.shape[0]} sector rows"
        )
    state = np.empty((s.shape[0], STATE_DIM), dtype=np.float64)
    state[:, :N_SECTORS] = np.clip(s / contract.max_range_m, 0.0, 1.0)
    state[:, N_SECTORS] = np.clip(distance / contract.goal_distance_scale_m, 0.0, 1.0)
    state[:, N_SECTORS + 1] = np.sin(bearing)
    state[:, N_SECTORS + 2] = np.cos(bearing)
    state[:, N_SECTORS + 3 :] = np.clip(np.nan_to_num(prev, nan=0.0), -1.0, 1.0)
    if not np.isfinite(state).all():
        raise MaplessRuntimeError(
            "state is not finite: check the pose and goal (NaN or inf in odometry or goal)"
        )
    return np.asarray(state, dtype=np.float32)


def _is_float_vector(value: Any, n: int) -> bool:
    """A float32/float64 numpy vector of shape (n,): its .tolist() is exact in float64."""
    return type(value) is np.ndarray and value.shape == (n,) and value.dtype.char in "fd"


def _float_row(value: Any, n: int) -> list[float]:
    """``np.asarray(value, float64).reshape(1, n)[0].tolist()``, cheaply for what the controller
    passes every scan (a tuple of Python floats, a float numpy vector)."""
    if type(value) is tuple and len(value) == n and all(type(v) is float for v in value):
        return list(value)
    if _is_float_vector(value, n):
        row: list[float] = value.tolist()
        return row
    row = np.asarray(value, dtype=np.float64).reshape(1, n)[0].tolist()
    return row


def build_state(
    sectors: npt.ArrayLike,
    pose: Sequence[float] | npt.ArrayLike,
    goal: Sequence[float] | npt.ArrayLike,
    prev_action: Sequence[float] | npt.ArrayLike,
    contract: Contract,
) -> FloatArray:
    """The policy input for one step: (14,) float32. See :func:`build_states`.

    The same arithmetic as :func:`build_states` (the same numpy functions for hypot, arctan2,
    sin and cos; IEEE float64 for the rest), written for one state because it runs every scan.
    """
    if _is_float_vector(sectors, N_SECTORS):
        sector_values: list[float] = sectors.tolist()  # type: ignore[union-attr]
    else:
        s = np.asarray(sectors, dtype=np.float64).reshape(1, -1)
        sector_values = s[0].tolist()
    x, y, yaw = _float_row(pose, 3)
    gx, gy = _float_row(goal, 2)
    prev = _float_row(prev_action, ACTION_DIM)
    if len(sector_values) != N_SECTORS:
        shape = (1, len(sector_values))  # as build_states sees it
        raise MaplessRuntimeError(f"sectors must be (N, {N_SECTORS}), got shape {shape}")
    return state_from_floats(sector_values, x, y, yaw, gx, gy, prev[0], prev[1], contract)


def _goal_and_previous(
    x: float,
    y: float,
    yaw: float,
    gx: float,
    gy: float,
    prev_left: float,
    prev_right: float,
    scale: float,
    distance: float,
) -> tuple[float, float, float, float, float]:
    """The state's last five entries (goal distance, bearing sin and cos, previous action)
    from Python floats, with :func:`build_states`'s numpy functions and IEEE operations."""
    # wrap_angle(arctan2 − yaw): Python's float % has numpy's mod semantics (sign of divisor).
    bearing = (float(np.arctan2(gy - y, gx - x)) - yaw + math.pi) % (2.0 * math.pi) - math.pi
    d = distance / scale  # np.clip(distance / scale, 0, 1); NaN stays NaN
    return (
        0.0 if d < 0.0 else 1.0 if d > 1.0 else d,
        float(np.sin(bearing)),
        float(np.cos(bearing)),
        _sanitize_one(prev_left),  # nan_to_num then clip to [-1, 1]
        _sanitize_one(prev_right),
    )


def _not_finite() -> MaplessRuntimeError:
    return MaplessRuntimeError(
        "state is not finite: check the pose and goal (NaN or inf in odometry or goal)"
    )


def state_from_floats(
    sector_values: list[float],
    x: float,
    y: float,
    yaw: float,
    gx: float,
    gy: float,
    prev_left: float,
    prev_right: float,
    contract: Contract,
    distance: float | None = None,
) -> FloatArray:
    """:func:`build_state` from Python floats (9 sector distances, pose, goal, previous
    action).

    Args:
        distance: ``float(np.hypot(gx - x, gy - y))`` if the caller computed it already.
    """
    if distance is None:
        distance = float(np.hypot(gx - x, gy - y))
    max_range = contract.max_range_m
    values = []
    for r in sector_values:  # np.clip(r / max_range, 0, 1); NaN stays NaN
        v = r / max_range
        values.append(0.0 if v < 0.0 else 1.0 if v > 1.0 else v)
    scale = contract.goal_distance_scale_m
    values.extend(_goal_and_previous(x, y, yaw, gx, gy, prev_left, prev_right, scale, distance))
    # Every entry is NaN or within [-1, 1], so the sum is finite exactly when all entries are.
    if not math.isfinite(math.fsum(values)):
        raise _not_finite()
    return np.array(values, dtype=np.float32)


class OneStateWriter:
    """:func:`state_from_floats` written into one preallocated (14,) float32 row: the
    controller's per-scan call, which writes the state straight into the policy's bound
    onnxruntime input (:meth:`mapless.runtime.onnx_policy.OnnxPolicy.single_step_io`).

    The same numbers as :func:`build_states`: when the contract's max_range is a float32
    number (3.5 is), the sector entries are one float32 ``np.divide`` of the float32 sector
    distances, which equals float64 division rounded to float32 (IEEE division is correctly
    rounded and float64 has more than 2·24 + 2 bits, so rounding twice changes nothing), and
    needs no clip because sector distances lie in [0, max_range]; otherwise they are the
    Python loop of :func:`state_from_floats`. ``tests/test_contract_perscan.py`` checks both.
    """

    def __init__(self, contract: Contract, row: FloatArray) -> None:
        if row.shape != (STATE_DIM,) or row.dtype != np.float32:
            raise MaplessRuntimeError(
                f"a state row must be ({STATE_DIM},) float32, got {row.shape} {row.dtype}"
            )
        self.row = row
        self.max_range = contract.max_range_m
        self.scale = contract.goal_distance_scale_m
        self._sectors = row[:N_SECTORS]
        self._rest = row[N_SECTORS:]
        exact = float(np.float32(self.max_range)) == self.max_range
        self._max_range32 = np.array(self.max_range, dtype=np.float32) if exact else None

    def write(
        self,
        distances: FloatArray,
        x: float,
        y: float,
        yaw: float,
        gx: float,
        gy: float,
        prev_left: float,
        prev_right: float,
        distance: float,
    ) -> None:
        """Write the state of one step into :attr:`row`.

        Args:
            distances: the (9,) float32 sector distances, in [0, max_range].
            distance: ``float(np.hypot(gx - x, gy - y))``.

        Raises:
            MaplessRuntimeError: the state is not finite (as :func:`state_from_floats`).
        """
        rest = _goal_and_previous(x, y, yaw, gx, gy, prev_left, prev_right, self.scale, distance)
        if not math.isfinite(rest[0] + rest[1] + rest[2]):  # the previous action is sanitized
            raise _not_finite()
        if self._max_range32 is not None:
            np.divide(distances, self._max_range32, self._sectors)
        else:
            max_range = self.max_range
            values = []
            for r in distances.tolist():
                v = r / max_range
                values.append(0.0 if v < 0.0 else 1.0 if v > 1.0 else v)
            if not math.isfinite(math.fsum(values)):
                raise _not_finite()
            self._sectors[:] = values
        self._rest[:] = rest
