"""The robot-side timing kernel: how long one control step takes on this machine, measured
against the floor, raw onnxruntime ``InferenceSession.run`` on the same model.

What a robot runs to time itself (``mapless bench latency`` reports it, see
docs/benchmarks.md): :func:`ratio_to_raw_onnxruntime` alternates blocks of
:meth:`Controller.on_scan` calls with blocks of bare ``session.run`` calls on the same
states (ABBA order, so drift and background load hit both alike), takes each block's
percentiles and reports the medians over the repeats and their ratio. Wall-clock and
thread-CPU time are both recorded: on a loaded machine the wall-clock p99 of the longer
call is dominated by preemption (a step 5x longer is 5x more likely to be descheduled), and
the CPU-time figures show what the code itself costs.

numpy and onnxruntime only.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import Scan
from mapless.runtime.controller import Controller, ControllerConfig, ControllerState
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.onnx_policy import INPUT_NAME, OUTPUT_NAME, OnnxPolicy, create_session
from mapless.runtime.stats import percentile_key, percentiles

QUANTILES = (50.0, 90.0, 99.0)


def _percentiles_us(samples_ns: npt.NDArray[np.int64]) -> dict[str, float]:
    summary = percentiles(samples_ns, QUANTILES, scale=1e-3, digits=2)  # ns -> µs
    return {key: summary[key] for key in map(percentile_key, QUANTILES)}


def _controller_block(
    controller: Controller, scans: Sequence[Scan], start: int, n: int, stamp: float
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], float]:
    wall = np.empty(n, dtype=np.int64)
    cpu = np.empty(n, dtype=np.int64)
    clock, thread_clock = time.perf_counter_ns, time.thread_time_ns
    k = len(scans)
    for i in range(n):
        stamp += 0.2
        j = start + i
        controller.update_odom(0.01 * (j % 7), -0.01 * (j % 5), 0.05 * (j % 11), stamp)
        c0 = thread_clock()
        t0 = clock()
        result = controller.on_scan(scans[j % k], stamp)
        t1 = clock()
        c1 = thread_clock()
        wall[i] = t1 - t0
        cpu[i] = c1 - c0
        if result.state is not ControllerState.RUNNING:
            raise MaplessRuntimeError(
                f"timing step {j} did not run the policy ({result.fault}: {result.detail}); "
                "the kernel would time a stop, not the pipeline"
            )
    return wall, cpu, stamp


def _raw_block(
    session: Any, feeds: Sequence[dict[str, npt.NDArray[np.float32]]], start: int, n: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    wall = np.empty(n, dtype=np.int64)
    cpu = np.empty(n, dtype=np.int64)
    clock, thread_clock = time.perf_counter_ns, time.thread_time_ns
    run, outputs = session.run, [OUTPUT_NAME]
    k = len(feeds)
    for i in range(n):
        feed = feeds[(start + i) % k]
        c0 = thread_clock()
        t0 = clock()
        run(outputs, feed)
        t1 = clock()
        c1 = thread_clock()
        wall[i] = t1 - t0
        cpu[i] = c1 - c0
    return wall, cpu


def ratio_to_raw_onnxruntime(
    model: str | os.PathLike[str],
    scans: Sequence[Scan],
    *,
    iterations: int = 2_000,
    repeats: int = 7,
    warmup: int = 300,
    goal: tuple[float, float] = (3.0, 2.0),
    cpu: int | None = None,
) -> dict[str, Any]:
    """``Controller.on_scan`` p99 over raw ``InferenceSession.run`` p99, same model, one run.

    Args:
        model: the policy file; the controller runs it through :class:`OnnxPolicy`, the floor
            is a bare session with the same options (one intra-op thread) fed the states the
            controller built, as (1, 14) float32 arrays.
        scans: LaserScan-like scans to cycle through (every one must let the policy run).
        iterations: calls per block; repeats: block pairs (ABBA order).
        cpu: pin this process to that core first (``taskset -c``), if given.

    Returns:
        ``{"on_scan_us": {...}, "raw_run_us": {...}, "ratio_p99": ..., ...}`` where each
        ``*_us`` holds the medians over repeats of the block percentiles (wall clock) and
        ``*_cpu_us`` the same for thread CPU time.
    """
    if iterations < 100 or repeats < 1:
        raise MaplessRuntimeError("timing needs iterations >= 100 and repeats >= 1")
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    policy = OnnxPolicy(model)
    session = create_session(Path(model).read_bytes(), str(model))
    controller = Controller(policy, ControllerConfig())
    controller.set_goal(*goal)
    controller.update_odom(0.0, 0.0, 0.0, 0.0)
    stamp = 0.0
    _, _, stamp = _controller_block(controller, scans, 0, warmup, stamp)
    states = []
    for j in range(len(scans)):
        stamp += 0.2
        controller.update_odom(0.0, 0.0, 0.0, stamp)
        result = controller.on_scan(scans[j], stamp)
        if result.obs is None:
            raise MaplessRuntimeError(f"scan {j} did not produce a state ({result.fault})")
        states.append({INPUT_NAME: result.obs.reshape(1, -1).copy()})
    _raw_block(session, states, 0, warmup)
    blocks: dict[str, list[dict[str, float]]] = {k: [] for k in ("on", "on_cpu", "raw", "raw_cpu")}
    for r in range(repeats):
        order = ("on", "raw") if r % 2 == 0 else ("raw", "on")
        for what in order:
            if what == "on":
                wall, cpu_ns, stamp = _controller_block(
                    controller, scans, r * iterations, iterations, stamp
                )
            else:
                wall, cpu_ns = _raw_block(session, states, r * iterations, iterations)
            blocks[what].append(_percentiles_us(wall))
            blocks[f"{what}_cpu"].append(_percentiles_us(cpu_ns))

    def median(name: str) -> dict[str, float]:
        return {
            key: round(statistics.median(b[key] for b in blocks[name]), 2)
            for key in blocks[name][0]
        }

    on, raw, on_cpu, raw_cpu = (median(k) for k in ("on", "raw", "on_cpu", "raw_cpu"))

    def ratio(a: float, b: float) -> float:
        return round(a / b, 2) if b > 0 else math.inf

    return {
        "what": "Controller.on_scan (OnnxPolicy) vs raw InferenceSession.run, same model",
        "model": str(model),
        "iterations": iterations,
        "repeats": repeats,
        "warmup": warmup,
        "cpus": sorted(os.sched_getaffinity(0)),
        "on_scan_us": on,
        "raw_run_us": raw,
        "on_scan_cpu_us": on_cpu,
        "raw_run_cpu_us": raw_cpu,
        "ratio_p99": ratio(on["p99"], raw["p99"]),
        "ratio_p50": ratio(on["p50"], raw["p50"]),
        "ratio_p99_cpu": ratio(on_cpu["p99"], raw_cpu["p99"]),
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "blocks_p99_us": {
            "on_scan": [b["p99"] for b in blocks["on"]],
            "raw_run": [b["p99"] for b in blocks["raw"]],
        },
    }


__all__ = ["ratio_to_raw_onnxruntime"]
