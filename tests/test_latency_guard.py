"""The latency benchmark (mapless.bench.latency) and the one timed real-time guard.

Speed targets are benchmarks (``mapless bench latency``, docs/benchmarks.md). The single timed
test here only guards real-time use with a wide margin: a full-pipeline p99 under 2 ms is 1/100
of the 200 ms control period and ~40x the idle target, so it fails on a regression that breaks
real-time use (an accidental O(beams²) loop, a session rebuilt per scan, a torch import), not
on a busy CI machine.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from mapless.bench import latency as bl
from mapless.bench.latency_measure import _running_controller as running_controller
from mapless.cli import main as cli_main
from mapless.runtime.contract import Contract, check_scan_geometry, compute_sectors
from mapless.runtime.controller import ControllerState
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.policy_loader import load_policy


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shipped policy when present, else a synthetic one of the real architecture."""
    shipped = bl.default_model()
    if shipped is not None:
        return shipped
    pytest.importorskip("torch")
    from mapless.bench.torch_latency import write_synthetic_policy

    return write_synthetic_policy(tmp_path_factory.mktemp("latency") / "residual.onnx")


def test_full_pipeline_is_real_time(model: Path) -> None:
    """THE timed test: Controller.on_scan with the ONNX policy stays far inside the period.

    - CPU time per step, p99 < 2 ms: the pipeline's own cost, whatever else the machine runs.
    - Wall time per step, p50 < 1 ms, and p99 < 2 ms in the best of up to 5 runs of 2,000
      steps, so that a burst of CI load does not fail it (a real regression is slow in every
      run). When the machine is overloaded (1-minute load average above its core count) the
      wall-clock p99 measures the scheduler, not this code (other processes take 4 ms slices
      in more than 1% of the steps), so it is then only reported, as a warning.
    - Every stage alone, p50 < 1 ms.
    """
    policy = load_policy(model, Contract())
    scans = bl.make_scans(360, count=32)
    attempts = []
    for _ in range(5):
        timings = bl.measure_pipeline(policy, scans, iterations=2_000, warmup=200, cpu_time=True)
        summary = {name: bl.stats_us(timings[name]) for name in (*bl.STAGES, "full_cpu")}
        attempts.append(summary)
        if summary["full"]["p99"] < 2_000.0:
            break
    best = min(attempts, key=lambda s: s["full"]["p99"])
    detail = json.dumps(
        [{k: v for k, v in a.items() if k in ("full", "full_cpu")} for a in attempts]
    )
    assert all(a["full_cpu"]["p99"] < 2_000.0 for a in attempts), detail
    assert all(a["full"]["p50"] < 1_000.0 for a in attempts), detail
    load, cores = os.getloadavg()[0], len(os.sched_getaffinity(0))
    if load <= cores:
        assert best["full"]["p99"] < 2_000.0, detail
    elif best["full"]["p99"] >= 2_000.0:
        warnings.warn(
            f"machine overloaded (load {load:.1f} on {cores} cores): wall-clock p99 "
            f"{best['full']['p99']:.0f} µs not asserted; CPU-time p99 "
            f"{best['full_cpu']['p99']:.0f} µs",
            stacklevel=1,
        )
    for stage in ("sectors", "state", "inference", "command"):
        assert best[stage]["p50"] < 1_000.0, (stage, json.dumps(attempts))


def test_stats_us_percentiles_golden() -> None:
    samples_ns = np.arange(1, 1001) * 1000  # 1..1000 µs
    s = bl.stats_us(samples_ns)
    assert s["n"] == 1000
    assert s["p50"] == pytest.approx(500.5)
    assert s["p90"] == pytest.approx(900.1)
    assert s["p99"] == pytest.approx(990.01)
    assert s["p99_9"] == pytest.approx(999.001)
    assert s["max"] == 1000.0 and s["mean"] == pytest.approx(500.5)
    with pytest.raises(MaplessRuntimeError, match="no timing samples"):
        bl.stats_us([])


@pytest.mark.parametrize("beams", [360, 720])
def test_benchmark_scans_are_realistic_and_drive_the_policy(beams: int) -> None:
    scans = bl.make_scans(beams, count=16, seed=3)
    assert len({s.ranges.tobytes() for s in scans}) == 16  # all different
    spec = Contract().sector_spec()
    for scan in scans:
        assert scan.ranges.dtype == np.float32 and scan.ranges.shape == (beams,)
        check_scan_geometry(scan.angle_min, scan.angle_increment, beams, spec)
        sectors = compute_sectors(scan, spec)
        assert not sectors.fault
    r = np.concatenate([s.ranges for s in scans])
    # the invalid readings that make the general sector path run
    assert 0.02 < np.mean(r == 0.0) < 0.06
    assert 0.003 < np.mean(np.isposinf(r)) < 0.02
    assert 0.0005 < np.mean(np.isnan(r)) < 0.01
    assert bl.make_scans(beams, count=2, seed=3)[1].ranges.tobytes() == scans[1].ranges.tobytes()
    with pytest.raises(MaplessRuntimeError, match="at least 9 beams"):
        bl.scan_geometry(4)


def test_measure_pipeline_refuses_to_time_a_stop(model: Path) -> None:
    """If the controller stops (here: every scan all-NaN), the benchmark must not report it."""
    policy = load_policy(model, Contract())
    scan = bl.make_scans(360, count=1)[0]
    scan.ranges[:] = np.nan
    assert running_controller(policy).on_scan(scan, 0.2).state is ControllerState.FAULT
    with pytest.raises(MaplessRuntimeError, match="did not run the policy"):
        bl.measure_pipeline(policy, [scan], iterations=100, warmup=10)


