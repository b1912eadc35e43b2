"""A real 2-node Ray cluster on localhost for the cluster tests (``tests/test_cluster_*.py``).

``ray start --head`` plus ``ray start --address`` (1 CPU each) with token authentication,
the dashboard off, ports picked free for this cluster only and a temp dir of its own.
Teardown kills exactly this cluster's processes (those whose command line names its temp
dir or its node-manager ports, and their descendants), never another Ray on the machine:
``ray stop`` would stop every Ray of the user.
"""

from __future__ import annotations

import os
import random
import secrets
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
RAY = BIN / "ray"
MAPLESS = BIN / "mapless"


def ray_available() -> bool:
    try:
        import ray.tune  # noqa: F401
    except ImportError:
        return False
    return True


def require_ray() -> None:
    """Skip (fail under CI=true) when the cluster extra is not installed."""
    if ray_available():
        return
    message = "ray[tune] (the 'cluster' extra) is not installed: pip install 'mapless[cluster]'"
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(message)
    pytest.skip(message)


def _free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("", port))
        except OSError:
            return False
    return True


def free_block(size: int) -> int:
    """First port of ``size`` consecutive free ports."""
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(30_000, 60_000 - size)
        if all(_free(p) for p in range(base, base + size)):
            return base
    raise RuntimeError("no block of free ports found")


def node_ports(base: int) -> list[str]:
    """``ray start`` options giving a node fixed ports from ``base`` (block of 40)."""
    return [
        f"--node-manager-port={base}",
        f"--object-manager-port={base + 1}",
        f"--runtime-env-agent-port={base + 2}",
        f"--dashboard-agent-grpc-port={base + 3}",
        f"--dashboard-agent-listen-port={base + 4}",
        f"--metrics-export-port={base + 5}",
        f"--min-worker-port={base + 10}",
        f"--max-worker-port={base + 39}",
    ]


@dataclass
class LocalCluster:
    """A running 2-node cluster: where it is and how to talk to it."""

    root: Path
    address: str
    env: dict[str, str]
    head_base: int
    worker_base: int
    log: list[str] = field(default_factory=list)

    @property
    def temp_dir(self) -> Path:
        return self.root / "ray"

    def run(
        self, args: list[str], timeout: float = 240, env: dict[str, str] | None = None
    ) -> subprocess.CompletedProcess[str]:
        """A ``mapless`` command as a driver of this cluster."""
        return subprocess.run(
            [str(MAPLESS), *args],
            env={**self.env, **(env or {})},
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )

    def processes(self, marker: str) -> list[int]:
        """Pids whose command line contains ``marker``, with all their descendants."""
        children: dict[int, list[int]] = {}
        roots: list[int] = []
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit():
                continue
            try:
                cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            children.setdefault(ppid, []).append(int(entry.name))
            if marker in cmdline:
                roots.append(int(entry.name))
        found: list[int] = []
        stack = list(roots)
        while stack:
            pid = stack.pop()
            if pid in found or pid == os.getpid():
                continue
            found.append(pid)
            stack += children.get(pid, [])
        return found

    def kill_worker_node(self) -> list[int]:
        """SIGKILL the worker node (its raylet, agents and workers)."""
        pids = self.processes(f"--node_manager_port={self.worker_base}")
        _kill(pids)
        return pids

    def markers(self) -> list[str]:
        """Command-line fragments that only this cluster's processes have: its temp dir, its
        nodes' node-manager ports, its GCS port (the Ray client server names only that)."""
        gcs_port = self.address.rsplit(":", 1)[1]
        return [
            str(self.temp_dir),
            f"--node_manager_port={self.worker_base}",
            f"--node_manager_port={self.head_base}",
            f":{gcs_port} ",
        ]

    def leftovers(self) -> list[int]:
        return sorted({pid for m in self.markers() for pid in self.processes(m)})

    def stop(self) -> None:
        """Kill every process of this cluster (by pid), nothing else."""
        for _ in range(3):
            pids = self.leftovers()
            if not pids:
                return
            _kill(pids)
            time.sleep(0.5)


def _kill(pids: list[int]) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def start_cluster(root: Path) -> LocalCluster:
    """Start head + worker (1 CPU each) with a fresh token; raises with the logs on failure."""
    root.mkdir(parents=True, exist_ok=True)
    token = root / "auth_token"
    token.write_text(secrets.token_hex(32))
    env = {
        **os.environ,
        "RAY_AUTH_MODE": "token",
        "RAY_AUTH_TOKEN_PATH": str(token),
        "RAY_USAGE_STATS_ENABLED": "0",
        "PYTHONUNBUFFERED": "1",
        # notice a dead node within ~3 s (GCS health checks), not Ray's default ~30 s
        "RAY_health_check_initial_delay_ms": "1000",
        "RAY_health_check_period_ms": "1000",
        "RAY_health_check_timeout_ms": "1000",
        "RAY_health_check_failure_threshold": "3",
    }
    env.pop("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", None)
    env.pop("RAY_ADDRESS", None)
    head_base, worker_base = free_block(40), free_block(40)
    port = free_block(2)
    cluster = LocalCluster(root, f"127.0.0.1:{port}", env, head_base, worker_base)
    commands = [
        [
            str(RAY), "start", "--head", f"--port={port}", "--num-cpus=1",
            "--include-dashboard=false", "--disable-usage-stats",
            f"--ray-client-server-port={port + 1}", f"--temp-dir={cluster.temp_dir}",
            *node_ports(head_base),
        ],
        [
            str(RAY), "start", f"--address={cluster.address}", "--num-cpus=1",
            "--disable-usage-stats", *node_ports(worker_base),
        ],
    ]  # fmt: skip
    try:
        for command in commands:
            done = subprocess.run(
                command, env=env, capture_output=True, text=True, timeout=120, check=False
            )
            cluster.log.append(done.stdout + done.stderr)
            if done.returncode != 0:
                raise RuntimeError(f"{' '.join(command)} failed:\n{done.stdout}\n{done.stderr}")
    except BaseException:
        cluster.stop()
        raise
    return cluster
