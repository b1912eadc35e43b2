"""``mapless demo``: the whole pipeline on the shipped policy and example data.

What ``make demo`` runs. Every step uses the same public functions as the individual
subcommands, and writes into ``--out`` (default ``out/demo``):

1. the contract, and what it makes of the example recording's scans;
2. the shipped policy evaluated in the simulator (held-out procedural layouts);
3. the shipped checkpoint exported to ONNX, verified, and inspected;
4. an episode rendered to a GIF;
5. replay of the example recording (and the real ones in ../shared/data when present);
6. a closed loop: simulator and ROS 2 node talking over localhost DDS until the goal;
7. a latency report against the real-time targets.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

from mapless.runtime.assets import example_bag

logger = logging.getLogger(__name__)


def pretrained_dir() -> Path:
    """train/pretrained, shipped as package data of mapless.train (found without a checkout)."""
    return Path(str(resources.files("mapless.train") / "pretrained"))


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the subcommand's options."""
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    parser.add_argument("--episodes", type=int, default=50, help="evaluation episodes")
    parser.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        help="policy checkpoint to run (default: the shipped train/pretrained/policy.pt)",
    )
    parser.add_argument(
        "--skip", action="append", default=[], help="skip a step by name (repeatable)"
    )


def _banner(number: int, title: str) -> None:
    print(f"\n[{number}/7] {title}", flush=True)


def step_contract(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """The contract's fingerprint and the example recording's sectors."""
    from mapless.runtime.contract import Contract
    from mapless.runtime.contract_cli import bag_sector_report

    contract = Contract()
    print(f"  contract {contract.fingerprint}: robot {contract.robot.name}, 9 sectors, ")
    print(f"  max range {contract.max_range_m} m, control period {contract.control_period_s} s")
    report = bag_sector_report(example_bag(), contract, 0.0, None, 3)
    print(f"  example bag: {report['scans']} scans on {report['topic']}; first sectors (m):")
    for row in report["first_sectors_m"]:
        print("   ", " ".join(f"{d:5.2f}" for d in row))
    return {"fingerprint": contract.fingerprint, "example_scans": report["scans"]}


def _cli(*argv: str) -> None:
    """Run a documented ``mapless`` subcommand in-process; a non-zero exit fails the step."""
    from mapless.cli import main

    print("  $ mapless " + " ".join(argv), flush=True)
    code = main(list(argv))
    if code != 0:
        raise RuntimeError(f"`mapless {' '.join(argv)}` exited with {code}")


def shipped_checkpoint(args: argparse.Namespace) -> Path:
    """The checkpoint the demo runs: ``--checkpoint``, or the shipped pretrained one."""
    path: Path = args.checkpoint or pretrained_dir() / "policy.pt"
    if not path.exists():
        raise FileNotFoundError(f"the shipped policy {path} is missing; run `make train`")
    return path


def step_evaluate(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """The shipped policy on held-out procedural layouts (no training needed)."""
    _cli(
        "eval",
        str(shipped_checkpoint(args)),
        "--scenario",
        "procedural",
        "--episodes",
        str(args.episodes),
        "--map-episodes",
        "0",
        "--out",
        str(out / "eval.json"),
    )
    return {}


def step_export(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Export the shipped checkpoint to ONNX (verified on every export) and inspect it."""
    _cli("export", str(shipped_checkpoint(args)), "-o", str(out / "policy.onnx"))
    _cli("inspect", str(out / "policy.onnx"))
    return {}


def step_render(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """One held-out procedural episode driven by the exported policy, as a GIF."""
    gif = out / "episode.gif"
    _cli(
        "sim",
        "--scenario",
        "procedural",
        "--split",
        "test",
        "--policy",
        str(out / "policy.onnx"),
        "--out",
        str(gif),
    )
    print(f"  episode GIF: {gif.resolve()}")
    return {}


def step_replay(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Replay the example recording, and the real ones in ../shared/data when present."""
    from mapless.runtime.replay import demo_bags

    bags = [str(p) for p in demo_bags()]
    _cli(
        "replay",
        *bags,
        "--model",
        str(out / "policy.onnx"),
        "--out",
        str(out / "replay"),
        "--force",
    )
    print(f"  replay report: {(out / 'replay').resolve()}")
    return {}


def step_closed_loop(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Simulator and ROS 2 node over localhost DDS until the robot reaches the goal."""
    from mapless.sim.ros_bridge import run_closed_loop

    result = run_closed_loop(out / "policy.onnx", scenario="easy", seed=0, timeout_s=90.0)
    print(
        f"  outcome: {result['outcome']} after {result['steps']} scans "
        f"({result['sim_time_s']:.1f} s simulated, {result['wall_time_s']:.1f} s wall); "
        f"goal distance {result['start_distance']:.2f} m -> {result['final_distance']:.2f} m"
    )
    latency = result.get("latency_ms")
    if latency:
        print(f"  node latency (scan received -> command published), ms: {latency}")
    if result["outcome"] != "goal":
        raise RuntimeError(f"closed loop ended with {result['outcome']!r}, not at the goal")
    return result


def step_latency(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """A short latency check of the exported policy against the real-time targets."""
    from mapless.bench import latency as bench_latency

    report = bench_latency.quick_report(out / "policy.onnx")
    print(bench_latency.format_report(report))
    return report


STEPS: list[tuple[str, str, Callable[..., dict[str, Any]]]] = [
    ("contract", "contract and example scans", step_contract),
    ("eval", "shipped policy, held-out evaluation", step_evaluate),
    ("export", "export to ONNX, verify, inspect", step_export),
    ("render", "render an episode", step_render),
    ("replay", "replay recordings", step_replay),
    ("closed-loop", "closed loop over ROS 2", step_closed_loop),
    ("latency", "latency report", step_latency),
]


def run(args: argparse.Namespace) -> int:
    """Run every step; a failing step is reported and the demo exits non-zero."""
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    failed: list[str] = []
    t_start = time.perf_counter()
    for number, (name, title, step) in enumerate(STEPS, start=1):
        if name in args.skip:
            print(f"\n[{number}/7] {title}: skipped (--skip {name})")
            continue
        _banner(number, title)
        t0 = time.perf_counter()
        try:
            step(out, args)
        except Exception as exc:
            logger.exception("demo step %s failed", name)
            print(f"  FAILED: {type(exc).__name__}: {exc}")
            failed.append(name)
        print(f"  ({time.perf_counter() - t0:.1f} s)")
    total = time.perf_counter() - t_start
    print(f"\ndemo finished in {total:.0f} s; outputs in {out.resolve()}")
    if failed:
        print(f"failed steps: {', '.join(failed)}")
        return 1
    return 0
