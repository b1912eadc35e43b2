"""``mapless node --model POLICY.onnx [--managed] [--params NAME|FILE] [--ros-args ...]``."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from collections.abc import Sequence
from types import FrameType
from typing import Any

import rclpy
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import ok as rclpy_ok
from rclpy.utilities import try_shutdown as rclpy_try_shutdown

from mapless.runtime.errors import MaplessError, MaplessRuntimeError
from mapless.runtime.ros.node import (
    NODE_NAME,
    ManagedMaplessNode,
    MaplessCore,
    MaplessNode,
    freeze_startup_objects,
)
from mapless.runtime.ros.paramfiles import params_file
from mapless.runtime.ros.params import EXECUTORS, SPECS

logger = logging.getLogger(__name__)


def make_executor(kind: str) -> Any:
    """The rclpy executor named by the ``executor`` parameter."""
    if kind == "events":
        from rclpy.experimental.events_executor import EventsExecutor

        return EventsExecutor()
    if kind == "multi":
        return MultiThreadedExecutor(num_threads=2)
    if kind == "single":
        return SingleThreadedExecutor()
    raise MaplessRuntimeError(
        f"bad ROS parameter: executor is {kind!r}; expected one of {list(EXECUTORS)}"
    )


def spin(model_path: str | None, ros_args: Sequence[str] = (), managed: bool = False) -> int:
    """Run the node until SIGINT/SIGTERM, then publish a zero command and exit.

    rclpy's own signal handlers would shut the context down before we could publish, so the
    node installs its own: a signal only sets a flag, the loop notices within 50 ms, and the
    zero command goes out while the context is still alive.
    """
    rclpy.init(args=[NODE_NAME, *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    received: list[int] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        received.append(signum)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    node: MaplessCore | None = None
    try:
        node = ManagedMaplessNode(model_path) if managed else MaplessNode(model_path)
        executor = make_executor(str(node.get_parameter("executor").value))
        executor.add_node(node)
        freeze_startup_objects()
        try:
            while not received and rclpy_ok() and not node.finalized:
                executor.spin_once(timeout_sec=0.05)
        finally:
            reason = (
                signal.Signals(received[0]).name
                if received
                else ("lifecycle shutdown" if node.finalized else "error")
            )
            node.stop(reason)
            executor.shutdown(timeout_sec=1.0)
        return 0
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if node is not None:
            node.destroy_node()  # type: ignore[attr-defined]
        rclpy_try_shutdown()  # type: ignore[no-untyped-call]


def configure(parser: argparse.ArgumentParser) -> None:
    """Options of ``mapless node``; everything after ``--ros-args`` goes to rclpy."""
    parser.add_argument(
        "--model",
        metavar="POLICY.onnx",
        help="the ONNX policy (same as -p model_path:=...)",
    )
    parser.add_argument(
        "--managed",
        action="store_true",
        help="start as a lifecycle (managed) node, unconfigured: drive it with the lifecycle "
        "services (configure, activate, deactivate, cleanup, shutdown)",
    )
    parser.add_argument(
        "--params",
        metavar="NAME|FILE",
        help="a parameter file: a shipped one by robot name (turtlebot3_burger, "
        "turtlebot3_waffle_pi) or a path (same as --ros-args --params-file FILE)",
    )
    parser.add_argument(
        "--ros-args",
        dest="ros_args",
        nargs=argparse.REMAINDER,
        default=[],
        help="ROS arguments, e.g. --ros-args -p robot_profile:=turtlebot3_waffle_pi "
        "-p goal_x:=1.0 -p goal_y:=0.5 -r /scan:=/base_scan -r __ns:=/robot1",
    )


def _parameter_error(exc: Exception) -> MaplessRuntimeError | None:
    """One line for the person at the robot, naming the parameter and its allowed range."""
    name = type(exc).__name__
    if not name.startswith(("InvalidParameter", "ParameterAlreadyDeclared", "ParameterNot")):
        return None
    text = str(exc)
    hint = ""
    for spec_name, spec in SPECS.items():
        if f"'{spec_name}'" in text or f" {spec_name} " in f" {text} " or spec_name in text:
            hint = f" (allowed range of {spec_name}: {spec.range_text()})"
            break
    return MaplessRuntimeError(
        f"bad ROS parameter: {text}{hint}; write floating-point values with a decimal point, "
        "e.g. -p max_range:=4.0"
    )


def run(args: argparse.Namespace) -> int:
    """``mapless node``: run until interrupted."""
    ros_args = list(args.ros_args)
    if getattr(args, "params", None):
        path = params_file(args.params)
        ros_args = ["--params-file", str(path), *ros_args]
    full = ["--ros-args", *ros_args] if ros_args else []
    try:
        return spin(args.model, full, managed=bool(getattr(args, "managed", False)))
    except MaplessError:
        raise
    except Exception as exc:  # rclpy parameter errors
        error = _parameter_error(exc)
        if error is not None:
            raise error from None
        raise


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mapless.runtime.ros [--model P] [--managed] [--ros-args ...]``."""
    parser = argparse.ArgumentParser(prog="python -m mapless.runtime.ros")
    configure(parser)
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        return run(args)
    except MaplessError as exc:
        sys.stderr.write(f"mapless node: error: {exc}\n")
        return 2


__all__ = ["configure", "main", "make_executor", "run", "spin"]
