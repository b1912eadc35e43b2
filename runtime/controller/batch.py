"""Bag replay's batched controller path: many scans of one geometry, the results of one
:meth:`Controller.on_scan` per scan.

Only replay needs it (the robot runs one scan at a time), so it lives apart from the
controller's core. It applies the same :func:`~mapless.runtime.controller.ladder.fault_ladder`
row by row and routes everything it does not batch (shutdown, expected frames, the
acceleration limiter, scans or stamps the contract refuses) through ``on_scan`` itself.
"""

from __future__ import annotations

import logging
import math
import time
import weakref
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import (
    ACTION_DIM,
    N_SECTORS,
    STATE_DIM,
    Scan,
    Sectors,
    WheelCommands,
    actions_to_commands,
    build_states,
    compute_sectors,
    compute_sectors_batch,
)
from mapless.runtime.controller.ladder import RUN, fault_ladder, result_stamp
from mapless.runtime.controller.types import ControllerState, Fault, StepResult
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.profiles import RobotProfile

if TYPE_CHECKING:
    from mapless.runtime.controller.core import Controller

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class BatchResult:
    """The outcomes of :meth:`Controller.on_scan_batch`, column-wise: row i is scan i.

    Attributes:
        states, faults, details, stamps_s: as in :class:`StepResult`, one per scan.
        has_sectors: False where the scan could not be read (then sectors are NaN).
        sectors: (N, 9) float32 metres; blind (N, 9); scan_fault (N,): as in :class:`Sectors`.
        command: the commands, fields of shape (N, 2) and (N,).
        obs: (N, 14) float32, NaN where the policy was not run.
        raw_action: (N, 2) float32, NaN where the policy did not return an action.
        goal_distance_m: (N,), NaN where not computed; inference_s: (N,), 0 where not run.
    """

    states: list[ControllerState]
    faults: list[Fault]
    details: list[str]
    stamps_s: npt.NDArray[np.float64]
    has_sectors: npt.NDArray[np.bool_]
    sectors: npt.NDArray[np.float32]
    blind: npt.NDArray[np.bool_]
    scan_fault: npt.NDArray[np.bool_]
    command: WheelCommands
    obs: npt.NDArray[np.float32]
    raw_action: npt.NDArray[np.float32]
    goal_distance_m: npt.NDArray[np.float64]
    inference_s: npt.NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.states)

    @classmethod
    def from_steps(cls, steps: list[StepResult]) -> BatchResult:
        """Column-wise view of single-step results."""
        n = len(steps)
        has = np.array([s.sectors is not None for s in steps], dtype=np.bool_)
        sectors = np.full((n, N_SECTORS), np.nan, dtype=np.float32)
        blind = np.zeros((n, N_SECTORS), dtype=np.bool_)
        scan_fault = np.zeros(n, dtype=np.bool_)
        width = next((s.obs.size for s in steps if s.obs is not None), STATE_DIM)
        obs = np.full((n, width), np.nan, dtype=np.float32)
        raw = np.full((n, ACTION_DIM), np.nan, dtype=np.float32)
        for i, s in enumerate(steps):
            if s.sectors is not None:
                sectors[i] = s.sectors.distances
                blind[i] = s.sectors.blind
                scan_fault[i] = bool(s.sectors.fault)
            if s.obs is not None:
                obs[i] = s.obs
            if s.raw_action is not None:
                raw[i] = s.raw_action
        command = WheelCommands(
            action=np.array([s.command.action for s in steps], dtype=np.float64).reshape(n, 2),
            wheel_mps=np.array([s.command.wheel_mps for s in steps], dtype=np.float64).reshape(
                n, 2
            ),
            wheel_radps=np.array([s.command.wheel_radps for s in steps], dtype=np.float64).reshape(
                n, 2
            ),
            linear_x=np.array([s.command.linear_x for s in steps], dtype=np.float64),
            angular_z=np.array([s.command.angular_z for s in steps], dtype=np.float64),
        )
        return cls(
            states=[s.state for s in steps],
            faults=[s.fault for s in steps],
            details=[s.detail for s in steps],
            stamps_s=np.array([s.stamp_s for s in steps], dtype=np.float64),
            has_sectors=has,
            sectors=sectors,
            blind=blind,
            scan_fault=scan_fault,
            command=command,
            obs=obs,
            raw_action=raw,
            goal_distance_m=np.array([s.goal_distance_m for s in steps], dtype=np.float64),
            inference_s=np.array([s.inference_s for s in steps], dtype=np.float64),
        )

    def step(self, i: int) -> StepResult:
        """Row ``i`` as a :class:`StepResult`."""
        c = self.command
        command = WheelCommands(
            action=c.action[i].copy(),
            wheel_mps=c.wheel_mps[i].copy(),
            wheel_radps=c.wheel_radps[i].copy(),
            linear_x=np.asarray(c.linear_x[i]),
            angular_z=np.asarray(c.angular_z[i]),
        )
        sectors = (
            Sectors(self.sectors[i].copy(), self.blind[i].copy(), bool(self.scan_fault[i]))
            if self.has_sectors[i]
            else None
        )
        obs = self.obs[i].copy() if not np.isnan(self.obs[i]).all() else None
        raw = self.raw_action[i].copy() if not np.isnan(self.raw_action[i]).all() else None
        return StepResult(
            command,
            self.states[i],
            self.faults[i],
            self.details[i],
            float(self.stamps_s[i]),
            sectors=sectors,
            obs=obs,
            raw_action=raw,
            goal_distance_m=float(self.goal_distance_m[i]),
            inference_s=float(self.inference_s[i]),
        )


