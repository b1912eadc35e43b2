"""Simulated LiDAR sensor profiles: the LaserScan geometry the simulator produces."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.sim.errors import SimError


@dataclass(frozen=True)
class SensorConfig:
    """Geometry of a simulated planar LiDAR, in the fields of sensor_msgs/LaserScan.

    Attributes:
        name: profile name.
        n_beams: number of beams (len(ranges)).
        angle_min_rad: angle of the first beam in the sensor frame (CCW > 0).
        angle_increment_rad: angle between beams (> 0: beams go counter-clockwise).
        range_min_m: readings below this are invalid (the contract ignores them).
        range_max_m: no return beyond this: the reading is +inf.
        rate_hz: scan rate; the contract's control period is one step per scan.
        mount_yaw_rad: nominal yaw of the sensor frame in the robot's base frame.
        mount_x_m, mount_y_m: position of the sensor in the base frame.
    """

    name: str
    n_beams: int
    angle_min_rad: float
    angle_increment_rad: float
    range_min_m: float
    range_max_m: float
    rate_hz: float = 5.0
    mount_yaw_rad: float = 0.0
    mount_x_m: float = 0.0
    mount_y_m: float = 0.0

    def __post_init__(self) -> None:
        if self.n_beams < 1:
            raise SimError(f"sensor {self.name!r}: n_beams must be >= 1, got {self.n_beams}")
        if not (self.angle_increment_rad > 0 and math.isfinite(self.angle_increment_rad)):
            raise SimError(
                f"sensor {self.name!r}: angle_increment_rad must be finite and > 0 "
                f"(beams counter-clockwise), got {self.angle_increment_rad!r}"
            )
        if (self.n_beams - 1) * self.angle_increment_rad > 2 * math.pi + 1e-9:
            raise SimError(
                f"sensor {self.name!r}: {self.n_beams} beams at "
                f"{math.degrees(self.angle_increment_rad):.3f}° span more than 360°"
            )
        if not (0 <= self.range_min_m < self.range_max_m):
            raise SimError(
                f"sensor {self.name!r}: need 0 <= range_min_m < range_max_m, got "
                f"{self.range_min_m!r}, {self.range_max_m!r}"
            )

    @property
    def angle_max_rad(self) -> float:
        """Angle of the last beam."""
        return self.angle_min_rad + (self.n_beams - 1) * self.angle_increment_rad

    def beam_angles(self) -> npt.NDArray[np.float64]:
        """Beam angles in the sensor frame, (n_beams,)."""
        angles = np.arange(self.n_beams, dtype=np.float64)
        angles *= self.angle_increment_rad
        angles += self.angle_min_rad
        return angles

    def replace(self, **changes: Any) -> SensorConfig:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


#: TurtleBot3 LDS-01 (HLS-LFCD2): 360 beams over 0..2π (1° step), 0.12–3.5 m, 5 Hz.
LDS01 = SensorConfig(
    name="lds01",
    n_beams=360,
    angle_min_rad=0.0,
    angle_increment_rad=2 * math.pi / 360,
    range_min_m=0.12,
    range_max_m=3.5,
    rate_hz=5.0,
)

#: The beams of an LDS-01 that the contract uses: −90°..+90° in 1° steps (181 beams). Its
#: sectors equal those of the full LDS-01 scan; it is the fast training profile.
LDS01_FRONTAL = SensorConfig(
    name="lds01_frontal",
    n_beams=181,
    angle_min_rad=-math.pi / 2,
    angle_increment_rad=2 * math.pi / 360,
    range_min_m=0.12,
    range_max_m=3.5,
    rate_hz=5.0,
)

#: A generic 180° scanner (Hokuyo URG-like): 512 beams over −90°..+90°, 0.02–5.6 m, 10 Hz.
GENERIC_180 = SensorConfig(
    name="generic_180",
    n_beams=512,
    angle_min_rad=-math.pi / 2,
    angle_increment_rad=math.pi / 511,
    range_min_m=0.02,
    range_max_m=5.6,
    rate_hz=10.0,
)

#: The paper's sensor (Slavova & Hristov 2025): "Lidar readings across 30 dimensions", equally
#: sampled over the frontal 180° (−90°..+90°, both ends included, 180/29 ≈ 6.2° apart), with
#: the LDS-01's range limits and rate. Every 20° sector gets 3 or 4 beams.
PAPER30 = SensorConfig(
    name="paper30",
    n_beams=30,
    angle_min_rad=-math.pi / 2,
    angle_increment_rad=math.pi / 29,
    range_min_m=0.12,
    range_max_m=3.5,
    rate_hz=5.0,
)

SENSOR_PROFILES: dict[str, SensorConfig] = {
    s.name: s for s in (LDS01, LDS01_FRONTAL, GENERIC_180, PAPER30)
}


def get_sensor(sensor: str | SensorConfig | dict[str, Any]) -> SensorConfig:
    """A sensor profile by name, a dict of :class:`SensorConfig` fields, or the object."""
    if isinstance(sensor, SensorConfig):
        return sensor
    if isinstance(sensor, dict):
        base = SENSOR_PROFILES.get(str(sensor.get("name", "lds01")), LDS01)
        known = {f.name for f in dataclasses.fields(SensorConfig)}
        unknown = sorted(set(sensor) - known)
        if unknown:
            raise SimError(f"unknown sensor fields {unknown}; expected some of {sorted(known)}")
        return dataclasses.replace(base, **sensor)
    if sensor not in SENSOR_PROFILES:
        raise SimError(
            f"unknown sensor profile {sensor!r}; available: {sorted(SENSOR_PROFILES)} "
            "(or pass a dict of SensorConfig fields)"
        )
    return SENSOR_PROFILES[sensor]
