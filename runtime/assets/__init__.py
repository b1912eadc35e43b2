"""Example data shipped inside the package, so every runtime command works from a wheel.

* ``example_bag/``: a small ROS 2 bag (MCAP, 100 scans) recorded from the simulator by
  tests/fixtures/make_example_bag.py;
* ``policy.onnx``: the shipped trained policy, a copy of train/pretrained/policy.onnx (the
  training side owns that one; ``make assets`` copies it here, tests/test_wheel.py checks that
  the two are identical).

Found with :mod:`importlib.resources`, never relative to a source checkout.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from mapless.runtime.errors import MaplessRuntimeError

EXAMPLE_BAG_NAME = "example_bag"
POLICY_NAME = "policy.onnx"


def asset(name: str) -> Path:
    """Path of the shipped asset ``name`` (a file or folder of this package)."""
    path = Path(str(resources.files(__name__) / name))
    if not path.exists():
        raise MaplessRuntimeError(
            f"shipped asset {name!r} is missing from {path.parent}: the mapless install is "
            "incomplete; reinstall the package"
        )
    return path


def example_bag() -> Path:
    """The example recording (a rosbag2 folder: metadata.yaml + example_bag.mcap)."""
    return asset(EXAMPLE_BAG_NAME)


def policy_onnx() -> Path:
    """The shipped trained ONNX policy."""
    return asset(POLICY_NAME)


__all__ = ["EXAMPLE_BAG_NAME", "POLICY_NAME", "asset", "example_bag", "policy_onnx"]
