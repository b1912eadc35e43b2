"""Each domain-randomization option changes what it should, and nothing else."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from mapless.sim.env import make_env
from mapless.sim.errors import SimError
from mapless.sim.randomization import Randomization

STEPS = 12
ACTIONS = np.tile(np.array([[0.7, 0.9]], np.float32), (STEPS, 1))
# an open stretch of the easy room: nothing is hit within STEPS steps
BASE = {"start": (-1.8, -0.3, 0.2), "goal": (1.8, 1.0), "max_steps": 100}


def trace(seed: int = 3, **rand: Any) -> dict[str, np.ndarray]:
    env = make_env("easy", randomization=rand or "off", **BASE)
    env.reset(seed=seed)
    sim = env.sim
    out: dict[str, list[np.ndarray]] = {"ranges": [], "pose": [], "odom": [], "goal": []}
    for a in ACTIONS:
        out["ranges"].append(sim.ranges[0].copy())
        out["pose"].append(sim.pose[0].copy())
        out["odom"].append(sim.odom[0].copy())
        out["goal"].append(sim.goal[0].copy())
        _o, _r, term, _t, _i = env.step(a)
        assert not term
    return {k: np.array(v) for k, v in out.items()}


BASELINE = None


def base() -> dict[str, np.ndarray]:
    global BASELINE
    if BASELINE is None:
        BASELINE = trace()
    return BASELINE


def same(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.array_equal(a, b, equal_nan=True))


def test_all_options_default_off_and_preset_on() -> None:
    assert Randomization().enabled == []
    assert len(Randomization.training().enabled) >= 10
    with pytest.raises(SimError, match="unknown randomization"):
        Randomization.from_any({"gravity": 1.0})
    with pytest.raises(SimError):
        Randomization(dropout_prob=2.0)


def test_range_noise_changes_only_ranges() -> None:
    b, r = base(), trace(range_noise_std_m=0.02)
    assert same(b["pose"], r["pose"]) and same(b["goal"], r["goal"])
    fin = np.isfinite(b["ranges"]) & np.isfinite(r["ranges"])
    diff = r["ranges"][fin] - b["ranges"][fin]
    assert 0.015 < diff.std() < 0.025 and abs(diff.mean()) < 0.003


def test_range_bias_is_constant_per_episode() -> None:
    b, r = base(), trace(range_bias_max_m=0.05)
    assert same(b["pose"], r["pose"])
    fin = np.isfinite(b["ranges"]) & np.isfinite(r["ranges"])
    diff = r["ranges"][fin] - b["ranges"][fin]
    assert np.ptp(diff) < 1e-5 and 0 < abs(diff[0]) <= 0.05


@pytest.mark.parametrize("value", ["nan", "inf", "zero"])
def test_dropout_replaces_some_beams_and_keeps_the_rest(value: str) -> None:
    b, r = base(), trace(dropout_prob=0.1, dropout_value=value)
    assert same(b["pose"], r["pose"])
    changed = ~np.isclose(b["ranges"], r["ranges"], equal_nan=True)
    frac = changed.mean()
    assert 0.05 < frac < 0.15
    dropped = r["ranges"][changed]
    expect = {"nan": np.isnan, "inf": np.isposinf, "zero": lambda x: x == 0}[value]
    assert expect(dropped).all()


def test_max_range_clipping_only_removes_far_returns() -> None:
    b, r = base(), trace(max_range_clip_min_m=1.5)
    assert same(b["pose"], r["pose"])
    lost = np.isfinite(b["ranges"]) & np.isinf(r["ranges"])
    assert lost.any() and (b["ranges"][lost] >= 1.5).all()
    kept = np.isfinite(r["ranges"])
    assert same(b["ranges"][kept], r["ranges"][kept])


def test_mount_yaw_error_rotates_the_scan_only() -> None:
    b, r = base(), trace(mount_yaw_error_max_rad=0.1)
    assert same(b["pose"], r["pose"]) and not same(b["ranges"], r["ranges"])
    env = make_env("easy", randomization={"mount_yaw_error_max_rad": 0.1}, **BASE)
    env.reset(seed=3)
    err = env.sim.mount_error[0]
    assert 0 < abs(err) <= 0.1


def test_sensor_latency_delays_the_scan() -> None:
    env = make_env("easy", randomization={"sensor_latency_max_steps": 2}, **BASE)
    delays = set()
    for seed in range(8):
        env.reset(seed=seed)
        delays.add(int(env.sim.scan_delay[0]))
    assert delays == {0, 1, 2}
    seed = next(s for s in range(8) if (env.reset(seed=s), env.sim.scan_delay[0] == 2)[1])
    b, r = trace(seed), trace(seed, sensor_latency_max_steps=2)
    assert same(b["pose"], r["pose"])
    assert same(r["ranges"][2:], b["ranges"][:-2])
    assert same(r["ranges"][0], b["ranges"][0])  # the queue starts filled with the first scan


def test_actuation_latency_delays_the_motion() -> None:
    seed = 0
    env = make_env("easy", randomization={"actuation_latency_max_steps": 1}, **BASE)
    while (env.reset(seed=seed), env.sim.act_delay[0])[1] != 1:
        seed += 1
    b, r = trace(seed), trace(seed, actuation_latency_max_steps=1)
    np.testing.assert_allclose(r["pose"][2:], b["pose"][1:-1], atol=1e-12)
    np.testing.assert_allclose(r["pose"][1], r["pose"][0], atol=1e-12)


def test_wheel_noise_changes_motion_and_odometry_sees_it() -> None:
    b, r = base(), trace(wheel_noise_std=0.1)
    assert not same(b["pose"], r["pose"])
    np.testing.assert_allclose(r["odom"], r["pose"], atol=1e-12)  # encoders see the wheels
    assert same(b["goal"], r["goal"])


def test_slip_moves_the_robot_less_than_odometry_thinks() -> None:
    b, r = base(), trace(slip_max=0.2)
    np.testing.assert_allclose(r["odom"], b["odom"], atol=1e-12)  # odometry: no slip
    travelled = np.hypot(*(r["pose"][-1, :2] - r["pose"][0, :2]))
    believed = np.hypot(*(r["odom"][-1, :2] - r["odom"][0, :2]))
    assert travelled < believed


def test_control_jitter_changes_step_durations() -> None:
    b, r = base(), trace(control_jitter=0.3)
    step_b = np.hypot(*np.diff(b["pose"][:, :2], axis=0).T)[3:]
    step_r = np.hypot(*np.diff(r["pose"][:, :2], axis=0).T)[3:]
    assert np.ptp(step_b) < 1e-9 < np.ptp(step_r)  # at full speed steps are equal unless jittered
    assert same(b["goal"], r["goal"])


def test_profile_scaling_changes_the_true_robot_not_the_commands() -> None:
    env = make_env("easy", randomization={"profile_scale_max": 0.2}, **BASE)
    env.reset(seed=3)
    scale = env.sim.worlds[0].scale
    assert scale != 1.0 and 0.8 <= scale <= 1.2
    assert env.sim.worlds[0].robot.wheel_radius_m == pytest.approx(0.033 * scale)
    b, r = base(), trace(profile_scale_max=0.2)
    assert not np.allclose(r["pose"], r["odom"])  # odometry uses the nominal geometry
    assert same(b["goal"], r["goal"]) and same(b["ranges"][0], r["ranges"][0])
