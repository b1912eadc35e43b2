"""Measurement kernels of ``mapless bench latency``: scan inputs, the controller pipeline and
its stages, paced loops, memory, the worker process and background load.

Split from :mod:`mapless.bench.latency` (the suite, the CLI), which re-exports every name.
"""

from __future__ import annotations

import contextlib
import gc
import importlib.util
import json
import logging
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import onnxruntime as ort

from mapless.runtime.contract import (
    Contract,
    Scan,
    Sectors,
    actions_to_commands,
    build_state,
    compute_sectors,
)
from mapless.runtime.controller import Controller, ControllerConfig, ControllerState
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.policy_loader import load_policy
from mapless.runtime.stats import percentiles

logger = logging.getLogger("mapless.bench.latency")

STAGES = ("full", "sectors", "state", "inference", "command")

#: Modules a runtime-only process must not have loaded.
HEAVY_MODULES = ("torch", "gymnasium", "pymunk", "rclpy", "matplotlib", "onnx")

_BURNER = r"""
import os, sys
os.nice(int(sys.argv[1]))
import numpy as np
rng = np.random.default_rng(0)
a = rng.random((192, 192))
src = rng.random(4_000_000)
dst = np.empty_like(src)
while True:
    for _ in range(8):
        a = a @ a
        a /= np.abs(a).max()
    np.copyto(dst, src)
"""

_BOOT = (
    "import json, os, sys; spec = json.loads(sys.argv[1]); cpus = spec.get('cpus'); "
    "cpus and os.sched_setaffinity(0, cpus); "
    "from mapless.bench.latency import worker_main; sys.exit(worker_main(spec))"
)


# --------------------------------------------------------------------------- statistics


def stats_us(samples_ns: npt.ArrayLike) -> dict[str, float]:
    """p50, p90, p99, p99.9, max and mean (µs) of timings in nanoseconds."""
    if np.size(samples_ns) == 0:
        raise MaplessRuntimeError("no timing samples to summarize")
    return percentiles(samples_ns, (50.0, 90.0, 99.0, 99.9), scale=1e-3, digits=3)


# --------------------------------------------------------------------------- inputs


def scan_geometry(n_beams: int) -> tuple[float, float, float, float]:
    """(angle_min, angle_increment, range_min, range_max) of the benchmark's scans.

    360 beams: a TurtleBot3 LDS-01 (0 to 359°, 0.12 to 3.5 m). Any other count: a 360° LiDAR
    starting at −180° with 0.1 to 12 m (720 beams ≈ an RPLIDAR/Hokuyo-class sensor).
    """
    if n_beams < 9:
        raise MaplessRuntimeError(f"a benchmark scan needs at least 9 beams, got {n_beams}")
    if n_beams == 360:
        return 0.0, 2.0 * math.pi / 360, 0.12, 3.5
    return -math.pi, 2.0 * math.pi / n_beams, 0.1, 12.0


def make_scans(n_beams: int = 360, count: int = 64, seed: int = 0) -> list[Scan]:
    """``count`` different, realistic scans: a smooth room profile with invalid readings.

    About 4% of beams read 0.0 (the LDS-01's "no return"), 1% +inf, 0.5% NaN, so the
    benchmark exercises the general sector path and not only the all-valid shortcut.
    """
    angle_min, increment, range_min, range_max = scan_geometry(n_beams)
    rng = np.random.default_rng(seed)
    theta = angle_min + increment * np.arange(n_beams)
    scans = []
    for _ in range(count):
        phases = rng.uniform(0, 2 * math.pi, 4)
        profile = 1.6 + sum((0.8 / (k + 1)) * np.sin((k + 1) * theta + phases[k]) for k in range(4))
        ranges = np.clip(profile + rng.normal(0.0, 0.02, n_beams), 0.2, range_max * 1.2)
        u = rng.random(n_beams)
        ranges[u < 0.04] = 0.0
        ranges[(u >= 0.04) & (u < 0.05)] = np.inf
        ranges[(u >= 0.05) & (u < 0.055)] = np.nan
        scans.append(Scan(angle_min, increment, range_min, range_max, ranges.astype(np.float32)))
    return scans


# --------------------------------------------------------------------------- policy


