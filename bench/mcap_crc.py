"""Cost of the MCAP chunk-CRC pass against reading the same bag with rosbags.

``python -m mapless.bench.mcap_crc [--mb 300] [--repeats 3]``: writes a LaserScan MCAP bag of
about ``--mb`` MB (rosbags' writer, chunk CRCs filled in as ``ros2 bag record`` does) into a
temporary folder, then times, interleaved, ``verify_mcap_chunks`` and rosbags' AnyReader
reading every message, on that bag and on the shipped example bag; prints the medians and
their ratio. The file is read through the page cache in both (it was just written).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mapless.runtime.replay.bag import EXAMPLE_BAG, open_bag, typestore
from mapless.runtime.replay.mcap_crc import mcap_files, verify_mcap_chunks, write_chunk_crcs


def write_big_bag(path: Path, megabytes: float) -> Path:
    """An MCAP bag of 720-beam LaserScans, about ``megabytes`` MB."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = typestore()
    scan_type = "sensor_msgs/msg/LaserScan"
    cls = store.types[scan_type]
    header = store.types["std_msgs/msg/Header"]
    stamp = store.types["builtin_interfaces/msg/Time"]
    ranges = np.random.default_rng(0).uniform(0.2, 3.5, 720).astype(np.float32)
    msg = cls(
        header(stamp(0, 0), "laser"),
        -np.pi,
        np.pi / 360,
        2 * np.pi,
        0.0,
        0.1,
        0.1,
        3.5,
        ranges,
        np.zeros(0, np.float32),
    )
    raw = store.serialize_cdr(msg, scan_type)
    n = int(megabytes * 1e6 / (len(raw) + 40))
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/scan", scan_type, typestore=store)
        for k in range(n):
            writer.write(conn, 10**18 + k * 10**8, raw)
    (mcap,) = mcap_files([path])
    write_chunk_crcs(mcap)
    return path


def read_all(bag: Path) -> int:
    with open_bag(bag) as reader:
        return sum(1 for _ in reader.messages())


def median_s(fn: Callable[[], object], times: list[float]) -> None:
    t = time.perf_counter()
    fn()
    times.append(time.perf_counter() - t)


def compare(bag: Path, repeats: int) -> tuple[float, float]:
    (mcap,) = mcap_files([bag])
    crc: list[float] = []
    read: list[float] = []
    for _ in range(repeats):
        median_s(lambda: verify_mcap_chunks(mcap), crc)
        median_s(lambda: read_all(bag), read)
    return statistics.median(crc), statistics.median(read)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mb", type=float, default=300.0, help="size of the generated bag")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        big = write_big_bag(Path(tmp) / "big", args.mb)
        for name, bag in (("example bag", EXAMPLE_BAG), ("generated bag", big)):
            size = sum(p.stat().st_size for p in mcap_files([bag]))
            crc, read = compare(bag, args.repeats)
            print(
                f"{name}: {size / 1e6:.1f} MB: CRC pass {crc * 1e3:.1f} ms "
                f"({size / 1e6 / crc:.0f} MB/s), rosbags reading all messages "
                f"{read * 1e3:.1f} ms: the pass costs {crc / read:.1%} of a read"
            )


if __name__ == "__main__":
    main()
