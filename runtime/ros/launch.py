"""Start ``mapless node`` as its own process, as it runs on a robot (tests, demo, fleets).

There is no ``ros2 launch`` with the PyPI wheels; :class:`NodeProcess` is the small part of it
that mapless needs: the console script with ``--ros-args``, a clean library environment, the
output in a log file, and a stop that sends a signal and waits.
"""

from __future__ import annotations

import math
import os
import random
import signal
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mapless.runtime.errors import MaplessRuntimeError

#: Environment every DDS participant of ours runs with in tests: discovery stays on this machine.
LOCALHOST_ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
_NODE_MODULE = "mapless.runtime.ros"


def _param_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if not math.isfinite(value):
            raise MaplessRuntimeError(
                f"ROS parameters given on the command line must be finite: {value}"
            )
        return repr(value)
    if isinstance(value, int):
        return str(value)
    text = str(value)
    return text if text else "''"


def node_command(
    model_path: str | os.PathLike[str] | None,
    params: Mapping[str, Any],
    *,
    managed: bool = False,
    ros_args: Sequence[str] = (),
    cli_args: Sequence[str] = (),
) -> list[str]:
    """The command line that starts ``mapless node`` with ROS parameters ``params``.

    It is the console script next to this interpreter when it exists (what a user types), so
    ros-wheels-bootstrapper's re-exec at first start is exercised as on a robot.
    """
    script = Path(sys.executable).with_name("mapless")
    base = [str(script), "node"] if script.exists() else [sys.executable, "-m", _NODE_MODULE]
    args = [*base]
    if model_path is not None:
        args += ["--model", str(model_path)]
    if managed:
        args.append("--managed")
    args += list(cli_args)
    if params or ros_args:
        args.append("--ros-args")
        for key, value in params.items():
            args += ["-p", f"{key}:={_param_value(value)}"]
        args += list(ros_args)
    return args


class NodeProcess:
    """``mapless node`` (or ``command``) in its own process, its output captured to a log file.

    The child starts with a clean ROS library environment (no ``LD_LIBRARY_PATH`` or bootstrap
    guard inherited from this process), as it would from a shell on the robot.

    Args:
        model_path: the policy (``--model``); None to leave it to the parameters.
        domain_id: ``ROS_DOMAIN_ID`` of the child.
        params: ``-p name:=value`` parameters.
        managed: start the lifecycle node (``--managed``).
        ros_args: more ROS arguments (``-r __ns:=/robot1``, ``--params-file F``).
        cli_args: more ``mapless node`` options (``--params turtlebot3_burger``).
        command: run this command line instead of ``mapless node`` (same environment).
    """

    def __init__(
        self,
        model_path: str | os.PathLike[str] | None,
        domain_id: int,
        params: Mapping[str, Any] | None = None,
        *,
        managed: bool = False,
        ros_args: Sequence[str] = (),
        cli_args: Sequence[str] = (),
        command: Sequence[str] | None = None,
    ) -> None:
        self.args = (
            list(command)
            if command is not None
            else node_command(
                model_path,
                dict(params or {}),
                managed=managed,
                ros_args=ros_args,
                cli_args=cli_args,
            )
        )
        env = {**os.environ, **LOCALHOST_ENV, "ROS_DOMAIN_ID": str(domain_id)}
        for key in ("_ROS_WHEELS_BOOTSTRAP_COMPLETE", "LD_LIBRARY_PATH"):
            env.pop(key, None)
        env.setdefault("PYTHONUNBUFFERED", "1")
        env["RCUTILS_COLORIZED_OUTPUT"] = "0"
        self._log = tempfile.NamedTemporaryFile(prefix="mapless-node-", suffix=".log", delete=False)
        self.log_path = Path(self._log.name)
        self._final_log: str | None = None
        self.process = subprocess.Popen(
            self.args, env=env, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )

    def poll(self) -> int | None:
        """The exit code, or None while running."""
        return self.process.poll()

    def log(self) -> str:
        """Everything the node printed so far (kept after :meth:`stop`)."""
        if self._final_log is not None:
            return self._final_log
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def log_tail(self, lines: int = 40) -> str:
        """The last lines the node printed (for error messages)."""
        return "\n".join(self.log().splitlines()[-lines:])

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
        """Send ``sig``, wait for the exit (kill after ``timeout_s``), return the exit code."""
        if self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self._final_log is None:
            self._final_log = self.log()
            self._log.close()
            self.log_path.unlink(missing_ok=True)
        return int(self.process.returncode)

    def __enter__(self) -> NodeProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def random_domain_id() -> int:
    """A ROS domain id in 1..100, so concurrent test runs on one machine do not hear each other."""
    return random.SystemRandom().randint(1, 100)


__all__ = ["LOCALHOST_ENV", "NodeProcess", "node_command", "random_domain_id"]
