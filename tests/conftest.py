"""Shared test fixtures: access to the real recordings and maps in ../shared/data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = Path(os.environ.get("MAPLESS_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))

BAGS = {
    "neato": SHARED_DATA / "bags" / "neato-real-comprobo24" / "obstacle-avoider",
    "tb3": SHARED_DATA / "bags" / "tb3-gazebo-walker" / "walker_bag",
    "hokuyo": SHARED_DATA
    / "bags"
    / "hokuyo-real-leg-tracker"
    / "demo_stationary_simple_environment.bag",
}
MAPS = {
    "turtlebot3_world": SHARED_DATA / "maps" / "turtlebot3_world" / "map.yaml",
    "depot": SHARED_DATA / "maps" / "nav2" / "depot.yaml",
    "warehouse": SHARED_DATA / "maps" / "nav2" / "warehouse.yaml",
    "willow_garage": SHARED_DATA / "maps" / "willow_garage" / "willow-2010-02-18-0.10.yaml",
}


def require_shared(path: Path) -> Path:
    """Return a shared-data path; fail under CI=true when it is missing, skip elsewhere."""
    if path.exists():
        return path
    message = f"shared data file {path} is missing (expected ../shared/data next to the repo)"
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(message)
    pytest.skip(message)


@pytest.fixture(params=sorted(BAGS))
def shared_bag(request: pytest.FixtureRequest) -> Path:
    """Each real recording in ../shared/data/bags (parametrized by name)."""
    return require_shared(BAGS[request.param])


@pytest.fixture(params=sorted(MAPS))
def shared_map(request: pytest.FixtureRequest) -> Path:
    """Each real map_server YAML in ../shared/data/maps (parametrized by name)."""
    return require_shared(MAPS[request.param])
