"""Reporting of ``mapless bench latency``: the targets, the verdict against them, the printed
report, the Markdown table, the histogram PNG and the JSON file.

Split from :mod:`mapless.bench.latency` (which measures); every name here is re-exported
there.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mapless.runtime.stats import percentiles

logger = logging.getLogger("mapless.bench.latency")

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
