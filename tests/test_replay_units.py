"""Golden values for replay's small pure functions: command alignment, agreement, latency
percentiles, strict JSON, CSV columns."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapless.runtime.contract import STATE_LAYOUT
from mapless.runtime.replay import (
    align_recorded,
    command_agreement,
    csv_columns,
    json_safe,
    latency_percentiles,
)

S = 1_000_000_000  # ns


def test_align_recorded_takes_the_last_command_before_the_next_scan() -> None:
    scans = np.array([0.0, 0.2, 0.4, 0.6]) * S
    cmd_t = np.array([0.05, 0.25, 0.27, 0.4]) * S
    cmds = np.array([[1.0, 0.1], [2.0, 0.2], [3.0, 0.3], [4.0, 0.4]])
    out = align_recorded(scans.astype(np.int64), cmd_t.astype(np.int64), cmds, hold_s=1.0)
    # step 0 -> last before 0.2 s: 0.05; step 1 -> before 0.4 s: 0.27 (0.4 itself is not
    # before); step 2 -> before 0.6 s: 0.4; step 3 -> before 0.6 + 0.2 s: 0.4.
    assert out[:, 0].tolist() == [1.0, 3.0, 4.0, 4.0]
    assert out[:, 1].tolist() == [0.1, 0.3, 0.4, 0.4]


def test_align_recorded_hold_and_no_command_yet() -> None:
    scans = (np.array([0.0, 0.2, 0.4, 0.6, 0.8]) * S).astype(np.int64)
    cmd_t = (np.array([0.3]) * S).astype(np.int64)
    out = align_recorded(scans, cmd_t, [[0.5, -1.0]], hold_s=0.35)
    # before 0.2 / 0.4: nothing / the 0.3 command; at 0.6 it is 0.3 s old (held), at 0.8 0.5 s
    # (too old), and for the last scan (end 1.0) 0.7 s.
    assert np.isnan(out[0]).all()
    assert out[1].tolist() == [0.5, -1.0] and out[2].tolist() == [0.5, -1.0]
    assert np.isnan(out[3]).all() and np.isnan(out[4]).all()
    assert np.isnan(align_recorded(scans, np.zeros(0, np.int64), np.zeros((0, 2)))).all()


def test_command_agreement_golden() -> None:
    policy = [[0.10, 0.50], [0.10, -0.50], [0.00, 0.01], [0.2, 1.0]]
    recorded = [[0.20, 0.40], [0.10, 0.30], [0.00, -0.02], [np.nan, np.nan]]
    a = command_agreement(policy, recorded)
    assert a["n"] == 3  # the step without a recorded command is left out
    # angular signs (deadband 0.05): policy +, -, 0; recorded +, +, 0 -> 2 of 3 agree
    assert a["angular_sign_agreement"] == pytest.approx(2 / 3)
    assert a["linear_sign_agreement"] == 1.0  # +, +, 0 both
    assert a["angular_mae"] == pytest.approx((0.10 + 0.80 + 0.03) / 3)
    assert a["linear_mae"] == pytest.approx(0.10 / 3)
    p, r = np.array([0.5, -0.5, 0.01]), np.array([0.4, 0.3, -0.02])
    pc, rc = p - p.mean(), r - r.mean()
    r_hand = (pc * rc).sum() / math.sqrt((pc**2).sum() * (rc**2).sum())
    assert a["angular_correlation"] == pytest.approx(r_hand)
    constant = command_agreement([[0.1, 0.2]] * 4, [[0.5, 0.1], [0.5, 0.2], [0.5, 0.3], [0.5, 0]])
    assert constant["linear_correlation"] is None and constant["angular_correlation"] is None
    assert command_agreement([], [])["n"] == 0


def test_latency_percentiles_golden() -> None:
    p = latency_percentiles(np.array([1.0, 2.0, 3.0, 4.0, 100.0]) * 1e-6)
    assert p["n"] == 5 and p["p50"] == pytest.approx(3.0) and p["max"] == pytest.approx(100.0)
    assert p["mean"] == pytest.approx(22.0)
    assert latency_percentiles([])["p99"] is None


def test_json_safe() -> None:
    assert json_safe({"a": [1.0, math.nan, (math.inf, 2)], "b": "x", "c": None}) == {
        "a": [1.0, None, [None, 2]],
        "b": "x",
        "c": None,
    }


def test_csv_columns_hold_the_state_layout_and_sectors() -> None:
    columns = csv_columns()
    assert len(columns) == len(set(columns))
    assert [c for c in columns if c.startswith("sector_")] == [f"sector_{k}" for k in range(9)]
    assert [c for c in columns if c.startswith("obs_")] == [f"obs_{n}" for n in STATE_LAYOUT]
    for name in ("bag_time_ns", "state", "fault", "inference_us", "recorded_angular_z"):
        assert name in columns
