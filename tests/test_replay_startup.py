"""`mapless replay` starts fast (issue 13, item 6): its start-up imports nothing heavy that it
does not need. Asserted on modules, not seconds (seconds depend on the machine and its load;
docs/benchmarks.md gives `python -X importtime` figures)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from replay_support import write_tiny_policy

from mapless.runtime.replay import EXAMPLE_BAG

#: Never imported when `mapless replay` starts (the command module and its options).
NOT_AT_START = (
    "matplotlib",
    "onnx",
    "onnxruntime",
    "rosbags",
    "torch",
    "PIL",
    "scipy",
    "sqlite3",
    "mapless.sim",
    "mapless.train",
    "mapless.export",
    "mapless.bench",
)
#: Never imported by a replay without plots.
NOT_WITHOUT_PLOTS = ("matplotlib", "onnx", "torch", "PIL", "mapless.sim", "mapless.train")


def imported(code: str) -> list[str]:
    """The modules a fresh interpreter has imported after running ``code``."""
    script = f"{code}\nimport sys\nprint('\\n'.join(sorted(sys.modules)))"
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.split()


def among(modules: list[str], names: tuple[str, ...]) -> list[str]:
    return [m for m in modules if any(m == n or m.startswith(n + ".") for n in names)]


def test_replay_command_start_up_imports_nothing_heavy() -> None:
    code = (
        "import argparse, mapless.cli\n"
        "from mapless.runtime import replay_cli\n"
        "replay_cli.configure(argparse.ArgumentParser())"
    )
    modules = imported(code)
    assert among(modules, NOT_AT_START) == []
    assert among(modules, ("mapless.runtime.replay.plots",)) == []
    # What it does need is there (so the listing is real): numpy, the replay loop.
    assert among(modules, ("numpy", "mapless.runtime.replay.loop"))


def test_replay_without_plots_never_imports_matplotlib(tmp_path: Path) -> None:
    model = write_tiny_policy(tmp_path / "tiny.onnx")
    args = [str(EXAMPLE_BAG), "--model", str(model), "--out", str(tmp_path / "out")]
    code = f"from mapless.cli import main\nassert main(['replay', *{args!r}, '--no-plots']) == 0"
    modules = imported(code)
    assert among(modules, NOT_WITHOUT_PLOTS) == []
    assert among(modules, ("onnxruntime", "rosbags"))  # it did load the policy and the bag
    assert (tmp_path / "out" / "replay_bag").is_dir()  # and replayed, output bag included
