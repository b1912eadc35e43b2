"""mapless.runtime is what runs on the robot: numpy (+ onnxruntime), no torch, pymunk, gymnasium.

Only the ROS node module(s) (runtime/ros_node.py, or a runtime/ros/ package) may import rclpy
and the ROS message packages. Checked two ways: by importing in a fresh interpreter and looking
at sys.modules, and statically over every file, where a module named in a string
(``importlib.import_module("rclpy")``, ``find_spec``, a ``python -m rclpy...`` argument) counts
as an import. The layer rule (runtime imports nothing of sim/train/export/bench/cli) is checked
in tests/test_layers.py.
"""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

RUNTIME = Path(__file__).resolve().parent.parent / "runtime"
HEAVY = {"torch", "pymunk", "gymnasium"}
ROS = {"rclpy"}
ROS_NODE_MODULES = ("ros_node.py", "ros/")  # files, or folders ending in "/", under runtime/


def is_ros_node_module(path: Path, root: Path = RUNTIME) -> bool:
    rel = path.relative_to(root).as_posix()
    return any(rel == m or (m.endswith("/") and rel.startswith(m)) for m in ROS_NODE_MODULES)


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
    """Top-level names of every import in a file, including lazy ones inside functions,
    import_module("...") / __import__("...") / find_spec("...") calls with a literal name, and
    string literals that are exactly a heavy or ROS module name (e.g. a ``-m rclpy...``
    argument)."""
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
            if called in ("import_module", "__import__", "find_spec") and node.args:
                arg = node.args[0]
                if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                    names.add(arg.value.split(".")[0])
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            top = node.value.split(".")[0]
            if re.fullmatch(r"[A-Za-z_][\w.]*", node.value) and (top in HEAVY or top == "rclpy"):
                names.add(top)
    return names


def static_problems(root: Path) -> list[str]:
    """Heavy imports anywhere, and ROS imports outside the node module(s), under ``root``."""
    problems = []
    for path in sorted(root.rglob("*.py")):
        names = _imported_top_levels(path)
        heavy = sorted(names & HEAVY)
        rel = path.relative_to(root).as_posix()
        if heavy:
            problems.append(f"runtime/{rel} imports {heavy}")
        ros = sorted(n for n in names if is_ros_package(n))
        if ros and not is_ros_node_module(path, root):
            problems.append(f"runtime/{rel} imports ROS packages {ros}")
    return problems


def test_static_imports_of_every_runtime_file() -> None:
    assert (RUNTIME / "contract.py").is_file()
    problems = static_problems(RUNTIME)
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
        "def g():\n"
        "    import subprocess, sys\n"
        "    subprocess.run([sys.executable, '-m', 'rclpy.executors'])\n"
        "    return importlib.util.find_spec('gymnasium'), 'torch is not needed here'\n"
    )
    names = _imported_top_levels(sample)
    assert {"numpy", "sensor_msgs", "torch", "pymunk", "importlib", "rclpy", "gymnasium"} <= names
    assert is_ros_package("sensor_msgs") and is_ros_package("rclpy")
    assert not is_ros_package("numpy") and not is_ros_package("rosbags")


def test_only_the_node_module_may_use_ros(tmp_path: Path) -> None:
    """Planted runtime files: ROS by string outside the node is reported, in the node it is not."""
    (tmp_path / "ros").mkdir()
    (tmp_path / "ros_node.py").write_text("import rclpy\nfrom std_msgs.msg import String\n")
    (tmp_path / "ros" / "qos.py").write_text("from rclpy.qos import QoSProfile\n")
    (tmp_path / "replay_cli.py").write_text(
        "import importlib\nnode = importlib.import_module('rclpy.node')\n"
    )
    (tmp_path / "bench.py").write_text("def f():\n    import torch\n")
    assert static_problems(tmp_path) == [
        "runtime/bench.py imports ['torch']",
        "runtime/replay_cli.py imports ROS packages ['rclpy']",
    ]
