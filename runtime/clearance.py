"""The clearance safety cap: an opt-in part of the contract's action → command path.

With ``Contract(clearance=ClearanceCap(d_stop_m, d_slow_m))`` the policy's forward speed is
capped by the frontal clearance before the action becomes wheel commands, in the simulator
(so training sees it) and on the robot (the :class:`~mapless.runtime.controller.Controller`),
with this one implementation. The rule, for an action (left, right) in [−1, 1]:

* ``d`` = the smallest of the five central sectors (indices 2..6, bearings −50° .. +50°),
  in metres, from the same scan the policy saw;
* ``f = clip((d − d_stop) / (d_slow − d_stop), 0, 1)``;
* forward part ``v = (left + right) / 2`` becomes ``min(v, f)``; the turning part
  ``h = (right − left) / 2`` is kept; ``left, right = v − h, v + h``.

So the cap never increases the forward speed, never touches reversing or turning in place,
is the identity when ``d ≥ d_slow`` and allows no forward motion when ``d ≤ d_stop``.
Its parameters are part of the contract fingerprint (``docs/contract.md``, "Contract
variants"). Numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.runtime.errors import MaplessRuntimeError

#: The sectors whose minimum is the frontal clearance: 2..6 of 9 (bearings −50° .. +50°).
CENTRAL_SECTORS = (2, 7)
RULE = "v=(l+r)/2 -> min(v, clip((d-d_stop)/(d_slow-d_stop),0,1)), (r-l)/2 kept"


def _finite(value: Any, what: str) -> float:
    if isinstance(value, str | bytes | bool) or value is None:
        raise MaplessRuntimeError(f"{what} must be a finite number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError):
        raise MaplessRuntimeError(f"{what} must be a finite number, got {value!r}") from None
    if not math.isfinite(number):
        raise MaplessRuntimeError(f"{what} must be a finite number, got {number!r}")
    return number


@dataclass(frozen=True)
class ClearanceCap:
    """Forward speed capped by frontal clearance (see the module docstring).

    Attributes:
        d_stop_m: at or below this clearance no forward motion is allowed.
        d_slow_m: at or above this clearance the cap does nothing; linear in between.
    """

    d_stop_m: float = 0.15
    d_slow_m: float = 0.30

    def __post_init__(self) -> None:
        stop = _finite(self.d_stop_m, "clearance cap d_stop_m")
        slow = _finite(self.d_slow_m, "clearance cap d_slow_m")
        if not 0.0 <= stop < slow:
            raise MaplessRuntimeError(
                f"clearance cap needs 0 <= d_stop_m < d_slow_m, got d_stop_m={stop}, "
                f"d_slow_m={slow}"
            )
        object.__setattr__(self, "d_stop_m", stop)
        object.__setattr__(self, "d_slow_m", slow)

    def to_dict(self) -> dict[str, Any]:
        """The fingerprinted parameters (rounded like the contract's other numbers)."""
        return {
            "d_stop_m": float(f"{self.d_stop_m:.12g}"),
            "d_slow_m": float(f"{self.d_slow_m:.12g}"),
            "sectors": list(range(*CENTRAL_SECTORS)),
            "rule": RULE,
        }

    @classmethod
    def from_dict(cls, data: Any) -> ClearanceCap:
        """Rebuild from :meth:`to_dict` output, refusing another rule or sector set."""
        if not isinstance(data, dict):
            raise MaplessRuntimeError(f"clearance cap parameters must be a dict, got {data!r}")
        cap = cls(
            _finite(data.get("d_stop_m"), "clearance cap d_stop_m"),
            _finite(data.get("d_slow_m"), "clearance cap d_slow_m"),
        )
        if data.get("sectors") != list(range(*CENTRAL_SECTORS)) or data.get("rule") != RULE:
            raise MaplessRuntimeError(
                f"clearance cap {data!r} uses another rule or sectors than this runtime's "
                f"({cap.to_dict()!r})"
            )
        return cap

    def describe(self) -> str:
        return f"clearance cap d_stop {self.d_stop_m:g} m, d_slow {self.d_slow_m:g} m"

    # -- the rule

    def factor_one(self, sectors_m: Any) -> float:
        """``f`` for one scan's 9 sector distances (metres); 0 when any is NaN."""
        lo, hi = CENTRAL_SECTORS
        values = [float(x) for x in sectors_m[lo:hi]]
        if any(x != x for x in values):
            return 0.0
        d = min(values)
        f = (d - self.d_stop_m) / (self.d_slow_m - self.d_stop_m)
        return 0.0 if f < 0.0 else 1.0 if f > 1.0 else f

    def apply_pair(self, left: float, right: float, sectors_m: Any) -> tuple[float, float]:
        """The capped action for one sanitized action (finite, in [−1, 1]) and its scan."""
        v = 0.5 * (left + right)
        f = self.factor_one(sectors_m)
        if v <= f:
            return left, right
        h = 0.5 * (right - left)
        return f - h, f + h

    def apply(self, actions: npt.ArrayLike, sectors_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Capped actions (N, 2) for sanitized actions (N, 2) and sectors (N, 9) in metres.

        Row i equals :meth:`apply_pair` of row i (the same float64 operations).
        """
        a = np.asarray(actions, dtype=np.float64)
        s = np.asarray(sectors_m, dtype=np.float64)
        lo, hi = CENTRAL_SECTORS
        d = s[..., lo:hi].min(axis=-1)
        f = np.clip((d - self.d_stop_m) / (self.d_slow_m - self.d_stop_m), 0.0, 1.0)
        f = np.where(np.isnan(d), 0.0, f)
        left, right = a[..., 0], a[..., 1]
        v = 0.5 * (left + right)
        h = 0.5 * (right - left)
        capped = v > f
        out = a.copy()
        out[..., 0] = np.where(capped, f - h, left)
        out[..., 1] = np.where(capped, f + h, right)
        return out


__all__ = ["CENTRAL_SECTORS", "RULE", "ClearanceCap"]
