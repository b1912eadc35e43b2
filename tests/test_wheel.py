"""The built wheel works anywhere: installed with ``mapless[replay]`` (runtime + bag replay) into
a throwaway venv without torch, run from a temporary directory far from this checkout.

Checks every runtime command on the example data shipped inside the package (``contract``,
``inspect``, ``replay``, ``bench latency --quick``), that version and commit were recorded at
build time, and that a command whose extra is missing (``eval``, ``sim``, ``export``...) exits 2
with one line naming the extra. Budget: about 60 s with the wheelhouse warm (build/wheelhouse),
under 2 minutes cold.
"""

from __future__ import annotations

import filecmp
import json
import os
import subprocess
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from wheel_support import REPO, build_wheel, install, make_venv, run

LAYER_FOLDERS = ("runtime", "sim", "train", "export", "bench", "cli")


@dataclass(frozen=True)
class Installed:
    python: Path
    mapless: Path
    wheel: Path
    workdir: Path  # a directory outside the checkout, the cwd of every command
    env: dict[str, str]
    how: str

    def cli(
        self, *args: str, expect: int = 0, timeout: float = 120
    ) -> subprocess.CompletedProcess[str]:
        return run(
            [str(self.mapless), *args],
            timeout=timeout,
            env=self.env,
            cwd=self.workdir,
            expect=expect,
        )

    def py(self, code: str) -> str:
        return run([str(self.python), "-c", code], env=self.env, cwd=self.workdir).stdout.strip()


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Installed]:
    root = tmp_path_factory.mktemp("wheel")
    wheel = build_wheel(root)
    python = make_venv(["python3.11"], root / "venv")
    how = install(python, wheel, "replay")
    workdir = root / "elsewhere"
    workdir.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["MAPLESS_SHARED_DATA"] = str(root / "no-shared-data")  # as on a robot: none
    env["MPLBACKEND"] = "Agg"
    yield Installed(python, python.parent / "mapless", wheel, workdir, env, how)


def test_wheel_holds_every_package_and_the_shipped_data(installed: Installed) -> None:
    with zipfile.ZipFile(installed.wheel) as zf:
        names = set(zf.namelist())
    for folder in LAYER_FOLDERS:
        for init in (REPO / folder).rglob("__init__.py"):
            rel = init.relative_to(REPO / folder).as_posix()
            assert f"mapless/{folder}/{rel}" in names, f"{folder}/{rel} is not in the wheel"
    for data in (
        "mapless/runtime/assets/policy.onnx",
        "mapless/runtime/assets/example_bag/metadata.yaml",
        "mapless/runtime/assets/example_bag/example_bag.mcap",
        "mapless/runtime/profiles/turtlebot3_burger.toml",
        "mapless/runtime/_build_info.py",
    ):
        assert data in names, data
    assert not any(n.startswith(("tests/", "tools/", "mapless/tests")) for n in names)


def test_venv_is_runtime_only_and_outside_the_checkout(installed: Installed) -> None:
    probe = (
        "import importlib.util as u, json, mapless.runtime as rt\n"
        "print(json.dumps({'file': rt.__file__, 'missing': [m for m in "
        "('torch', 'pymunk', 'gymnasium', 'rclpy') if u.find_spec(m) is None]}))"
    )
    info = json.loads(installed.py(probe))
    assert info["missing"] == ["torch", "pymunk", "gymnasium", "rclpy"], info
    assert Path(info["file"]).is_relative_to(installed.python.parent.parent), info
    assert installed.how in ("wheelhouse", "registry")


def test_version_and_commit_recorded_at_build(installed: Installed) -> None:
    info = json.loads(
        installed.py(
            "import json; from mapless.runtime.version import build_info as b; "
            "print(json.dumps(b()))"
        )
    )
    head = run(["git", "rev-parse", "--short=12", "HEAD"], cwd=REPO).stdout.strip()
    assert info["recorded"] == "at build" and info["commit"].startswith(head), info
    assert info["version"] == installed.cli("--version").stdout.split()[1]


def test_contract_and_contract_on_the_shipped_bag(installed: Installed) -> None:
    data = json.loads(installed.cli("contract", "--json").stdout)
    assert data["robot"]["name"] == "turtlebot3_burger" and len(data["fingerprint"]) == 16
    bag = installed.py("from mapless.runtime.assets import example_bag; print(example_bag())")
    out = installed.cli("contract", "--bag", bag).stdout
    assert "100 scans on /scan" in out


def test_inspect_without_torch(installed: Installed) -> None:
    policy = installed.py("from mapless.runtime.assets import policy_onnx; print(policy_onnx())")
    out = installed.cli("inspect", policy).stdout
    assert "onnx.checker (full): passed" in out and "parity PASSED" in out
    assert "runtime load (OnnxPolicy, 1 thread): ok" in out


def test_replay_the_shipped_bag_with_the_shipped_policy(installed: Installed) -> None:
    bag, policy = installed.py(
        "from mapless.runtime.assets import example_bag, policy_onnx; print(example_bag()); "
        "print(policy_onnx())"
    ).splitlines()
    installed.cli("replay", bag, "--model", policy, "--out", "replay_out", "--no-plots")
    summary = json.loads((installed.workdir / "replay_out" / "summary.json").read_text())
    assert summary["n_scans"] == 100 and summary["n_policy_steps"] > 50, summary
    assert (installed.workdir / "replay_out" / "steps.csv").is_file()


def test_bench_latency_quick(installed: Installed) -> None:
    """The robot-side benchmark runs from the wheel (shortened further: this checks that it
    works here, not how fast; docs/benchmarks.md has the real runs)."""
    short = ["--no-load", "--iterations", "200", "--warmup", "20", "--duration", "0.5"]
    args = ["bench", "latency", "--quick", *short, "--out", "bench/latency.json"]
    out = installed.cli(*args, timeout=240)
    report = json.loads((installed.workdir / "bench" / "latency.json").read_text())
    assert report["quick"] is True and "runtime-only peak RSS" in out.stdout, out.stdout[-2000:]


@pytest.mark.parametrize(
    ("command", "extra"),
    [
        (["eval", "policy.onnx"], "train"),
        (["sim", "--out", "x.png"], "sim"),
        (["train", "--total-steps", "10"], "train"),
        (["export", "policy.pt", "-o", "x.onnx"], "export"),
        (["node"], "ros"),
        (["bench", "sim"], "sim"),
    ],
    ids=lambda v: v if isinstance(v, str) else v[0] + ("-" + v[1] if v[0] == "bench" else ""),
)
def test_missing_extra_is_one_line_exit_2(
    installed: Installed, command: list[str], extra: str
) -> None:
    out = installed.cli(*command, expect=2)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
    assert f"pip install 'mapless[{extra}" in lines[0], lines[0]


def test_runtime_policy_is_the_trained_one() -> None:
    """runtime/assets/policy.onnx is a copy of train/pretrained/policy.onnx (`make assets`)."""
    shipped = REPO / "train" / "pretrained" / "policy.onnx"
    assert filecmp.cmp(REPO / "runtime" / "assets" / "policy.onnx", shipped, shallow=False), (
        "runtime/assets/policy.onnx differs from train/pretrained/policy.onnx: run `make assets`"
    )
