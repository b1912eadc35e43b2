"""`import mapless.runtime` works in a venv that has only the `runtime` extra installed.

Builds a throwaway virtual environment with numpy and onnxruntime (the versions pinned in
requirements.lock) and this repository installed without dependencies, then runs the contract
and the controller there. Nothing else is installed, so any stray import of torch, pymunk,
gymnasium, rclpy or rosbags fails the test.
"""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _pins(*names: str) -> list[str]:
    lock = (REPO / "requirements.lock").read_text().splitlines()
    found = {}
    for line in lock:
        match = re.match(r"^([A-Za-z0-9_.-]+)==(\S+)$", line)
        if match and match.group(1).lower() in names:
            found[match.group(1).lower()] = line
    missing = set(names) - set(found)
    assert not missing, f"requirements.lock lacks {missing}"
    return [found[n] for n in names]


@pytest.mark.timeout(600)
def test_runtime_extra_alone_is_enough(tmp_path: Path) -> None:
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    pip = [str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    subprocess.run([*pip, *_pins("numpy", "onnxruntime")], check=True)
    subprocess.run([*pip, "--no-deps", str(REPO)], check=True, cwd=tmp_path)
    probe = textwrap.dedent(
        """
        import math, sys
        import numpy as np
        import mapless.runtime as rt
        from mapless.runtime.controller import Controller, ControllerState

        class Forward:
            def act(self, state):
                return np.ones(2, dtype=np.float32)

        scan = rt.Scan(0.0, 2 * math.pi / 360, 0.12, 3.5, [1.0] * 360)
        assert rt.scan_to_sectors(scan).tolist() == [1.0] * 9
        ctrl = Controller(Forward())
        ctrl.set_goal(2.0, 0.0)
        ctrl.update_odom(0.0, 0.0, 0.0, 0.0)
        result = ctrl.on_scan(scan, 0.1)
        assert result.state is ControllerState.RUNNING, result
        import onnxruntime  # the runtime extra's other dependency is usable
        heavy = {"torch", "pymunk", "gymnasium", "rclpy", "rosbags", "matplotlib"}
        assert not heavy & set(sys.modules), heavy & set(sys.modules)
        for name in ("torch", "pymunk", "gymnasium", "rclpy"):
            try:
                __import__(name)
            except ImportError:
                pass
            else:
                raise AssertionError(f"{name} is importable: the venv is not runtime-only")
        print("runtime-only OK", rt.Contract().fingerprint)
        """
    )
    out = subprocess.run(
        [str(python), "-c", probe], capture_output=True, text=True, cwd=tmp_path, check=False
    )
    assert out.returncode == 0, out.stderr
    assert "runtime-only OK" in out.stdout
