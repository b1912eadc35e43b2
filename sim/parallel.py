"""Slices of a vector env: stepped in this process or in a worker process (the second core).

A :class:`LocalPart` owns a :class:`~mapless.sim.core.BatchSim` for a contiguous slice of the
vector env's worlds and does its SAME_STEP autoresets. A :class:`RemotePart` runs a LocalPart in
a worker process (forkserver); the vector env sends it the actions first, steps its own slice
meanwhile, then collects. Env i is seeded with ``seed + i`` whichever part holds it, so the
trajectories do not depend on the number of workers.
"""

from __future__ import annotations

import multiprocessing as mp
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
import numpy.typing as npt
from gymnasium.utils import seeding

from mapless.sim.config import SimConfig
from mapless.sim.core import BatchSim
from mapless.sim.errors import SimError

StepOut = tuple[
    npt.NDArray[np.float32],
    npt.NDArray[np.float64],
    npt.NDArray[np.bool_],
    npt.NDArray[np.bool_],
    dict[str, Any],
    npt.NDArray[np.bool_],
    npt.NDArray[np.float32],
]


class LocalPart:
    """A slice of worlds stepped in this process."""

    def __init__(self, config: SimConfig, n_envs: int) -> None:
        self.sim = BatchSim(config, n_envs)
        self.n = n_envs

    def reset(
        self, seeds: list[int | None] | None
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float64]]:
        if seeds is not None:
            for i, s in enumerate(seeds):
                rng, _ = seeding.np_random(s)
                self.sim.seed_env(i, rng)
        obs = self.sim.reset_envs(np.arange(self.n))
        return obs, self.sim.distance.copy()

    def step(self, actions: npt.NDArray[np.float32]) -> StepOut:
        obs, reward, terminated, truncated, info = self.sim.step(actions)
        done = terminated | truncated
        idx = np.flatnonzero(done)
        final_rows = obs[idx].copy()
        if idx.size:
            obs = obs.copy()
            obs[idx] = self.sim.reset_envs(idx)
        return obs, reward, terminated, truncated, info, done, final_rows

    def step_async(self, actions: npt.NDArray[np.float32]) -> None:
        self._pending = self.step(actions)

    def step_wait(self) -> StepOut:
        return self._pending

    def close(self) -> None:
        return None


def _worker(conn: Connection, config: SimConfig, n_envs: int) -> None:
    part = LocalPart(config, n_envs)
    conn.send(("ready", None))
    while True:
        cmd, data = conn.recv()
        try:
            if cmd == "step":
                conn.send(("ok", part.step(data)))
            elif cmd == "reset":
                conn.send(("ok", part.reset(data)))
            elif cmd == "close":
                conn.send(("ok", None))
                break
        except Exception as exc:  # report to the parent, which raises it as SimError
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


class RemotePart:
    """A slice of worlds stepped in a worker process (forkserver)."""

    def __init__(self, config: SimConfig, n_envs: int) -> None:
        ctx = mp.get_context("forkserver")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child, config, n_envs), daemon=True)
        self.proc.start()
        child.close()
        self.n = n_envs
        self._recv()

    def _recv(self) -> Any:
        try:
            status, data = self.conn.recv()
        except EOFError:
            raise SimError("the simulator worker process died") from None
        if status == "error":
            raise SimError(f"simulator worker failed: {data}")
        return data

    def reset(
        self, seeds: list[int | None] | None
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float64]]:
        self.conn.send(("reset", seeds))
        out: tuple[npt.NDArray[np.float32], npt.NDArray[np.float64]] = self._recv()
        return out

    def step_async(self, actions: npt.NDArray[np.float32]) -> None:
        self.conn.send(("step", actions))

    def step_wait(self) -> StepOut:
        out: StepOut = self._recv()
        return out

    def close(self) -> None:
        if self.proc.is_alive():
            try:
                self.conn.send(("close", None))
                self.conn.recv()
            except (BrokenPipeError, EOFError):
                pass
            self.proc.join(timeout=5)
        if self.proc.is_alive():
            self.proc.terminate()
