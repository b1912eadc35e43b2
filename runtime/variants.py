"""The contract variants as user-facing numbers: one mapping for the node, replay and eval.

``clearance_stop``/``clearance_slow`` (metres; both 0: off), ``history`` (1: off) and
``recurrent`` (the hidden size of a recurrent policy; 0: off) are the
knobs the ROS node's parameters, ``mapless eval`` and ``mapless train`` expose;
:func:`contract_variant` turns them into :class:`~mapless.runtime.contract.Contract` keyword
arguments and :func:`variant_of` reads them back from a stored contract's parameters.
"""

from __future__ import annotations

from typing import Any

from mapless.runtime.clearance import ClearanceCap
from mapless.runtime.history import check_history
from mapless.runtime.memory import check_recurrent


def contract_variant(
    clearance_stop_m: float = 0.0,
    clearance_slow_m: float = 0.0,
    history: int = 1,
    recurrent: int = 0,
) -> dict[str, Any]:
    """``Contract`` keyword arguments (``clearance``, ``history``, ``recurrent``) for the given
    knobs; empty when every variant is off (the default contract)."""
    out: dict[str, Any] = {}
    if clearance_stop_m or clearance_slow_m:
        out["clearance"] = ClearanceCap(clearance_stop_m, clearance_slow_m)
    if history != 1:
        out["history"] = check_history(history)
    if recurrent != 0:
        out["recurrent"] = check_recurrent(recurrent)
    return out


def variant_of(params: dict[str, Any]) -> dict[str, Any]:
    """The variant keyword arguments stored in a contract's :meth:`Contract.to_dict` output."""
    out: dict[str, Any] = {}
    if "clearance_cap" in params:
        out["clearance"] = ClearanceCap.from_dict(params["clearance_cap"])
    if "history" in params:
        out["history"] = check_history(params["history"])
    if "recurrent" in params:
        out["recurrent"] = check_recurrent(params["recurrent"])
    return out


__all__ = ["contract_variant", "variant_of"]