def _numbers(values: Any, flatten: bool = False) -> tuple[npt.NDArray[np.float64], list[Any]]:
    """``values`` flattened as float64 with each entry that the one-scan path would refuse
    (NaN, ±inf, huge ints, booleans, strings, None) as NaN, plus the original entries for
    the rows that go through that path."""
    if isinstance(values, np.ndarray) and values.dtype.kind == "f":
        column = np.asarray(values, dtype=np.float64).reshape(-1)
        return column, column.tolist()
    if isinstance(values, np.ndarray) or flatten:
        originals = list(np.asarray(values, dtype=object).reshape(-1).tolist())
    else:
        originals = list(values)  # a list of stamps: each entry is one scan's, even a list
    column = np.array([result_stamp(v) for v in originals], dtype=np.float64)
    return column, originals


def _zero_commands(n: int) -> WheelCommands:
    """n stop commands (what zero_command gives, as (n, 2) and (n,) arrays)."""
    return WheelCommands(
        action=np.zeros((n, 2)),
        wheel_mps=np.zeros((n, 2)),
        wheel_radps=np.zeros((n, 2)),
        linear_x=np.zeros(n),
        angular_z=np.zeros(n),
    )


def on_scan_batch(
    ctrl: Controller,
    ranges: npt.ArrayLike,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    stamps_s: npt.ArrayLike,
    poses: npt.ArrayLike | None = None,
    odom_stamps_s: npt.ArrayLike | None = None,
    frame_id: str = "",
) -> BatchResult:
    """Many scans of one geometry at once, with the same results as one call per scan.

    Equivalent to, for each row i: ``update_odom(*poses[i], odom_stamps_s[i])`` when
    ``poses[i]`` is finite (NaN rows mean "no new odometry before this scan"), then
    ``on_scan(Scan(angle_min, angle_increment, range_min, range_max, ranges[i]),
    stamps_s[i])``. Bag replay uses it; ``tests/test_controller.py`` checks it against
    the per-scan path value for value.

    What does not depend on the previous step (sectors, faults, goal distances, the
    state vectors) is computed for the whole batch; only the policy runs scan by scan,
    because each state holds the previous action. That previous action is predicted as
    the clipped raw action (exact whenever the twist limits do not bind) and then checked
    against the contract's command conversion of the whole batch; after a wrong
    prediction the rest of the batch is redone step by step. The policy must therefore be
    deterministic, as ONNX policies are. Shutdown, ``expected_frame``, the acceleration
    limiter, the contract variants (clearance cap, history) and scans the contract refuses go
    through :meth:`on_scan` one by one.

    Args:
        ranges: (N, beams) ranges of N scans sharing the angle and range fields.
        stamps_s: (N,) scan times (the caller's clock, ascending).
        poses: (N, 3) latest odometry x, y, yaw at each scan (None: no new odometry).
        odom_stamps_s: (N,) when each of those odometry poses was received.
        frame_id: the scans' frame (checked only with ``expected_frame``).
    """
    stamps, stamps_in = _numbers(stamps_s)
    n = int(stamps.size)
    r = np.asarray(ranges)
    if poses is not None:
        p, _ = _numbers(poses, flatten=True)
        if p.size != 3 * n:
            raise MaplessRuntimeError(f"poses has {p.size} numbers for {n} scans; expected (N, 3)")
        p = p.reshape(n, 3)
        o, odom_in = _numbers(odom_stamps_s)
        if o.size != n:
            raise MaplessRuntimeError(f"odom_stamps_s has {o.size} entries for {n} scans")
        new_odom: npt.NDArray[np.bool_] = np.asarray(np.isfinite(p).all(axis=1))
    else:
        p = np.zeros((n, 3))
        o = np.zeros(n)
        odom_in = o.tolist()
        new_odom = np.zeros(n, dtype=np.bool_)

    def scan(i: int) -> Scan:
        row = r[i] if r.ndim >= 1 and i < r.shape[0] else None  # None: scan_invalid
        return Scan(angle_min, angle_increment, range_min, range_max, row, frame_id=frame_id)

    def one_by_one() -> BatchResult:
        results = []
        for i in range(n):
            if new_odom[i]:
                ctrl.update_odom(p[i, 0], p[i, 1], p[i, 2], odom_in[i])
            results.append(ctrl.on_scan(scan(i), stamps_in[i]))
        return BatchResult.from_steps(results)

    if (
        n == 0
        or ctrl._shutdown
        or ctrl.config.expected_frame
        or ctrl.config.accel_limit
        or ctrl.contract.is_variant  # clearance cap, history: one by one (docs/contract.md)
        or r.ndim != 2
        or r.shape[0] != n
        or r.dtype.kind not in "iuf"
        or not np.isfinite(stamps).all()
        or not np.isfinite(o[new_odom]).all()
    ):
        return one_by_one()
    try:
        compute_sectors(scan(0), ctrl.spec)  # the per-scan checks of the scan's fields
        sectors = compute_sectors_batch(
            r, angle_min, angle_increment, range_min, range_max, ctrl.spec
        )
    except MaplessRuntimeError:
        return one_by_one()
    geometry_error = ctrl._check_geometry(scan(0), int(r.shape[1]))
    for stamp in stamps.tolist():
        ctrl._track_rate(stamp)
        ctrl.last_scan_s = stamp

    # The pose in effect at each scan: the latest finite odometry row, else the current.
    latest = np.maximum.accumulate(np.where(new_odom, np.arange(n), -1))
    has_pose = latest >= 0
    px = np.where(has_pose, p[np.maximum(latest, 0), 0], np.nan)
    py = np.where(has_pose, p[np.maximum(latest, 0), 1], np.nan)
    pyaw = np.where(has_pose, p[np.maximum(latest, 0), 2], np.nan)
    ostamp = np.where(has_pose, o[np.maximum(latest, 0)], ctrl.odom_stamp_s)
    odom_errors = [None if k >= 0 else ctrl.odom_error for k in latest.tolist()]
    if new_odom.any():
        ctrl.odom_error = None
    if ctrl.pose is not None:
        px = np.where(has_pose, px, ctrl.pose[0])
        py = np.where(has_pose, py, ctrl.pose[1])
        pyaw = np.where(has_pose, pyaw, ctrl.pose[2])
        has_pose = np.ones(n, dtype=np.bool_)
    if has_pose[-1]:
        ctrl.pose = (float(px[-1]), float(py[-1]), float(pyaw[-1]))
        ctrl.odom_stamp_s = float(ostamp[-1])

    goal_distance = np.full(n, np.nan)
    distance = np.full(n, np.nan)
    if ctrl.goal is not None:
        distance = np.hypot(ctrl.goal[0] - px, ctrl.goal[1] - py)
    scan_faults = np.asarray(sectors.fault, dtype=np.bool_).reshape(n)
    ages = stamps - ostamp
    # Rows every check of the ladder passes, found with numpy (NaN compares False, so a NaN
    # age or distance goes through the ladder itself); the ladder decides the others.
    timeout = ctrl.config.odom_timeout_s
    with np.errstate(invalid="ignore"):
        clear = (
            ~scan_faults
            & has_pose
            & (ages <= timeout)
            & (ages >= -timeout)
            & (distance > ctrl.config.goal_tolerance_m)
        )
    if geometry_error is not None or ctrl.goal_error is not None or ctrl.goal is None:
        clear[:] = False
    if any(e is not None for e in odom_errors):
        clear &= np.array([e is None for e in odom_errors], dtype=np.bool_)
    verdicts = [RUN] * n
    for i in np.flatnonzero(~clear).tolist():
        verdicts[i] = fault_ladder(
            ctrl.config,
            geometry_error=geometry_error,
            scan_fault=bool(scan_faults[i]),
            goal_set=ctrl.goal is not None,
            goal_error=ctrl.goal_error,
            pose_known=bool(has_pose[i]),
            odom_error=odom_errors[i],
            odom_age_s=float(ages[i]),
            goal_distance_m=float(distance[i]),
        )
    states = [v[0] for v in verdicts]
    faults = [v[1] for v in verdicts]
    details = [v[2] for v in verdicts]
    candidate = np.array([v is RUN for v in verdicts], dtype=np.bool_)
    shown = candidate | np.array(
        [v[0] is ControllerState.GOAL_REACHED for v in verdicts], dtype=np.bool_
    )
    goal_distance[shown] = distance[shown]

    obs = np.full((n, STATE_DIM), np.nan, dtype=np.float32)
    raw_actions = np.full((n, ACTION_DIM), np.nan, dtype=np.float32)
    inference = np.zeros(n)
    running = np.zeros(n, dtype=np.bool_)
    if candidate.any():
        assert ctrl.goal is not None
        idx = np.flatnonzero(candidate)
        obs[idx] = build_states(
            sectors.distances[idx],
            np.stack([px[idx], py[idx], pyaw[idx]], axis=1),
            np.broadcast_to(np.asarray(ctrl.goal, dtype=np.float64), (idx.size, 2)),
            np.zeros((idx.size, ACTION_DIM)),
            ctrl.contract,
        )
        prev = ctrl.prev_action.copy()
        start, exact = 0, False
        if _batchable(ctrl):
            # Batched inference, settled row by row (see _settle_batched); whatever it leaves
            # (a policy error, a non-finite action) goes through the exact one-by-one loop.
            start, prev = _settle_batched(
                ctrl, candidate, obs, raw_actions, inference, running, states, faults, details, prev
            )
            exact = True
        while start < n:
            wrong = _run_policy_steps(
                ctrl,
                start,
                exact,
                prev,
                candidate,
                obs,
                raw_actions,
                inference,
                running,
                states,
                faults,
                details,
            )
            if wrong is None:
                break
            # The prediction of step `wrong`'s commanded action was off: redo the rest.
            prev = actions_to_commands(
                raw_actions[wrong].astype(np.float64), ctrl.robot
            ).action.astype(np.float64)
            start, exact = wrong + 1, True

    command = _zero_commands(n)
    if running.any():
        converted = actions_to_commands(raw_actions[running].astype(np.float64), ctrl.robot)
        for name in ("action", "wheel_mps", "wheel_radps", "linear_x", "angular_z"):
            getattr(command, name)[running] = getattr(converted, name)
    if states[-1] is ControllerState.RUNNING:
        ctrl.prev_action = np.array(command.action[-1], dtype=np.float64)
    else:
        ctrl.prev_action = np.zeros(2, dtype=np.float64)
    if running.any():
        ctrl._prev_command_s = float(stamps[np.flatnonzero(running)[-1]])
    result = BatchResult(
        states=states,
        faults=faults,
        details=details,
        stamps_s=stamps,
        has_sectors=np.ones(n, dtype=np.bool_),
        sectors=np.asarray(sectors.distances, dtype=np.float32),
        blind=np.asarray(sectors.blind, dtype=np.bool_),
        scan_fault=np.asarray(sectors.fault, dtype=np.bool_).reshape(n),
        command=command,
        obs=obs,
        raw_action=raw_actions,
        goal_distance_m=goal_distance,
        inference_s=inference,
    )
    ctrl.last_result = result.step(n - 1)
    return result


