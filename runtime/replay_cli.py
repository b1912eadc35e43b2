"""``mapless replay BAG... --model policy.onnx --out DIR``: a policy on recorded bags, offline.

Reads ROS 1 ``.bag`` files and ROS 2 bags (sqlite3 or MCAP) without a ROS install, runs the
same controller as the ROS 2 node scan by scan, and writes steps.csv, summary.json, PNG plots
and an MCAP bag with the policy's commands into DIR (see ``docs/replay.md``). With several
bags each gets its own folder DIR/NAME plus DIR/index.json.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from mapless.runtime.contract import Contract
from mapless.runtime.controller import CONTROLLER_DEFAULTS
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.profiles import DEFAULT_PROFILE
from mapless.runtime.replay import FIXED_GOAL_NO_ODOM, ReplayOptions, replay_bags


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the subcommand's options."""
    parser.add_argument(
        "bags",
        nargs="+",
        type=Path,
        metavar="BAG",
        help="ROS 1 .bag file or ROS 2 bag folder (sqlite3 or MCAP)",
    )
    parser.add_argument(
        "--model", required=True, type=Path, help="ONNX policy written by `mapless export`"
    )
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--scan-topic", help="LaserScan topic (default: found automatically)")
    parser.add_argument("--odom-topic", help="nav_msgs/Odometry topic (default: found)")
    parser.add_argument(
        "--cmd-topic", help="recorded Twist/TwistStamped commands (default: found, e.g. /cmd_vel)"
    )
    goal = parser.add_mutually_exclusive_group()
    goal.add_argument(
        "--goal", nargs=2, type=float, metavar=("X", "Y"), help="goal in the odometry frame (m)"
    )
    goal.add_argument(
        "--goal-from-end",
        action="store_true",
        help="goal = the last odometry pose (default when the bag has odometry)",
    )
    parser.add_argument(
        "--profile",
        help="robot profile name or .toml; default: the one the policy was exported for "
        f"(its contract), e.g. {DEFAULT_PROFILE}. A policy made for another profile is refused",
    )
    parser.add_argument(
        "--mount-yaw",
        default="auto",
        help="LiDAR yaw in the base frame, degrees counter-clockwise, or 'auto' (default): "
        "from the bag's /tf_static, else 0",
    )
    parser.add_argument(
        "--goal-tolerance", type=float, default=CONTROLLER_DEFAULTS.goal_tolerance_m, help="metres"
    )
    parser.add_argument(
        "--odom-timeout",
        type=float,
        default=CONTROLLER_DEFAULTS.odom_timeout_s,
        help="odometry older than this (s, recording time) stops the policy",
    )
    parser.add_argument(
        "--accel-limit", action="store_true", help="limit wheel acceleration as the node can"
    )
    parser.add_argument("--no-bag", action="store_true", help="do not write the MCAP output bag")
    parser.add_argument(
        "--markers",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="with the output bag, write what the policy sees (sector wedges, goal, commanded "
        "arc) as visualization_msgs/MarkerArray on /mapless/sectors, one per scan, for Foxglove "
        "(default: on; --no-markers writes the bag faster)",
    )
    parser.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    parser.add_argument("--force", action="store_true", help="replace an existing --out folder")
    parser.add_argument(
        "--allow-partial",
        action="store_true",
        help="replay a bag that lost messages (fewer than its index lists, undecodable ones, "
        "an unreadable chunk) instead of refusing it (exit 2); summary.json's data_loss then "
        "says how many were lost and where",
    )
    parser.epilog = (
        f"Without odometry the robot is taken to stand still at the origin and the goal is "
        f"{FIXED_GOAL_NO_ODOM} m (or --goal)."
    )


def _fmt(value: Any, spec: str = ".3f") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return format(value, spec)


def report_lines(summary: dict[str, Any]) -> list[str]:
    """A short human-readable report of one bag's summary."""
    topics = summary["topics"]
    lines = [
        f"{summary['bag']['path']} ({summary['bag']['storage']}): {summary['n_scans']} scans on "
        f"{topics['scan']}, odometry {topics['odom'] or 'none'}, recorded commands "
        f"{topics['cmd'] or 'none'}",
        f"  goal ({summary['goal']['x']:.2f}, {summary['goal']['y']:.2f}) from "
        f"{summary['goal']['source']}",
        f"  policy ran on {summary['n_policy_steps']} scans; states "
        + ", ".join(f"{k} {v}" for k, v in summary["states"].items() if v),
        f"  faults {summary['n_faults']}{' ' + str(summary['faults']) if summary['faults'] else ''}"
        f"; blind-sector rate "
        f"{_fmt(summary['blind_sector_rate'])}",
        f"  inference p50 {_fmt(summary['inference_us']['p50'], '.1f')} us, p99 "
        f"{_fmt(summary['inference_us']['p99'], '.1f')} us",
    ]
    agreement = summary.get("agreement")
    if agreement:
        lines.append(
            f"  vs recorded commands ({agreement['n']} steps): angular sign agreement "
            f"{_fmt(agreement['angular_sign_agreement'], '.2f')}, correlation "
            f"{_fmt(agreement['angular_correlation'], '.2f')}"
        )
    for reason, detail in summary.get("fault_details", {}).items():
        text = detail if len(detail) <= 240 else detail[:237] + "..."
        lines.append(f"  first {reason}: {text}")
    for warning in summary.get("warnings", []):
        lines.append(f"  warning: {warning}")
    lines.append(f"  report: {summary['out_dir']}")
    return lines


def run(args: argparse.Namespace) -> int:
    """Replay the bags and print where the report is."""
    mount_yaw: float | None = None
    if str(args.mount_yaw).lower() != "auto":
        try:
            mount_yaw = math.radians(float(args.mount_yaw))
        except ValueError:
            mount_yaw = math.nan
        if not math.isfinite(mount_yaw):
            raise MaplessRuntimeError(
                f"--mount-yaw must be 'auto' or a finite number of degrees, got {args.mount_yaw!r}"
            )
    if args.goal is not None and not all(math.isfinite(v) for v in args.goal):
        raise MaplessRuntimeError(f"--goal must be two finite numbers, got {args.goal}")
    options = ReplayOptions(
        scan_topic=args.scan_topic,
        odom_topic=args.odom_topic,
        cmd_topic=args.cmd_topic,
        goal=tuple(args.goal) if args.goal is not None else None,
        goal_from_end=args.goal_from_end,
        mount_yaw_rad=mount_yaw,
        goal_tolerance_m=args.goal_tolerance,
        odom_timeout_s=args.odom_timeout,
        accel_limit=args.accel_limit,
        write_bag=not args.no_bag,
        markers=args.markers,
        plots=not args.no_plots,
        overwrite=args.force,
        allow_partial=args.allow_partial,
    )
    contract = Contract.for_profile(args.profile) if args.profile else None
    result = replay_bags(args.bags, args.model, args.out, options, contract)
    for summary in result["bags"]:
        print("\n".join(report_lines(summary)))
    if len(result["bags"]) > 1:
        print(f"{len(result['bags'])} reports in {result['out_dir']} (index: index.json)")
    return 0
