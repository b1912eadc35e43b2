"""Policies are checked against the contract of the env they drive, not a default one."""

from __future__ import annotations

from pathlib import Path

import pytest

from mapless.runtime.errors import MaplessError
from mapless.sim.cli import render_episode

SHIPPED = Path(__file__).resolve().parent.parent / "train" / "pretrained"


@pytest.mark.parametrize("name", ["policy.onnx", "policy.pt"])
def test_sim_refuses_a_policy_trained_for_another_robot(tmp_path: Path, name: str) -> None:
    with pytest.raises(MaplessError) as refused:
        render_episode(
            tmp_path / "run.png", "easy", str(SHIPPED / name), robot="turtlebot3_waffle_pi"
        )
    message = str(refused.value)
    assert "robot.name" in message and "turtlebot3_waffle_pi" in message
    assert not (tmp_path / "run.png").exists()


def test_sim_runs_the_policy_in_its_own_robot(tmp_path: Path) -> None:
    summary = render_episode(tmp_path / "run.png", "easy", str(SHIPPED / "policy.onnx"), steps=5)
    assert summary["steps"] >= 1 and (tmp_path / "run.png").exists()