def _run_policy_steps(
    ctrl: Controller,
    start: int,
    exact: bool,
    prev: npt.NDArray[np.float64],
    candidate: npt.NDArray[np.bool_],
    obs: npt.NDArray[np.float32],
    raw_actions: npt.NDArray[np.float32],
    inference: npt.NDArray[np.float64],
    running: npt.NDArray[np.bool_],
    states: list[ControllerState],
    faults: list[Fault],
    details: list[str],
) -> int | None:
    """The sequential part of :meth:`on_scan_batch`, from row ``start``.

    Returns the first row whose predicted commanded action turned out wrong (the rows
    after it must be redone with ``exact``), or None.
    """
    act = ctrl.policy.act
    clock = time.perf_counter
    # The previous action as build_states writes it: float32 of a value in [-1, 1]. Kept
    # as Python floats (exactly float32 values) because this loop runs once per scan.
    p0, p1 = prev.astype(np.float32).tolist()
    used: dict[int, tuple[float, float]] = {}  # row -> predicted action fed to the next
    last_running = -1
    n = candidate.size
    running_state, no_fault = ControllerState.RUNNING, Fault.NONE
    for i in range(start, n):
        if not candidate[i]:
            p0 = p1 = 0.0
            last_running = -1
            continue
        row = obs[i]
        row[STATE_DIM - 2] = p0
        row[STATE_DIM - 1] = p1
        if last_running >= 0:
            used[last_running] = (p0, p1)
        if exact:
            running[i] = False
            raw_actions[i] = np.nan
            inference[i] = 0.0
            states[i], faults[i], details[i] = running_state, no_fault, ""
        t0 = clock()
        try:
            raw = np.asarray(act(row), dtype=np.float32).reshape(-1)
        except Exception as exc:  # any policy failure must stop the robot
            states[i], faults[i] = ControllerState.FAULT, Fault.POLICY_ERROR
            details[i] = f"{type(exc).__name__}: {exc}"
            p0 = p1 = 0.0
            last_running = -1
            continue
        inference[i] = clock() - t0
        if raw.shape != (2,) or not (math.isfinite(raw[0]) and math.isfinite(raw[1])):
            states[i], faults[i] = ControllerState.FAULT, Fault.POLICY_ERROR
            details[i] = f"policy returned {raw!r}; expected 2 finite numbers"
            p0 = p1 = 0.0
            last_running = -1
            continue
        raw_actions[i] = raw
        running[i] = True
        if exact:
            exact_action = actions_to_commands(raw.astype(np.float64), ctrl.robot).action
            p0, p1 = exact_action.astype(np.float32).tolist()
        else:
            r0, r1 = raw.tolist()  # float32 values: clipping to [-1, 1] stays exact
            p0 = -1.0 if r0 < -1.0 else 1.0 if r0 > 1.0 else r0
            p1 = -1.0 if r1 < -1.0 else 1.0 if r1 > 1.0 else r1
        last_running = i
    if exact or not used:
        return None
    rows = np.array(sorted(used))
    exact32 = actions_to_commands(raw_actions[rows].astype(np.float64), ctrl.robot).action.astype(
        np.float32
    )
    predicted = np.array([used[k] for k in rows.tolist()], dtype=np.float32)
    bad = np.flatnonzero((exact32 != predicted).any(axis=1))
    return int(rows[bad[0]]) if bad.size else None


