"""mapless.runtime is what runs on the robot: numpy (+ onnxruntime), no torch, pymunk, gymnasium.

Only runtime/ros/ (and the runtime/ros_node.py shim) may import rclpy and the ROS message
packages. Checked two ways: by
importing in a fresh interpreter and looking at sys.modules, and statically over every file.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

RUNTIME = Path(__file__).resolve().parent.parent / "runtime"
HEAVY = {"torch", "pymunk", "gymnasium"}
ROS = {"rclpy"}
ROS_NODE = "ros_node.py"
ROS_PACKAGE = RUNTIME / "ros"


def is_ros_package(top: str) -> bool:
    """rclpy, rcl*/rosidl*/tf2* client libraries and message packages (*_msgs, *_interfaces)."""
    return (
        top in ROS
        or top.startswith(("rcl", "rosidl", "tf2", "rosbag2_py", "ament_"))
        or top.endswith(("_msgs", "_srvs", "_interfaces"))
    )


def _loaded_after(statement: str) -> list[str]:
    code = (
        "import json, sys\n"
        f"{statement}\n"
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert out.returncode == 0, out.stderr
    loaded: list[str] = json.loads(out.stdout.strip().splitlines()[-1])
    return loaded


@pytest.mark.parametrize(
    "statement",
    [
        "import mapless.runtime",
        "import mapless.runtime.contract, mapless.runtime.profiles, mapless.runtime.errors",
        "from mapless.runtime import scan_to_sectors, Contract, load_profile\n"
        "import mapless.runtime.contract as c\n"
        "c.scan_to_sectors(c.Scan(0.0, 0.0175, 0.1, 3.5, [1.0] * 360))\n"
        "c.actions_to_commands([0.5, 0.5], load_profile('turtlebot3_waffle_pi'))",
    ],
    ids=["package", "submodules", "used"],
)
def test_runtime_import_pulls_no_heavy_or_ros_module(statement: str) -> None:
    loaded = _loaded_after(statement)
    assert "mapless" in loaded and "numpy" in loaded  # the probe itself works
    assert sorted(HEAVY & set(loaded)) == []
    assert [m for m in loaded if is_ros_package(m)] == []


def test_probe_sees_imported_modules() -> None:
    """The sys.modules probe is not vacuous: it sees a module that was imported."""
    assert "json" in _loaded_after("import json")


def _imported_top_levels(path: Path) -> set[str]:
    """Top-level names of every import in a file, including lazy ones inside functions and
    importlib.import_module("...") / __import__("...") calls with a literal name."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call):
            func = node.func
            called = (
                func.attr
                if isinstance(func, ast.Attribute)
                else func.id
                if isinstance(func, ast.Name)
                else ""
            )
            if called in ("import_module", "__import__") and node.args:
                arg = node.args[0]
                if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                    names.add(arg.value.split(".")[0])
    return names


def test_static_imports_of_every_runtime_file() -> None:
    files = sorted(RUNTIME.rglob("*.py"))
    assert RUNTIME / "contract.py" in files
    problems = []
    for path in files:
        names = _imported_top_levels(path)
        heavy = sorted(names & HEAVY)
        if heavy:
            problems.append(f"{path.relative_to(RUNTIME.parent)} imports {heavy}")
        ros = sorted(n for n in names if is_ros_package(n))
        if ros and path.name != ROS_NODE and ROS_PACKAGE not in path.parents:
            problems.append(f"{path.relative_to(RUNTIME.parent)} imports ROS packages {ros}")
    assert problems == [], "\n".join(problems)


def test_static_scanner_sees_lazy_and_dynamic_imports(tmp_path: Path) -> None:
    sample = tmp_path / "sample.py"
    sample.write_text(
        "import numpy as np\n"
        "from sensor_msgs.msg import LaserScan\n"
        "def f():\n"
        "    import torch.nn\n"
        "    import importlib\n"
        "    return importlib.import_module('pymunk')\n"
        "from . import sibling\n"
    )
    names = _imported_top_levels(sample)
    assert {"numpy", "sensor_msgs", "torch", "pymunk", "importlib"} <= names
    assert is_ros_package("sensor_msgs") and is_ros_package("rclpy")
    assert not is_ros_package("numpy") and not is_ros_package("rosbags")
