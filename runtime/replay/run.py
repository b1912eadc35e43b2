"""Replaying bags: options, the policy and its contract, and :func:`replay_bag` /
:func:`replay_bags`, which run :class:`~mapless.runtime.replay.loop.ReplayLoop` over a bag and
write steps.csv, summary.json, plots and the output bag into an atomically renamed folder."""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import json
import logging
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mapless.runtime.contract import Contract, contract_summary
from mapless.runtime.controller import CONTROLLER_DEFAULTS, Controller, ControllerConfig, Policy
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.policy_loader import load_policy
from mapless.runtime.replay.bag import (
    BagTopics,
    TopicInfo,
    bag_name,
    bag_storage,
    mount_yaw_from_tf,
    open_bag,
    resolve_bag_path,
    select_topics,
    write_error,
    writer_errors,
)
from mapless.runtime.replay.cdr import decode_odom_pose, odom_pose
from mapless.runtime.replay.loop import ReplayLoop
from mapless.runtime.replay.mcap_crc import damaged_chunks_note
from mapless.runtime.replay.messages import ODOMETRY
from mapless.runtime.replay.outdir import atomic_out_dir
from mapless.runtime.replay.summary import CMD_HOLD_S, align_recorded, json_safe, summarize_steps
from mapless.runtime.replay.table import StepTable, write_steps_csv
from mapless.runtime.version import __version__

logger = logging.getLogger(__name__)

#: Without odometry the robot is taken to stand still at the origin of its own frame, and
#: (unless ``--goal`` is given) the goal is this point: 2 m straight ahead. The policy then
#: sees a constant goal, so its commands show how it reacts to the scans alone.
FIXED_GOAL_NO_ODOM = (2.0, 0.0)


@dataclass(frozen=True)
class ReplayOptions:
    """How to replay a bag (the CLI's options).

    Attributes:
        scan_topic, odom_topic, cmd_topic: topics (None: found automatically).
        goal: goal (x, y) in the odometry frame; None: see ``goal_from_end``.
        goal_from_end: use the last odometry pose as the goal (the default when the bag has
            odometry and no goal is given).
        mount_yaw_rad: LiDAR yaw in the robot's base frame; None (default): read it from the
            bag's /tf_static (base_link or base_footprint → the scan's frame), else 0.
        goal_tolerance_m, odom_timeout_s, accel_limit: the controller's settings.
        write_bag: write the MCAP output bag.
        markers: with the output bag, also write what the policy sees (sector wedges, goal,
            commanded arc) as one ``visualization_msgs/MarkerArray`` per scan on
            ``/mapless/sectors``, for Foxglove.
        plots: write the PNG plots.
        overwrite: replace an existing output folder.
        allow_partial: replay a bag that lost messages (fewer than its index promises,
            undecodable ones, an unreadable chunk) instead of refusing it; summary.json's
            ``data_loss`` then says how many were lost and where.
    """

    scan_topic: str | None = None
    odom_topic: str | None = None
    cmd_topic: str | None = None
    goal: tuple[float, float] | None = None
    goal_from_end: bool = False
    mount_yaw_rad: float | None = None
    goal_tolerance_m: float = CONTROLLER_DEFAULTS.goal_tolerance_m
    odom_timeout_s: float = CONTROLLER_DEFAULTS.odom_timeout_s
    accel_limit: bool = CONTROLLER_DEFAULTS.accel_limit
    write_bag: bool = True
    markers: bool = True
    plots: bool = True
    overwrite: bool = False
    allow_partial: bool = False


def model_contract(path: str | os.PathLike[str]) -> Contract | None:
    """The contract stored in an ONNX policy's metadata, or None if it cannot be read (then
    :class:`~mapless.runtime.onnx_policy.OnnxPolicy` reports what is wrong with the file)."""
    from mapless.runtime import onnx_policy

    try:
        data = Path(path).read_bytes()
        metadata = onnx_policy.read_metadata(onnx_policy.create_session(data, str(path)))
        return Contract.from_dict(json.loads(metadata[onnx_policy.KEY_CONTRACT]))
    except (OSError, MaplessRuntimeError, KeyError, ValueError, TypeError):
        return None


def resolve_contract(model: str | os.PathLike[str] | Policy, contract: Contract | None) -> Contract:
    """The contract to replay with: the given one, else the policy file's own, else the
    policy object's ``contract`` attribute, else ``Contract()``."""
    if contract is not None:
        return contract
    if isinstance(model, str | os.PathLike):
        return model_contract(model) or Contract()
    own = getattr(model, "contract", None)
    return own if isinstance(own, Contract) else Contract()


