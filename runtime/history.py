"""The stacked-state memory variant: the last k contract states, oldest first.

With ``Contract(history=k)`` (k > 1) the policy's observation is the concatenation of the
last k 14-value states, ``[s_{t-k+1}, ..., s_{t-1}, s_t]``, shape (14·k,). Each state already
holds the previous command (``prev_action_left/right``), so the stack also carries the last
k commands; nothing else is added. The buffer *restarts* whenever the sequence of driven
steps is broken: at an episode's reset in the simulator, and on the robot at the first
policy step after a new goal, after any step that commanded zero (a fault, no goal, goal
reached, the watchdog) and at start-up. A restart fills all k slots with the current state,
so the first observation of every run is k copies of one state, in training as on the robot.

One class serves both: the simulator holds N rows, the controller one. Numpy only.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from mapless.runtime.errors import MaplessRuntimeError

#: Largest history the contract accepts (a 14·k input; beyond this it is a typo, not a design).
MAX_HISTORY = 64


def check_history(k: object) -> int:
    """``k`` as a valid history length (an int in [1, MAX_HISTORY]), else a named error."""
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 1 <= k <= MAX_HISTORY:
        raise MaplessRuntimeError(
            f"contract history must be an integer in [1, {MAX_HISTORY}], got {k!r}"
        )
    return int(k)


class StateHistory:
    """N rows of the last ``k`` states, each row flattened to (k·dim,), oldest first.

    Args:
        n: rows (envs in the simulator, 1 in the controller).
        k: states per row.
        dim: size of one state (the contract's 14).
    """

    def __init__(self, n: int, k: int, dim: int) -> None:
        self.n, self.k, self.dim = int(n), check_history(k), int(dim)
        self.buffer = np.zeros((self.n, self.k * self.dim), dtype=np.float32)

    def restart(self, rows: npt.ArrayLike, states: npt.ArrayLike) -> npt.NDArray[np.float32]:
        """Fill every slot of ``rows`` with their ``states`` (M, dim); returns (M, k·dim)."""
        idx = np.asarray(rows, dtype=np.int64).reshape(-1)
        s = self._states(states, idx.size)
        self.buffer[idx] = np.tile(s, (1, self.k))
        return self.buffer[idx]  # fancy indexing: a copy

    def push(self, states: npt.ArrayLike) -> npt.NDArray[np.float32]:
        """Append one state per row (N, dim), dropping the oldest; returns a copy (N, k·dim)."""
        s = self._states(states, self.n)
        d = self.dim
        self.buffer[:, :-d] = self.buffer[:, d:]
        self.buffer[:, -d:] = s
        return self.buffer.copy()

    def _states(self, states: npt.ArrayLike, m: int) -> npt.NDArray[np.float32]:
        s = np.asarray(states, dtype=np.float32)
        if s.shape != (m, self.dim):
            raise MaplessRuntimeError(
                f"history expects states of shape ({m}, {self.dim}), got {s.shape}"
            )
        return s


class OneHistory:
    """The controller's one-row history with the restart rule of the module docstring."""

    def __init__(self, k: int, dim: int) -> None:
        self._rows = StateHistory(1, k, dim)
        self.stale = True

    def observe(self, state: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        """The stacked observation (k·dim,) after this driven step's ``state`` (dim,)."""
        one = state.reshape(1, -1)
        if self.stale:
            self.stale = False
            stacked = self._rows.restart([0], one)
        else:
            stacked = self._rows.push(one)
        row: npt.NDArray[np.float32] = stacked[0]
        return row

    def restart(self) -> None:
        """Break the sequence: the next :meth:`observe` fills every slot with its state."""
        self.stale = True


__all__ = ["MAX_HISTORY", "OneHistory", "StateHistory", "check_history"]
