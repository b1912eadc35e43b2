"""`mapless bench sim`'s IR-SIM comparison: ratios when IR-SIM is there, a note when not."""

from __future__ import annotations

import pytest

from mapless.bench import sim as bench_sim


def test_without_irsim_reports_absolute_numbers_and_says_the_peer_is_missing(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(bench_sim, "irsim_version", lambda: None)
    out = bench_sim.compare_with_irsim("paper", seconds=0.1, repeats=2, num_envs=4)
    assert "not installed" in out["peer_missing"] and "mapless[peers]" in out["peer_missing"]
    assert "ratio_to_irsim" not in out
    assert set(out["median_env_steps_per_s"]) == {"mapless_single_360", "mapless_batched_training"}
    assert len(out["runs_env_steps_per_s"]["mapless_single_360"]) == 2  # interleaved repeats
    assert all(v > 0 for v in out["median_env_steps_per_cpu_s"].values())


def test_with_irsim_reports_both_numbers_and_the_ratio(tmp_path: object) -> None:
    pytest.importorskip("irsim", reason="IR-SIM (the peers extra) is not installed")
    out = bench_sim.compare_with_irsim("paper", seconds=0.2, repeats=1, num_envs=4)
    med = out["median_env_steps_per_s"]
    assert med["irsim_single_360"] > 0 and out["peer_version"] == bench_sim.IRSIM_VERSION
    ratios = out["ratio_to_irsim"]
    assert ratios["single_360"] == pytest.approx(
        med["mapless_single_360"] / med["irsim_single_360"], rel=0.01
    )
    assert set(ratios) == {"single_360", "batched_training_4"}
    assert "ratio_to_irsim_cpu_time" in out


def test_irsim_world_has_the_paper_room_and_a_360_beam_lidar(tmp_path: object) -> None:
    yaml = pytest.importorskip("yaml")
    from pathlib import Path

    path = bench_sim.irsim_world(Path(str(tmp_path)) / "w.yaml")
    world = yaml.safe_load(path.read_text())
    lidar = world["robot"][0]["sensors"][0]
    assert lidar["number"] == 360 and lidar["range_max"] == 3.5
    shapes = [o["shape"]["name"] for o in world["obstacle"]]
    assert shapes.count("polygon") == 5 and shapes.count("circle") == 3
    assert shapes.count("linestring") == 1