def describe_model(model: Any, policy: Policy) -> dict[str, Any]:
    describe = getattr(policy, "describe", None)
    if callable(describe):
        info = describe()
        if isinstance(info, dict):
            return info
    if isinstance(model, str | os.PathLike):
        return {"path": str(model)}
    return {"object": type(policy).__name__}


def last_odom_pose(reader: Any, odom: TopicInfo) -> tuple[float, float, float] | None:
    """The last finite pose on the odometry topic (recording order), or None."""
    conns = [c for c in reader.connections if c.topic == odom.name and c.msgtype == ODOMETRY]
    ros1 = not reader.is2
    last: tuple[float, float, float] | None = None
    with contextlib.suppress(Exception):  # an unreadable chunk: the main pass counts it
        for conn, _, raw in reader.messages(connections=conns):
            pose = decode_odom_pose(raw, ros1)
            if pose is None:
                try:
                    pose = odom_pose(reader.deserialize(raw, conn.msgtype))
                except Exception:  # a damaged message; the main pass counts it
                    continue
            if math.isfinite(pose[0]) and math.isfinite(pose[1]) and math.isfinite(pose[2]):
                last = pose
    return last


def replay_bag(
    bag: str | os.PathLike[str],
    model: str | os.PathLike[str] | Policy,
    out_dir: str | os.PathLike[str],
    options: ReplayOptions | None = None,
    contract: Contract | None = None,
) -> dict[str, Any]:
    """Replay one bag through the controller and write every output into ``out_dir``.

    Args:
        bag: a ROS 1 ``.bag`` file or a ROS 2 bag folder (sqlite3 or MCAP).
        model: path to an ONNX policy (loaded with OnnxPolicy), or any object with ``act``.
        out_dir: the output folder (created; must not exist or be empty unless overwrite).
        options: topics, goal and controller settings.
        contract: the runtime contract (robot profile included). Default: the one stored in
            the ONNX file, i.e. what the policy was trained for; a given contract that differs
            from the file's is refused, naming the differences.

    Returns:
        The summary (what ``summary.json`` holds).

    Raises:
        MaplessRuntimeError: missing, corrupt or empty bag, no LaserScan topic, bad options.
    """
    opts = options or ReplayOptions()
    contract = resolve_contract(model, contract)
    out = Path(out_dir)
    bag_path = resolve_bag_path(bag)
    policy = load_policy(model, contract)
    gc_was_enabled = gc.isenabled()
    gc.disable()  # ~8% faster; what a replay allocates per scan forms no reference cycles
    try:
        with atomic_out_dir(out, opts.overwrite) as tmp:
            summary = _BagReplay(bag_path, model, policy, opts, contract).write(tmp)
    finally:
        if gc_was_enabled:
            gc.enable()
    summary["out_dir"] = str(out)
    logger.info("replay of %s written to %s", bag_path, out)
    return summary


@dataclass
class _Goal:
    """The goal the controller is given, and where it came from (for summary.json)."""

    xy: tuple[float, float]
    info: dict[str, Any]


