"""Shared test fixtures: access to the real recordings and maps in ../shared/data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from mapless.runtime.data import SHARED_BAGS, SHARED_MAPS, find_shared_data, shared_data_root
from mapless.runtime.errors import MaplessRuntimeError

REPO_ROOT = Path(__file__).resolve().parent.parent
#: The shared data folder (mapless.runtime.data's lookup), None when this machine has none.
SHARED_DATA = find_shared_data()
_ROOT = SHARED_DATA if SHARED_DATA is not None else Path("<no shared data>")

BAGS = {name: _ROOT / relative for name, relative in SHARED_BAGS.items()}
MAPS = {name: _ROOT / relative for name, relative in SHARED_MAPS.items()}


def require_shared(path: Path) -> Path:
    """Return a shared-data path; fail under CI=true when it is missing, skip elsewhere."""
    if path.exists():
        return path
    try:
        shared_data_root()
        message = f"shared data file {path} is missing"
    except MaplessRuntimeError as exc:
        message = str(exc)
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
