"""The shipped ``--params-file`` files (package ``mapless.params``), found by robot name."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from mapless.runtime.errors import MaplessRuntimeError

#: The package that holds the shipped parameter files (``params/*.yaml`` in the repository).
PARAMS_PACKAGE = "mapless.params"


def shipped_params() -> dict[str, Path]:
    """Robot name -> shipped parameter file."""
    try:
        folder = resources.files(PARAMS_PACKAGE)
    except ModuleNotFoundError:
        return {}
    return {
        Path(str(entry)).stem: Path(str(entry))
        for entry in folder.iterdir()
        if str(entry).endswith(".yaml")
    }


def params_file(name_or_path: str) -> Path:
    """A parameter file: an existing path, or the shipped file of a robot name.

    Raises:
        MaplessRuntimeError: neither a file nor a shipped name (the message lists the names).
    """
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = shipped_params()
    if name_or_path in shipped:
        return shipped[name_or_path]
    raise MaplessRuntimeError(
        f"parameter file {name_or_path!r} not found; shipped: {sorted(shipped)} or give a path"
    )


__all__ = ["PARAMS_PACKAGE", "params_file", "shipped_params"]
