"""``mapless bench latency``: does scan → command fit a real-time control loop on 2 cores?

What is timed is what runs on the robot: :meth:`mapless.runtime.controller.Controller.on_scan`
(LaserScan-like message → 9 sectors → 14-value state → ONNX inference → wheel and twist
commands, with every safety check), and each of its stages on its own (``sectors``
:func:`~mapless.runtime.contract.compute_sectors`, ``state``
:func:`~mapless.runtime.contract.build_state`, ``inference``
:meth:`~mapless.runtime.onnx_policy.OnnxPolicy.act`, ``command``
:func:`~mapless.runtime.contract.actions_to_commands`).

Every condition runs in a fresh worker process (``python -c ... worker_main``) that imports
only ``mapless.runtime`` (numpy + onnxruntime), so CPU affinity
(``os.sched_setaffinity``), onnxruntime thread settings and peak RSS belong to that condition
alone. Conditions (see docs/benchmarks.md, "Latency"):

* ``idle_1core`` / ``idle_2core``: pinned to one core / to two cores, 1 intra-op thread
  (``idle_2core_2threads``: 2 intra-op threads);
* ``load_2core`` / ``load_1core``: the same while the benchmark runs one CPU-and-memory burner
  process per core (numpy matmuls and 32 MB copies, a stand-in for a perception stack), which
  it starts before and stops after;
* ``beams_720``: a 720-beam scan instead of the 360-beam LDS-01 one;
* ``arch_residual`` / ``arch_vanilla``: both architectures at batch 1 (a missing one is a
  synthetic policy: real graph, random weights, written by :mod:`mapless.bench.torch_latency`);
* paced loops at 10 Hz and 50 Hz (and 50 Hz under load) for a fixed duration: wake-up jitter,
  latency and deadline misses (a step that completes later than one period after its
  scheduled start);
* PyTorch eager vs onnxruntime inference of the same checkpoint (a torch subprocess);
* the ROS 2 node end to end (publisher/subscriber process ↔ ``mapless node`` process), when
  rclpy is installed.

numpy and onnxruntime only at import; matplotlib is imported only to draw the histogram.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import gc
import importlib.util
import json
import logging
import math
import os
import platform
import subprocess
import sys
import tempfile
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

logger = logging.getLogger(__name__)

SCHEMA = "mapless.bench.latency/1"

#: The real-time targets of issue 8 (benchmarks, not tests): name -> (limit, unit, what).
TARGETS: dict[str, tuple[float, str, str]] = {
    "full_p99_idle_us": (50.0, "µs", "full pipeline p99, one idle core, 1 thread"),
    "full_p99_load_us": (
        1000.0,
        "µs",
        "full pipeline p99 under background load (control loop prioritized)",
    ),
    "deadline_misses_50hz": (0.0, "", "deadline misses at 50 Hz (idle and prioritized load)"),
    "node_e2e_p99_ms": (5.0, "ms", "ROS 2 node end to end p99 (scan published → command)"),
    "rss_mb": (150.0, "MB", "peak RSS of a runtime-only process (numpy + onnxruntime)"),
    "on_scan_ratio_p99": (
        1.5,
        "×",
        "Controller.on_scan p99 / raw InferenceSession.run p99 (same model, one core, same run)",
    ),
}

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


# --------------------------------------------------------------------------- subprocesses


def _torch_eager(
    model: Path, checkpoint: Path | None, iterations: int, timeout_s: float = 600.0
) -> dict[str, Any]:
    command = [
        sys.executable,
        "-m",
        "mapless.bench.torch_latency",
        "eager",
        "--onnx",
        str(model),
        "--iterations",
        str(iterations),
        "--threads",
        "1",
    ]
    if checkpoint is not None:
        command += ["--checkpoint", str(checkpoint)]
    return _json_subprocess(command, "PyTorch eager comparison", timeout_s)


def _synthetic_policy(arch: str, path: Path) -> Path:
    command = [
        sys.executable,
        "-m",
        "mapless.bench.torch_latency",
        "synth",
        "--arch",
        arch,
        "-o",
        str(path),
    ]
    _json_subprocess(command, f"synthetic {arch} policy", 300.0)
    return path


def _node_e2e(model: Path, scans: int, rate_hz: float, timeout_s: float) -> dict[str, Any]:
    command = [
        sys.executable,
        "-m",
        "mapless.bench.node_latency",
        "--model",
        str(model),
        "--scans",
        str(scans),
        "--rate",
        str(rate_hz),
    ]
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return _json_subprocess(command, "ROS 2 node end-to-end", timeout_s, env)


def _json_subprocess(
    command: list[str], what: str, timeout_s: float, env: dict[str, str] | None = None
) -> dict[str, Any]:
    try:
        proc = subprocess.run(
            command, capture_output=True, text=True, timeout=timeout_s, check=False, env=env
        )
    except subprocess.TimeoutExpired:
        raise MaplessRuntimeError(f"{what} did not finish within {timeout_s:.0f} s") from None
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise MaplessRuntimeError(f"{what} failed (exit code {proc.returncode}): {tail}")
    data: dict[str, Any] = json.loads(lines[-1])
    return data


def _fifo_allowed() -> bool:
    """Whether this process may use SCHED_FIFO (root, CAP_SYS_NICE or an rtprio limit)."""
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    except (ImportError, OSError, ValueError):
        soft = 0
    return os.geteuid() == 0 or soft >= 10


def _available(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


# --------------------------------------------------------------------------- machine


def machine_info() -> dict[str, Any]:
    """What the numbers were measured on."""
    cpu_model = "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu_model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "nproc": os.cpu_count(),
        "cpus_allowed": sorted(os.sched_getaffinity(0)),
        "cpu_model": cpu_model,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "onnxruntime": ort.__version__,
        "loadavg": [round(x, 2) for x in os.getloadavg()],
    }


# --------------------------------------------------------------------------- the suite


def _cpu_sets() -> tuple[list[int], list[int]]:
    """(one core, two cores). The one core is the last allowed one: on most machines device
    interrupts go to CPU 0, so a control loop is best pinned away from it."""
    allowed = sorted(os.sched_getaffinity(0))
    return allowed[-1:], allowed[:2]


def measure_ratio(
    model: Path, cpus: Sequence[int], iterations: int, repeats: int, warmup: int
) -> dict[str, Any]:
    """The runtime's timing kernel (:mod:`mapless.runtime.timing`) in a pinned worker."""
    spec = {
        "kind": "ratio",
        "model": str(model),
        "iterations": iterations,
        "repeats": repeats,
        "warmup": warmup,
        "cpus": list(cpus),
    }
    result = run_worker(spec)
    result["loadavg_before"] = [round(x, 2) for x in os.getloadavg()]
    return result


