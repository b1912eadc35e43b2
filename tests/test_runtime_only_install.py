"""The runtime on Python 3.12 (Ubuntu 24.04 / apt ROS 2 Jazzy), from the runtime extras only.

Builds the wheel, installs ``mapless[replay]`` (runtime + bag replay: numpy, onnxruntime, onnx,
rosbags, matplotlib; never torch, pymunk, gymnasium) into a throwaway Python 3.12 venv with
pytest and hypothesis, and runs there the tests that need nothing but the runtime
(RUNTIME_TESTS). They import ``mapless`` from the installed wheel: this repository has no
``mapless/`` folder, so the source tree cannot shadow it.

Needs ``python3.12`` (pyenv: ``PYENV_VERSION=3.12.1 python3.12``). Without it the test is
skipped with a message, except under CI (``CI=true``), where that is a failure.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
from pathlib import Path

import pytest
from wheel_support import REPO, build_wheel, install, lock_pins, make_venv, run

#: tests that use only mapless.runtime (checked below) and finish in seconds.
RUNTIME_TESTS = (
    "tests/test_contract_golden.py",
    "tests/test_controller.py",
    "tests/test_replay_units.py",
    "tests/test_replay_sequential.py",
    "tests/test_runtime_isolation.py",
)
FORBIDDEN = ("mapless.sim", "mapless.train", "mapless.export", "mapless.bench", "mapless.cli")


def python312() -> list[str] | None:
    """A command that starts Python 3.12, or None."""
    env = {**os.environ, "PYENV_VERSION": "3.12.1"}
    for exe in ("python3.12",):
        if shutil.which(exe) is None:
            continue
        probe = subprocess.run(
            [exe, "-c", "import sys; print(sys.version_info[:2] == (3, 12))"],
            capture_output=True, text=True, env=env, check=False, timeout=60,
        )  # fmt: skip
        if probe.stdout.strip() == "True":
            return ["env", "PYENV_VERSION=3.12.1", exe]
    return None


def test_selected_tests_use_only_the_runtime() -> None:
    for name in RUNTIME_TESTS:
        tree = ast.parse((REPO / name).read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            mods = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            bad = [m for m in mods if m.startswith(FORBIDDEN) or m.split(".")[0] == "torch"]
            assert not bad, f"{name} imports {bad}: not a runtime-only test"


@pytest.mark.timeout(600)
def test_runtime_tests_pass_on_python312_with_runtime_extras_only(tmp_path: Path) -> None:
    python = python312()
    if python is None:
        if os.environ.get("CI") == "true":
            pytest.fail("python3.12 is missing (PYENV_VERSION=3.12.1 python3.12): CI needs it")
        pytest.skip("python3.12 not found (PYENV_VERSION=3.12.1 python3.12): 3.12 check skipped")
    wheel = build_wheel(tmp_path)
    venv_python = make_venv(python, tmp_path / "venv312")
    tools = lock_pins("pytest", "hypothesis", "pytest-timeout")
    install(venv_python, wheel, "replay", extra_pins=tuple(tools))
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["MPLBACKEND"] = "Agg"
    where = run(
        [str(venv_python), "-c", "import sys, mapless.runtime as r; print(sys.version); "
         "print(r.__file__); import importlib.util as u; print(u.find_spec('torch'))"],
        env=env, cwd=tmp_path,
    ).stdout.splitlines()  # fmt: skip
    assert where[0].startswith("3.12") and where[-1] == "None", where
    assert Path(where[1]).is_relative_to(tmp_path / "venv312"), where
    out = subprocess.run(
        [str(venv_python), "-m", "pytest", "-q", "-p", "no:cacheprovider", "-x", *RUNTIME_TESTS],
        capture_output=True, text=True, cwd=REPO, env=env, timeout=480, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    assert " passed" in out.stdout and "skipped" not in out.stdout.splitlines()[-1], out.stdout