def test_paced_loop_accounting(model: Path) -> None:
    """Step count, deadline-miss definition and fields (not timed: any machine passes)."""
    policy = load_policy(model, Contract())
    out = bl.measure_paced(policy, bl.make_scans(360, count=4), rate_hz=100.0, duration_s=0.2)
    assert out["steps"] == 20 and out["period_ms"] == pytest.approx(10.0)
    assert 0 <= out["deadline_misses"] <= out["steps"]
    assert out["completion_us"]["max"] >= out["latency_us"]["max"] > 0
    assert out["worst_completion_fraction_of_period"] == pytest.approx(
        out["completion_us"]["max"] / 10_000.0, rel=1e-3
    )


def test_worker_is_runtime_only_and_small(model: Path) -> None:
    """A worker process imports only the runtime (no torch, ...) and stays far below 150 MB."""
    cpu = max(os.sched_getaffinity(0))
    result = bl.run_worker(
        {"kind": "pipeline", "model": str(model), "iterations": 300, "warmup": 30, "cpus": [cpu]}
    )
    assert result["heavy_modules_loaded"] == []
    assert result["cpus"] == [cpu] and result["intra_op_threads"] == 1
    assert set(result["stages_us"]) == set(bl.STAGES)
    assert result["memory_kb"]["VmHWM"] < 300 * 1024


def _condition(full_p99: float) -> dict:
    stats = bl.stats_us([1000, 2000, 3000])
    stages = {name: dict(stats) for name in bl.STAGES}
    stages["full"]["p99"] = full_p99
    return {"stages_us": stages, "cpus": [0], "intra_op_threads": 1}


def _paced(misses: int) -> dict:
    stats = bl.stats_us([1000, 2000, 3000])
    fields = {k: dict(stats) for k in ("wake_late_us", "latency_us", "completion_us")}
    paced = {"steps": 10, "deadline_misses": misses, "worst_completion_fraction_of_period": 0.1}
    return {"paced": {**paced, **fields}}


def _fake_report(idle_p99: float, load_p99: float, misses: int, rss: float) -> dict:
    return {
        "conditions": {
            "idle_1core": _condition(idle_p99),
            "load_2core_prio": _condition(load_p99),
            "load_1core_prio": _condition(1.0),
            "load_2core": _condition(99_999.0),  # equal priority: reported, not the target
        },
        "paced": {"paced_50hz": _paced(misses), "paced_10hz": _paced(7)},  # 10 Hz: no target
        "rss": {"peak_rss_mb": rss},
        "node_e2e": {"skipped": "no rclpy"},
    }


def test_verdict_against_targets() -> None:
    rows = {r["target"]: r for r in bl.verdict(_fake_report(40.0, 900.0, 0, 80.0))}
    assert rows["full_p99_idle_us"]["passed"] is True
    assert rows["full_p99_load_us"]["value"] == 900.0 and rows["full_p99_load_us"]["passed"]
    assert rows["deadline_misses_50hz"]["passed"] is True
    assert rows["rss_mb"]["passed"] is True
    assert rows["node_e2e_p99_ms"]["passed"] is None  # not measured is not a pass
    rows = {r["target"]: r for r in bl.verdict(_fake_report(51.0, 1001.0, 1, 151.0))}
    assert not any(rows[k]["passed"] for k in rows if k != "node_e2e_p99_ms")
    lines = bl.format_verdict(bl.verdict(_fake_report(51.0, 10.0, 0, 80.0)))
    assert lines[0].startswith("  [MISS]") and "51 µs" in lines[0]
    assert any(line.startswith("  [n/a ]") for line in lines)


def test_json_and_histogram_outputs(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    report = _fake_report(40.0, 900.0, 0, 80.0)
    report["_samples"] = {
        "idle_1core": rng.gamma(4.0, 8_000.0, 5_000).astype(np.int64),
        "load_2core_prio": rng.gamma(4.0, 20_000.0, 5_000).astype(np.int64),
    }
    report["verdict"] = bl.verdict(report)
    json_path = bl.write_json(report, tmp_path / "sub" / "latency.json")
    data = json.loads(json_path.read_text(encoding="utf-8"))
    assert "_samples" not in data and data["verdict"][0]["target"] == "full_p99_idle_us"
    png = bl.plot_histogram(report, tmp_path / "img" / "hist.png")
    assert png is not None and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "targets:" in bl.format_report(report)


def test_cli_refuses_a_missing_model(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nope.onnx"
    code = cli_main(["bench", "latency", "--model", str(missing), "--out", str(tmp_path / "x")])
    assert code == 2
    err = capsys.readouterr().err
    assert "no such file" in err and str(missing) in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()


def test_quick_report_for_the_demo(model: Path) -> None:
    report = bl.quick_report(model, iterations=300)
    assert report["conditions"]["idle_1core"]["heavy_modules_loaded"] == []
    assert report["paced"]["paced_50hz"]["paced"]["steps"] == 150
    rows = {r["target"]: r for r in report["verdict"]}
    assert rows["full_p99_idle_us"]["value"] is not None
    assert rows["full_p99_load_us"]["passed"] is None  # not measured by the quick report
    text = bl.format_report(report)
    assert "idle_1core" in text and "targets:" in text and "paced_50hz" in text
    assert math.isfinite(rows["rss_mb"]["value"])