def run_suite(
    model: Path,
    quick: bool = False,
    iterations: int | None = None,
    warmup: int | None = None,
    paced_duration_s: float | None = None,
    checkpoint: Path | None = None,
    torch_eager: bool = True,
    node: bool | None = None,
    node_scans: int | None = None,
    node_rate_hz: float = 20.0,
    load: bool = True,
    rss_python: str | None = None,
    samples_dir: Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Every condition of the benchmark; returns the report (see :func:`verdict`)."""
    say = progress or (lambda text: logger.info("%s", text))
    iters = iterations or (2_000 if quick else 10_000)
    warm = warmup if warmup is not None else (300 if quick else 1_000)
    duration = paced_duration_s or (3.0 if quick else 20.0)
    one, two = _cpu_sets()
    report: dict[str, Any] = {
        "schema": SCHEMA,
        "date_utc": dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat(),
        "quick": quick,
        "machine": machine_info(),
        "model": {
            "path": str(model),
            "arch": model_arch(model),
            "synthetic": is_synthetic(model),
        },
        "targets": {k: {"limit": v[0], "unit": v[1], "what": v[2]} for k, v in TARGETS.items()},
        "conditions": {},
        "paced": {},
    }
    base = {"kind": "pipeline", "model": str(model), "iterations": iters, "warmup": warm}
    tmp = tempfile.TemporaryDirectory(prefix="mapless-bench-")
    samples = samples_dir or Path(tmp.name)
    samples.mkdir(parents=True, exist_ok=True)

    def condition(name: str, description: str, **spec: Any) -> None:
        say(f"latency: {name} ({description})")
        full_spec = {**base, "samples_path": str(samples / f"{name}.npy"), **spec}
        result = run_worker(full_spec)
        result["description"] = description
        result["load"] = False
        report["conditions"][name] = result

    try:
        say("latency: on_scan vs raw onnxruntime run, interleaved, one core")
        report["ratio_to_raw_ort"] = measure_ratio(
            model, one, min(iters, 3_000), 5 if quick else 9, min(warm, 500)
        )
        condition("idle_1core", "idle, pinned to one core, 1 intra-op thread", cpus=one)
        if len(two) == 2:
            condition("idle_2core", "idle, pinned to two cores, 1 intra-op thread", cpus=two)
            condition(
                "idle_2core_2threads",
                "idle, pinned to two cores, 2 intra-op threads",
                cpus=two,
                threads=2,
            )
        if _fifo_allowed():
            condition(
                "idle_1core_fifo",
                "idle, one core, SCHED_FIFO 10 (chrt -f 10): no preemption by other processes",
                cpus=one,
                sched_fifo=10,
            )
        condition("beams_720", "idle, one core, 720-beam scans", cpus=one, beams=720)
        # Both architectures at batch 1: the model under test plus a synthetic other one.
        arch = report["model"]["arch"]
        for other in ("residual", "vanilla"):
            if other == arch:
                path, synthetic = model, report["model"]["synthetic"]
            elif _available("torch"):
                path = _synthetic_policy(other, Path(tmp.name) / f"{other}.onnx")
                synthetic = True
            else:
                report["conditions"][f"arch_{other}"] = {"skipped": "torch is not installed"}
                continue
            condition(
                f"arch_{other}",
                f"idle, one core, {other} architecture"
                + (" (synthetic weights)" if synthetic else ""),
                cpus=one,
                model=str(path),
            )
            report["conditions"][f"arch_{other}"]["synthetic"] = synthetic
        for rate in (10.0, 50.0):
            name = f"paced_{rate:g}hz"
            say(f"latency: {name} for {duration:g} s")
            report["paced"][name] = run_worker(
                {
                    "kind": "paced",
                    "model": str(model),
                    "rate_hz": rate,
                    "duration_s": duration,
                    "cpus": two or one,
                },
            )
            report["paced"][name]["load"] = False
        if load:
            for suffix, niceness, priority in (
                ("", 0, "load at the benchmark's priority"),
                ("_prio", 19, "load at nice +19: the control loop has priority"),
            ):
                with background_load(len(two) or 1, niceness) as pids:
                    say(f"latency: background load started ({len(pids)} burners, {priority})")
                    for name, cpus, description in (
                        (f"load_2core{suffix}", two, "two busy cores"),
                        (f"load_1core{suffix}", one, "pinned to one busy core"),
                    ):
                        condition(name, f"{description}, {priority}, 1 intra-op thread", cpus=cpus)
                        report["conditions"][name]["load"] = True
                        report["conditions"][name]["load_processes"] = len(pids)
                        report["conditions"][name]["load_niceness_added"] = niceness
                    if not niceness and _fifo_allowed():
                        condition(
                            "load_2core_fifo",
                            "two busy cores, load at the benchmark's nice but the benchmark "
                            "SCHED_FIFO 10 (chrt -f 10), 1 intra-op thread",
                            cpus=two,
                            sched_fifo=10,
                        )
                        report["conditions"]["load_2core_fifo"]["load"] = True
                    name = f"paced_50hz_load{suffix}"
                    say(f"latency: {name} for {duration:g} s")
                    paced = run_worker(
                        {
                            "kind": "paced",
                            "model": str(model),
                            "rate_hz": 50.0,
                            "duration_s": duration,
                            "cpus": two or one,
                        },
                    )
                    paced["load"] = True
                    paced["load_niceness_added"] = niceness
                    paced["description"] = f"50 Hz on two busy cores, {priority}"
                    report["paced"][name] = paced
                    if not niceness and _fifo_allowed():
                        say("latency: paced_50hz_load_fifo")
                        paced = run_worker(
                            {
                                "kind": "paced",
                                "model": str(model),
                                "rate_hz": 50.0,
                                "duration_s": duration,
                                "cpus": two or one,
                                "sched_fifo": 10,
                            },
                        )
                        paced["load"] = True
                        paced["description"] = "50 Hz on two busy cores, benchmark SCHED_FIFO 10"
                        report["paced"]["paced_50hz_load_fifo"] = paced
        say("latency: runtime-only peak RSS")
        report["rss"] = _rss(model, rss_python)
        if torch_eager and _available("torch"):
            say("latency: PyTorch eager vs onnxruntime")
            try:
                report["torch_eager"] = _torch_eager(model, checkpoint, iters)
            except MaplessRuntimeError as exc:
                report["torch_eager"] = {"skipped": str(exc)}
        else:
            report["torch_eager"] = {"skipped": "disabled or torch not installed"}
        want_node = node if node is not None else _available("rclpy")
        if want_node:
            n_scans = node_scans or (300 if quick else 2_000)
            rate = 50.0 if quick else node_rate_hz
            say(f"latency: ROS 2 node end to end over {n_scans} scans at {rate:g} Hz")
            try:
                report["node_e2e"] = _node_e2e(model, n_scans, rate, 120.0 + 2 * n_scans / rate)
            except MaplessRuntimeError as exc:
                report["node_e2e"] = {"skipped": str(exc)}
        else:
            report["node_e2e"] = {"skipped": "disabled or rclpy not installed"}
        report["_samples"] = {p.stem: np.load(p) for p in sorted(samples.glob("*.npy"))}
    finally:
        tmp.cleanup()
    report["machine"]["loadavg_after"] = [round(x, 2) for x in os.getloadavg()]
    report["verdict"] = verdict(report)
    return report


def _rss(model: Path, rss_python: str | None) -> dict[str, Any]:
    spec = {"kind": "rss", "model": str(model), "iterations": 2_000, "warmup": 100}
    result = run_worker(spec)
    out: dict[str, Any] = {
        "python": result["python"],
        "peak_rss_mb": round(result["memory_kb"]["VmHWM"] / 1024.0, 1),
        "heavy_modules_loaded": result["heavy_modules_loaded"],
        "what": "fresh process: import mapless.runtime (numpy + onnxruntime), load the policy, "
        "2,000 controller steps; peak RSS = VmHWM",
    }
    if rss_python:
        other = run_worker(spec, python=rss_python)
        out["runtime_only_venv"] = {
            "python": other["python"],
            "peak_rss_mb": round(other["memory_kb"]["VmHWM"] / 1024.0, 1),
            "heavy_modules_loaded": other["heavy_modules_loaded"],
        }
    return out


# --------------------------------------------------------------------------- verdict


def verdict(report: dict[str, Any]) -> list[dict[str, Any]]:
    """Each target with the measured value and whether it is met (None: not measured)."""
    conditions = report.get("conditions", {})

    def full_p99(name: str) -> float | None:
        c = conditions.get(name, {})
        return float(c["stages_us"]["full"]["p99"]) if "stages_us" in c else None

    # The load target is judged as deployed: the control loop above the load's priority
    # (nice); the equal-priority runs are reported beside it (see docs/benchmarks.md).
    loaded = [v for v in (full_p99("load_2core_prio"), full_p99("load_1core_prio")) if v]
    paced = report.get("paced", {})
    misses = [
        p["paced"]["deadline_misses"]
        for k, p in paced.items()
        if k in ("paced_50hz", "paced_50hz_load_prio")
    ]
    node = report.get("node_e2e", {})
    rss = report.get("rss", {})
    ratio = report.get("ratio_to_raw_ort", {}).get("ratio", {})
    values: dict[str, float | None] = {
        "on_scan_ratio_p99": float(ratio["ratio_p99"]) if "ratio_p99" in ratio else None,
        "full_p99_idle_us": full_p99("idle_1core"),
        "full_p99_load_us": max(loaded) if loaded else None,
        "deadline_misses_50hz": float(sum(misses)) if misses else None,
        "node_e2e_p99_ms": float(node["e2e_ms"]["p99"]) if "e2e_ms" in node else None,
        "rss_mb": float(rss["peak_rss_mb"]) if "peak_rss_mb" in rss else None,
    }
    out = []
    for key, (limit, unit, what) in TARGETS.items():
        value = values[key]
        out.append(
            {
                "target": key,
                "what": what,
                "limit": limit,
                "unit": unit,
                "value": None if value is None else round(value, 3),
                "passed": None if value is None else bool(value <= limit),
            }
        )
    return out


def format_verdict(rows: Sequence[dict[str, Any]]) -> list[str]:
    """One line per target: PASS / MISS / n/a, value and limit."""
    lines = []
    for row in rows:
        mark = {True: "PASS", False: "MISS", None: "n/a "}[row["passed"]]
        value = "not measured" if row["value"] is None else f"{row['value']:g} {row['unit']}"
        lines.append(f"  [{mark}] {row['what']}: {value} (target ≤ {row['limit']:g} {row['unit']})")
    return lines


def format_report(report: dict[str, Any]) -> str:
    """A short human-readable report: stage percentiles per condition and the targets."""
    lines = []
    machine = report.get("machine", {})
    model = report.get("model", {})
    lines.append(
        f"latency of {model.get('path')} ({model.get('arch')}"
        f"{', synthetic weights' if model.get('synthetic') else ''}) on "
        f"{machine.get('nproc')}× {machine.get('cpu_model')}, onnxruntime "
        f"{machine.get('onnxruntime')}"
    )
    for name, c in report.get("conditions", {}).items():
        if "stages_us" not in c:
            lines.append(f"  {name}: skipped ({c.get('skipped')})")
            continue
        s = c["stages_us"]
        f = s["full"]
        lines.append(
            f"  {name:<20} full p50 {f['p50']:7.1f}  p99 {f['p99']:7.1f}  p99.9 "
            f"{f['p99_9']:8.1f}  max {f['max']:8.1f} µs | p50 sectors {s['sectors']['p50']:.1f}"
            f" state {s['state']['p50']:.1f} inference {s['inference']['p50']:.1f} command "
            f"{s['command']['p50']:.1f} µs  [cpus {c['cpus']}, {c['intra_op_threads']} thread]"
        )
    for name, p in report.get("paced", {}).items():
        q = p["paced"]
        lines.append(
            f"  {name:<20} {q['steps']} steps: {q['deadline_misses']} deadline misses, wake-up "
            f"late p99 {q['wake_late_us']['p99']:.0f} µs, latency p99 "
            f"{q['latency_us']['p99']:.0f} µs, worst completion "
            f"{100 * q['worst_completion_fraction_of_period']:.2f}% of the period"
        )
    ratio = report.get("ratio_to_raw_ort", {}).get("ratio")
    if ratio:
        on, raw = ratio["on_scan_us"], ratio["raw_run_us"]
        on_cpu, raw_cpu = ratio["on_scan_cpu_us"], ratio["raw_run_cpu_us"]
        lines.append(
            f"  on_scan / raw onnxruntime run (cpus {ratio['cpus']}, {ratio['repeats']}×"
            f"{ratio['iterations']} interleaved, load {ratio['load_avg_1min']}): p99 "
            f"{on['p99']:.1f} / {raw['p99']:.1f} µs = {ratio['ratio_p99']:.2f}×, p50 "
            f"{on['p50']:.1f} / {raw['p50']:.1f} µs = {ratio['ratio_p50']:.2f}×; thread CPU "
            f"p99 {on_cpu['p99']:.1f} / {raw_cpu['p99']:.1f} µs = {ratio['ratio_p99_cpu']:.2f}×"
        )
    torch_eager = report.get("torch_eager", {})
    if "ratio_p50" in torch_eager:
        lines.append(
            f"  PyTorch eager / onnxruntime inference: p50 {torch_eager['torch_us']['p50']:.1f} "
            f"/ {torch_eager['onnxruntime_us']['p50']:.1f} µs = {torch_eager['ratio_p50']:.1f}×"
        )
    node = report.get("node_e2e", {})
    if "e2e_ms" in node:
        e = node["e2e_ms"]
        lines.append(
            f"  ROS 2 node end to end over {e['n']} scans: p50 {e['p50']:.2f}, p99 "
            f"{e['p99']:.2f}, max {e['max']:.2f} ms"
        )
    rss = report.get("rss", {})
    if "peak_rss_mb" in rss:
        lines.append(
            f"  runtime-only peak RSS {rss['peak_rss_mb']:.1f} MB "
            f"(heavy modules loaded: {rss.get('heavy_modules_loaded') or 'none'})"
        )
    lines.append("targets:")
    lines.extend(format_verdict(report.get("verdict", [])))
    return "\n".join(lines)


# --------------------------------------------------------------------------- outputs


def plot_histogram(report: dict[str, Any], path: Path) -> Path | None:
    """Histogram PNG of the full-pipeline timings per condition (None without matplotlib)."""
    samples: dict[str, np.ndarray] = report.get("_samples", {})
    if not samples:
        return None
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        logger.warning("matplotlib is not installed; no histogram written")
        return None
    order = [
        n
        for n in (
            "idle_1core",
            "idle_1core_fifo",
            "beams_720",
            "load_2core",
            "load_2core_prio",
            "load_2core_fifo",
        )
        if n in samples
    ]
    fig, ax = plt.subplots(figsize=(9, 5), dpi=110)
    low = min(float(samples[n].min()) for n in order) / 1000.0
    high = max(float(samples[n].max()) for n in order) / 1000.0
    bins = np.geomspace(max(low * 0.9, 1.0), max(high * 1.1, 100.0), 160)
    for name in order:
        us = samples[name] / 1000.0
        p = percentiles(us, (50, 99))
        p50, p99 = p["p50"], p["p99"]
        ax.hist(
            us,
            bins=bins.tolist(),
            histtype="step",
            linewidth=1.3,
            label=f"{name} (p50 {p50:.0f}, p99 {p99:.0f}, max {us.max():.0f} µs)",
        )
    ax.axvline(50.0, color="k", linestyle="--", linewidth=1, label="idle target: p99 ≤ 50 µs")
    ax.axvline(1000.0, color="r", linestyle=":", linewidth=1, label="load target: p99 ≤ 1 ms")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("Controller.on_scan: LaserScan → wheel/twist command (µs, log scale)")
    ax.set_ylabel("steps")
    model = report.get("model", {})
    ax.set_title(
        f"mapless full-pipeline latency, {model.get('arch')} policy, "
        f"{report.get('machine', {}).get('nproc')} cores"
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def format_markdown(report: dict[str, Any]) -> str:
    """The report's result tables in Markdown (what docs/benchmarks.md shows)."""
    out = [
        "| condition | cpus | threads | full p50 | p90 | p99 | p99.9 | max | sectors p50 | "
        "state p50 | inference p50 | command p50 |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, c in report.get("conditions", {}).items():
        if "stages_us" not in c:
            out.append(f"| {name} | skipped: {c.get('skipped')} |||||||||||")
            continue
        s = c["stages_us"]
        f = s["full"]
        cpus = ",".join(str(x) for x in c["cpus"])
        out.append(
            f"| {name} | {cpus} | {c['intra_op_threads']} | {f['p50']:.1f} | {f['p90']:.1f} | "
            f"{f['p99']:.1f} | {f['p99_9']:.1f} | {f['max']:.0f} | {s['sectors']['p50']:.1f} | "
            f"{s['state']['p50']:.1f} | {s['inference']['p50']:.1f} | {s['command']['p50']:.1f} |"
        )
    out += [
        "",
        "| paced loop | steps | deadline misses | wake-up late p50 / p99 / max (µs) | "
        "latency p50 / p99 / max (µs) | worst completion (% of period) |",
        "|---|---|---|---|---|---|",
    ]
    for name, p in report.get("paced", {}).items():
        q = p["paced"]
        w, lat = q["wake_late_us"], q["latency_us"]
        out.append(
            f"| {name} | {q['steps']} | {q['deadline_misses']} | {w['p50']:.0f} / "
            f"{w['p99']:.0f} / {w['max']:.0f} | {lat['p50']:.0f} / {lat['p99']:.0f} / "
            f"{lat['max']:.0f} | {100 * q['worst_completion_fraction_of_period']:.1f} |"
        )
    out += ["", "| target | measured | limit | result |", "|---|---|---|---|"]
    for row in report.get("verdict", []):
        mark = {True: "met", False: "**missed**", None: "not measured"}[row["passed"]]
        value = "—" if row["value"] is None else f"{row['value']:g} {row['unit']}"
        out.append(f"| {row['what']} | {value} | ≤ {row['limit']:g} {row['unit']} | {mark} |")
    return "\n".join(out) + "\n"


def write_json(report: dict[str, Any], path: Path) -> Path:
    """The report without raw samples, as indented JSON."""
    clean = {k: v for k, v in report.items() if not k.startswith("_")}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(clean, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    return path


# --------------------------------------------------------------------------- demo


def quick_report(
    model_path: str | os.PathLike[str] | None = None, iterations: int = 3_000
) -> dict[str, Any]:
    """A short latency check for ``make demo`` (about 10 s): idle one core, 50 Hz, RSS.

    Runs in worker processes like the full benchmark; returns a report that
    :func:`format_report` prints (its ``verdict`` has the targets not measured here as n/a).
    """
    model = Path(model_path) if model_path is not None else default_model()
    if model is None:
        raise MaplessRuntimeError(
            "no policy to benchmark: pass a model path (the shipped train/pretrained/"
            "policy.onnx is not in this install)"
        )
    one, two = _cpu_sets()
    report: dict[str, Any] = {
        "schema": SCHEMA,
        "quick": True,
        "machine": machine_info(),
        "model": {"path": str(model), "arch": model_arch(model), "synthetic": is_synthetic(model)},
        "conditions": {},
        "paced": {},
    }
    c = run_worker(
        {
            "kind": "pipeline",
            "model": str(model),
            "iterations": iterations,
            "warmup": 300,
            "cpus": one,
        }
    )
    c["description"] = "idle, pinned to one core, 1 intra-op thread"
    report["conditions"]["idle_1core"] = c
    report["ratio_to_raw_ort"] = measure_ratio(model, one, 1_000, 5, 200)
    report["paced"]["paced_50hz"] = run_worker(
        {
            "kind": "paced",
            "model": str(model),
            "rate_hz": 50.0,
            "duration_s": 3.0,
            "cpus": two or one,
        }
    )
    report["rss"] = {
        "peak_rss_mb": round(c["memory_kb"]["VmHWM"] / 1024.0, 1),
        "heavy_modules_loaded": c["heavy_modules_loaded"],
    }
    report["verdict"] = verdict(report)
    return report


# --------------------------------------------------------------------------- CLI


def configure(parser: argparse.ArgumentParser) -> None:
    """Options of ``mapless bench latency``."""
    parser.add_argument(
        "--model",
        default=None,
        help="ONNX policy to benchmark (default: the shipped train/pretrained/policy.onnx)",
    )
    parser.add_argument(
        "--out", default="out/bench/latency.json", help="JSON report (default: %(default)s)"
    )
    parser.add_argument(
        "--png",
        default=None,
        help="histogram PNG (default: latency_hist.png next to --out)",
    )
    parser.add_argument(
        "--quick", action="store_true", help="short run (2,000 iterations, 3 s paced loops)"
    )
    parser.add_argument("--iterations", type=int, default=None, help="timed steps per stage")
    parser.add_argument("--warmup", type=int, default=None, help="untimed steps first")
    parser.add_argument("--duration", type=float, default=None, help="seconds per paced loop")
    parser.add_argument(
        "--checkpoint",
        default=None,
        help="the .pt the model was exported from, for the PyTorch eager comparison "
        "(default: policy.pt next to the model, if present)",
    )
    parser.add_argument("--no-torch", action="store_true", help="skip the PyTorch comparison")
    parser.add_argument(
        "--ratio-only",
        action="store_true",
        help="only on_scan vs raw InferenceSession.run on one core (the issue-13 ratio)",
    )
    parser.add_argument("--repeats", type=int, default=9, help="block pairs for --ratio-only")
    parser.add_argument("--no-load", action="store_true", help="skip the background-load runs")
    node = parser.add_mutually_exclusive_group()
    node.add_argument(
        "--node",
        dest="node",
        action="store_true",
        default=None,
        help="measure the ROS 2 node end to end (default: if rclpy is installed)",
    )
    node.add_argument("--no-node", dest="node", action="store_false")
    parser.add_argument(
        "--node-scans", type=int, default=None, help="scans for the node run (default 2,000)"
    )
    parser.add_argument(
        "--node-rate", type=float, default=20.0, help="scan rate of the node run (Hz)"
    )
    parser.add_argument(
        "--rss-python",
        default=None,
        help="also measure peak RSS with this interpreter (e.g. a venv with only numpy, "
        "onnxruntime and mapless installed --no-deps)",
    )


def run(args: argparse.Namespace) -> int:
    """``mapless bench latency``: run the suite, write JSON + PNG, print the report."""
    model = Path(args.model) if args.model else default_model()
    if model is None:
        raise MaplessRuntimeError(
            "no policy to benchmark: pass --model FILE.onnx (the shipped "
            "train/pretrained/policy.onnx is not present)"
        )
    if not model.is_file():
        raise MaplessRuntimeError(f"--model {model}: no such file")
    if args.iterations is not None and args.iterations < 100:
        raise MaplessRuntimeError(f"--iterations must be >= 100, got {args.iterations}")
    checkpoint = Path(args.checkpoint) if args.checkpoint else model.with_suffix(".pt")
    out = Path(args.out)
    png = Path(args.png) if args.png else out.with_name("latency_hist.png")
    started = time.perf_counter()
    if args.ratio_only:
        return _run_ratio_only(args, model, out, started)
    report = run_suite(
        model,
        quick=args.quick,
        iterations=args.iterations,
        warmup=args.warmup,
        paced_duration_s=args.duration,
        checkpoint=checkpoint if checkpoint.is_file() else None,
        torch_eager=not args.no_torch,
        node=args.node,
        node_scans=args.node_scans,
        node_rate_hz=args.node_rate,
        load=not args.no_load,
        rss_python=args.rss_python,
    )
    report["command"] = "mapless " + " ".join(sys.argv[1:]) if sys.argv else ""
    report["wall_s"] = round(time.perf_counter() - started, 1)
    write_json(report, out)
    out.with_suffix(".md").write_text(format_markdown(report), encoding="utf-8")
    written = plot_histogram(report, png)
    print(format_report(report))
    print(f"wrote {out}, {out.with_suffix('.md')}" + (f" and {written}" if written else ""))
    return 0


def _run_ratio_only(args: argparse.Namespace, model: Path, out: Path, started: float) -> int:
    one, _ = _cpu_sets()
    report: dict[str, Any] = {
        "schema": SCHEMA,
        "date_utc": dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat(),
        "quick": False,
        "machine": machine_info(),
        "model": {"path": str(model), "arch": model_arch(model), "synthetic": is_synthetic(model)},
        "conditions": {},
        "paced": {},
        "ratio_to_raw_ort": measure_ratio(
            model, one, args.iterations or 3_000, args.repeats, args.warmup or 500
        ),
    }
    report["verdict"] = [r for r in verdict(report) if r["target"] == "on_scan_ratio_p99"]
    report["command"] = "mapless " + " ".join(sys.argv[1:]) if sys.argv else ""
    report["wall_s"] = round(time.perf_counter() - started, 1)
    write_json(report, out)
    print(format_report(report))
    print(f"wrote {out}")
    return 0


__all__ = [
    "SCHEMA",
    "STAGES",
    "TARGETS",
    "background_load",
    "configure",
    "default_model",
    "format_markdown",
    "format_report",
    "format_verdict",
    "make_scans",
    "measure_paced",
    "measure_pipeline",
    "measure_ratio",
    "quick_report",
    "run",
    "run_suite",
    "run_worker",
    "stats_us",
    "verdict",
    "worker_main",
]
