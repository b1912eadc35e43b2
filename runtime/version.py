"""Version and provenance of this install (no third-party imports).

A built wheel carries both, recorded by the build (``mapless.runtime._build_info``, written by
tools/build_hooks.py): nothing is looked up from a checkout. An editable or source-tree install
has no such file; there the commit is read live from git, because the tree changes under it.
"""

from __future__ import annotations

import importlib
import subprocess
from importlib import metadata
from pathlib import Path
from types import ModuleType


def _load_build_info() -> ModuleType | None:
    try:
        return importlib.import_module("mapless.runtime._build_info")
    except ImportError:  # editable / source tree: not built
        return None


_build_info = _load_build_info()


def _installed_version() -> str:
    if _build_info is not None:
        return str(_build_info.VERSION)
    try:
        return metadata.version("mapless")
    except metadata.PackageNotFoundError:  # a source tree that is not installed at all
        return "0.0.0+unknown"


__version__ = _installed_version()

#: Deprecated: the folder above this package. Only a source checkout has the repository
#: there; in a wheel it is site-packages/mapless. Use :func:`source_checkout`,
#: :mod:`mapless.runtime.assets` (shipped data) or the data-root lookup instead.
REPO_ROOT = Path(__file__).resolve().parent.parent


def source_checkout() -> Path | None:
    """The repository this package runs from, when it is a git checkout (an editable
    install); None for an installed wheel."""
    root = Path(__file__).resolve().parent.parent
    if (root / ".git").exists() and (root / "pyproject.toml").is_file():
        return root
    return None


def git_commit() -> str:
    """The commit this install was built from (``-dirty`` if modified), or ``unknown``.

    A wheel answers from what its build recorded; an editable install asks git.
    """
    if _build_info is not None:
        return str(_build_info.COMMIT)
    root = source_checkout()
    if root is None:
        return "unknown"
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"


def build_info() -> dict[str, str]:
    """version, commit and how they were found (``built`` or ``source checkout``)."""
    return {
        "version": __version__,
        "commit": git_commit(),
        "recorded": "at build" if _build_info is not None else "live (source checkout)",
        "built_at": str(getattr(_build_info, "BUILT_AT", "")),
    }
