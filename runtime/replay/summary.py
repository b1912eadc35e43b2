"""``summary.json``'s numbers: command statistics, latency percentiles, agreement with the
recorded commands, and the alignment of recorded commands with scans."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import N_SECTORS
from mapless.runtime.controller import ControllerState
from mapless.runtime.stats import empty_percentiles, percentiles

#: A recorded command counts as "in effect" at a scan for this long after it was recorded
#: (cmd_vel is published irregularly; robot bases typically stop after ~0.5-1 s without one).
CMD_HOLD_S = 1.0
#: Below these magnitudes a velocity counts as zero when comparing signs.
ANGULAR_DEADBAND_RADPS = 0.05
LINEAR_DEADBAND_MPS = 0.01


def align_recorded(
    scan_ns: npt.ArrayLike,
    cmd_ns: npt.ArrayLike,
    cmd_values: npt.ArrayLike,
    hold_s: float = CMD_HOLD_S,
) -> npt.NDArray[np.float64]:
    """The recorded command that was in effect while the policy's command for each scan would
    have been: the last one recorded before the next scan, if at most ``hold_s`` older.

    The policy's command for scan k is its reaction to that scan and holds until scan k+1. A
    recording robot's own controller also answers scan k shortly after it, so its command
    for the same interval is the last one recorded before scan k+1 (for the last scan: before
    t_k plus the median scan period). Commands older than ``hold_s`` at that moment count as
    none (the base would have stopped), giving NaN.

    Args:
        scan_ns: (N,) scan recording times, ascending.
        cmd_ns: (M,) command recording times, ascending.
        cmd_values: (M, 2) recorded linear.x, angular.z.

    Returns:
        (N, 2) float64, NaN where no recorded command was in effect.
    """
    scans = np.asarray(scan_ns, dtype=np.int64)
    times = np.asarray(cmd_ns, dtype=np.int64)
    values = np.asarray(cmd_values, dtype=np.float64).reshape(-1, 2)
    out = np.full((scans.size, 2), np.nan)
    if scans.size == 0 or times.size == 0:
        return out
    period = int(np.median(np.diff(scans))) if scans.size > 1 else 0
    ends = np.append(scans[1:], scans[-1] + max(period, 1))
    idx = np.searchsorted(times, ends, side="left") - 1
    ok = idx >= 0
    age_s = np.where(ok, (ends - times[np.maximum(idx, 0)]) * 1e-9, np.inf)
    ok &= age_s <= hold_s
    out[ok] = values[idx[ok]]
    return out


def _stats(values: npt.ArrayLike) -> dict[str, float | None]:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"mean": None, "std": None, "min": None, "max": None}
    return {
        "mean": float(v.mean()),
        "std": float(v.std()),
        "min": float(v.min()),
        "max": float(v.max()),
    }


def latency_percentiles(inference_s: npt.ArrayLike) -> dict[str, float | int | None]:
    """Count, mean, p50/p90/p99 and max of per-step inference times, in microseconds."""
    if np.size(inference_s) == 0:
        return dict(empty_percentiles())
    return dict(percentiles(inference_s, scale=1e6))


def _sign(x: npt.NDArray[np.float64], deadband: float) -> npt.NDArray[np.int64]:
    return np.where(x > deadband, 1, np.where(x < -deadband, -1, 0)).astype(np.int64)


def _correlation(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> float | None:
    if a.size < 3 or np.std(a) == 0.0 or np.std(b) == 0.0:
        return None
    return float(np.corrcoef(a, b)[0, 1])


def command_agreement(
    policy: npt.ArrayLike, recorded: npt.ArrayLike
) -> dict[str, float | int | None]:
    """How the policy's (linear_x, angular_z) compare with the recorded ones, step-aligned.

    Args:
        policy: (N, 2) policy linear_x, angular_z at the steps where the policy ran.
        recorded: (N, 2) the recorded command in effect at the same steps (NaN: none).

    Returns:
        ``n`` compared steps; ``angular_sign_agreement`` / ``linear_sign_agreement``: fraction
        of steps where the signs agree (|ω| < 0.05 rad/s and |v| < 0.01 m/s count as zero);
        ``angular_correlation`` / ``linear_correlation``: Pearson r (None if a side is
        constant or fewer than 3 steps); ``angular_mae`` / ``linear_mae``: mean |difference|.
    """
    p = np.asarray(policy, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(recorded, dtype=np.float64).reshape(-1, 2)
    ok = np.isfinite(r).all(axis=1) & np.isfinite(p).all(axis=1)
    p, r = p[ok], r[ok]
    out: dict[str, float | int | None] = {"n": int(p.shape[0])}
    if p.shape[0] == 0:
        out.update(
            angular_sign_agreement=None,
            linear_sign_agreement=None,
            angular_correlation=None,
            linear_correlation=None,
            angular_mae=None,
            linear_mae=None,
        )
        return out
    ang = _sign(p[:, 1], ANGULAR_DEADBAND_RADPS) == _sign(r[:, 1], ANGULAR_DEADBAND_RADPS)
    lin = _sign(p[:, 0], LINEAR_DEADBAND_MPS) == _sign(r[:, 0], LINEAR_DEADBAND_MPS)
    out.update(
        angular_sign_agreement=float(ang.mean()),
        linear_sign_agreement=float(lin.mean()),
        angular_correlation=_correlation(p[:, 1], r[:, 1]),
        linear_correlation=_correlation(p[:, 0], r[:, 0]),
        angular_mae=float(np.abs(p[:, 1] - r[:, 1]).mean()),
        linear_mae=float(np.abs(p[:, 0] - r[:, 0]).mean()),
    )
    return out


def summarize_steps(
    states: Sequence[str],
    faults: Sequence[str],
    sectors_valid: npt.ArrayLike,
    blind: npt.ArrayLike,
    scan_fault: npt.ArrayLike,
    linear_x: npt.ArrayLike,
    angular_z: npt.ArrayLike,
    wheel_mps: npt.ArrayLike,
    inference_s: npt.ArrayLike,
    recorded: npt.ArrayLike,
) -> dict[str, Any]:
    """The numeric part of ``summary.json``, from per-step columns.

    Tests recompute this from ``steps.csv`` and compare with the file.
    """
    st = np.asarray(states)
    running = st == ControllerState.RUNNING.value
    valid = np.asarray(sectors_valid, dtype=bool)
    b = np.asarray(blind, dtype=bool).reshape(-1, N_SECTORS)[valid]
    fault_counts: dict[str, int] = {}
    for f in faults:
        if f:
            fault_counts[f] = fault_counts.get(f, 0) + 1
    state_counts = {s.value: int((st == s.value).sum()) for s in ControllerState}
    v = np.asarray(linear_x, dtype=np.float64)
    w = np.asarray(angular_z, dtype=np.float64)
    wheels = np.asarray(wheel_mps, dtype=np.float64).reshape(-1, 2)
    rec = np.asarray(recorded, dtype=np.float64).reshape(-1, 2)
    return {
        "n_scans": len(st),
        "n_policy_steps": int(running.sum()),
        "states": state_counts,
        "n_faults": int(sum(fault_counts.values())),
        "faults": dict(sorted(fault_counts.items())),
        "n_scan_faults": int(np.asarray(scan_fault, dtype=bool).sum()),
        "blind_sector_rate": float(b.mean()) if b.size else None,
        "blind_sector_rate_per_sector": [float(x) for x in b.mean(axis=0)] if b.size else None,
        "commands": {
            "linear_x_mps": _stats(v),
            "angular_z_radps": _stats(w),
            "wheel_left_mps": _stats(wheels[:, 0]),
            "wheel_right_mps": _stats(wheels[:, 1]),
            "running_linear_x_mps": _stats(v[running]),
            "running_angular_z_radps": _stats(w[running]),
        },
        "inference_us": latency_percentiles(np.asarray(inference_s)[running]),
        "agreement": command_agreement(np.stack([v, w], axis=1)[running], rec[running])
        if np.isfinite(rec).any()
        else None,
    }


def json_safe(value: Any) -> Any:
    """``value`` with NaN and ±inf floats replaced by None (strict JSON), recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value