def default_model() -> Path | None:
    """The shipped policy: ``train/pretrained/policy.onnx`` (beside its checkpoint, for the
    PyTorch comparison) if this install has it, else the runtime's copy."""
    try:
        spec = importlib.util.find_spec("mapless.train")
    except (ImportError, ValueError):
        spec = None
    for location in (spec.submodule_search_locations or []) if spec else []:
        candidate = Path(location) / "pretrained" / "policy.onnx"
        if candidate.is_file():
            return candidate
    from mapless.runtime.assets import policy_onnx

    return policy_onnx()


def model_arch(model: str | os.PathLike[str]) -> str:
    """The architecture recorded in an exported policy's metadata, or ``"unknown"``."""
    from mapless.runtime.onnx_policy import KEY_ARCHITECTURE

    options = ort.SessionOptions()
    options.log_severity_level = 3
    session = ort.InferenceSession(str(model), options, providers=["CPUExecutionProvider"])
    meta = dict(session.get_modelmeta().custom_metadata_map)
    try:
        config = json.loads(meta.get(KEY_ARCHITECTURE, "{}")).get("model_config", {})
        return str(config.get("arch", "unknown"))
    except (json.JSONDecodeError, AttributeError):
        return "unknown"


def is_synthetic(model: str | os.PathLike[str]) -> bool:
    """Whether ``model`` is a random-weight policy written for latency measurement."""
    from mapless.runtime.onnx_policy import KEY_CHECKPOINT

    options = ort.SessionOptions()
    options.log_severity_level = 3
    session = ort.InferenceSession(str(model), options, providers=["CPUExecutionProvider"])
    meta = dict(session.get_modelmeta().custom_metadata_map)
    return str(meta.get(KEY_CHECKPOINT, "")).startswith("synthetic")


# --------------------------------------------------------------------------- measurement


def _running_controller(policy: Any) -> Controller:
    controller = Controller(policy, ControllerConfig(contract=Contract()))
    controller.set_goal(3.0, 2.0)
    controller.update_odom(0.0, 0.0, 0.0, 0.0)
    return controller


def measure_pipeline(
    policy: Any, scans: Sequence[Scan], iterations: int, warmup: int, cpu_time: bool = False
) -> dict[str, npt.NDArray[np.int64]]:
    """Nanosecond timings of the full pipeline and of each stage, ``iterations`` each.

    The full pipeline is :meth:`Controller.on_scan` with fresh odometry before every scan
    (odometry arrives in its own callback on the robot, so it is not timed). The stages run
    afterwards in their own loops on the inputs the full run produced. The garbage collector
    stays enabled, as on the robot.

    With ``cpu_time``, ``full_cpu`` also holds each step's thread CPU time (immune to being
    preempted by other processes; includes ~0.5 µs for reading the clock).
    """
    clock = time.perf_counter_ns
    thread_clock = time.thread_time_ns
    full_cpu = np.zeros(iterations if cpu_time else 0, dtype=np.int64)
    c0 = c1 = 0
    controller = _running_controller(policy)
    k = len(scans)
    full = np.empty(iterations, dtype=np.int64)
    stamp = 0.0
    not_running = 0
    sectors_list: list[Sectors] = []
    states: list[npt.NDArray[np.float32]] = []
    actions: list[npt.NDArray[np.float32]] = []
    for i in range(warmup + iterations):
        stamp += 0.2
        scan = scans[i % k]
        controller.update_odom(0.01 * (i % 7), -0.01 * (i % 5), 0.05 * (i % 11), stamp)
        if cpu_time:
            c0 = thread_clock()
        t0 = clock()
        result = controller.on_scan(scan, stamp)
        t1 = clock()
        if cpu_time:
            c1 = thread_clock()
        if i >= warmup:
            full[i - warmup] = t1 - t0
            if cpu_time:
                full_cpu[i - warmup] = c1 - c0
            if result.state is not ControllerState.RUNNING:
                not_running += 1
        if i < k:
            if result.sectors is None or result.obs is None or result.raw_action is None:
                raise MaplessRuntimeError(
                    f"benchmark step {i} did not run the policy ({result.fault}: "
                    f"{result.detail}); the stages cannot be timed on its inputs"
                )
            sectors_list.append(result.sectors)
            states.append(result.obs)
            actions.append(result.raw_action)
    if not_running:
        raise MaplessRuntimeError(
            f"{not_running} of {iterations} benchmark steps did not run the policy "
            f"(last: {controller.last_result.fault if controller.last_result else '?'}); "
            "the benchmark would time a stop, not the pipeline"
        )
    spec = controller.spec
    contract = controller.contract
    robot = controller.robot
    pose = controller.pose or (0.0, 0.0, 0.0)
    goal = controller.goal or (3.0, 2.0)
    prev = controller.prev_action
    out: dict[str, npt.NDArray[np.int64]] = {"full": full}
    if cpu_time:
        out["full_cpu"] = full_cpu
    loops: dict[str, Callable[[int], object]] = {
        "sectors": lambda j: compute_sectors(scans[j % k], spec),
        "state": lambda j: build_state(sectors_list[j % k].distances, pose, goal, prev, contract),
        "inference": lambda j: policy.act(states[j % k]),
        "command": lambda j: actions_to_commands(actions[j % k], robot),
    }
    for name, step in loops.items():
        samples = np.empty(iterations, dtype=np.int64)
        for j in range(warmup):
            step(j)
        for j in range(iterations):
            t0 = clock()
            step(j)
            samples[j] = clock() - t0
        out[name] = samples
    return out


