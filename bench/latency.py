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
import datetime as dt
import importlib.util
import json
import logging
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from mapless.bench.latency_measure import (
    HEAVY_MODULES,
    STAGES,
    background_load,
    default_model,
    is_synthetic,
    make_scans,
    measure_paced,
    measure_pipeline,
    model_arch,
    process_memory_kb,
    run_worker,
    scan_geometry,
    stats_us,
    timer_overhead_ns,
    worker_main,
)
from mapless.bench.latency_report import (
    TARGETS,
    format_markdown,
    format_report,
    format_verdict,
    plot_histogram,
    verdict,
    write_json,
)
from mapless.bench.machine import cpu_model
from mapless.runtime.errors import MaplessRuntimeError

logger = logging.getLogger(__name__)

SCHEMA = "mapless.bench.latency/1"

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
    return {
        "nproc": os.cpu_count(),
        "cpus_allowed": sorted(os.sched_getaffinity(0)),
        "cpu_model": cpu_model(),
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
    "HEAVY_MODULES",
    "SCHEMA",
    "STAGES",
    "TARGETS",
    "background_load",
    "configure",
    "default_model",
    "format_markdown",
    "format_report",
    "format_verdict",
    "is_synthetic",
    "make_scans",
    "measure_paced",
    "measure_pipeline",
    "measure_ratio",
    "model_arch",
    "plot_histogram",
    "process_memory_kb",
    "quick_report",
    "run",
    "run_suite",
    "run_worker",
    "scan_geometry",
    "stats_us",
    "timer_overhead_ns",
    "verdict",
    "worker_main",
    "write_json",
]