class _BagReplay:
    """One bag's replay: set up the controller and goal, run the loop, write the outputs."""

    def __init__(
        self,
        bag_path: Path,
        model: Any,
        policy: Policy,
        opts: ReplayOptions,
        contract: Contract,
    ) -> None:
        self.bag_path = bag_path
        self.model = model
        self.policy = policy
        self.opts = opts
        self.contract = contract
        self.warnings: list[str] = []

    def _warn(self, message: str) -> None:
        logger.warning(message)
        self.warnings.append(message)

    def write(self, tmp: Path) -> dict[str, Any]:
        """Replay the bag and write every output into ``tmp``; return the summary."""
        wall0 = time.perf_counter()
        opts = self.opts
        with open_bag(self.bag_path) as reader:
            topics = select_topics(reader, opts.scan_topic, opts.odom_topic, opts.cmd_topic)
            if topics.unknown:
                self._warn(
                    "skipping topics with message types rosbags does not know (the bag carries "
                    f"no definitions for them): {', '.join(topics.unknown)}"
                )
            if topics.scan.count == 0:
                raise MaplessRuntimeError(
                    f"bag {str(self.bag_path)!r} is empty: LaserScan topic "
                    f"{topics.scan.name!r} has no messages"
                )
            mount_yaw, mount_source = self._mount_yaw(reader, topics)
            config = ControllerConfig(
                contract=self.contract,
                mount_yaw_rad=mount_yaw,
                goal_tolerance_m=opts.goal_tolerance_m,
                odom_timeout_s=opts.odom_timeout_s,
                accel_limit=opts.accel_limit,
            )
            controller = Controller(self.policy, config)
            have_odom = topics.odom is not None and topics.odom.count > 0
            goal = self._goal(reader, topics, have_odom)
            controller.set_goal(*goal.xy)
            write_errors: tuple[type[BaseException], ...] = (OSError, *writer_errors())
            try:
                from mapless.runtime.replay.output_bag import OutputBag  # with a bag only

                out_bag = (
                    OutputBag(
                        tmp / "replay_bag",
                        reader,
                        topics,
                        markers_range_m=self.contract.max_range_m if opts.markers else None,
                    )
                    if opts.write_bag
                    else None
                )
            except write_errors as exc:
                raise write_error(tmp, exc) from None
            loop = ReplayLoop(reader, topics, controller, out_bag, have_odom, tmp, self.bag_path)
            loop.run()
        if loop.bad_odom:
            self._warn(f"ignored {loop.bad_odom} odometry message(s) with a non-finite pose")
        account = loop.account
        if not account.complete:
            if not opts.allow_partial:
                raise MaplessRuntimeError(
                    f"{account.summary()}; nothing written (--allow-partial replays what "
                    "could be read and records the loss in summary.json)"
                )
            self._warn(account.summary())
        table = loop.table
        if table.n == 0:
            raise MaplessRuntimeError(
                f"no LaserScan message of {topics.scan.name!r} in {str(self.bag_path)!r} could "
                "be decoded; the bag is empty or damaged"
            )
        if controller.rate_warning:
            self.warnings.append(controller.rate_warning)
        if loop.cmd_ns:
            table.cols["recorded"][: table.n] = align_recorded(
                table.column("bag_time_ns"),
                np.asarray(loop.cmd_ns),
                np.asarray(loop.cmd_values),
                CMD_HOLD_S,
            )
        table.goal = goal.xy
        write_steps_csv(table, tmp / "steps.csv")
        summary = self._summary(table, topics, loop, goal, have_odom, mount_yaw, mount_source)
        summary["outputs"] = ["steps.csv", "summary.json"]
        if opts.plots:
            from mapless.runtime.replay.plots import write_plots

            summary["outputs"] += write_plots(
                table, tmp, self.bag_path.name, self.contract.max_range_m
            )
        if opts.write_bag:
            summary["outputs"].append("replay_bag")
        summary["wall_s"] = time.perf_counter() - wall0
        safe: dict[str, Any] = json_safe(summary)
        (tmp / "summary.json").write_text(json.dumps(safe, indent=2) + "\n")
        return safe

    def _mount_yaw(self, reader: Any, topics: BagTopics) -> tuple[float, str]:
        """The LiDAR's mount yaw and where it came from."""
        if self.opts.mount_yaw_rad is not None:
            return self.opts.mount_yaw_rad, "--mount-yaw"
        found = mount_yaw_from_tf(reader, topics.scan)
        mount_yaw, source = found if found else (0.0, "default (no /tf_static for it)")
        if mount_yaw != 0.0:
            logger.info("LiDAR mount yaw %.1f° (%s)", math.degrees(mount_yaw), source)
        return mount_yaw, source

    def _goal(self, reader: Any, topics: BagTopics, have_odom: bool) -> _Goal:
        """The goal: --goal, else the end of the recording's odometry, else straight ahead."""
        opts = self.opts
        info: dict[str, Any]
        if opts.goal is not None:
            xy = (float(opts.goal[0]), float(opts.goal[1]))
            info = {"source": "--goal", "frame": "odometry" if have_odom else "robot"}
        elif opts.goal_from_end or have_odom:
            if not have_odom:
                raise MaplessRuntimeError(
                    f"--goal-from-end needs odometry, but bag {str(self.bag_path)!r} has no "
                    f"nav_msgs/Odometry messages; topics found: "
                    + "; ".join(str(t) for t in topics.topics)
                )
            assert topics.odom is not None
            end = last_odom_pose(reader, topics.odom)
            if end is None:
                raise MaplessRuntimeError(
                    f"odometry topic {topics.odom.name!r} of bag {str(self.bag_path)!r} has no "
                    "readable message: the bag looks corrupt"
                    + damaged_chunks_note([self.bag_path], int(reader.start_time))
                )
            xy = (end[0], end[1])
            info = {"source": "end of recording (last odometry pose)", "frame": "odometry"}
        else:
            xy = FIXED_GOAL_NO_ODOM
            info = {"source": "fixed (no odometry)", "frame": "robot"}
        info["x"], info["y"] = xy
        if not have_odom:
            note = (
                "the bag has no odometry: the robot is taken to stand still at (0, 0) facing +x "
                f"and the goal is ({xy[0]:g}, {xy[1]:g}) m in that frame"
            )
            info["note"] = note
            self._warn(note)
        return _Goal(xy, info)

    def _summary(
        self,
        table: StepTable,
        topics: BagTopics,
        loop: ReplayLoop,
        goal: _Goal,
        have_odom: bool,
        mount_yaw: float,
        mount_source: str,
    ) -> dict[str, Any]:
        """What summary.json holds, less outputs and wall time."""
        c = table.column
        numbers = summarize_steps(
            table.states(),
            table.faults(),
            np.isfinite(c("sectors")[:, 0]),
            c("blind"),
            c("scan_fault"),
            c("linear_x"),
            c("angular_z"),
            c("wheel_mps"),
            c("inference_s"),
            c("recorded"),
        )
        if numbers["n_policy_steps"] == 0:
            counts = {k: v for k, v in numbers["states"].items() if v}
            self._warn(
                f"the policy never ran: controller states {counts}, faults {numbers['faults']}; "
                "see the fault column of steps.csv"
            )
        times = c("bag_time_ns")
        periods = np.diff(times) * 1e-9
        fault_details: dict[str, str] = {}  # the first detail of each fault reason
        for reason, detail in zip(table.faults(), table.details, strict=True):
            if reason and reason not in fault_details:
                fault_details[reason] = detail
        opts = self.opts
        return {
            "mapless_version": __version__,
            "bag": {
                "path": str(self.bag_path),
                "storage": bag_storage(self.bag_path),
                "duration_s": float((times[-1] - times[0]) * 1e-9),
                "topics": [
                    {"name": t.name, "type": t.msgtype, "messages": t.count} for t in topics.topics
                ],
                "skipped_unknown_types": list(topics.unknown),
            },
            "topics": {
                "scan": topics.scan.name,
                "odom": topics.odom.name if topics.odom else None,
                "cmd": topics.cmd.name if topics.cmd else None,
                "cmd_type": topics.cmd.msgtype if topics.cmd else None,
            },
            "scan": {
                "beams": sorted({int(x) for x in c("n_beams").tolist()}),
                "rate_hz": float(1.0 / np.median(periods))
                if periods.size and np.median(periods) > 0
                else None,
            },
            "odometry": {"messages": loop.odom_count, "used": have_odom},
            "recorded_commands": {"messages": len(loop.cmd_ns), "hold_s": CMD_HOLD_S}
            if topics.cmd
            else None,
            "goal": goal.info,
            "model": describe_model(self.model, self.policy),
            "contract": contract_summary(self.contract),
            "controller": {
                "mount_yaw_rad": mount_yaw,
                "mount_yaw_source": mount_source,
                "goal_tolerance_m": opts.goal_tolerance_m,
                "odom_timeout_s": opts.odom_timeout_s,
                "accel_limit": opts.accel_limit,
            },
            **numbers,
            "first_fault_detail": next(iter(fault_details.values()), ""),
            "fault_details": fault_details,
            "data_loss": loop.account.to_json(),
            "warnings": self.warnings,
        }