#: Batched inference runs over windows of at most this many consecutive running steps
#: (only the rows whose guess changed run again, so a wide window costs little).
SETTLE_WINDOW = 8192
#: A run whose rows keep changing (more than SETTLE_EFFORT evaluations per row settled,
#: beyond SETTLE_WARMUP windows' worth: the first passes settle little while every row
#: converges) narrows its window, down to SETTLE_MIN_WINDOW rows: a policy whose steps
#: settle slowly then costs about what windows of 32 rows cost.
SETTLE_MIN_WINDOW = 32
SETTLE_EFFORT = 32
SETTLE_WARMUP = 16
#: How many rows of the first batched run are checked against one-row ``act`` calls.
_INDEPENDENCE_CHECKS = 4


#: policy -> whether its batched results matched one-state calls (checked once per policy)
_ROWS_CHECKED: weakref.WeakKeyDictionary[Any, bool] = weakref.WeakKeyDictionary()


def _batchable(ctrl: Controller) -> bool:
    """Whether ``ctrl``'s policy may run many states in one call: it says its rows are
    independent (``rows_independent``, as :class:`~mapless.runtime.onnx_policy.OnnxPolicy`
    does) and the first batched run agreed bit for bit with one-row calls (checked once per
    controller in :func:`_settle_batched`)."""
    policy = ctrl.policy
    if not getattr(policy, "rows_independent", False):
        return False
    try:
        return _ROWS_CHECKED.get(policy, True)
    except TypeError:  # not weakly referenceable: no cache, no batches
        return False


