"""Batched inference in bag replay gives exactly the sequential controller's steps.

``Controller.on_scan_batch`` runs many policy steps per policy call (runtime/controller/
batch.py, ``_settle_batched``) although each state holds the previous step's command. Here
its results are compared with one ``on_scan`` per scan: value for value on synthetic
scenarios that reach every fault (policy errors, non-finite actions, stale and missing
odometry, scans without a valid beam, goal reached, twist limits that bind), and byte for
byte in ``steps.csv`` (all but the policy-time column) on the example bag, every shared
recording and a bag with faults and time gaps, with the shipped ONNX policy.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import BAGS, require_shared
from replay_support import Message, laser_scan, odometry, typestore, write_ros2_bag
from test_controller import (
    assert_same_controller_state,
    assert_same_steps,
    batch_scenario,
    run_batches,
    run_one_by_one,
)

from mapless.runtime import Contract, Scan
from mapless.runtime.assets import example_bag, policy_onnx
from mapless.runtime.contract import actions_to_commands
from mapless.runtime.controller import BatchResult, Controller, ControllerConfig, Fault
from mapless.runtime.controller import batch as batch_module
from mapless.runtime.onnx_policy import OnnxPolicy
from mapless.runtime.replay import ReplayOptions, replay_bag


class RowwisePolicy:
    """Deterministic and elementwise (so a batch equals its rows bit for bit), depending
    strongly on the previous action; NaN near obstacles, raises in a band of goal bearings,
    saturates (beyond ±1) elsewhere."""

    rows_independent = True

    def __init__(self, seed: int = 0, fail: bool = True) -> None:
        rng = np.random.default_rng(seed)
        # a weak dependence on the previous action, as trained policies have (contracting)
        self.w = (rng.normal(0.0, 1.0, size=(6,)) * [0.4, 0.4, 1.0, 0.4, 0.4, 1.0]).astype(
            np.float32
        )
        self.fail = fail
        self.calls = 0
        self.rows = 0

    def act(self, state: np.ndarray) -> np.ndarray:
        self.calls += 1
        x = np.asarray(state, dtype=np.float32)
        self.rows += 1 if x.ndim == 1 else x.shape[0]
        if self.fail and np.any((x[..., 10] > 0.30) & (x[..., 10] < 0.33)):
            raise RuntimeError("session died")
        w = self.w
        left = np.tanh(w[0] * x[..., 12] + w[1] * x[..., 13] + w[2] * x[..., 4] + 0.3)
        right = np.tanh(w[3] * x[..., 13] - w[4] * x[..., 12] + w[5] * x[..., 10])
        out = np.stack([np.float32(1.2) * left, np.float32(1.2) * right], axis=-1)
        if self.fail:
            out = np.where((x[..., 4] < 0.05)[..., None], np.float32(np.nan), out)
        return np.asarray(out, dtype=np.float32)


class DriftingPolicy(RowwisePolicy):
    """Claims independent rows but gives batches other numbers than single states."""

    def act(self, state: np.ndarray) -> np.ndarray:
        out = super().act(state)
        return out if np.ndim(state) == 1 else out * np.float32(0.999)


def compare(policy_seq: Any, policy_bat: Any, seed: int, contract: Contract | None = None) -> Any:
    config = ControllerConfig(contract=contract or Contract())
    sc = batch_scenario(seed)
    seq_ctrl, bat_ctrl = Controller(policy_seq, config), Controller(policy_bat, config)
    for ctrl in (seq_ctrl, bat_ctrl):
        ctrl.set_goal(1.0, 0.5)
    seq = run_one_by_one(seq_ctrl, sc)
    bat = run_batches(bat_ctrl, sc, cuts=[1, 37, 38, 150, 151 + seed])
    assert_same_steps(seq, bat)
    assert_same_controller_state(seq_ctrl, bat_ctrl)
    return seq


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_batched_inference_equals_one_scan_at_a_time(seed: int) -> None:
    policy = RowwisePolicy(seed)
    seq = compare(RowwisePolicy(seed), policy, seed)
    kinds = {(s.state.value, s.fault) for s in seq}
    assert ("running", Fault.NONE) in kinds and ("fault", Fault.POLICY_ERROR) in kinds
    assert ("fault", Fault.ODOM_STALE) in kinds and ("fault", Fault.SCAN_FAULT) in kinds
    assert policy.rows > policy.calls  # it did run several states per call


def test_batched_inference_when_twist_limits_bind() -> None:
    robot = dataclasses.replace(Contract().robot, max_linear_mps=0.1, max_angular_radps=1.0)
    policy = RowwisePolicy(5, fail=False)
    compare(RowwisePolicy(5, fail=False), policy, 5, Contract(robot=robot))
    assert policy.rows > policy.calls  # several states per call, also with the limits binding


def test_a_policy_whose_batches_differ_runs_one_state_at_a_time() -> None:
    policy = DriftingPolicy(1, fail=False)
    compare(RowwisePolicy(1, fail=False), policy, 1)
    assert batch_module._ROWS_CHECKED[policy] is False


@pytest.mark.parametrize("narrow", [False, True])
def test_long_runs_of_policy_steps_settle_in_windows(
    narrow: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Thousands of consecutive policy steps with the shipped ONNX policy: identical, and
    far fewer onnxruntime calls than steps; also with the window narrowed at every call (as
    for a policy that settles slowly), when rows beyond the window get new guesses."""
    if narrow:
        monkeypatch.setattr(batch_module, "SETTLE_EFFORT", 0)
        monkeypatch.setattr(batch_module, "SETTLE_WARMUP", 0)
        monkeypatch.setattr(batch_module, "SETTLE_WINDOW", 512)
    rng = np.random.default_rng(4)
    n, beams = 3000, 360
    ranges = rng.uniform(0.3, 3.0, (n, beams)).astype(np.float32)
    ranges[rng.random((n, beams)) < 0.3] = np.inf
    stamps = 0.2 * np.arange(n) + 1.0
    poses = np.column_stack([np.linspace(0, 2, n), np.linspace(0, -1, n), np.linspace(0, 6, n)])
    results = {}
    for name in ("one", "batch"):
        policy = OnnxPolicy(policy_onnx())
        calls = [0]
        act = policy.act

        def counted(state: Any, out: Any = None, act: Any = act, calls: list[int] = calls) -> Any:
            calls[0] += 1
            return act(state, out)

        policy.act = counted  # type: ignore[method-assign]
        io = policy.single_step_io

        def counted_io(io: Any = io, calls: list[int] = calls) -> Any:
            """The controller's one-state path runs the bound session, not act: count it."""
            obs, action, run = io()

            def run_counted() -> None:
                calls[0] += 1
                run()

            return obs, action, run_counted

        policy.single_step_io = counted_io  # type: ignore[method-assign]
        ctrl = Controller(policy)
        ctrl.set_goal(5.0, 5.0)
        steps: list[Any] = []
        if name == "one":
            for i in range(n):
                ctrl.update_odom(*poses[i].tolist(), float(stamps[i]) - 0.01)
                steps.append(
                    ctrl.on_scan(
                        Scan(0.0, 2 * math.pi / beams, 0.12, 3.5, ranges[i]), float(stamps[i])
                    )
                )
        else:
            for a in range(0, n, 1024):
                b = min(a + 1024, n)
                out = ctrl.on_scan_batch(
                    ranges[a:b],
                    0.0,
                    2 * math.pi / beams,
                    0.12,
                    3.5,
                    stamps[a:b],
                    poses[a:b],
                    stamps[a:b] - 0.01,
                )
                steps.extend(out.step(i) for i in range(len(out)))
        results[name] = (steps, calls[0])
    assert_same_steps(results["one"][0], results["batch"][0])
    assert results["one"][1] == n
    assert results["batch"][1] < n / 4


