"""MCAP chunk CRCs (issue 14, items 4 and 6): a chunk whose records do not match its CRC32 is
reported with where it is (chunk index, byte offset, time span) by replay and `contract --bag`
(exit 2); correct chunks and chunks with CRC 0 ("not computed") pass.

The bags are written here with rosbags' writer; as ``ros2 bag record`` does, their chunks then
get CRCs (``write_ros2_bag``; rosbags itself leaves them 0)."""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from replay_support import (
    GoalSeekingStub,
    garble_mcap_chunk,
    simple_bag_messages,
    typestore,
    write_ros2_bag,
)

from mapless.cli import main
from mapless.runtime.data import SHARED_BAGS, existing_shared
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.replay import EXAMPLE_BAG, ReplayOptions, replay_bag
from mapless.runtime.replay.mcap_crc import mcap_files, verify_mcap_chunks, write_chunk_crcs

FAST = ReplayOptions(plots=False, write_bag=False)


def chunk_crcs(mcap: Path) -> list[int]:
    """The CRC field of every chunk of ``mcap`` (a test-side reading of the format)."""
    data = mcap.read_bytes()
    pos, crcs = 8, []
    while pos + 9 <= len(data) and data[pos] != 0x02:
        length = struct.unpack_from("<Q", data, pos + 1)[0]
        if data[pos] == 0x06:
            crcs.append(struct.unpack_from("<I", data, pos + 9 + 24)[0])
        pos += 9 + length
    return crcs


