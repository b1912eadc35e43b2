"""`mapless sim`, `mapless bench sim` and the rollout recorder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from mapless.cli import main
from mapless.runtime.contract import Scan, scan_to_sectors
from mapless.sim.record import rollout


def test_sim_cli_writes_gif_and_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gif = tmp_path / "run.gif"
    assert (
        main(
            [
                "sim",
                "--scenario",
                "easy",
                "--policy",
                "heuristic",
                "--out",
                str(gif),
                "--steps",
                "40",
                "--size",
                "200",
            ]
        )
        == 0
    )
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["out"] == str(gif) and report["frames"] >= 2
    with Image.open(gif) as im:
        assert im.n_frames >= 2 and im.size == (200, 200)
    png = tmp_path / "last.png"
    assert (
        main(
            [
                "sim",
                "--scenario",
                "procedural",
                "--policy",
                "random",
                "--out",
                str(png),
                "--steps",
                "5",
            ]
        )
        == 0
    )
    with Image.open(png) as im:
        assert im.format == "PNG"


def test_sim_cli_reports_bad_input_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        main(["sim", "--policy", str(tmp_path / "missing.onnx"), "--out", str(tmp_path / "x.gif")])
        == 2
    )
    err = capsys.readouterr().err
    assert "missing.onnx" in err and "Traceback" not in err
    assert main(["sim", "--out", str(tmp_path / "x.mp4")]) == 2


def test_bench_sim_writes_json_with_unit_keys(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    assert main(["bench", "sim", "--quick", "--num-envs", "8", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    for key in ("single_lds01_360", "batched_training_random", "batched_lds01_360_heuristic"):
        assert data[key]["env_steps_per_s"] > 0
    assert data["single_lds01_360"]["beams"] == 360


def test_rollout_records_laserscan_shaped_steps() -> None:
    records = rollout("paper", "heuristic", steps=30, seed=2)
    assert 2 <= len(records) <= 31
    r = records[3]
    assert set(r) >= {"t", "scan", "pose", "odom", "twist", "cmd", "action", "goal", "state"}
    assert isinstance(r["scan"], Scan) and len(r["scan"].ranges) == 360
    assert r["t"] == pytest.approx(0.6)
    # the recorded scan reproduces the recorded state's sectors through the contract
    sectors = scan_to_sectors(r["scan"])
    np.testing.assert_allclose(sectors / 3.5, r["state"][:9], atol=1e-6)
    assert abs(r["twist"][0]) <= 0.22 + 1e-9
    assert r["cmd"]["linear_x"] == pytest.approx(0.5 * sum(r["cmd"]["wheel_mps"]))


@pytest.mark.parametrize("name", ["policy.onnx", "policy.pt"])
def test_sim_cli_runs_the_shipped_trained_policy(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = Path(__file__).resolve().parent.parent / "train" / "pretrained" / name
    if not path.exists():
        pytest.skip(f"{path} is not shipped")
    out = tmp_path / "run.png"
    assert main(["sim", "--scenario", "easy", "--policy", str(path), "--seed", "1",
                 "--steps", "100", "--out", str(out)]) == 0  # fmt: skip
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["outcome"] == "goal"  # the trained policy solves an easy episode
    assert out.exists()
