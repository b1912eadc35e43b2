"""Bad input to `mapless replay`: each case gives a clear message, never a traceback, and a
failed replay never leaves an output folder that looks complete. Bags are written here with
the rosbags writer."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from replay_support import (
    GoalSeekingStub,
    Message,
    laser_scan,
    odometry,
    read_steps,
    simple_bag_messages,
    strip_definitions,
    twist,
    typestore,
    write_ros1_bag,
    write_ros2_bag,
    write_tiny_policy,
)

from mapless.cli import main
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.replay import ReplayOptions, replay_bag, replay_bags

FAST = ReplayOptions(plots=False, write_bag=False)


@pytest.fixture(scope="module")
def store():  # type: ignore[no-untyped-def]
    return typestore()


@pytest.fixture(scope="module")
def good_bag(tmp_path_factory: pytest.TempPathFactory, store) -> Path:  # type: ignore[no-untyped-def]
    return write_ros2_bag(
        tmp_path_factory.mktemp("bags") / "good", simple_bag_messages(store, n_scans=30)
    )


def replay_error(bag: Path, out: Path, options: ReplayOptions = FAST) -> str:
    with pytest.raises(MaplessRuntimeError) as info:
        replay_bag(bag, GoalSeekingStub(), out, options)
    assert not out.exists() or not any(out.iterdir()), "failed replay left output behind"
    leftovers = [p.name for p in out.parent.iterdir() if ".partial-" in p.name]
    assert not leftovers, leftovers
    return str(info.value)


def test_missing_file(tmp_path: Path) -> None:
    message = replay_error(tmp_path / "nope.bag", tmp_path / "out")
    assert "does not exist" in message and "nope.bag" in message


def test_folder_that_is_not_a_bag(tmp_path: Path) -> None:
    (tmp_path / "stuff").mkdir()
    (tmp_path / "stuff" / "notes.txt").write_text("hi")
    message = replay_error(tmp_path / "stuff", tmp_path / "out")
    assert "not a ROS 2 bag" in message and "metadata.yaml" in message and "notes.txt" in message


def test_storage_file_resolves_to_its_bag_folder(good_bag: Path, tmp_path: Path) -> None:
    db3 = next(good_bag.glob("*.db3"))
    summary = replay_bag(db3, GoalSeekingStub(), tmp_path / "out", FAST)
    assert summary["bag"]["path"] == str(good_bag) and summary["n_scans"] == 30


@pytest.mark.parametrize("keep", [0.5, 0.1])
def test_truncated_sqlite3(good_bag: Path, tmp_path: Path, keep: float) -> None:
    bag = tmp_path / "truncated"
    bag.mkdir()
    (bag / "metadata.yaml").write_bytes((good_bag / "metadata.yaml").read_bytes())
    db3 = next(good_bag.glob("*.db3"))
    data = db3.read_bytes()
    (bag / db3.name).write_bytes(data[: int(len(data) * keep)])
    message = replay_error(bag, tmp_path / "out")
    assert "corrupt or truncated" in message and str(bag) in message


def test_truncated_mcap(store, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    good = write_ros2_bag(tmp_path / "good_mcap", simple_bag_messages(store), storage="mcap")
    bag = tmp_path / "truncated_mcap"
    bag.mkdir()
    (bag / "metadata.yaml").write_bytes((good / "metadata.yaml").read_bytes())
    mcap = next(good.glob("*.mcap"))
    data = mcap.read_bytes()
    (bag / mcap.name).write_bytes(data[: len(data) // 2])
    message = replay_error(bag, tmp_path / "out")
    assert "corrupt or truncated" in message


def test_truncated_and_garbage_ros1(store, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    good = write_ros1_bag(tmp_path / "good.bag", simple_bag_messages(store, n_scans=10))
    truncated = tmp_path / "truncated.bag"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    assert "corrupt or truncated" in replay_error(truncated, tmp_path / "out1")
    garbage = tmp_path / "garbage.bag"
    garbage.write_bytes(b"this is not a bag\n" * 100)
    assert "corrupt or truncated" in replay_error(garbage, tmp_path / "out2")


def test_no_laserscan_topic_lists_topics(store, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    messages = [
        Message("/odom", "nav_msgs/msg/Odometry", 10**9 + k, odometry(store, 10**9, 0, 0, 0))
        for k in range(3)
    ] + [Message("/cmd_vel", "geometry_msgs/msg/Twist", 2 * 10**9, twist(store, 0.1, 0.0))]
    bag = write_ros2_bag(tmp_path / "no_scan", messages)
    message = replay_error(bag, tmp_path / "out")
    assert "no sensor_msgs/LaserScan topic" in message
    assert "/odom (nav_msgs/msg/Odometry, 3 msgs)" in message
    assert "/cmd_vel (geometry_msgs/msg/Twist, 1 msgs)" in message


def test_explicit_topic_missing_or_wrong_type(good_bag: Path, tmp_path: Path) -> None:
    message = replay_error(good_bag, tmp_path / "a", ReplayOptions(scan_topic="/laser"))
    assert "'/laser' is not in bag" in message and "/scan (sensor_msgs/msg/LaserScan" in message
    message = replay_error(good_bag, tmp_path / "b", ReplayOptions(scan_topic="/odom"))
    assert "'/odom'" in message and "expected a LaserScan" in message


def test_unknown_types_are_skipped_with_a_warning(tmp_path: Path) -> None:
    from rosbags.typesys import get_types_from_msg

    store = typestore()
    store.register(get_types_from_msg("int32 level\nfloat64 volts\n", "my_robot/msg/Battery"))
    battery = store.types["my_robot/msg/Battery"]
    messages = simple_bag_messages(store, n_scans=10) + [
        Message("/battery", "my_robot/msg/Battery", 10**18 + k, battery(level=k, volts=12.0))
        for k in range(4)
    ]
    bag = write_ros2_bag(tmp_path / "custom", messages, store=store)
    strip_definitions(bag)  # like the Neato bag: no definitions, so my_robot/... is unknown
    summary = replay_bag(bag, GoalSeekingStub(), tmp_path / "out", FAST)
    assert summary["n_scans"] == 10
    assert summary["bag"]["skipped_unknown_types"] == ["/battery (my_robot/msg/Battery)"]
    assert any("/battery (my_robot/msg/Battery)" in w for w in summary["warnings"])


def test_empty_bags(store, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    nothing = write_ros2_bag(tmp_path / "nothing", [])
    assert "is empty" in replay_error(nothing, tmp_path / "out1")
    no_scans = write_ros2_bag(
        tmp_path / "no_scans",
        [Message("/odom", "nav_msgs/msg/Odometry", 10**9, odometry(store, 10**9, 0, 0, 0))],
        topics=[("/scan", "sensor_msgs/msg/LaserScan")],
    )
    message = replay_error(no_scans, tmp_path / "out2")
    assert "is empty" in message and "'/scan' has no messages" in message


def test_damaged_messages_are_skipped_and_counted(store, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from rosbags.rosbag2 import Writer

    bag = tmp_path / "damaged"
    with Writer(bag, version=9) as writer:
        conn = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store)
        for k in range(6):
            msg = laser_scan(store, 10**18 + k * 2 * 10**8, np.full(360, 1.5))
            data = bytes(store.serialize_cdr(msg, "sensor_msgs/msg/LaserScan"))
            writer.write(conn, 10**18 + k * 2 * 10**8, data[:30] if k in (2, 4) else data)
    assert "/scan: 2 message(s) could not be decoded" in replay_error(bag, tmp_path / "out")
    partial = ReplayOptions(plots=False, write_bag=False, allow_partial=True)
    summary = replay_bag(bag, GoalSeekingStub(), tmp_path / "out", partial)
    assert summary["n_scans"] == 4
    assert summary["data_loss"]["topics"][0]["undecodable"] == 2
    assert any("lost 2 of 6 messages" in w for w in summary["warnings"])
    only_damaged = tmp_path / "only_damaged"
    with Writer(only_damaged, version=9) as writer:
        conn = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store)
        writer.write(conn, 10**18, b"\x00\x01\x00\x00garbage")
    assert "could be decoded" in replay_error(only_damaged, tmp_path / "out2", partial)


def test_odd_scans_become_faults_not_errors(store, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Scans a driver may send: 'no return' as 0.0 everywhere, a field of view that misses
    the frontal sectors, no beams at all. The controller stops on each and says why."""
    t0 = 10**18
    right_half_nan = np.full(360, 2.0)
    right_half_nan[270:] = np.nan  # bearings -90..-1 degrees: sectors 0-3 see nothing
    scans = [
        laser_scan(store, t0, np.zeros(360)),  # 0.0 = no return on every beam
        laser_scan(
            store,
            t0 + 2 * 10**8,
            np.full(90, 1.0),
            angle_min=-0.4,
            angle_increment=math.radians(0.5),
        ),  # only ±22° covered
        laser_scan(store, t0 + 4 * 10**8, np.zeros(0)),  # no beams
        laser_scan(store, t0 + 6 * 10**8, np.full(360, np.nan)),
        laser_scan(store, t0 + 8 * 10**8, np.full(360, 2.0)),  # a good one
        laser_scan(store, t0 + 10 * 10**8, right_half_nan),  # blind on the right only
    ]
    messages = [
        Message("/scan", "sensor_msgs/msg/LaserScan", t0 + k * 2 * 10**8 + 1, s)
        for k, s in enumerate(scans)
    ] + [
        Message("/odom", "nav_msgs/msg/Odometry", t0 + k * 10**8, odometry(store, t0, 0, 0, 0))
        for k in range(10)
    ]
    bag = write_ros2_bag(tmp_path / "odd", messages)
    summary = replay_bag(bag, GoalSeekingStub(), tmp_path / "out", ReplayOptions(goal=(3.0, 0)))
    assert summary["faults"] == {"no_valid_frontal_beam": 2, "scan_geometry": 1, "scan_invalid": 1}
    assert summary["n_policy_steps"] == 2
    steps = read_steps(tmp_path / "out" / "steps.csv")
    assert steps["fault"] == [
        "no_valid_frontal_beam",
        "scan_geometry",
        "scan_invalid",
        "no_valid_frontal_beam",
        "",
        "",
    ]
    assert steps["sector_0"][2] == "nan" and steps["n_beams"][2] == "0"
    assert summary["first_fault_detail"] == "no valid beam in the frontal 180°"
    assert "no beam falls in" in summary["fault_details"]["scan_geometry"]
    assert "no beams" in summary["fault_details"]["scan_invalid"]
    flags = [
        [steps[f"blind_{k}"][i] for k in range(9)] + [steps["scan_fault"][i]] for i in range(6)
    ]
    assert flags[0] == ["1"] * 10  # every sector blind, and so a scan fault
    assert flags[4] == ["0"] * 10
    assert flags[5] == ["1", "1", "1", "1", "0", "0", "0", "0", "0", "0"]
    assert summary["blind_sector_rate_per_sector"][0] > summary["blind_sector_rate_per_sector"][8]


