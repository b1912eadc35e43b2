"""Replay gives exactly what the node's controller gives when the bag's messages are fed to it
one by one in recording order (update_odom per odometry message, on_scan per scan), also
across scan-geometry changes, late and stale odometry, and non-finite odometry."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from replay_support import (
    GoalSeekingStub,
    Message,
    laser_scan,
    odometry,
    read_steps,
    twist,
    typestore,
    write_ros2_bag,
)

from mapless.runtime.controller import Controller, ControllerConfig, yaw_from_quaternion
from mapless.runtime.replay import ReplayOptions, open_bag, replay_bag


def varied_bag(path: Path) -> Path:
    store = typestore()
    rng = np.random.default_rng(7)
    t0 = 1_750_000_000 * 10**9
    messages: list[Message] = []
    for k in range(60):
        t = t0 + k * 200_000_000
        if k < 20:
            beams, angle_min, inc = 360, 0.0, 2 * math.pi / 360
        elif k < 40:
            beams, angle_min, inc = 720, -math.pi, 2 * math.pi / 720  # another driver
        else:
            beams, angle_min, inc = 181, -math.pi / 2, math.pi / 180  # frontal half only
        ranges = rng.uniform(0.2, 4.5, beams).astype(np.float32)
        ranges[rng.random(beams) < 0.1] = np.inf
        ranges[rng.random(beams) < 0.05] = 0.0  # another "no return" coding
        if k == 30:
            ranges[:] = np.nan  # a scan without a valid beam
        messages.append(
            Message(
                "/scan",
                "sensor_msgs/msg/LaserScan",
                t + 7_000_000,
                laser_scan(store, t, ranges, angle_min=angle_min, angle_increment=inc),
            )
        )
        # Odometry from scan 3 on, at 10 Hz, with a 1.2 s gap (stale) and one NaN pose.
        if k >= 3 and not 45 <= k < 51:
            for half in (0, 1):
                x, y, yaw = 0.03 * k, 0.01 * k, 0.02 * k
                if k == 25 and half == 1:
                    x = float("nan")
                messages.append(
                    Message(
                        "/odom",
                        "nav_msgs/msg/Odometry",
                        t + half * 100_000_000,
                        odometry(store, t, x, y, yaw),
                    )
                )
        if k % 3 == 0:
            messages.append(
                Message(
                    "/cmd_vel",
                    "geometry_msgs/msg/Twist",
                    t + 20_000_000,
                    twist(store, 0.1, 0.2 * math.sin(k / 5)),
                )
            )
    return write_ros2_bag(path, messages)


def sequential(bag: Path, goal: tuple[float, float]) -> list[Any]:
    """The node's way: every message in recording order into one Controller."""
    controller = Controller(GoalSeekingStub(), ControllerConfig())
    controller.set_goal(*goal)
    results = []
    with open_bag(bag) as reader:
        for conn, t_ns, raw in reader.messages():
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/odom":
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                controller.update_odom(
                    p.x, p.y, yaw_from_quaternion(q.x, q.y, q.z, q.w), t_ns * 1e-9
                )
            elif conn.topic == "/scan":
                results.append(controller.on_scan(msg, t_ns * 1e-9))
    return results


def test_replay_equals_feeding_the_controller_message_by_message(tmp_path: Path) -> None:
    bag = varied_bag(tmp_path / "varied")
    goal = (5.0, 2.0)
    summary = replay_bag(
        bag,
        GoalSeekingStub(),
        tmp_path / "out",
        ReplayOptions(goal=goal, write_bag=False, plots=False),
    )
    steps = read_steps(tmp_path / "out" / "steps.csv")
    expected = sequential(bag, goal)
    assert len(expected) == summary["n_scans"] == 60
    assert steps["state"] == [r.state.value for r in expected]
    assert steps["fault"] == [r.fault.value for r in expected]
    for name in ("linear_x", "angular_z"):
        got = np.array([float(v) for v in steps[name]])
        want = np.array([float(getattr(r.command, name)) for r in expected])
        np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-12)
    obs = np.array([[float(steps[c][i]) for c in steps if c.startswith("obs_")] for i in range(60)])
    for i, r in enumerate(expected):
        if r.obs is None:
            assert np.isnan(obs[i]).all()
        else:
            np.testing.assert_allclose(obs[i], r.obs, rtol=1e-6, atol=1e-7)
    # The scenario reaches what it was built for.
    faults = summary["faults"]
    assert faults["no_odometry"] == 3 and faults["odometry_stale"] == 4
    assert faults["no_valid_frontal_beam"] == 1
    assert summary["scan"]["beams"] == [181, 360, 720]
    assert any("non-finite pose" in w for w in summary["warnings"])


def test_output_bag_keeps_every_message_including_after_the_last_scan(tmp_path: Path) -> None:
    bag = varied_bag(tmp_path / "varied")  # odometry continues 93 ms after the last scan
    replay_bag(
        bag, GoalSeekingStub(), tmp_path / "out", ReplayOptions(goal=(5.0, 2.0), plots=False)
    )
    with open_bag(bag) as reader:
        original = {c.topic: c.msgcount for c in reader.connections}
        last_scan = max(t for c, t, _ in reader.messages() if c.topic == "/scan")
        last_odom = max(t for c, t, _ in reader.messages() if c.topic == "/odom")
    assert last_odom > last_scan
    with open_bag(tmp_path / "out" / "replay_bag") as reader:
        written = {c.topic: c.msgcount for c in reader.connections}
        times = [t for _, t, _ in reader.messages()]
    assert written["/scan"] == original["/scan"] and written["/odom"] == original["/odom"]
    assert written["/mapless/cmd_vel"] == original["/scan"]
    assert times == sorted(times) and times[-1] == last_odom
