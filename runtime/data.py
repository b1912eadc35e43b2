"""Where the shared data lives (the real recordings and maps): the one lookup.

1. ``$MAPLESS_SHARED_DATA``, when set;
2. else ``../shared/data`` beside the repository, but only when mapless runs from a source
   checkout (:func:`checkout_root`; a wheel has no repository);
3. else :func:`shared_data_root` raises an error that names both.

:func:`find_shared_data` is the same lookup for optional uses (demo bags, held-out maps):
None instead of the error.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from mapless.runtime.errors import MaplessRuntimeError

#: The environment variable that points at the shared data folder.
ENV_VAR = "MAPLESS_SHARED_DATA"

#: The real recordings, by short name: where each lies below the shared data folder.
SHARED_BAGS: dict[str, str] = {
    "neato": "bags/neato-real-comprobo24/obstacle-avoider",
    "tb3": "bags/tb3-gazebo-walker/walker_bag",
    "hokuyo": "bags/hokuyo-real-leg-tracker/demo_stationary_simple_environment.bag",
}
#: The real map_server maps, by short name: where each YAML lies below the shared data folder.
SHARED_MAPS: dict[str, str] = {
    "turtlebot3_world": "maps/turtlebot3_world/map.yaml",
    "depot": "maps/nav2/depot.yaml",
    "warehouse": "maps/nav2/warehouse.yaml",
    "willow_garage": "maps/willow_garage/willow-2010-02-18-0.10.yaml",
}


def checkout_root() -> Path | None:
    """The source checkout this package is imported from, or None when it is installed.

    A checkout is recognised by its ``pyproject.toml`` next to the ``runtime/`` folder that
    holds this module (in a wheel, ``runtime/`` is ``site-packages/mapless/runtime``).
    """
    root = Path(__file__).resolve().parent.parent
    return root if (root / "pyproject.toml").is_file() else None


def _checkout_data() -> Path | None:
    checkout = checkout_root()
    return checkout.parent / "shared" / "data" if checkout is not None else None


def _env_data() -> Path | None:
    env = os.environ.get(ENV_VAR, "")
    return Path(env).expanduser() if env else None


def find_shared_data() -> Path | None:
    """The shared data folder, or None when there is none (see the module's lookup order).

    A set ``$MAPLESS_SHARED_DATA`` wins even when it is not a folder (None then): a wrong
    setting is not silently replaced by another folder.
    """
    env = _env_data()
    if env is not None:
        return env if env.is_dir() else None
    checkout = _checkout_data()
    return checkout if checkout is not None and checkout.is_dir() else None


def shared_data_root() -> Path:
    """The shared data folder, else :class:`MaplessRuntimeError` saying what was looked at."""
    found = find_shared_data()
    if found is not None:
        return found
    env, checkout = _env_data(), _checkout_data()
    if env is not None:
        why = f"${ENV_VAR} is {str(env)!r}, which is not a folder"
    elif checkout is None:
        why = f"${ENV_VAR} is not set and mapless is installed, not run from a checkout"
    else:
        why = (
            f"${ENV_VAR} is not set and {checkout} (../shared/data beside the checkout) is missing"
        )
    raise MaplessRuntimeError(
        f"no shared data folder (the real recordings and maps): {why}; "
        f"set {ENV_VAR}=/path/to/shared/data"
    )


def existing_shared(entries: Mapping[str, str]) -> dict[str, Path]:
    """The entries of ``entries`` (e.g. :data:`SHARED_MAPS`) that exist here, as full paths
    (empty without a shared data folder)."""
    root = find_shared_data()
    if root is None:
        return {}
    paths = {name: root / relative for name, relative in entries.items()}
    return {name: path for name, path in paths.items() if path.exists()}


__all__ = [
    "ENV_VAR",
    "SHARED_BAGS",
    "SHARED_MAPS",
    "checkout_root",
    "existing_shared",
    "find_shared_data",
    "shared_data_root",
]