def commanded_actions(raw: npt.NDArray[np.float32], robot: RobotProfile) -> npt.NDArray[np.float64]:
    """``actions_to_commands(raw, robot).action`` for an (N, 2) float32 array of finite
    actions, bit for bit (the same float64 operations in the same order; NaN rows give NaN
    here), in a third of the numpy calls: :func:`_settle_batched` needs it once per policy
    call. ``tests/test_replay_batched.py`` holds it to ``actions_to_commands``."""
    top = robot.max_wheel_speed_mps
    wheels: npt.NDArray[np.float64] = np.clip(raw.astype(np.float64), -1.0, 1.0) * top
    left, right = wheels[:, 0], wheels[:, 1]
    v = np.clip(0.5 * (left + right), -robot.max_linear_mps, robot.max_linear_mps)
    half = 0.5 * np.clip(
        (right - left) / robot.wheel_separation_m, -robot.max_angular_radps, robot.max_angular_radps
    )
    half *= robot.wheel_separation_m
    action = np.empty_like(wheels)
    np.clip(v - half, -top, top, out=action[:, 0])
    np.clip(v + half, -top, top, out=action[:, 1])
    action /= top
    return action


def _bits(x: npt.NDArray[np.float32]) -> npt.NDArray[np.uint32]:
    """float32 values as their bit patterns (so -0.0 differs from 0.0, as it would in the CSV)."""
    return np.ascontiguousarray(x).view(np.uint32)