def timer_overhead_ns(n: int = 20_000) -> float:
    """Median cost of one ``perf_counter_ns`` pair (subtract nothing; it is reported)."""
    clock = time.perf_counter_ns
    samples = np.empty(n, dtype=np.int64)
    for i in range(n):
        t0 = clock()
        samples[i] = clock() - t0
    return float(np.median(samples))


def measure_paced(
    policy: Any, scans: Sequence[Scan], rate_hz: float, duration_s: float
) -> dict[str, Any]:
    """Run the pipeline at ``rate_hz`` for ``duration_s`` as a timer-driven node would.

    Step k is scheduled at ``start + k/rate``; the loop sleeps until then (``time.sleep``),
    runs :meth:`Controller.on_scan` and records the wake-up lateness, the pipeline latency and
    the completion time since the scheduled start. A deadline miss is a completion later than
    one period after the scheduled start (the next scan would already be due).
    """
    period = 1.0 / rate_hz
    controller = _running_controller(policy)
    k = len(scans)
    n = max(1, round(duration_s * rate_hz))
    late = np.empty(n)
    latency = np.empty(n)
    completion = np.empty(n)
    for i in range(min(k, 200)):  # warm-up outside the paced window
        controller.update_odom(0.0, 0.0, 0.0, i * period)
        controller.on_scan(scans[i % k], i * period)
    clock = time.perf_counter
    start = clock() + 0.05
    for i in range(n):
        scheduled = start + i * period
        remaining = scheduled - clock()
        if remaining > 0:
            time.sleep(remaining)
        woke = clock()
        stamp = 1000.0 + i * period
        controller.update_odom(0.0, 0.0, 0.0, stamp)
        controller.on_scan(scans[i % k], stamp)
        done = clock()
        late[i] = woke - scheduled
        latency[i] = done - woke
        completion[i] = done - scheduled
    misses = int(np.count_nonzero(completion > period))
    return {
        "rate_hz": rate_hz,
        "period_ms": period * 1000.0,
        "duration_s": duration_s,
        "steps": n,
        "deadline_misses": misses,
        "wake_late_us": stats_us(late * 1e9),
        "latency_us": stats_us(latency * 1e9),
        "completion_us": stats_us(completion * 1e9),
        "jitter_us_std": round(float(np.std(late) * 1e6), 3),
        "worst_completion_fraction_of_period": round(float(completion.max() / period), 5),
    }


def process_memory_kb() -> dict[str, int]:
    """VmHWM (peak RSS) and VmRSS of this process, in kB (Linux /proc)."""
    out: dict[str, int] = {}
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                if key in ("VmHWM", "VmRSS"):
                    out[key] = int(value.split()[0])
    except OSError:
        import resource

        out["VmHWM"] = int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    return out


