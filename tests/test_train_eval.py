"""Evaluation reports: Wilson intervals in every output, and ``--failures`` artifacts."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from PIL import Image

from mapless.runtime.stats import wilson_interval
from mapless.sim.outcomes import Outcome
from mapless.train import eval_cli
from mapless.train.checkpoint import save_checkpoint
from mapless.train.errors import TrainError
from mapless.train.eval_cli import format_table
from mapless.train.evaluate import EvalResult
from mapless.train.failures import CATEGORIES, GIF_MAX_FRAMES, failure_category
from mapless.train.models import ActorCritic, ModelConfig


def test_wilson_reference_values() -> None:
    # Closed form (Wilson 1927), figures worked by hand to 5 decimals (z = 1.96).
    assert wilson_interval(20, 20) == pytest.approx((0.83887, 1.0), abs=1e-5)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.27753), abs=1e-5)
    assert wilson_interval(5, 10) == pytest.approx((0.23659, 0.76341), abs=1e-5)
    assert wilson_interval(190, 200) == pytest.approx((0.91042, 0.97262), abs=1e-5)
    with pytest.raises(ValueError, match="at least one trial"):
        wilson_interval(0, 0)
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(11, 10)


@given(st.integers(1, 5000), st.data())
def test_wilson_contains_the_rate_and_narrows(trials: int, data: st.DataObject) -> None:
    k = data.draw(st.integers(0, trials))
    low, high = wilson_interval(k, trials)
    assert 0.0 <= low <= k / trials <= high <= 1.0
    wider_low, wider_high = wilson_interval(k, trials, z=2.58)  # 99% contains 95%
    assert wider_low <= low and high <= wider_high
    more_low, more_high = wilson_interval(4 * k, 4 * trials)  # 4x the data: narrower
    assert more_high - more_low < high - low


def test_eval_result_reports_intervals_and_table() -> None:
    outcomes = [Outcome.GOAL] * 18 + [Outcome.COLLISION] + [Outcome.TIMEOUT]
    result = EvalResult.from_episodes(outcomes, [1.0] * 20, [10] * 20, seed=0, scenario="x")
    data = result.to_dict(per_episode=False)
    assert (data["success_ci95_low"], data["success_ci95_high"]) == wilson_interval(18, 20)
    assert (data["collision_ci95_low"], data["collision_ci95_high"]) == wilson_interval(1, 20)
    assert data["success_rate"] == 0.9 and data["collision_rate"] == 0.05
    table = format_table({"x": data}, "title")
    low, high = wilson_interval(18, 20)
    assert f"[{100 * low:4.1f}, {100 * high:5.1f}]" in table and "90.0%" in table
    assert "collision [95% CI]" in table and "5.0%" in table
    assert math.isclose(data["timeout_rate"], 0.05)


def _forward_checkpoint(path: Path) -> Path:
    """A checkpoint whose deterministic policy drives straight ahead at full speed."""
    model = ActorCritic(ModelConfig(arch="vanilla"))
    last = [m for m in model.actor.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(3.0)
    return save_checkpoint(path, model)


def test_eval_failures_writes_pictures_and_index(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    policy = _forward_checkpoint(tmp_path / "forward.pt")
    parser = argparse.ArgumentParser()
    eval_cli.configure(parser)
    out, failures = tmp_path / "eval.json", tmp_path / "failures"
    argv = [str(policy), "--scenario", "paper", "--episodes", "3", "--seed", "11"]
    argv += ["--failures", str(failures), "--gif", "--out", str(out)]
    assert eval_cli.run(parser.parse_args(argv)) == 0
    report = json.loads(out.read_text())
    index = json.loads((failures / "index.json").read_text())
    failed = round(3 * (1.0 - report["success_rate"]))
    assert failed >= 2 and len(index["failures"]) == failed  # driving blind mostly hits walls
    assert report["collision_rate"] > 0 and "outcomes" not in report  # per-episode lists dropped
    assert sum(c["episodes"] for c in report["failures"]["counts"]) == failed
    for entry in index["failures"]:
        assert entry["outcome"] in ("collision", "timeout") and entry["replay_matches"], entry
        assert entry["seed"] == 11 + entry["episode"] and len(entry["sectors_m"]) == 9
        png = Image.open(failures / entry["png"])
        assert png.format == "PNG" and png.size[0] > png.size[1]  # the frame plus the panel
        gif = Image.open(failures / entry["gif"])
        assert gif.format == "GIF" and gif.n_frames == min(entry["steps"] + 1, GIF_MAX_FRAMES)
        assert entry["category"] in CATEGORIES and entry["category"].startswith(entry["outcome"])
        if entry["category"] == "collision_seen_ahead":
            assert min(entry["sectors_m"]) < 0.3
    assert any(e["category"] == "collision_seen_ahead" for e in index["failures"])
    assert "collision [95% CI]" in capsys.readouterr().out
    with pytest.raises(TrainError, match="--gif needs --failures"):
        eval_cli.run(parser.parse_args([str(policy), "--scenario", "paper", "--gif"]))


def test_failure_categories() -> None:
    assert failure_category("collision", 3, [2.0] * 9, 3.0) == "collision_at_start"
    assert failure_category("collision", 40, [2.0] * 8 + [0.1], 3.0) == "collision_seen_ahead"
    assert failure_category("collision", 40, [0.6] * 9, 3.0) == "collision_unseen"
    assert failure_category("timeout", 300, [0.6] * 9, 0.8) == "timeout_near_goal"
    assert failure_category("timeout", 300, [0.6] * 9, 2.5) == "timeout_stuck"
