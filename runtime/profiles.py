"""Robot profiles: the differential-drive geometry and limits the contract converts actions with.

Profiles are TOML files (read with the standard library's :mod:`tomllib`, so the runtime needs
no YAML parser). The shipped ones live in ``mapless/runtime/profiles/``; a path to your own
file works everywhere a profile name does.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from mapless.runtime.errors import MaplessRuntimeError

_FLOAT_FIELDS = (
    "wheel_radius_m",
    "wheel_separation_m",
    "max_linear_mps",
    "max_angular_radps",
    "max_wheel_speed_mps",
    "max_wheel_accel_mps2",
    "footprint_radius_m",
)


@dataclass(frozen=True)
class RobotProfile:
    """Geometry and limits of a differential-drive robot.

    Attributes:
        name: identifier, e.g. ``turtlebot3_burger``.
        wheel_radius_m: wheel radius, converts wheel rim speed (m/s) to rad/s.
        wheel_separation_m: distance between the two wheel contact points.
        max_linear_mps: published limit on the body's forward speed.
        max_angular_radps: published limit on the body's yaw rate.
        max_wheel_speed_mps: rim speed of one wheel at a full command (action = ±1).
        max_wheel_accel_mps2: wheel acceleration limit (simulator, optional runtime limiter).
        footprint_radius_m: the robot's collision radius as navigation stacks use it (Nav2's
            ``robot_radius``); the simulator's robot body is a circle of this radius. It need
            not contain every corner of ``footprint`` (the Burger's rear corners stick out).
        footprint: polygon of the footprint in the base frame, metres, counter-clockwise or not.
    """

    name: str
    wheel_radius_m: float
    wheel_separation_m: float
    max_linear_mps: float
    max_angular_radps: float
    max_wheel_speed_mps: float
    max_wheel_accel_mps2: float
    footprint_radius_m: float
    footprint: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        for field in _FLOAT_FIELDS:
            value = getattr(self, field)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise MaplessRuntimeError(
                    f"robot profile {self.name!r}: {field} must be a finite number > 0, "
                    f"got {value!r}"
                )

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-serializable) of every field."""
        data = dataclasses.asdict(self)
        data["footprint"] = [[float(x), float(y)] for x, y in self.footprint]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RobotProfile:
        """Build a profile from a dict such as :meth:`to_dict` or a parsed TOML file."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        missing = sorted(known - set(data) - {"footprint"})
        if unknown or missing:
            raise MaplessRuntimeError(
                f"robot profile {data.get('name', '?')!r}: "
                + (f"missing fields {missing}" if missing else "")
                + ("; " if missing and unknown else "")
                + (f"unknown fields {unknown}" if unknown else "")
                + f"; expected exactly {sorted(known)}"
            )
        kwargs = dict(data)
        kwargs["footprint"] = tuple((float(p[0]), float(p[1])) for p in data.get("footprint", ()))
        for field in _FLOAT_FIELDS:
            if isinstance(kwargs[field], int):
                kwargs[field] = float(kwargs[field])
        return cls(**kwargs)

    def scaled(self, factor: float) -> RobotProfile:
        """The same robot with every length and speed multiplied by ``factor``.

        Used by the simulator's profile-scaling randomization; angular limits are kept.
        """
        return dataclasses.replace(
            self,
            wheel_radius_m=self.wheel_radius_m * factor,
            wheel_separation_m=self.wheel_separation_m * factor,
            max_linear_mps=self.max_linear_mps * factor,
            max_wheel_speed_mps=self.max_wheel_speed_mps * factor,
            max_wheel_accel_mps2=self.max_wheel_accel_mps2 * factor,
            footprint_radius_m=self.footprint_radius_m * factor,
            footprint=tuple((x * factor, y * factor) for x, y in self.footprint),
        )


def available_profiles() -> list[str]:
    """Names of the profiles shipped with the package."""
    folder = resources.files("mapless.runtime") / "profiles"
    return sorted(
        p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml")
    )


def load_profile(name_or_path: str | Path) -> RobotProfile:
    """Load a shipped profile by name (``turtlebot3_burger``) or any TOML file by path."""
    text: str
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise MaplessRuntimeError(f"robot profile file {str(path)!r} does not exist")
        text = path.read_text(encoding="utf-8")
        origin = str(path)
    else:
        names = available_profiles()
        if str(name_or_path) not in names:
            raise MaplessRuntimeError(
                f"unknown robot profile {str(name_or_path)!r}; shipped profiles are {names}, "
                "or pass the path of a .toml file"
            )
        resource = resources.files("mapless.runtime") / "profiles" / f"{name_or_path}.toml"
        text = resource.read_text(encoding="utf-8")
        origin = str(name_or_path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MaplessRuntimeError(f"robot profile {origin!r} is not valid TOML: {exc}") from None
    return RobotProfile.from_dict(data)


DEFAULT_PROFILE = "turtlebot3_burger"