def replay_bags(
    bags: Sequence[str | os.PathLike[str]],
    model: str | os.PathLike[str] | Policy,
    out_dir: str | os.PathLike[str],
    options: ReplayOptions | None = None,
    contract: Contract | None = None,
) -> dict[str, Any]:
    """Replay several bags; one bag writes into ``out_dir``, several into ``out_dir/NAME``.

    With several bags the whole set is written into one temporary folder that replaces
    ``out_dir`` when every bag is done, so a failure in any bag leaves no partial set.

    Returns:
        ``{"out_dir": ..., "bags": [summary, ...]}``; with several bags the same object is
        written to ``out_dir/index.json``.
    """
    if not bags:
        raise MaplessRuntimeError("no bag given")
    out = Path(out_dir)
    contract = resolve_contract(model, contract)
    policy = load_policy(model, contract)
    if len(bags) == 1:
        return {"out_dir": str(out), "bags": [replay_bag(bags[0], policy, out, options, contract)]}
    names = [bag_name(resolve_bag_path(b)) for b in bags]
    if len(set(names)) != len(names):
        names = [f"{i:02d}_{n}" for i, n in enumerate(names)]
    opts = options or ReplayOptions()
    # All bags go into one temporary folder that replaces out_dir at the end, as one bag does.
    inner = dataclasses.replace(opts, overwrite=False)
    with atomic_out_dir(out, opts.overwrite) as tmp:
        summaries = []
        for bag, name in zip(bags, names, strict=True):
            s = replay_bag(bag, policy, tmp / name, inner, contract)
            s["out_dir"] = str(out / name)
            s["model"] = describe_model(model, policy)
            summaries.append(s)
        index = {"out_dir": str(out), "bags": summaries}
        (tmp / "index.json").write_text(json.dumps(json_safe(index), indent=2) + "\n")
    return index
