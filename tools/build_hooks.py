"""setuptools build steps that record provenance in the built package (pyproject cmdclass).

``build_py`` writes ``mapless/runtime/_build_info.py`` (VERSION, COMMIT, BUILT_AT) into the
build, so an installed wheel knows its version and commit without a checkout. The commit is
``git describe`` of the source tree at build time; a build from an sdist (no ``.git``) keeps the
file that ``sdist`` wrote into the archive. Editable installs get no file: they read git live
(mapless.runtime.version), because their tree changes under them.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

from setuptools.command.build_py import build_py
from setuptools.command.sdist import sdist

ROOT = Path(__file__).resolve().parent.parent
INFO = Path("runtime") / "_build_info.py"  # source-relative; installed as mapless.runtime._build_info


def git_describe(root: Path = ROOT) -> str | None:
    """``git describe --always --dirty`` of ``root``, or None outside a git checkout."""
    if not (root / ".git").exists():
        return None
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def _recorded_commit(root: Path) -> str | None:
    path = root / INFO
    if not path.is_file():
        return None
    scope: dict[str, object] = {}
    exec(path.read_text(encoding="utf-8"), scope)  # our own generated file
    commit = scope.get("COMMIT")
    return commit if isinstance(commit, str) else None


def info_source(version: str, root: Path = ROOT) -> str:
    commit = git_describe(root) or _recorded_commit(root) or "unknown"
    built = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return (
        '"""Written by the package build (tools/build_hooks.py); do not edit."""\n\n'
        f"VERSION = {version!r}\nCOMMIT = {commit!r}\nBUILT_AT = {built!r}\n"
    )


class BuildPyWithProvenance(build_py):
    """build_py, plus mapless/runtime/_build_info.py in the build."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        target = Path(self.build_lib) / "mapless" / "runtime" / "_build_info.py"
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(info_source(self.distribution.get_version()), encoding="utf-8")


class SdistWithProvenance(sdist):
    """sdist, plus runtime/_build_info.py in the archive (a build from it has no .git)."""

    def make_release_tree(self, base_dir: str, files: list[str]) -> None:
        super().make_release_tree(base_dir, files)
        target = Path(base_dir) / INFO
        target.unlink(missing_ok=True)  # a hard link to the source copy, if any
        target.write_text(info_source(self.distribution.get_version()), encoding="utf-8")