def worker_main(spec: dict[str, Any]) -> int:
    """One benchmark condition in this (fresh) process; prints one JSON line on stdout.

    ``spec`` keys: kind (``pipeline``, ``paced`` or ``rss``), model, threads, beams,
    iterations, warmup, rate_hz, duration_s, samples_path (optional .npy for the full
    pipeline's raw timings), cpus (applied by the bootstrap before any import),
    sched_fifo (a SCHED_FIFO priority, as ``chrt -f``; needs CAP_SYS_NICE).
    """
    threads = int(spec.get("threads", 1))
    scheduler = "SCHED_OTHER"
    if spec.get("sched_fifo"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(spec["sched_fifo"])))
        except PermissionError:
            raise MaplessRuntimeError(
                "SCHED_FIFO is not permitted for this user (needs CAP_SYS_NICE or an rtprio limit)"
            ) from None
        scheduler = f"SCHED_FIFO {int(spec['sched_fifo'])}"
    policy = load_policy(spec["model"], Contract(), threads=threads)
    scans = make_scans(int(spec.get("beams", 360)), seed=int(spec.get("seed", 0)))
    result: dict[str, Any] = {
        "kind": spec["kind"],
        "cpus": sorted(os.sched_getaffinity(0)),
        "intra_op_threads": threads,
        "inter_op_threads": 1,
        "ort_execution_mode": "sequential, thread spinning off (OnnxPolicy defaults)",
        "beams": int(spec.get("beams", 360)),
        "niceness": os.nice(0),
        "scheduler": scheduler,
    }
    if spec["kind"] == "ratio":
        from mapless.runtime.timing import ratio_to_raw_onnxruntime

        result["ratio"] = ratio_to_raw_onnxruntime(
            spec["model"],
            scans,
            iterations=int(spec.get("iterations", 2_000)),
            repeats=int(spec.get("repeats", 7)),
            warmup=int(spec.get("warmup", 300)),
        )
    elif spec["kind"] == "paced":
        result["paced"] = measure_paced(
            policy, scans, float(spec["rate_hz"]), float(spec["duration_s"])
        )
    else:
        iterations = int(spec.get("iterations", 10_000))
        warmup = int(spec.get("warmup", 1_000))
        timings = measure_pipeline(policy, scans, iterations, warmup)
        result["iterations"] = iterations
        result["warmup"] = warmup
        result["stages_us"] = {name: stats_us(timings[name]) for name in STAGES}
        result["timer_overhead_ns"] = timer_overhead_ns()
        result["gc_enabled"] = gc.isenabled()
        if spec.get("samples_path"):
            np.save(spec["samples_path"], timings["full"])
    result["memory_kb"] = process_memory_kb()
    result["heavy_modules_loaded"] = [m for m in HEAVY_MODULES if m in sys.modules]
    result["python"] = sys.executable
    print(json.dumps(result))
    return 0


def run_worker(
    spec: dict[str, Any], python: str | None = None, timeout_s: float = 600.0
) -> dict[str, Any]:
    """Run :func:`worker_main` in a fresh interpreter (pinned to ``spec['cpus']``)."""
    command = [python or sys.executable, "-c", _BOOT, json.dumps(spec)]
    try:
        proc = subprocess.run(
            command, capture_output=True, text=True, timeout=timeout_s, check=False
        )
    except subprocess.TimeoutExpired:
        raise MaplessRuntimeError(
            f"benchmark worker ({spec['kind']}) did not finish within {timeout_s:.0f} s"
        ) from None
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise MaplessRuntimeError(
            f"benchmark worker ({spec['kind']}, model {spec.get('model')}) failed with exit "
            f"code {proc.returncode}: {tail}"
        )
    data: dict[str, Any] = json.loads(lines[-1])
    return data


# --------------------------------------------------------------------------- load


@contextlib.contextmanager
def background_load(n_workers: int | None = None, niceness: int = 0) -> Iterator[list[int]]:
    """Start one CPU+memory burner process per core; stop them all on exit. Yields pids.

    Args:
        n_workers: burner processes (default: one per allowed core).
        niceness: added to the burners' nice value; 0 = the same priority as the benchmark,
            19 = the lowest (the control loop has priority over the load, as deployed).
    """
    n = n_workers or len(os.sched_getaffinity(0))
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _BURNER, str(niceness)],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for _ in range(n)
    ]
    try:
        time.sleep(1.0)  # let them reach full speed
        dead = [p.pid for p in procs if p.poll() is not None]
        if dead:
            raise MaplessRuntimeError(f"background load processes {dead} exited at start")
        yield [p.pid for p in procs]
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
