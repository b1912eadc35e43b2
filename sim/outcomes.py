"""How an episode ended: the one definition of the outcome codes and names.

The simulator writes them into ``info["episode_outcome"]`` (an int array: ``Outcome`` is an
``IntEnum``, so ``codes == Outcome.GOAL`` works on numpy arrays); training, evaluation, the
sim CLI and the closed-loop ROS check read them from there.
"""

from __future__ import annotations

import enum


class Outcome(enum.IntEnum):
    """Episode outcome codes (``info["episode_outcome"]``)."""

    RUNNING = 0  #: not finished (or, for other envs' episodes, unknown)
    GOAL = 1  #: reached the goal (terminated)
    COLLISION = 2  #: hit an obstacle (terminated)
    TIMEOUT = 3  #: the episode's step limit (truncated)

    @property
    def label(self) -> str:
        """Lower-case name for reports and JSON: ``"goal"``, ``"collision"``, ..."""
        return self.name.lower()

    @classmethod
    def label_of(cls, code: int) -> str:
        """The label of ``code``, or ``"unknown"`` for a code that is not an outcome."""
        try:
            return cls(int(code)).label
        except ValueError:
            return "unknown"


__all__ = ["Outcome"]
