"""The example bag shipped in the package (runtime/assets/example_bag, recorded from the simulator):
its content, its generator, and replay on it, including a round trip that reproduces the
recorded commands when the recording's own policy is replayed."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from replay_support import read_steps, recompute_summary, write_tiny_policy

from mapless.runtime.assets import example_bag
from mapless.runtime.replay import (
    LASER_SCAN,
    ODOMETRY,
    TWIST,
    ReplayOptions,
    bag_topics,
    open_bag,
    replay_bag,
    replay_bags,
)

FIXTURES = Path(__file__).resolve().parent / "fixtures"
EXAMPLE = example_bag()  # runtime/assets/example_bag, shipped in the package


def example_goal(bag: Path = EXAMPLE) -> tuple[float, float]:
    text = (bag / "metadata.yaml").read_text()
    line = next(x for x in text.splitlines() if "mapless.goal:" in x)
    x, y = line.split(":", 1)[1].split()
    return float(x), float(y)


def describe(bag: Path) -> dict[str, object]:
    with open_bag(bag) as reader:
        topics = {t.name: (t.msgtype, t.count) for t in bag_topics(reader)}
        scan_conn = [c for c in reader.connections if c.topic == "/scan"]
        first = next(iter(reader.messages(connections=scan_conn)))
        scan = reader.deserialize(first[2], LASER_SCAN)
    return {
        "topics": topics,
        "beams": len(scan.ranges),
        "angle_min": scan.angle_min,
        "frame": scan.header.frame_id,
    }


def test_shipped_example_bag_content() -> None:
    info = describe(EXAMPLE)
    assert info["topics"] == {
        "/scan": (LASER_SCAN, 100),
        "/odom": (ODOMETRY, 100),
        "/cmd_vel": (TWIST, 100),
    }
    assert info["beams"] == 360 and info["angle_min"] == 0.0 and info["frame"] == "base_scan"
    assert sum(p.stat().st_size for p in EXAMPLE.iterdir()) < 400_000  # small
    assert (EXAMPLE / "example_bag.mcap").is_file()


def test_generator_writes_the_same_kind_of_bag(tmp_path: Path) -> None:
    sys.path.insert(0, str(FIXTURES))
    try:
        from make_example_bag import make_example_bag
    finally:
        sys.path.remove(str(FIXTURES))
    bag = make_example_bag(tmp_path / "regenerated", steps=30)
    info = describe(bag)
    shipped = describe(EXAMPLE)
    assert {k: v[0] for k, v in info["topics"].items()} == {  # type: ignore[union-attr]
        k: v[0]
        for k, v in shipped["topics"].items()  # type: ignore[union-attr]
    }
    assert (info["beams"], info["angle_min"], info["frame"]) == (
        shipped["beams"],
        shipped["angle_min"],
        shipped["frame"],
    )
    # The episode itself depends on the simulator's version; what must hold is that the
    # recorded commands are the heuristic's answers to the recorded scans.
    summary = replay_bag(
        bag,
        Heuristic(),
        tmp_path / "out",
        ReplayOptions(goal=example_goal(bag), plots=False, write_bag=False),
    )
    assert summary["agreement"]["n"] >= 20 and summary["agreement"]["angular_mae"] < 1e-6


def test_replay_example_bag_with_onnx_policy(tmp_path: Path) -> None:
    model = write_tiny_policy(tmp_path / "tiny.onnx")
    result = replay_bags([EXAMPLE], model, tmp_path / "out")
    summary = result["bags"][0]
    out = tmp_path / "out"
    for name in ("steps.csv", "summary.json", "sectors.png", "commands.png", "trajectory.png"):
        assert (out / name).stat().st_size > 0
    assert json.loads((out / "summary.json").read_text())["n_scans"] == 100
    again = recompute_summary(read_steps(out / "steps.csv"))
    assert summary["n_policy_steps"] == again["n_policy_steps"] > 90
    assert summary["agreement"]["n"] == again["agreement_n"]
    assert summary["goal"]["source"].startswith("end of recording")


class Heuristic:
    """The simulator's goal-seeking heuristic (mapless.sim.policies.goal_seeking_policy), as a
    replay policy. ``frozen=True`` uses the copy below, the heuristic exactly as it was when the
    shipped example bag was recorded, so that test does not depend on later simulator edits."""

    def __init__(self, frozen: bool = False) -> None:
        if frozen:
            self.act_fn = recorded_heuristic
        else:
            from mapless.sim.policies import goal_seeking_policy

            self.act_fn = goal_seeking_policy()

    def act(self, state: np.ndarray) -> np.ndarray:
        return np.asarray(self.act_fn(state), dtype=np.float32)


def recorded_heuristic(obs: np.ndarray) -> np.ndarray:
    """goal_seeking_policy as of the shipped example bag (one state)."""
    o = np.atleast_2d(np.asarray(obs, dtype=np.float64))
    sectors = o[:, :9]
    bearing = np.arctan2(o[:, 10], o[:, 11])
    front = sectors[:, 3:6].min(axis=1)
    left = sectors[:, 5:9].min(axis=1)
    right = sectors[:, 0:4].min(axis=1)
    turn = np.clip(1.5 * bearing, -1.0, 1.0)
    avoid = np.where(front < 0.15, np.where(left > right, 1.0, -1.0), 0.0)
    turn = np.where(front < 0.15, avoid, turn + 0.6 * (right - left))
    speed = np.clip((front - 0.06) * 4.0, 0.0, 1.0) * np.clip(1.0 - np.abs(bearing) / 2.0, 0.2, 1.0)
    actions = np.stack([speed - 0.5 * turn, speed + 0.5 * turn], axis=1)
    out: np.ndarray = np.clip(actions, -1.0, 1.0).astype(np.float32)[0]
    return out


def test_replaying_the_recording_policy_reproduces_its_commands(tmp_path: Path) -> None:
    """Scan → state in replay equals the simulator's (the same contract), and recorded commands
    are aligned to the right scans: the heuristic's replayed commands match its recorded ones."""
    summary = replay_bag(
        EXAMPLE,
        Heuristic(frozen=True),
        tmp_path / "out",
        ReplayOptions(goal=example_goal(), plots=False, write_bag=False),
    )
    agreement = summary["agreement"]
    assert summary["n_policy_steps"] >= 95 and agreement["n"] >= 95
    assert agreement["angular_mae"] < 1e-6 and agreement["linear_mae"] < 1e-6
    assert agreement["angular_sign_agreement"] == 1.0
    assert agreement["angular_correlation"] > 0.999999


def test_demo_bags_lists_the_example_first() -> None:
    from mapless.runtime.data import SHARED_BAGS, existing_shared
    from mapless.runtime.replay import EXAMPLE_BAG, demo_bags

    assert demo_bags(include_shared=False) == [EXAMPLE_BAG] and EXAMPLE_BAG == EXAMPLE
    assert demo_bags() == [EXAMPLE, *existing_shared(SHARED_BAGS).values()]