# --------------------------------------------------------------------------- whole replays


def sequential_on_scan_batch(
    ctrl: Controller,
    ranges: Any,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    stamps_s: Any,
    poses: Any = None,
    odom_stamps_s: Any = None,
    frame_id: str = "",
) -> BatchResult:
    """What the node's controller does: update_odom and on_scan, one scan at a time."""
    results = []
    for i in range(len(stamps_s)):
        if poses is not None and np.isfinite(poses[i]).all():
            ctrl.update_odom(*[float(v) for v in poses[i]], float(odom_stamps_s[i]))
        scan = Scan(angle_min, angle_increment, range_min, range_max, ranges[i], frame_id=frame_id)
        results.append(ctrl.on_scan(scan, float(stamps_s[i])))
    return BatchResult.from_steps(results)


def steps_without_timing(path: Path) -> list[str]:
    """steps.csv's lines without the inference_us column (wall time, differs run to run)."""
    lines = path.read_text().splitlines()
    col = lines[0].split(",").index("inference_us")
    return [",".join(c for k, c in enumerate(line.split(",")) if k != col) for line in lines]


def faulty_bag(path: Path) -> Path:
    """Scans with gaps (2 s without scans, odometry stopping), all-NaN scans, a geometry
    change and non-finite odometry, between long runs of policy steps."""
    store = typestore()
    rng = np.random.default_rng(11)
    t0 = 1_760_000_000 * 10**9
    messages: list[Message] = []
    k_time = 0
    for k in range(400):
        k_time += 200_000_000 if k not in (120, 300) else 2_000_000_000  # stamp gaps
        t = t0 + k_time
        beams, angle_min, inc = (
            (360, 0.0, 2 * math.pi / 360) if k < 250 else (181, -math.pi / 2, math.pi / 180)
        )
        ranges = rng.uniform(0.3, 3.0, beams).astype(np.float32)
        ranges[rng.random(beams) < 0.2] = np.inf
        if k in (50, 51, 200):
            ranges[:] = np.nan  # no valid beam
        messages.append(
            Message(
                "/scan",
                "sensor_msgs/msg/LaserScan",
                t + 5_000_000,
                laser_scan(store, t, ranges, angle_min=angle_min, angle_increment=inc),
            )
        )
        if not 160 <= k < 170:  # odometry stops for 2 s: stale
            x = 0.01 * k if k != 90 else float("nan")
            messages.append(
                Message(
                    "/odom", "nav_msgs/msg/Odometry", t, odometry(store, t, x, 0.005 * k, 0.01 * k)
                )
            )
    written: Path = write_ros2_bag(path, messages)
    return written


