"""Connecting to Ray: an embedded local instance by default, or a cluster at an address.

``--ray`` without a value starts an embedded Ray inside the command (no setup). It listens on
the loopback interface only (the Ray node IP is 127.0.0.1, so every gRPC server binds to
127.0.0.1), the dashboard is off and usage statistics are not sent. ``--ray HOST:PORT``
connects to a running cluster (``ray start --head``); Ray's token authentication is on
(``RAY_AUTH_MODE=token`` unless the user set another mode), and the token comes from
``RAY_AUTH_TOKEN``, ``RAY_AUTH_TOKEN_PATH`` or ``~/.ray/auth_token``. A wrong or missing
token is refused by the cluster; that and every other connection failure is a
:class:`~mapless.train.errors.TrainError` naming the address.
"""

from __future__ import annotations

import argparse
import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from mapless.train.errors import TrainError

log = logging.getLogger(__name__)

#: ``--ray`` given without an address: start an embedded local Ray.
LOCAL = "local"
EXTRA = "cluster"


def require_ray(what: str) -> Any:
    """Import and return ``ray`` (with Tune), or raise a one-line error naming the extra."""
    try:
        import ray
        import ray.tune
    except ImportError as exc:
        raise TrainError(
            f"{what} needs Ray, from the '{EXTRA}' extra (ray[tune]==2.60.0), which is not "
            f"installed ({exc.name} missing): pip install 'mapless[{EXTRA}]'"
        ) from None
    return ray


def add_ray_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """``--ray [ADDRESS]``: run ``what`` on Ray (embedded local Ray without an address)."""
    parser.add_argument(
        "--ray",
        nargs="?",
        const=LOCAL,
        default=None,
        metavar="ADDRESS",
        help=f"run {what} on Ray: without ADDRESS an embedded local Ray (loopback only, no "
        "dashboard), with HOST:PORT a running cluster (token auth, see docs/cluster.md); "
        f"needs the '{EXTRA}' extra",
    )


def is_local(address: str | None) -> bool:
    return address in (None, "", LOCAL)


def _prepare_environment(address: str | None) -> None:
    """Environment Ray reads at import time: must run before the first ``import ray``."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("RAY_AUTH_MODE", "token")
    if is_local(address):
        # Linux Ray otherwise resolves 127.0.0.1 to the host's reachable IP and binds its
        # gRPC servers to 0.0.0.0; in single-node mode it keeps the loopback address.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")


def init_ray(address: str | None, num_cpus: int | None = None) -> Any:
    """Start (``address`` local/None) or join (``HOST:PORT``) Ray; returns the ``ray`` module."""
    _prepare_environment(address)
    ray = require_ray("this command")
    if ray.is_initialized():
        return ray
    quiet = {"logging_level": logging.WARNING, "log_to_driver": False}
    try:
        if is_local(address):
            ray.init(
                num_cpus=num_cpus,
                include_dashboard=False,
                _node_ip_address="127.0.0.1",
                **quiet,
            )
        else:
            ray.init(address=address, **quiet)
    except Exception as exc:  # Ray raises several types (ConnectionError, AuthenticationError)
        where = "an embedded local Ray" if is_local(address) else f"Ray at {address}"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        hint = ""
        if not is_local(address) and os.environ.get("RAY_AUTH_MODE") == "token":
            hint = (
                " (with token auth a wrong or missing token fails like this: check "
                "RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH or ~/.ray/auth_token)"
            )
        raise TrainError(
            f"cannot start or join {where}: {type(exc).__name__}: {first}{hint}"
        ) from exc
    resources = ray.cluster_resources()
    log.info(
        "Ray %s: %d node(s), %s CPUs",
        "embedded" if is_local(address) else address,
        len([n for n in ray.nodes() if n.get("Alive")]),
        resources.get("CPU", 0),
    )
    return ray


@contextmanager
def ray_session(address: str | None, num_cpus: int | None = None) -> Iterator[Any]:
    """``init_ray`` for the duration of a ``with`` block; shuts Ray down (and an embedded
    instance with it) at the end, also after an error."""
    ray = init_ray(address, num_cpus)
    try:
        yield ray
    finally:
        ray.shutdown()


def node_id() -> str:
    """Ray node id of the calling worker process (hex), or ``""`` outside Ray."""
    try:
        import ray
    except ImportError:
        return ""
    if not ray.is_initialized():
        return ""
    return str(ray.get_runtime_context().get_node_id())


__all__ = [
    "EXTRA",
    "LOCAL",
    "add_ray_argument",
    "init_ray",
    "node_id",
    "ray_session",
    "require_ray",
]