def test_goal_from_end_without_odometry(store, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    bag = write_ros2_bag(tmp_path / "no_odom", simple_bag_messages(store, odom=False, cmd=None))
    message = replay_error(bag, tmp_path / "out", ReplayOptions(goal_from_end=True))
    assert "--goal-from-end needs odometry" in message and "/scan" in message


def test_existing_output_is_not_clobbered(good_bag: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    with pytest.raises(MaplessRuntimeError, match="exists and is not empty"):
        replay_bag(good_bag, GoalSeekingStub(), out, FAST)
    assert (out / "precious.txt").read_text() == "keep me"
    replay_bag(good_bag, GoalSeekingStub(), out, ReplayOptions(plots=False, overwrite=True))
    assert not (out / "precious.txt").exists() and (out / "summary.json").exists()


def test_interrupted_replay_leaves_no_complete_looking_output(
    good_bag: Path, tmp_path: Path
) -> None:
    class Interrupting:
        calls = 0

        def act(self, state: np.ndarray) -> np.ndarray:
            self.calls += 1
            if self.calls == 5:
                raise KeyboardInterrupt
            return np.zeros(2, dtype=np.float32)

    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        replay_bag(good_bag, Interrupting(), out)
    assert not out.exists()
    assert not list(tmp_path.iterdir())


def test_cli_prints_one_line_errors(
    good_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = write_tiny_policy(tmp_path / "tiny.onnx")
    code = main(
        ["replay", str(tmp_path / "missing"), "--model", str(model), "--out", str(tmp_path / "out")]
    )
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert err.startswith("mapless replay: error: bag") and "does not exist" in err
    bad_model = tmp_path / "bad.onnx"
    bad_model.write_bytes(b"not onnx")
    code = main(["replay", str(good_bag), "--model", str(bad_model), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and "bad.onnx" in err
    assert not (tmp_path / "o").exists()


def test_cli_replays_several_bags(
    good_bag: Path,
    store,
    tmp_path: Path,  # type: ignore[no-untyped-def]
    capsys: pytest.CaptureFixture[str],
) -> None:
    model = write_tiny_policy(tmp_path / "tiny.onnx")
    ros1 = write_ros1_bag(
        tmp_path / "ros1.bag", simple_bag_messages(store, n_scans=12, cmd="twist")
    )
    stamped = write_ros2_bag(
        tmp_path / "stamped", simple_bag_messages(store, cmd="stamped"), storage="mcap"
    )
    out = tmp_path / "out"
    code = main(
        [
            "replay",
            str(good_bag),
            str(ros1),
            str(stamped),
            "--model",
            str(model),
            "--out",
            str(out),
            "--goal",
            "1.0",
            "0.2",
        ]
    )
    printed = capsys.readouterr().out
    assert code == 0
    index = json.loads((out / "index.json").read_text())
    assert [Path(b["out_dir"]).name for b in index["bags"]] == ["good", "ros1", "stamped"]
    for summary in index["bags"]:
        assert (Path(summary["out_dir"]) / "replay_bag" / "metadata.yaml").exists()
        assert summary["goal"]["x"] == 1.0 and summary["agreement"]["n"] > 0
        assert f"report: {summary['out_dir']}" in printed
    assert index["bags"][1]["bag"]["storage"] == "rosbag1"
    assert index["bags"][2]["topics"]["cmd_type"] == "geometry_msgs/msg/TwistStamped"
    assert index["bags"][0]["model"]["path"] == str(model)


def test_replay_bags_api(good_bag: Path, tmp_path: Path) -> None:
    result = replay_bags([good_bag], GoalSeekingStub(), tmp_path / "out", FAST)
    assert result["bags"][0]["n_scans"] == 30 and result["out_dir"] == str(tmp_path / "out")


def test_unwritable_output_is_a_clear_error(good_bag: Path, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(MaplessRuntimeError, match="exists and is not a folder"):
        replay_bag(good_bag, GoalSeekingStub(), blocker, FAST)
    with pytest.raises(MaplessRuntimeError, match="cannot create the output folder"):
        replay_bag(good_bag, GoalSeekingStub(), blocker / "sub" / "out", FAST)


def test_mount_yaw_from_tf_static(store, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    t = store.types

    def transform(parent: str, child: str, yaw: float) -> object:
        return t["geometry_msgs/msg/TransformStamped"](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=parent
            ),
            child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=0.1, y=0.0, z=0.2),
                rotation=t["geometry_msgs/msg/Quaternion"](
                    x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
                ),
            ),
        )

    tf = t["tf2_msgs/msg/TFMessage"](
        transforms=[
            transform("base_footprint", "base_link", 0.0),
            transform("base_link", "plate", math.radians(60)),
            transform("plate", "base_scan", math.radians(30)),
        ]
    )
    messages = [
        Message("/tf_static", "tf2_msgs/msg/TFMessage", 10**18 - 1, tf),
        *simple_bag_messages(store, n_scans=5),
    ]
    bag = write_ros2_bag(tmp_path / "tf", messages)
    summary = replay_bag(bag, GoalSeekingStub(), tmp_path / "a", FAST)
    assert summary["controller"]["mount_yaw_rad"] == pytest.approx(math.pi / 2)
    assert summary["controller"]["mount_yaw_source"] == (
        "/tf_static base_link <- plate <- base_scan"
    )
    explicit = replay_bag(
        bag,
        GoalSeekingStub(),
        tmp_path / "b",
        ReplayOptions(plots=False, write_bag=False, mount_yaw_rad=0.25),
    )
    assert explicit["controller"]["mount_yaw_rad"] == 0.25
    assert explicit["controller"]["mount_yaw_source"] == "--mount-yaw"
    # The yaw changes the sectors: something at +45..+90° seen through a 90° mount.
    a = read_steps(tmp_path / "a" / "steps.csv")
    b = read_steps(tmp_path / "b" / "steps.csv")
    assert a["sector_8"] != b["sector_8"]


def test_contract_comes_from_the_policy_file(
    good_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from mapless.runtime.contract import Contract

    waffle = Contract.for_profile("turtlebot3_waffle_pi")
    model = write_tiny_policy(tmp_path / "waffle.onnx", contract=waffle)
    summary = replay_bag(good_bag, model, tmp_path / "a", FAST)
    assert summary["contract"]["robot"] == "turtlebot3_waffle_pi"
    assert summary["contract"]["fingerprint"] == waffle.fingerprint
    # Asking for another robot than the policy's is refused, naming what differs.
    code = main(
        [
            "replay",
            str(good_bag),
            "--model",
            str(model),
            "--out",
            str(tmp_path / "b"),
            "--profile",
            "turtlebot3_burger",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "robot.name" in err and "Traceback" not in err
    assert not (tmp_path / "b").exists()


def test_several_bags_are_all_or_nothing(good_bag: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    with pytest.raises(MaplessRuntimeError, match="does not exist"):
        replay_bags([good_bag, tmp_path / "missing.bag"], GoalSeekingStub(), out, FAST)
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == []
    # A set replaces an earlier single-bag report completely (with overwrite).
    replay_bag(good_bag, GoalSeekingStub(), out, FAST)
    assert (out / "steps.csv").exists()
    second = write_ros2_bag(tmp_path / "bags2" / "second", [])  # empty: fails in the middle
    with pytest.raises(MaplessRuntimeError, match="is empty"):
        replay_bags(
            [good_bag, second],
            GoalSeekingStub(),
            out,
            ReplayOptions(plots=False, write_bag=False, overwrite=True),
        )
    assert (out / "steps.csv").exists()  # the old report is untouched
    result = replay_bags(
        [good_bag, good_bag],
        GoalSeekingStub(),
        out,
        ReplayOptions(plots=False, write_bag=False, overwrite=True),
    )
    assert sorted(p.name for p in out.iterdir()) == ["00_good", "01_good", "index.json"]
    assert [Path(s["out_dir"]) for s in result["bags"]] == [out / "00_good", out / "01_good"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("mode", ["MESSAGE", "FILE"])
def test_compressed_bags(store, tmp_path: Path, mode: str) -> None:  # type: ignore[no-untyped-def]
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    bag = tmp_path / "zstd"
    writer = Writer(bag, version=9)
    writer.set_compression(CompressionMode[mode], CompressionFormat.ZSTD)
    writer.open()
    conns: dict[str, object] = {}
    for m in simple_bag_messages(store, n_scans=10):
        if m.topic not in conns:
            conns[m.topic] = writer.add_connection(m.topic, m.msgtype, typestore=store)
        writer.write(conns[m.topic], m.t_ns, store.serialize_cdr(m.msg, m.msgtype))  # type: ignore[arg-type]
    writer.close()
    summary = replay_bag(
        bag,
        GoalSeekingStub(),
        tmp_path / "out",
        ReplayOptions(goal=(2.0, 1.0), plots=False, write_bag=False),
    )
    assert summary["n_scans"] == 10 and summary["n_policy_steps"] == 10
    assert summary["agreement"]["n"] > 0


@pytest.mark.parametrize("compression", ["BZ2", "LZ4"])
def test_compressed_ros1_bags(store, tmp_path: Path, compression: str) -> None:  # type: ignore[no-untyped-def]
    bag = write_ros1_bag(tmp_path / "c.bag", simple_bag_messages(store, n_scans=8), compression)
    summary = replay_bag(bag, GoalSeekingStub(), tmp_path / "out", ReplayOptions(goal=(2.0, 1.0)))
    assert summary["bag"]["storage"] == "rosbag1" and summary["n_policy_steps"] == 8
    assert (tmp_path / "out" / "replay_bag" / "metadata.yaml").exists()
