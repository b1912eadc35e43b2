"""Buffered per-env random streams, so per-step noise costs no Python call per env and step.

Each env has its own generator per noise kind (derived from its ``np_random`` when seeded),
so enabling one randomization option never changes the numbers another option draws, and
env i of a batch draws exactly what a single env seeded alike draws.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

Draw = Callable[[np.random.Generator, tuple[int, ...]], npt.NDArray[np.float32]]


def normal(g: np.random.Generator, shape: tuple[int, ...]) -> npt.NDArray[np.float32]:
    return g.standard_normal(shape, dtype=np.float32)


def uniform(g: np.random.Generator, shape: tuple[int, ...]) -> npt.NDArray[np.float32]:
    return g.random(shape, dtype=np.float32)


class StepNoise:
    """N independent streams of draws of a fixed shape, buffered ``chunk`` rows at a time."""

    def __init__(self, n_envs: int, shape: tuple[int, ...], draw: Draw, chunk: int = 32) -> None:
        self.n = n_envs
        self.shape = shape
        self.draw = draw
        self.chunk = chunk
        self.buf = np.zeros((n_envs, chunk, *shape), dtype=np.float32)
        self.cursor = np.full(n_envs, chunk, dtype=np.int64)
        self.gens: list[np.random.Generator | None] = [None] * n_envs
        self._rows = np.arange(n_envs)

    def seed(self, i: int, seed: int) -> None:
        """Restart env i's stream from ``seed``."""
        self.gens[i] = np.random.default_rng(seed)
        self.cursor[i] = self.chunk

    def take(self, envs: npt.NDArray[np.int64]) -> npt.NDArray[np.float32]:
        """The next draw of each env in ``envs`` (distinct env indices): (len(envs), *shape)."""
        if envs.size == self.n:  # every env (envs is 0..n-1): no gathers of the cursors
            return self._take_all()
        empty = envs[self.cursor[envs] >= self.chunk]
        for i in empty.tolist():
            self._refill(i)
        out = self.buf[envs, self.cursor[envs]]
        self.cursor[envs] += 1
        return out

    def _take_all(self) -> npt.NDArray[np.float32]:
        """:meth:`take` of every env."""
        cursor = self.cursor
        for i in np.flatnonzero(cursor >= self.chunk).tolist():
            self._refill(i)
        out = self.buf[self._rows, cursor]
        cursor += 1
        return out

    def _refill(self, i: int) -> None:
        """Draw env i's next ``chunk`` rows."""
        g = self.gens[i]
        if g is None:
            g = self.gens[i] = np.random.default_rng(i)
        self.buf[i] = self.draw(g, (self.chunk, *self.shape))
        self.cursor[i] = 0
