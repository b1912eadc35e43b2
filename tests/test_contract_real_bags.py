"""The contract on every LaserScan of the three real recordings in ../shared/data/bags.

Read with the real rosbags library (never copied into the repo). Each scan's sectors are
checked against the documented rules via the independent per-beam reference in
contract_reference.py: values, blind flags (blind iff no beam of the sector has a distance)
and the fault flag (iff every sector is blind).
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import BAGS, require_shared
from contract_reference import reference_sectors

from mapless.runtime import SectorSpec, check_scan_geometry, compute_sectors, compute_sectors_batch

LASER_SCAN = "sensor_msgs/msg/LaserScan"

# What the shared README says about each recording.
EXPECTED = {
    "neato": {"beams": 361, "min_messages": 153},  # /scan and /stable_scan
    "tb3": {"beams": 360, "min_messages": 78},
    "hokuyo": {"beams": 512, "min_messages": 1265},
}


@functools.cache
def read_scans(name: str) -> list[Any]:
    """Every LaserScan message of a bag, deserialized with rosbags."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path: Path = BAGS[name]
    kwargs: dict[str, Any] = {}
    if path.suffix != ".bag":  # ROS 2 bags carry no message definitions
        kwargs["default_typestore"] = get_typestore(Stores.ROS2_HUMBLE)
    with AnyReader([path], **kwargs) as reader:
        # Only the scan connections: the Neato bag also has neato2_interfaces types that
        # rosbags does not know.
        connections = [c for c in reader.connections if c.msgtype == LASER_SCAN]
        return [
            reader.deserialize(raw, conn.msgtype)
            for conn, _, raw in reader.messages(connections=connections)
        ]


@pytest.fixture(params=sorted(BAGS))
def bag(request: pytest.FixtureRequest) -> tuple[str, list[Any]]:
    require_shared(BAGS[request.param])
    return request.param, read_scans(request.param)


def test_bag_contents_as_documented(bag: tuple[str, list[Any]]) -> None:
    name, scans = bag
    assert len(scans) >= EXPECTED[name]["min_messages"]
    assert {len(m.ranges) for m in scans} == {EXPECTED[name]["beams"]}
    assert all(isinstance(m.ranges, np.ndarray) for m in scans)  # what rosbags gives


@pytest.mark.parametrize("max_range", [3.5, 10.0])
def test_every_scan_follows_the_documented_rules(
    bag: tuple[str, list[Any]], max_range: float
) -> None:
    name, scans = bag
    spec = SectorSpec(max_range_m=max_range)
    m32 = np.float32(max_range)
    n_blind = n_fault = 0
    for i, msg in enumerate(scans):
        out = compute_sectors(msg, spec)
        d = out.distances
        assert d.dtype == np.float32 and d.shape == (9,)
        assert np.isfinite(d).all() and (d >= 0).all() and (d <= m32).all(), (name, i, d)
        distances, blind, fault = reference_sectors(
            msg.angle_min,
            msg.angle_increment,
            msg.range_min,
            msg.range_max,
            msg.ranges,
            max_range,
        )
        np.testing.assert_array_equal(d, np.asarray(distances, np.float32), err_msg=f"{name}#{i}")
        assert out.blind.tolist() == blind, (name, i)
        assert out.fault == fault == all(blind), (name, i)
        n_blind += sum(blind)
        n_fault += fault
    # These recordings see obstacles: most sectors of most scans are not blind.
    assert n_blind < 0.5 * 9 * len(scans)
    assert n_fault < len(scans)


def test_batch_over_the_whole_bag_equals_per_message(bag: tuple[str, list[Any]]) -> None:
    name, scans = bag
    first = scans[0]
    geometry = (first.angle_min, first.angle_increment, first.range_min, first.range_max)
    assert all(
        (m.angle_min, m.angle_increment, m.range_min, m.range_max) == geometry for m in scans
    )
    batch = compute_sectors_batch(np.stack([m.ranges for m in scans]), *geometry)
    for i, msg in enumerate(scans):
        single = compute_sectors(msg)
        np.testing.assert_array_equal(batch.distances[i], single.distances, err_msg=f"{name}#{i}")
        np.testing.assert_array_equal(batch.blind[i], single.blind)


def test_geometry_covers_the_frontal_field(bag: tuple[str, list[Any]]) -> None:
    _, scans = bag
    msg = scans[0]
    layout = check_scan_geometry(msg.angle_min, msg.angle_increment, len(msg.ranges))
    counts = np.bincount(layout.sector_of_beam[layout.sector_of_beam >= 0], minlength=9)
    # 20° sectors: the 1° scans (Neato, TB3 Gazebo) put 20 or 21 beams in each, the 0.35°
    # Hokuyo 56 or 57. float32 message angles must not drop the boundary beams.
    step_deg = abs(math.degrees(msg.angle_increment))
    assert counts.min() >= math.floor(20 / step_deg)
    assert counts.max() <= math.ceil(20 / step_deg) + 1


def test_recordings_exercise_the_invalid_reading_rules() -> None:
    """The bags contain what the rules are for: +inf (Neato, TB3) and NaN (Hokuyo)."""
    require_shared(BAGS["neato"])
    require_shared(BAGS["hokuyo"])
    neato = np.concatenate([m.ranges for m in read_scans("neato")])
    hokuyo = np.concatenate([m.ranges for m in read_scans("hokuyo")])
    assert np.isposinf(neato).mean() > 0.5
    assert np.isnan(hokuyo).any() and np.isposinf(hokuyo).any()
