"""``kill -9`` during training, export and replay leaves no partial file under a final name, and
``--resume`` continues the killed training run.

Real processes, really killed (SIGKILL: no handler, no cleanup) while they write: each is
killed once its temporary output exists (a checkpoint after the second one, the export's
temporary ONNX file, replay's hidden partial folder). Afterwards every file under a final name
is complete (it loads), and anything else is one of the hidden temporaries the writers use
(``.NAME.PID.*.tmp``, ``.OUT.partial-PID-*``), which no reader picks up; the next write of the
same output (resume, re-export, replay again) removes those of dead writers
(mapless.runtime.atomic), so nothing is left behind.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from replay_support import simple_bag_messages, typestore, write_ros2_bag

from mapless.runtime.assets import policy_onnx

REPO = Path(__file__).resolve().parent.parent
CHECKPOINT = REPO / "train" / "pretrained" / "policy.pt"
HIDDEN_TEMP = re.compile(r"^\.[^/]+\.(\d+\.\w+\.tmp|partial-\d+\.[0-9a-f]+)$")


def _start(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with log.open("wb") as out:
        return subprocess.Popen(
            [sys.executable, *args], stdout=out, stderr=subprocess.STDOUT, env=env, cwd=log.parent
        )


def _kill_when(
    proc: subprocess.Popen[bytes], ready: Callable[[], bool], log: Path, timeout: float
) -> None:
    """SIGKILL ``proc`` as soon as ``ready()``; fail if it ends or times out first."""
    deadline = time.monotonic() + timeout
    while not ready():
        if proc.poll() is not None:
            tail = log.read_text()[-3000:]
            pytest.fail(f"process ended (exit {proc.returncode}) before the kill:\n{tail}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"not ready after {timeout} s:\n{log.read_text()[-3000:]}")
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait(timeout=30) == -signal.SIGKILL


def _partial_files(folder: Path, final: set[str]) -> list[str]:
    """Files in ``folder`` that are neither a final name nor a hidden temporary."""
    return sorted(
        p.name for p in folder.iterdir() if p.name not in final and not HIDDEN_TEMP.match(p.name)
    )


@pytest.mark.timeout(180)
def test_kill_during_training_then_resume(tmp_path: Path) -> None:
    from mapless.train.checkpoint import load_checkpoint

    run_dir = tmp_path / "run"
    options = [
        "-m", "mapless.train.cli", "--scenario", "easy", "--run-dir", str(run_dir),
        "--num-envs", "4", "--num-steps", "32", "--num-minibatches", "2", "--update-epochs", "1",
        "--eval-every", "1", "--eval-episodes", "2", "--final-eval-episodes", "0",
        "--no-final-eval-maps", "--no-stop-at-target", "--no-progress", "--no-tensorboard",
        "--torch-threads", "1",
    ]  # fmt: skip
    log = tmp_path / "train.log"
    proc = _start([*options, "--total-steps", "1000000"], log)
    last = run_dir / "last.pt"
    first: list[float] = []

    def second_checkpoint_written() -> bool:
        if not last.exists():
            return False
        mtime = last.stat().st_mtime_ns
        first.append(mtime)
        return mtime != first[0]

    _kill_when(proc, second_checkpoint_written, log, timeout=120)
    for pt in run_dir.glob("*.pt"):
        load_checkpoint(pt)  # complete: a torn file would not load
    _model, saved = load_checkpoint(last)
    step = int(saved["global_step"])
    assert step > 0
    visible_temp = [p.name for p in run_dir.iterdir() if ".tmp" in p.name and p.name[0] != "."]
    assert visible_temp == []
    batch = 4 * 32
    resumed = subprocess.run(
        [sys.executable, *options, "--total-steps", str(step + 2 * batch), "--resume"],
        capture_output=True, text=True, timeout=150, check=False, cwd=tmp_path,
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stdout[-2000:] + resumed.stderr[-3000:]
    _model, after = load_checkpoint(last)
    assert int(after["global_step"]) >= step + batch, (step, after["global_step"])
    assert (run_dir / "summary.json").is_file()
    assert [p.name for p in run_dir.iterdir() if p.name.endswith(".tmp")] == []


@pytest.mark.timeout(120)
def test_kill_during_export_leaves_no_onnx(tmp_path: Path) -> None:
    out = tmp_path / "policy.onnx"
    log = tmp_path / "export.log"
    proc = _start(["-m", "mapless.cli", "export", str(CHECKPOINT), "-o", str(out)], log)
    _kill_when(proc, lambda: any(tmp_path.glob(".policy.onnx.*.tmp")), log, timeout=90)
    assert not out.exists(), "a killed export left policy.onnx behind"
    assert _partial_files(tmp_path, {"export.log"}) == []
    from mapless.runtime.atomic import atomic_write

    with atomic_write(out) as fh:  # the next write of policy.onnx (as a re-export does it)
        fh.write(b"x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export.log", "policy.onnx"]


@pytest.mark.timeout(120)
def test_kill_during_replay_leaves_no_output_folder(tmp_path: Path) -> None:
    bag = write_ros2_bag(
        tmp_path / "long_bag", simple_bag_messages(typestore(), n_scans=3000), storage="mcap"
    )
    out = tmp_path / "replay_out"
    log = tmp_path / "replay.log"
    args = [
        "-m",
        "mapless.cli",
        "replay",
        str(bag),
        "--model",
        str(policy_onnx()),
        "--out",
        str(out),
    ]
    proc = _start(args, log)
    _kill_when(proc, lambda: any(tmp_path.glob(".replay_out.partial-*")), log, timeout=60)
    assert not out.exists(), "a killed replay left its output folder behind"
    assert _partial_files(tmp_path, {"long_bag", "replay.log"}) == []
    from mapless.cli import main

    short = write_ros2_bag(tmp_path / "short_bag", simple_bag_messages(typestore(), n_scans=20))
    assert main(["replay", str(short), "--model", str(policy_onnx()), "--out", str(out)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []
