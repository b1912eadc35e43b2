"""The layer rule, checked by every means a module can reach another.

    runtime <- sim <- train <- export <- bench <- cli     (an arrow points at what may be used)

import-linter (``make layers``, the ``[tool.importlinter]`` contract in pyproject.toml) sees
``import`` statements, including lazy ones inside functions. This file catches what it cannot
see: a module named in a string (``importlib.import_module("mapless.train.x")``,
``find_spec``, ``resources.files``) and a ``python -m mapless.X`` subprocess, both of which show
up as a string literal that names a mapless module. It also checks that the ``mapless``
entry point (cli/__init__.py) imports the layers lazily, and that both checks fail on a
planted violation.
"""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
#: package folder -> rank; a module may use modules of its own or a lower rank.
LAYERS = {"runtime": 0, "sim": 1, "train": 2, "export": 3, "bench": 4, "cli": 5}
#: a string literal that is exactly a mapless module name (docstrings and prose never match).
MODULE_LITERAL = re.compile(r"^mapless\.(" + "|".join(LAYERS) + r")(\.[A-Za-z_]\w*)*$")
#: what the entry point (cli/__init__.py) may import at module level: the stdlib and these.
ENTRY_POINT_EAGER = {"mapless.runtime.errors", "mapless.runtime.version"}


@dataclass(frozen=True)
class Use:
    """One reference from a file to a mapless module."""

    path: Path
    line: int
    target: str  # e.g. "mapless.train.evaluate"
    how: str  # "import", "lazy import", "string"

    @property
    def layer(self) -> str:
        return self.target.split(".")[1]


def _resolve_relative(module: str | None, level: int, package: str) -> str:
    parts = package.split(".")
    base = parts[: len(parts) - level + 1]
    return ".".join([*base, module] if module else base)


def uses_in(path: Path, package: str) -> list[Use]:
    """Every import of, and every string literal naming, a mapless module in ``path``.

    ``package`` is the dotted package the file belongs to (for relative imports).
    """
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    top_level = {id(node) for node in tree.body}
    found: list[Use] = []
    for node in ast.walk(tree):
        targets: list[str] = []
        how = "lazy import" if id(node) not in top_level else "import"
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = (
                _resolve_relative(node.module, node.level, package)
                if node.level
                else (node.module or "")
            )
            targets = [mod]
            if mod == "mapless":
                targets = [f"mapless.{alias.name}" for alias in node.names]
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if MODULE_LITERAL.match(node.value):
                targets, how = [node.value], "string"
        found += [
            Use(path, getattr(node, "lineno", 0), t, how)
            for t in targets
            if MODULE_LITERAL.match(t)
        ]
    return found


def layer_violations(root: Path) -> list[str]:
    """Every use in ``root``'s layer folders of a module in a higher layer, one line each."""
    problems = []
    for folder, rank in LAYERS.items():
        for path in sorted((root / folder).rglob("*.py")):
            rel = path.relative_to(root / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            is_pkg = path.name == "__init__.py"
            package = ".".join(["mapless", folder, *(parts if is_pkg else parts[:-1])])
            for use in uses_in(path, package):
                if LAYERS[use.layer] > rank:
                    problems.append(
                        f"{path.relative_to(root)}:{use.line}: {folder} may not use "
                        f"{use.target} ({use.how}; {use.layer} is a higher layer)"
                    )
    entry = root / "cli" / "__init__.py"
    if entry.exists():
        for use in uses_in(entry, "mapless.cli"):
            if use.how == "import" and use.target not in ENTRY_POINT_EAGER:
                problems.append(
                    f"{entry.relative_to(root)}:{use.line}: the entry point imports "
                    f"{use.target} eagerly; import subcommand modules when they run"
                )
    return problems


def test_no_module_uses_a_higher_layer() -> None:
    problems = layer_violations(REPO)
    assert problems == [], "\n".join(problems)


def test_scanner_sees_every_kind_of_use(tmp_path: Path) -> None:
    """A planted file with each kind of upward reference: every one is reported."""
    for folder in LAYERS:
        (tmp_path / folder).mkdir()
    (tmp_path / "runtime" / "planted.py").write_text(
        "import importlib, subprocess, sys\n"
        "from importlib import resources\n"
        "from mapless.runtime import contract\n"  # allowed: same layer
        "from .. import sim\n"  # relative, upward
        "def f():\n"
        "    from mapless.train.evaluate import load_policy\n"
        "    importlib.import_module('mapless.export.inspect')\n"
        "    resources.files('mapless.train')\n"
        "    subprocess.run([sys.executable, '-m', 'mapless.bench.latency'])\n"
        "    return 'mapless.train_git_commit', 'see mapless.sim for details'\n"  # not modules
    )
    (tmp_path / "cli" / "__init__.py").write_text(
        "import argparse\nfrom mapless.runtime.errors import MaplessError\n"
        "from mapless.train import cli\n"
    )
    problems = layer_violations(tmp_path)
    text = "\n".join(problems)
    for target, how in [
        ("mapless.sim", "import"),
        ("mapless.train.evaluate", "lazy import"),
        ("mapless.export.inspect", "string"),
        ("mapless.train", "string"),
        ("mapless.bench.latency", "string"),
    ]:
        assert f"may not use {target} ({how};" in text, text
    assert "the entry point imports mapless.train eagerly" in text
    assert "mapless.runtime.contract" not in text and "train_git_commit" not in text
    assert len(problems) == 6, text


def _lint_imports(root: Path) -> subprocess.CompletedProcess[str]:
    """import-linter with the project's contract, on a copy of the packages under ``root``."""
    lint = Path(sys.executable).with_name("lint-imports")
    if not lint.exists():
        if os.environ.get("CI") == "true":
            pytest.fail(f"{lint} is missing: import-linter is a dev dependency")
        pytest.skip(f"{lint} is missing: install import-linter (dev extra)")
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run(
        [str(lint), "--config", str(REPO / "pyproject.toml"), "--no-cache"],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


@pytest.mark.timeout(180)
def test_import_linter_contract_holds_and_catches_a_planted_violation(tmp_path: Path) -> None:
    """The pyproject contract passes on (a copy of) the tree and fails once sim imports train."""
    pkg = tmp_path / "mapless"
    for folder in LAYERS:
        shutil.copytree(
            REPO / folder, pkg / folder, ignore=shutil.ignore_patterns("__pycache__", "*.pyc")
        )
    clean = _lint_imports(tmp_path)
    assert clean.returncode == 0, clean.stdout + clean.stderr
    assert "BROKEN" not in clean.stdout and "KEPT" in clean.stdout
    (pkg / "sim" / "planted.py").write_text(
        "def f():\n    from mapless.train import config\n    return config\n"
    )
    broken = _lint_imports(tmp_path)
    assert broken.returncode != 0
    assert "mapless.sim.planted -> mapless.train.config" in broken.stdout, broken.stdout
