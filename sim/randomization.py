"""Domain randomization for sim-to-real. Every option is off (0) by default.

Per-episode draws happen at reset from the env's ``np_random``; per-step draws happen every
step. ``Randomization.training()`` is the preset the training configuration uses.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from mapless.sim.errors import SimError


@dataclass(frozen=True)
class Randomization:
    """Domain randomization options (all off by default).

    Sensor:
        range_noise_std_m: Gaussian noise on every finite reading, per step.
        range_bias_max_m: a constant offset per episode, uniform in ±this.
        dropout_prob: probability that a beam reads "no return", per beam per step.
        dropout_value: what a dropped beam reads: "nan", "inf" or "zero" (drivers differ).
        max_range_clip_min_m: if > 0, the effective maximum range is drawn per episode
            uniformly in [this, sensor range_max]; farther returns read +inf.
        mount_yaw_error_max_rad: the true sensor yaw differs from the nominal one by a
            per-episode offset uniform in ±this (the scan is still reported as nominal).
        sensor_latency_max_steps: the observed scan is 0..this control steps old (per
            episode, uniform integer).
    Actuation:
        actuation_latency_max_steps: wheel commands take effect 0..this steps late.
        wheel_noise_std: multiplicative Gaussian noise on each wheel's speed, per step.
        slip_max: per step and wheel, the ground moves 0..this fraction slower than the
            wheel turns (odometry does not see it).
        control_jitter: each step lasts control_period·(1 + U(−j, j)).
        profile_scale_max: the true robot (wheel radius and separation, footprint, speed and
            acceleration limits) is the nominal one scaled by U(1 − s, 1 + s) per episode;
            commands are still computed with the nominal profile.
    """

    range_noise_std_m: float = 0.0
    range_bias_max_m: float = 0.0
    dropout_prob: float = 0.0
    dropout_value: str = "inf"
    max_range_clip_min_m: float = 0.0
    mount_yaw_error_max_rad: float = 0.0
    sensor_latency_max_steps: int = 0
    actuation_latency_max_steps: int = 0
    wheel_noise_std: float = 0.0
    slip_max: float = 0.0
    control_jitter: float = 0.0
    profile_scale_max: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "dropout_value":
                if v not in ("nan", "inf", "zero"):
                    raise SimError(f"dropout_value must be 'nan', 'inf' or 'zero', got {v!r}")
                continue
            if not isinstance(v, int | float) or v < 0:
                raise SimError(f"randomization {f.name} must be a number >= 0, got {v!r}")
        if self.dropout_prob > 1 or self.slip_max >= 1 or self.profile_scale_max >= 0.5:
            raise SimError(
                "randomization: need dropout_prob <= 1, slip_max < 1, profile_scale_max < 0.5"
            )
        if self.control_jitter >= 1:
            raise SimError(f"control_jitter must be < 1, got {self.control_jitter}")

    @property
    def enabled(self) -> list[str]:
        """Names of the options that are on."""
        off = Randomization()
        return [
            f.name
            for f in dataclasses.fields(self)
            if f.name != "dropout_value" and getattr(self, f.name) != getattr(off, f.name)
        ]

    @classmethod
    def training(cls) -> Randomization:
        """Moderate randomization matching what the shared real recordings show."""
        return cls(
            range_noise_std_m=0.01,
            range_bias_max_m=0.01,
            dropout_prob=0.02,
            dropout_value="inf",
            max_range_clip_min_m=0.0,
            mount_yaw_error_max_rad=0.03,
            sensor_latency_max_steps=1,
            actuation_latency_max_steps=1,
            wheel_noise_std=0.05,
            slip_max=0.05,
            control_jitter=0.1,
            profile_scale_max=0.05,
        )

    @classmethod
    def from_any(cls, value: Randomization | dict[str, Any] | str | None) -> Randomization:
        """From an object, a dict of fields, ``"off"``/None or ``"training"``."""
        if value is None or value == "off":
            return cls()
        if value == "training":
            return cls.training()
        if isinstance(value, Randomization):
            return value
        if isinstance(value, dict):
            known = {f.name for f in dataclasses.fields(cls)}
            unknown = sorted(set(value) - known)
            if unknown:
                raise SimError(f"unknown randomization options {unknown}; known: {sorted(known)}")
            return cls(**value)
        raise SimError(
            f"randomization must be 'off', 'training', a dict or a Randomization, got {value!r}"
        )