def _rows_agree(ctrl: Controller, states: npt.NDArray[np.float32], out: Any) -> bool:
    """Once per controller: do a few rows of a batched run equal one-row ``act`` calls, bit
    for bit? (They do for onnxruntime's CPU kernels; a policy for which they did not would be
    run one state at a time.)"""
    policy = ctrl.policy
    if policy in _ROWS_CHECKED:
        return _ROWS_CHECKED[policy]
    rows = np.unique(np.linspace(0, states.shape[0] - 1, _INDEPENDENCE_CHECKS).astype(int))
    act = policy.act
    agree = all(
        np.array_equal(
            _bits(np.asarray(act(states[i].copy()), dtype=np.float32).reshape(-1)),
            _bits(np.asarray(out[i], dtype=np.float32)),
        )
        for i in rows.tolist()
    )
    _ROWS_CHECKED[policy] = agree
    if not agree:
        logger.warning(
            "the policy's batched results differ from one-state calls: it runs one state at a time"
        )
    return agree


def _settle_batched(
    ctrl: Controller,
    candidate: npt.NDArray[np.bool_],
    obs: npt.NDArray[np.float32],
    raw_actions: npt.NDArray[np.float32],
    inference: npt.NDArray[np.float64],
    running: npt.NDArray[np.bool_],
    states: list[ControllerState],
    faults: list[Fault],
    details: list[str],
    prev: npt.NDArray[np.float64],
) -> tuple[int, npt.NDArray[np.float64]]:
    """The policy steps of :meth:`on_scan_batch` with many states per policy call, giving
    exactly what one call per step gives.

    Each state holds the previous step's commanded action, so step k's input depends on
    step k-1's output. Within a run of consecutive policy steps this iterates (Jacobi): every
    row of a window holds a guess of its previous action (at first the action held, then
    the commanded action its predecessor's latest output gives) and is run again only when
    that guess changed, bit for bit, since the row was last run: a row's output depends on
    nothing else. The first row's input is known exactly; a row's input is exact when its
    predecessor's was and its guess equals its predecessor's commanded action. Those rows
    are settled (their results are then exactly the one-step results, since a batched run
    equals one-row runs row for row) and the window moves on. Every call settles at least
    its first row, and in practice rows settle after a few runs each.

    Returns the first row not settled (``candidate.size`` when all are) and the commanded
    action that precedes it; the caller finishes from there one step at a time (a policy
    error, a non-finite action, a policy whose rows turned out not to be independent).
    """
    n = candidate.size
    idx = np.flatnonzero(candidate)
    if not idx.size:
        return n, prev
    breaks = np.flatnonzero(np.diff(idx) != 1) + 1
    starts = idx[np.concatenate(([0], breaks))].tolist()
    ends = (idx[np.concatenate((breaks - 1, [idx.size - 1]))] + 1).tolist()
    zero = np.zeros(ACTION_DIM, dtype=np.float64)
    p64 = prev if starts[0] == 0 else zero
    for a, b in zip(starts, ends, strict=True):
        if a > 0:
            p64 = zero  # the step before a run of policy steps stopped: previous action 0
        stop, p64 = _settle_run(ctrl, a, b, p64, obs, raw_actions, inference, running)
        if stop < b:
            return stop, p64
    return n, p64


