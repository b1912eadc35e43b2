"""Nothing lost silently (issue 14, item 4; defects 5 and 7): replay and `contract --bag`
count every message the bag's index promises, say how many were lost and where, and refuse
(exit 2) unless --allow-partial; unopenable bags are one line, exit 2, no traceback.

The damaged bags are made here: the shipped example MCAP with 512 random bytes over one
chunk's records, and sqlite3 / ROS 1 bags written with rosbags' writers, then truncated."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from replay_support import (
    GoalSeekingStub,
    _rebuild,
    garble_mcap_chunk,
    laser_scan,
    simple_bag_messages,
    typestore,
    write_ros1_bag,
    write_ros2_bag,
    write_tiny_policy,
)

from mapless.cli import main
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.replay import EXAMPLE_BAG, ReplayOptions, replay_bag

FAST = ReplayOptions(plots=False, write_bag=False)


@pytest.fixture(scope="module")
def garbled(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The example bag (100 scans, 100 odometry, 100 commands in one MCAP chunk) with 512
    garbage bytes a quarter of the way into its chunk."""
    bag = tmp_path_factory.mktemp("loss") / "garbled"
    garble_mcap_chunk(EXAMPLE_BAG, bag, fraction=0.25)
    return bag


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_policy(tmp_path_factory.mktemp("model") / "tiny.onnx")


def one_line(err: str) -> str:
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def test_garbled_chunk_is_refused_with_how_many_and_where(garbled: Path, tmp_path: Path) -> None:
    with pytest.raises(MaplessRuntimeError) as info:
        replay_bag(garbled, GoalSeekingStub(), tmp_path / "out", FAST)
    message = str(info.value)
    assert str(garbled) in message and "--allow-partial" in message
    assert "/scan: " in message and "of 100 messages the index lists were not read" in message
    assert "MCAP chunk at byte" in message  # where
    assert not (tmp_path / "out").exists()


def test_allow_partial_records_the_loss(garbled: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    partial = dataclasses.replace(FAST, allow_partial=True)
    summary = replay_bag(garbled, GoalSeekingStub(), out, partial)
    loss = summary["data_loss"]
    assert loss is not None
    assert json.loads((out / "summary.json").read_text())["data_loss"] == loss
    scan = next(t for t in loss["topics"] if t["topic"] == "/scan")
    assert scan["expected"] == 100 and 0 < scan["read"] == summary["n_scans"] < 100
    assert scan["missing"] == 100 - scan["read"] and scan["undecodable"] == 0
    assert loss["lost"] == sum(t["missing"] + t["undecodable"] for t in loss["topics"])
    # The messages are missing from after the last scan read to the end of the recording.
    assert any("missing after" in w and "of the recording" in w for w in loss["where"])
    assert any("lost" in w for w in summary["warnings"])
    steps = (out / "steps.csv").read_text().splitlines()
    assert len(steps) == 1 + summary["n_scans"]


def test_cli_replay_and_contract_on_the_garbled_bag(
    garbled: Path, model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["replay", str(garbled), "--model", str(model), "--no-plots", "--no-bag"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 2
    assert "lost" in one_line(capsys.readouterr().err)
    assert not (tmp_path / "a").exists()
    assert main([*args, "--out", str(tmp_path / "b"), "--allow-partial"]) == 0
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["data_loss"]["lost"] > 0
    capsys.readouterr()
    assert main(["contract", "--bag", str(garbled)]) == 2
    captured = capsys.readouterr()
    assert "(LOST: the index lists 100)" in captured.out
    line = one_line(captured.err)
    assert line.startswith("mapless contract: error:") and "of 100 messages" in line


def test_complete_bag_reports_no_loss(
    model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    summary = replay_bag(EXAMPLE_BAG, GoalSeekingStub(), tmp_path / "out", FAST)
    assert summary["data_loss"] is None and summary["n_scans"] == 100
    assert main(["contract", "--bag", str(EXAMPLE_BAG)]) == 0
    assert "100 scans on /scan\n" in capsys.readouterr().out


@pytest.mark.parametrize("kind", ["db3", "ros1"])
def test_contract_on_a_truncated_bag_is_one_line(
    kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    messages = simple_bag_messages(typestore(), n_scans=30)
    if kind == "db3":
        good = write_ros2_bag(tmp_path / "good", messages)
        bag = tmp_path / "truncated"
        bag.mkdir()
        (bag / "metadata.yaml").write_bytes((good / "metadata.yaml").read_bytes())
        db3 = next(good.glob("*.db3"))
        (bag / db3.name).write_bytes(db3.read_bytes()[: db3.stat().st_size // 2])
    else:
        good = write_ros1_bag(tmp_path / "good.bag", messages)
        bag = tmp_path / "truncated.bag"
        bag.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    assert main(["contract", "--bag", str(bag)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    line = one_line(captured.err)
    assert line.startswith("mapless contract: error:") and str(bag) in line
    assert "corrupt or truncated" in line


def test_undecodable_scans_are_counted_as_lost(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rosbags.rosbag2 import Writer

    store = typestore()
    bag = tmp_path / "damaged"
    with Writer(bag, version=9) as writer:
        conn = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store)
        for k in range(6):
            t_ns = 10**18 + k * 2 * 10**8
            data = bytes(
                store.serialize_cdr(laser_scan(store, t_ns, np.full(360, 1.5)), conn.msgtype)
            )
            writer.write(conn, t_ns, data[:30] if k in (2, 4) else data)
    assert main(["contract", "--bag", str(bag)]) == 2
    line = one_line(capsys.readouterr().err)
    assert "lost 2 of 6 messages" in line and "2 message(s) could not be decoded" in line
    assert "at 0.40 s, 0.80 s" in line  # where: their recording times


def test_unreadable_chunk_stops_reading_and_says_where(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A ROS 1 bag of LZ4 chunks with one chunk garbled: rosbags cannot go on after it."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store, store1 = typestore(), get_typestore(Stores.ROS1_NOETIC)
    bag = tmp_path / "lz4.bag"
    writer = Writer(bag)
    writer.set_compression(Writer.CompressionFormat.LZ4)
    writer.chunk_threshold = 4096  # a chunk every few scans
    with writer:
        conn = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store1)
        for k in range(40):
            t_ns = 10**18 + k * 2 * 10**8
            msg = _rebuild(laser_scan(store, t_ns, np.full(360, 1.0 + 0.01 * k)), store1)
            writer.write(conn, t_ns, store1.serialize_ros1(msg, conn.msgtype))
    data = bytearray(bag.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = np.random.default_rng(0).bytes(64)
    bag.write_bytes(bytes(data))
    with pytest.raises(MaplessRuntimeError) as info:
        replay_bag(bag, GoalSeekingStub(), tmp_path / "out", FAST)
    message = str(info.value)
    assert "corrupt or truncated" in message and "of 40 messages" in message
    assert "reading stopped after" in message
    partial = dataclasses.replace(FAST, allow_partial=True)
    summary = replay_bag(bag, GoalSeekingStub(), tmp_path / "out", partial)
    loss = summary["data_loss"]
    assert loss["read_error"] and 0 < summary["n_scans"] < 40
    assert loss["lost"] == 40 - summary["n_scans"]
    assert main(["contract", "--bag", str(bag)]) == 2
    assert "reading stopped after" in one_line(capsys.readouterr().err)
