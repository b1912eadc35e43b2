"""``mapless contract``: show the contract, and what it makes of a sensor's scans.

Without arguments it prints the contract's parameters and fingerprint for a robot profile. With
``--bag`` it reads the LaserScan messages of a recording (rosbags, the ``replay`` extra) and
prints the sectors of the first scans plus how often each sector was blind: the quickest way to
see whether a new robot's LiDAR driver, mount and field of view fit the policy. Every scan the
bag's index lists is counted: a bag that loses some (damaged chunk or message) is reported,
with how many and where, and exits 2; an unopenable bag is one line, exit 2.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from mapless.runtime.contract import N_SECTORS, Contract, check_scan_geometry, compute_sectors
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.profiles import DEFAULT_PROFILE


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the subcommand's options."""
    parser.add_argument("--profile", default=DEFAULT_PROFILE, help="robot profile name or .toml")
    parser.add_argument("--mount-yaw", type=float, default=0.0, help="LiDAR mount yaw (rad)")
    parser.add_argument("--bag", type=Path, help="a ROS 1 or ROS 2 bag with LaserScan messages")
    parser.add_argument("--scan-topic", help="LaserScan topic (default: the first one found)")
    parser.add_argument("--show", type=int, default=5, help="how many scans to print")
    parser.add_argument("--json", action="store_true", help="print the contract as JSON")


def bag_sector_report(
    bag: Path, contract: Contract, mount_yaw_rad: float, scan_topic: str | None, show: int
) -> dict[str, Any]:
    """Sectors of every LaserScan in a bag: first ``show`` rows, blind rate, fault count, and
    ``data_loss`` (None, or what the bag's index promises that could not be read).

    Raises:
        MaplessRuntimeError: missing, foreign or unopenable bag (one line), no LaserScan topic.
    """
    from mapless.runtime.replay.accounting import MessageAccount
    from mapless.runtime.replay.bag import open_bag
    from mapless.runtime.replay.cdr import decode_scan
    from mapless.runtime.replay.messages import LASER_SCAN

    spec = contract.sector_spec(mount_yaw_rad)
    rows: list[list[float]] = []
    blind = np.zeros(N_SECTORS, dtype=np.int64)
    faults = 0
    count = 0
    geometry_error: str | None = None
    with open_bag(bag) as reader:
        scans = [c for c in reader.connections if c.msgtype == LASER_SCAN]
        if scan_topic:
            scans = [c for c in scans if c.topic == scan_topic]
        if not scans:
            topics = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
            raise MaplessRuntimeError(
                f"no LaserScan topic{f' {scan_topic!r}' if scan_topic else ''} in {bag}; "
                f"topics found: {topics}"
            )
        topic = scans[0].topic
        account = MessageAccount(reader, [c for c in scans if c.topic == topic], bag)
        ros1 = not reader.is2
        for connection, t_ns, raw in account.messages():
            msg: Any = decode_scan(raw, ros1)
            if msg is None:
                try:
                    msg = reader.deserialize(raw, connection.msgtype)
                except Exception:  # damaged: counted, reported below
                    account.undecodable(connection.topic, t_ns)
                    continue
            if count == 0:
                try:
                    check_scan_geometry(
                        msg.angle_min, msg.angle_increment, len(msg.ranges), spec=spec
                    )
                except MaplessRuntimeError as exc:
                    geometry_error = str(exc)
            result = compute_sectors(msg, spec)
            blind += np.asarray(result.blind, dtype=np.int64)
            faults += int(bool(result.fault))
            if len(rows) < show:
                rows.append([round(float(d), 3) for d in result.distances])
            count += 1
    return {
        "bag": str(bag),
        "topic": topic,
        "scans": count,
        "scans_in_index": account.topics[topic].expected,
        "first_sectors_m": rows,
        "blind_rate_per_sector": [round(float(b) / max(count, 1), 4) for b in blind],
        "fault_scans": faults,
        "geometry_error": geometry_error,
        "data_loss": None if account.complete else account.summary(),
    }


def run(args: argparse.Namespace) -> int:
    """Print the contract (and a bag's sectors)."""
    contract = Contract.for_profile(args.profile)
    report = None
    if args.bag is not None:  # read first: an unreadable bag is one line and nothing else
        report = bag_sector_report(
            args.bag, contract, args.mount_yaw, args.scan_topic, max(args.show, 0)
        )
    if args.json:
        print(json.dumps({"fingerprint": contract.fingerprint, **contract.to_dict()}, indent=2))
    else:
        robot = contract.robot
        print(f"contract {contract.fingerprint} (version {contract.to_dict()['contract_version']})")
        print(
            f"  robot: {robot.name}: wheel radius {robot.wheel_radius_m} m, separation "
            f"{robot.wheel_separation_m} m, {robot.max_wheel_speed_mps} m/s per wheel"
        )
        print(f"  sectors: {N_SECTORS} over the frontal 180°, max range {contract.max_range_m} m")
        print(f"  control period: {contract.control_period_s} s")
    if report is not None:
        listed = report["scans_in_index"]
        print(
            f"{report['bag']}: {report['scans']} scans on {report['topic']}"
            + (f" (LOST: the index lists {listed})" if listed != report["scans"] else "")
        )
        if report["geometry_error"]:
            print(f"  GEOMETRY ERROR: {report['geometry_error']}")
        print("  first scans, sectors 0 (right) .. 8 (left), metres:")
        for row in report["first_sectors_m"]:
            print("   ", " ".join(f"{d:5.2f}" for d in row))
        print("  blind rate per sector:", report["blind_rate_per_sector"])
        print(f"  scans with no valid frontal beam (fault): {report['fault_scans']}")
        if report["data_loss"]:
            raise MaplessRuntimeError(report["data_loss"])
    return 0