def _settle_run(
    ctrl: Controller,
    a: int,
    b: int,
    p64: npt.NDArray[np.float64],
    obs: npt.NDArray[np.float32],
    raw_actions: npt.NDArray[np.float32],
    inference: npt.NDArray[np.float64],
    running: npt.NDArray[np.bool_],
) -> tuple[int, npt.NDArray[np.float64]]:
    """:func:`_settle_batched` for one run of policy steps, rows ``a:b`` (``p64``: the
    commanded action before row ``a``). Returns the first row not settled and the commanded
    action before it."""
    act = ctrl.policy.act
    robot = ctrl.robot
    clock = time.perf_counter
    cols = slice(STATE_DIM - ACTION_DIM, STATE_DIM)
    k = b - a
    x_run = obs[a:b]
    guess = np.empty((k, ACTION_DIM), dtype=np.float32)
    guess[:] = p64.astype(np.float32)  # the first guess: the action held
    out = np.empty((k, ACTION_DIM), dtype=np.float32)
    command = np.empty((k, ACTION_DIM), dtype=np.float64)
    command32 = np.empty((k, ACTION_DIM), dtype=np.float32)
    fresh = np.zeros(k, dtype=np.bool_)  # out[j] is the output for the input guess[j]
    nonfinite = np.zeros(k, dtype=np.bool_)  # out[j] is not finite
    share = np.zeros(k)  # per row: its share of the time of the call that last ran it
    done = seen = 0  # rows settled; rows run at least once
    window, effort = SETTLE_WINDOW, 0
    while done < k:
        end = min(done + window, k)
        if end > seen:  # rows new to the window: their predecessor's latest command
            if seen:
                guess[seen:end] = command32[seen - 1]
            seen = end
        rows = done + np.flatnonzero(~fresh[done:end])
        dt = 0.0  # (no row to run: rows beyond a narrowed window whose inputs held)
        if rows.size:
            effort += rows.size
            x = x_run[rows]
            x[:, cols] = guess[rows]
            t0 = clock()
            try:
                y = np.asarray(act(x), dtype=np.float32)
            except Exception:  # the one-step loop names the failure and stops the robot
                return a + done, p64
            dt = clock() - t0
            if y.shape != (rows.size, ACTION_DIM) or not _rows_agree(ctrl, x, y):
                return a + done, p64
            share[rows] = dt / rows.size
            out[rows] = y
            c = commanded_actions(y, robot)
            command[rows] = c
            c32 = c.astype(np.float32)
            command32[rows] = c32
            fresh[rows] = True
            nonfinite[rows] = ~np.isfinite(y).all(axis=1)
            # each row run gives its successor (in the window or not) a new guess, its commanded
            # action; the successor runs again if that changed its guess
            succ = rows + 1
            if succ[-1] == k:
                succ, c32 = succ[:-1], c32[:-1]
            changed = (_bits(c32) != _bits(guess[succ])).any(axis=1)
            guess[succ] = c32
            fresh[succ[changed]] = False
        # rows settle up to the first that must run again, or the first non-finite action
        bad = ~fresh[done:end]
        bad[1:] |= nonfinite[done : end - 1]
        first = np.flatnonzero(bad)
        m = int(first[0]) if first.size else end - done  # rows with exact inputs (>= 1)
        settled = m - 1 if nonfinite[done + m - 1] else m  # ... and a finite action
        if settled:
            rows_s = slice(a + done, a + done + settled)
            obs[rows_s, cols] = guess[done : done + settled]
            raw_actions[rows_s] = out[done : done + settled]
            running[rows_s] = True
            # the call that settled them, shared; without one, each row's share of its last
            inference[rows_s] = dt / settled if dt else share[done : done + settled]
            p64 = command[done + settled - 1].copy()
        if settled < m:  # a non-finite action: the one-step loop makes it a policy fault
            return a + done + settled, p64
        done += settled
        if effort > SETTLE_EFFORT * done + SETTLE_WARMUP * window and window > SETTLE_MIN_WINDOW:
            window = max(window // 4, SETTLE_MIN_WINDOW)  # slow to settle: fewer rows at once
    return b, p64