def both_ways(bag: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, **options: Any) -> None:
    opts = ReplayOptions(write_bag=False, plots=False, **options)
    replay_bag(bag, policy_onnx(), tmp_path / "batched", opts)
    with monkeypatch.context() as m:
        m.setattr(Controller, "on_scan_batch", sequential_on_scan_batch)
        replay_bag(bag, policy_onnx(), tmp_path / "sequential", opts)
    batched = steps_without_timing(tmp_path / "batched" / "steps.csv")
    sequential = steps_without_timing(tmp_path / "sequential" / "steps.csv")
    assert len(batched) == len(sequential) > 1
    for k, (a, b) in enumerate(zip(batched, sequential, strict=True)):
        assert a == b, f"steps.csv line {k} differs:\n{a}\n{b}"


@pytest.mark.parametrize("name", sorted(BAGS))
def test_replay_of_each_shared_bag_is_byte_identical(
    name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    both_ways(require_shared(BAGS[name]), tmp_path, monkeypatch)


def test_replay_of_the_example_bag_is_byte_identical(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    both_ways(example_bag(), tmp_path, monkeypatch)


def test_replay_around_faults_and_gaps_is_byte_identical(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    bag = faulty_bag(tmp_path / "faulty")
    both_ways(bag, tmp_path, monkeypatch, goal=(3.0, 2.0))
    steps = steps_without_timing(tmp_path / "batched" / "steps.csv")
    faults = {line.rsplit(",", 1)[1] for line in steps[1:]}
    assert {"", "odometry_stale", "no_valid_frontal_beam"} <= faults


@pytest.mark.parametrize("limits", [None, (0.1, 1.0), (0.05, 0.3)])
def test_commanded_actions_equal_actions_to_commands_bit_for_bit(
    limits: tuple[float, float] | None,
) -> None:
    robot = Contract().robot
    if limits is not None:
        robot = dataclasses.replace(robot, max_linear_mps=limits[0], max_angular_radps=limits[1])
    rng = np.random.default_rng(7)
    raw = np.concatenate(
        [
            rng.uniform(-1.5, 1.5, (5000, 2)),
            rng.normal(0.0, 1e-3, (500, 2)),
            [[1.0, -1.0], [-0.0, 0.0], [np.inf, -np.inf], [1e-30, -1e-30]],
        ]
    ).astype(np.float32)
    got = batch_module.commanded_actions(raw, robot)
    want = actions_to_commands(raw.astype(np.float64), robot).action
    assert np.array_equal(got.view(np.uint64), want.view(np.uint64))


@pytest.mark.parametrize("repeated", [0.0, 0.5, 0.9, 1.0])
def test_steps_csv_numbers_equal_one_percent_per_row(repeated: float) -> None:
    """steps.csv's column-wise formatting (each distinct value once, then a join or one
    ``%`` per row) gives exactly what one ``%`` per row gives: -0.0 vs 0.0, NaN, inf, and
    columns from all distinct to all equal."""
    from mapless.runtime.replay.table import _number_text

    rng = np.random.default_rng(int(repeated * 10))
    k = 700
    formats = ["%.6f", "%d", *["%.6g"] * 6, *["%.7g"] * 6, *["%.9g"] * 6, "%.3f"]
    block = rng.normal(0.0, 3.0, (k, len(formats)))
    block[:, 1] = rng.integers(0, 2000, k)
    few = rng.random(len(formats)) < repeated  # these columns take a handful of values
    few[1] = False  # the beam count stays an integer
    palette = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 1.0, 0.1, 3.5, -2.75, 1e-7])
    for j in np.flatnonzero(few):
        block[:, j] = rng.choice(palette, k)
    block[rng.random((k, len(formats))) < 0.01] = -0.0
    want = [",".join(formats) % tuple(row) for row in block.tolist()]
    assert _number_text(block, formats) == want