@pytest.fixture(scope="module")
def two_chunks(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An MCAP bag of 800 scans + odometry + commands: two chunks (rosbags cuts at 1 MiB),
    both with CRCs."""
    bag = write_ros2_bag(
        tmp_path_factory.mktemp("crc") / "two",
        simple_bag_messages(typestore(), 800),
        storage="mcap",
    )
    crcs = chunk_crcs(next(bag.glob("*.mcap")))
    assert len(crcs) == 2 and all(crcs)
    return bag


def garble_second_chunk(src: Path, dst: Path) -> tuple[int, int]:
    """A copy of ``src`` with 512 random bytes inside its second chunk's message data (the
    record structure stays intact); (the chunk's byte offset, where the garbage is)."""
    shutil.copytree(src, dst)
    mcap = next(dst.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    pos, chunks = 8, []
    while data[pos] != 0x02:
        length = struct.unpack_from("<Q", data, pos + 1)[0]
        if data[pos] == 0x06:
            chunks.append((pos, length))
        pos += 9 + length
    offset, length = chunks[1]
    where = offset + length // 2
    data[where : where + 512] = np.random.default_rng(1).bytes(512)
    mcap.write_bytes(bytes(data))
    return offset, where


def test_correct_chunks_pass(two_chunks: Path) -> None:
    assert verify_mcap_chunks(next(two_chunks.glob("*.mcap"))) == []
    summary = replay_bag(two_chunks, GoalSeekingStub(), two_chunks.parent / "out", FAST)
    assert summary["data_loss"] is None and summary["n_scans"] == 800


def test_garbled_chunk_is_reported_with_its_location(
    two_chunks: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / "garbled"
    offset, _ = garble_second_chunk(two_chunks, bag)
    mcap = next(bag.glob("*.mcap"))
    (bad,) = verify_mcap_chunks(mcap)
    assert (bad.index, bad.offset) == (1, offset)
    assert bad.start_ns > 1_700_000_000 * 10**9 and bad.end_ns > bad.start_ns
    assert bad.messages > 0 and "CRC32 of its records is" in bad.detail
    where = f"MCAP chunk 1 at byte {offset} of {mcap.name}"

    with pytest.raises(MaplessRuntimeError) as info:
        replay_bag(bag, GoalSeekingStub(), tmp_path / "out", FAST)
    assert where in str(info.value) and "--allow-partial" in str(info.value)
    assert not (tmp_path / "out").exists()

    partial = ReplayOptions(plots=False, write_bag=False, allow_partial=True)
    summary = replay_bag(bag, GoalSeekingStub(), tmp_path / "partial", partial)
    (recorded,) = summary["data_loss"]["bad_chunks"]
    assert (recorded["index"], recorded["offset"]) == (1, offset)
    assert any(where in w for w in summary["data_loss"]["where"])
    assert 0 < summary["n_scans"] < 800  # the first chunk's scans

    assert main(["contract", "--bag", str(bag)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mapless contract: error:") and where in err[0]


def test_crc_zero_is_accepted(tmp_path: Path) -> None:
    """CRC 0 means "not computed": such a chunk passes, garbage in it is not detectable."""
    plain = write_ros2_bag(
        tmp_path / "plain", simple_bag_messages(typestore(), 40), storage="mcap", chunk_crcs=False
    )
    assert chunk_crcs(next(plain.glob("*.mcap"))) == [0]
    garble_mcap_chunk(plain, tmp_path / "garbled", fraction=0.5)
    assert verify_mcap_chunks(next((tmp_path / "garbled").glob("*.mcap"))) == []
    assert verify_mcap_chunks(next(plain.glob("*.mcap"))) == []


def test_example_and_shared_mcap_bags_pass(tmp_path: Path) -> None:
    """The shipped example bag (CRC 0) and any shared MCAP recording pass; the example bag
    with its CRCs filled in passes too and replays completely."""
    shared = mcap_files(list(existing_shared(SHARED_BAGS).values()))
    for mcap in [*mcap_files([EXAMPLE_BAG]), *shared]:
        assert verify_mcap_chunks(mcap) == [], mcap
    copy = tmp_path / "example"
    shutil.copytree(EXAMPLE_BAG, copy)
    mcap = next(copy.glob("*.mcap"))
    mcap.chmod(0o644)
    assert write_chunk_crcs(mcap) == 1 and all(chunk_crcs(mcap))
    assert write_chunk_crcs(mcap) == 0  # already there: left as it is
    assert verify_mcap_chunks(mcap) == []
    summary = replay_bag(copy, GoalSeekingStub(), tmp_path / "out", FAST)
    assert summary["data_loss"] is None and summary["n_scans"] == 100


def test_zstd_chunks_are_checked(tmp_path: Path) -> None:
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    store = typestore()
    bag = tmp_path / "zstd"
    writer = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        conns: dict[str, object] = {}
        for m in simple_bag_messages(store, 40):
            if m.topic not in conns:
                conns[m.topic] = writer.add_connection(m.topic, m.msgtype, typestore=store)
            writer.write(conns[m.topic], m.t_ns, store.serialize_cdr(m.msg, m.msgtype))
    mcap = next(bag.glob("*.mcap"))
    assert write_chunk_crcs(mcap) == 1
    assert verify_mcap_chunks(mcap) == []
    data = bytearray(mcap.read_bytes())
    crc_at = 8 + 9 + 26 + 9 + 24  # header record (26 bytes of content), then the chunk's CRC
    assert data[8 + 9 + 26] == 0x06
    data[crc_at] ^= 0xFF  # a wrong CRC: the decompressed records no longer match
    mcap.write_bytes(bytes(data))
    (bad,) = verify_mcap_chunks(mcap)
    assert bad.index == 0 and "CRC32 of its records" in bad.detail


def test_replay_output_bag_carries_crcs(tmp_path: Path) -> None:
    opts = ReplayOptions(plots=False, write_bag=True)
    replay_bag(EXAMPLE_BAG, GoalSeekingStub(), tmp_path / "out", opts)
    (mcap,) = mcap_files([tmp_path / "out" / "replay_bag"])
    assert chunk_crcs(mcap) and all(chunk_crcs(mcap))
    assert verify_mcap_chunks(mcap) == []


def test_one_damaged_chunk_holding_all_odometry_is_named(tmp_path: Path) -> None:
    """The goal comes from the last odometry pose: with the only chunk damaged there is none,
    and the error names the chunk."""
    good = write_ros2_bag(tmp_path / "good", simple_bag_messages(typestore(), 40), storage="mcap")
    garble_mcap_chunk(good, tmp_path / "bad", fraction=0.5)
    with pytest.raises(MaplessRuntimeError) as info:
        replay_bag(tmp_path / "bad", GoalSeekingStub(), tmp_path / "out", FAST)
    message = str(info.value)
    assert "has no readable message" in message and str(tmp_path / "bad") in message
    assert "MCAP chunk 0 at byte 43 of good.mcap" in message and "is damaged: CRC32" in message
