"""Replay of the real recordings in ../shared/data/bags (all three, plus one converted to MCAP).

Each replay must write every output, and summary.json must agree with steps.csv (recomputed
here from the CSV).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import BAGS, require_shared
from replay_support import convert_to_mcap, read_steps, recompute_summary, write_tiny_policy

from mapless.runtime.contract import N_SECTORS, STATE_LAYOUT
from mapless.runtime.replay import ReplayOptions, csv_columns, open_bag, replay_bag


@pytest.fixture(scope="module")
def policy_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_policy(tmp_path_factory.mktemp("policy") / "tiny.onnx")


def check_consistent(out: Path) -> dict[str, Any]:
    """Every output exists and summary.json's numbers match a recomputation from steps.csv."""
    for name in ("steps.csv", "summary.json", "sectors.png", "commands.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert (out / "replay_bag" / "metadata.yaml").is_file()
    assert list((out / "replay_bag").glob("*.mcap"))
    summary = json.loads((out / "summary.json").read_text())
    steps = read_steps(out / "steps.csv")
    assert list(steps) == csv_columns()
    again = recompute_summary(steps)
    assert summary["n_scans"] == again["n_scans"]
    assert summary["n_policy_steps"] == again["n_policy_steps"]
    assert summary["n_faults"] == again["n_faults"]
    assert summary["faults"] == again["faults"]
    assert summary["n_scan_faults"] == again["n_scan_faults"]
    assert summary["blind_sector_rate"] == pytest.approx(again["blind_sector_rate"], abs=1e-12)
    assert summary["blind_sector_rate_per_sector"] == pytest.approx(
        again["blind_sector_rate_per_sector"], abs=1e-12
    )
    assert summary["commands"]["linear_x_mps"]["mean"] == pytest.approx(again["linear_mean"])
    assert summary["commands"]["angular_z_radps"]["max"] == pytest.approx(again["angular_max"])
    if again["inference_p50"] is not None:
        assert summary["inference_us"]["p50"] == pytest.approx(again["inference_p50"], abs=0.01)
        assert summary["inference_us"]["max"] == pytest.approx(again["inference_max"], abs=0.01)
    if "agreement_n" in again:
        agreement = summary["agreement"]
        assert agreement["n"] == again["agreement_n"]
        assert agreement["angular_sign_agreement"] == pytest.approx(again["angular_sign_agreement"])
        if again["angular_correlation"] is None:
            assert agreement["angular_correlation"] is None
        else:
            assert agreement["angular_correlation"] == pytest.approx(
                again["angular_correlation"], abs=1e-6
            )
    # The state vector in the CSV is the contract's: sectors / max_range.
    running = np.array(steps["state"]) == "running"
    sectors = np.array([[float(v) for v in steps[f"sector_{k}"]] for k in range(N_SECTORS)]).T
    obs = np.array([[float(v) for v in steps[f"obs_{name}"]] for name in STATE_LAYOUT[:9]]).T
    np.testing.assert_allclose(obs[running], sectors[running] / 3.5, atol=2e-6)
    return summary


def output_bag_counts(out: Path) -> dict[str, int]:
    with open_bag(out / "replay_bag") as reader:
        return {c.topic: c.msgcount for c in reader.connections}


def test_neato_sqlite3(policy_path: Path, tmp_path: Path) -> None:
    bag = require_shared(BAGS["neato"])
    summary = replay_bag(bag, policy_path, tmp_path / "out")
    check_consistent(tmp_path / "out")
    assert summary["n_scans"] == 153
    assert summary["topics"] == {
        "scan": "/scan",
        "odom": "/odom",
        "cmd": "/cmd_vel",
        "cmd_type": "geometry_msgs/msg/Twist",
    }
    # The Neato's own types are skipped with a warning that names them.
    assert summary["bag"]["skipped_unknown_types"] == [
        "/accel (neato2_interfaces/msg/Accel)",
        "/bump (neato2_interfaces/msg/Bump)",
    ]
    assert any("neato2_interfaces/msg/Accel" in w for w in summary["warnings"])
    assert summary["goal"]["source"].startswith("end of recording")
    assert summary["agreement"]["n"] > 50
    # The Neato's laser is mounted backwards: /tf_static says base_link -> base_laser_link
    # has yaw 180°, and replay uses it.
    assert abs(summary["controller"]["mount_yaw_rad"]) == pytest.approx(math.pi, abs=1e-3)
    assert summary["controller"]["mount_yaw_source"] == "/tf_static base_link <- base_laser_link"
    counts = output_bag_counts(tmp_path / "out")
    assert counts["/scan"] == 153 and counts["/odom"] == 166
    assert counts["/tf"] == 498 and counts["/tf_static"] == 2  # so viewers can place scans
    assert counts["/mapless/cmd_vel"] == counts["/mapless/wheel_velocities"] == 153


def test_tb3_gazebo_uses_recording_time(policy_path: Path, tmp_path: Path) -> None:
    bag = require_shared(BAGS["tb3"])
    summary = replay_bag(bag, policy_path, tmp_path / "out", ReplayOptions(goal=(1.0, 0.5)))
    check_consistent(tmp_path / "out")
    steps = read_steps(tmp_path / "out" / "steps.csv")
    # Header stamps are simulation time (~1937 s); alignment used recording time, so odometry
    # (recorded at ~30 Hz) is fresh at every scan and the policy ran on every scan.
    assert float(steps["header_stamp_s"][0]) < 1e5 < float(steps["bag_time_ns"][0]) * 1e-9
    assert summary["n_scans"] == 78
    assert summary["goal"] == {"source": "--goal", "frame": "odometry", "x": 1.0, "y": 0.5}
    assert summary["n_faults"] == 0 and summary["n_policy_steps"] == 78
    assert summary["controller"]["mount_yaw_rad"] == 0.0  # no /tf_static in this bag
    assert summary["agreement"]["n"] > 0


def test_hokuyo_ros1_without_odometry(policy_path: Path, tmp_path: Path) -> None:
    bag = require_shared(BAGS["hokuyo"])
    summary = replay_bag(bag, policy_path, tmp_path / "out")
    check_consistent(tmp_path / "out")
    assert summary["bag"]["storage"] == "rosbag1"
    assert summary["n_scans"] == 1265
    assert summary["topics"]["odom"] is None and summary["agreement"] is None
    assert summary["goal"]["source"] == "fixed (no odometry)"
    assert (summary["goal"]["x"], summary["goal"]["y"]) == (2.0, 0.0)
    assert "no odometry" in summary["goal"]["note"]
    assert any("no odometry" in w for w in summary["warnings"])
    # 10 Hz scans against a 5 Hz contract: reported.
    assert any("10.0 Hz" in w for w in summary["warnings"])
    counts = output_bag_counts(tmp_path / "out")
    assert counts["/scan"] == 1265 and counts["/mapless/cmd_vel"] == 1265


def test_tb3_converted_to_mcap_gives_same_steps(policy_path: Path, tmp_path: Path) -> None:
    bag = require_shared(BAGS["tb3"])
    mcap = convert_to_mcap(bag, tmp_path / "walker_mcap")
    assert list(mcap.glob("*.mcap"))
    options = ReplayOptions(plots=False, write_bag=False)
    a = replay_bag(bag, policy_path, tmp_path / "a", options)
    b = replay_bag(mcap, policy_path, tmp_path / "b", options)
    assert b["bag"]["storage"] == "rosbag2-mcap" and a["bag"]["storage"] == "rosbag2-sqlite3"
    steps_a = read_steps(tmp_path / "a" / "steps.csv")
    steps_b = read_steps(tmp_path / "b" / "steps.csv")
    for column in csv_columns():
        if column != "inference_us":
            assert steps_a[column] == steps_b[column], column
    assert a["agreement"] == b["agreement"]


def test_replay_of_output_bag_reproduces_commands(policy_path: Path, tmp_path: Path) -> None:
    """The output MCAP holds the original scans and odometry: replaying it gives the same
    commands, and its own /mapless/cmd_vel is recognized as a command topic."""
    bag = require_shared(BAGS["tb3"])
    first = replay_bag(bag, policy_path, tmp_path / "first", ReplayOptions(plots=False))
    second = replay_bag(
        tmp_path / "first" / "replay_bag",
        policy_path,
        tmp_path / "second",
        ReplayOptions(plots=False, write_bag=False, cmd_topic="/mapless/cmd_vel"),
    )
    assert second["n_scans"] == first["n_scans"]
    agreement = second["agreement"]
    assert agreement["n"] == first["n_policy_steps"]
    assert agreement["angular_sign_agreement"] == 1.0
    assert agreement["angular_mae"] == pytest.approx(0.0, abs=1e-9)
    assert math.isclose(agreement["angular_correlation"], 1.0, abs_tol=1e-9)


def test_output_bag_commands_match_steps_csv(policy_path: Path, tmp_path: Path) -> None:
    bag = require_shared(BAGS["neato"])
    replay_bag(bag, policy_path, tmp_path / "out", ReplayOptions(plots=False))
    steps = read_steps(tmp_path / "out" / "steps.csv")
    got: dict[str, list[object]] = {"twist": [], "wheels": [], "status": [], "t": []}
    with open_bag(tmp_path / "out" / "replay_bag") as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            "/scan": "sensor_msgs/msg/LaserScan",
            "/odom": "nav_msgs/msg/Odometry",
            "/mapless/cmd_vel": "geometry_msgs/msg/Twist",
            "/mapless/wheel_velocities": "std_msgs/msg/Float64MultiArray",
            "/mapless/status": "std_msgs/msg/String",
            "/mapless/sectors": "visualization_msgs/msg/MarkerArray",  # test_replay_markers.py
            "/tf": "tf2_msgs/msg/TFMessage",
            "/tf_static": "tf2_msgs/msg/TFMessage",
        }
        mapless = [
            c
            for c in reader.connections
            if c.topic.startswith("/mapless/") and c.topic != "/mapless/sectors"
        ]
        for conn, t_ns, raw in reader.messages(connections=mapless):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/mapless/cmd_vel":
                got["twist"].append((msg.linear.x, msg.angular.z))
                got["t"].append(t_ns)
            elif conn.topic == "/mapless/wheel_velocities":
                got["wheels"].append(tuple(msg.data.tolist()))
            else:
                got["status"].append(json.loads(msg.data))
    assert got["t"] == [int(v) for v in steps["bag_time_ns"]]
    np.testing.assert_allclose(
        got["twist"],
        [[float(v), float(w)] for v, w in zip(steps["linear_x"], steps["angular_z"], strict=True)],
        rtol=1e-8,
    )
    np.testing.assert_allclose(
        got["wheels"],
        [
            [float(a), float(b)]
            for a, b in zip(steps["wheel_left_radps"], steps["wheel_right_radps"], strict=True)
        ],
        rtol=1e-8,
    )
    assert [s["state"] for s in got["status"]] == steps["state"]
    assert [s["fault"] for s in got["status"]] == steps["fault"]
