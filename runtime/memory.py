"""The recurrent memory variant: a policy with a hidden state that the runtime carries.

With ``Contract(recurrent=H)`` (H > 0) the policy is a recurrent actor: besides the paper's
14-value state it takes its own hidden state ``h_in`` (H float32 values) and returns the next
one, ``h_out``, with the action. The runtime carries ``h_out`` into the next step's ``h_in``.
The hidden state is *zeroed* whenever the sequence of driven steps is broken, on the same
events as the history variant's restart (:mod:`mapless.runtime.history`): at an episode's
reset in the simulator, and on the robot at start-up, on a new goal and after any step that
commanded zero (a fault, no goal, goal reached, the watchdog). The observation itself stays
the 14-value state (``obs_dim`` is 14).

Numpy only (the onnxruntime policy that carries the state is
:class:`mapless.runtime.recurrent_policy.RecurrentOnnxPolicy`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from mapless.runtime.errors import MaplessRuntimeError

if TYPE_CHECKING:
    from mapless.runtime.contract import Contract

#: Largest hidden size the contract accepts (beyond this it is a typo, not a design).
MAX_HIDDEN = 1024
#: Graph input of a recurrent policy: the hidden state, float32 [batch, H].
HIDDEN_INPUT_NAME = "h_in"
#: Graph output of a recurrent policy: the next hidden state, float32 [batch, H].
HIDDEN_OUTPUT_NAME = "h_out"


def check_recurrent(h: object) -> int:
    """``h`` as a valid hidden size (an int in [0, MAX_HIDDEN]; 0: not recurrent)."""
    if isinstance(h, bool) or not isinstance(h, int | np.integer) or not 0 <= h <= MAX_HIDDEN:
        raise MaplessRuntimeError(
            f"contract recurrent (hidden size) must be an integer in [0, {MAX_HIDDEN}], got {h!r}"
        )
    return int(h)


def recurrent_reset(policy: Any, contract: Contract) -> Callable[[], None] | None:
    """The ``reset_hidden`` of the policy a controller runs under ``contract``: None on a
    contract without the recurrent variant; the policy's method (called once here: start-up)
    when it has one; else a named error (a recurrent contract needs a policy that carries a
    hidden state, such as :class:`~mapless.runtime.recurrent_policy.RecurrentOnnxPolicy`)."""
    if not contract.recurrent:
        return None
    reset = getattr(policy, "reset_hidden", None)
    if not callable(reset):
        raise MaplessRuntimeError(
            f"contract recurrent {contract.recurrent} needs a policy that carries a hidden state "
            f"(with reset_hidden(), e.g. RecurrentOnnxPolicy); got {type(policy).__name__}"
        )
    reset()
    checked: Callable[[], None] = reset
    return checked


__all__ = [
    "HIDDEN_INPUT_NAME",
    "HIDDEN_OUTPUT_NAME",
    "MAX_HIDDEN",
    "check_recurrent",
    "recurrent_reset",
]
