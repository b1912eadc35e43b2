"""The ``mapless`` command line: one entry point, one subcommand per job.

Subcommand modules are imported only when their subcommand runs, so ``mapless replay`` on a
robot with only the runtime extra never imports torch. Each module defines
``configure(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from mapless.runtime.errors import MaplessError
from mapless.runtime.version import __version__

#: subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("mapless.cli.demo", "the whole pipeline on example data (what `make demo` runs)"),
    "contract": ("mapless.runtime.contract_cli", "print the contract, or sectors of a bag"),
    "sim": ("mapless.sim.cli", "roll out a policy in the simulator and write a PNG or GIF"),
    "train": ("mapless.train.cli", "train a PPO policy"),
    "sweep": ("mapless.train.distributed.sweep", "hyperparameter sweep on Ray Tune"),
    "eval": ("mapless.train.eval_cli", "evaluate a checkpoint or ONNX policy"),
    "experiment": ("mapless.train.experiment", "reproduce the paper's experiment"),
    "export": ("mapless.export.cli", "export a checkpoint to ONNX and verify it"),
    "inspect": ("mapless.export.inspect", "show an ONNX policy's contract and check it"),
    "replay": ("mapless.runtime.replay_cli", "run a policy on recorded bags, offline"),
    "node": ("mapless.runtime.ros.cli", "run the ROS 2 node"),
}

#: ``mapless bench KIND`` -> (module, help)
BENCHES: dict[str, tuple[str, str]] = {
    "sim": ("mapless.bench.sim", "simulator env-steps/s"),
    "train": ("mapless.bench.train", "training throughput"),
    "replay": ("mapless.bench.replay", "bag replay scans/s"),
    "latency": ("mapless.bench.latency", "scan-to-command latency"),
}


def _add_lazy(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], name: str, module: str, help_: str
) -> None:
    parser = sub.add_parser(name, help=help_, description=help_)
    parser.set_defaults(_module=module)


def _build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mapless",
        description="Mapless LiDAR navigation: train, export, replay, run on ROS 2, benchmark.",
    )
    parser.add_argument("--version", action="version", version=f"mapless {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        _add_lazy(sub, name, module, help_)
    bench = sub.add_parser("bench", help="benchmarks (results go to JSON and docs/benchmarks.md)")
    bench_sub = bench.add_subparsers(dest="bench", metavar="KIND")
    for name, (module, help_) in BENCHES.items():
        _add_lazy(bench_sub, name, module, help_)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mapless`` console script."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = _build_parser(args_list)
    # First pass: find the subcommand; second pass: let its module add its own options.
    wants_help = any(a in ("-h", "--help") for a in args_list)
    known, _ = parser.parse_known_args([a for a in args_list if a not in ("-h", "--help")])
    module_name = getattr(known, "_module", None)
    if module_name is None:
        if known.command == "bench":
            parser.parse_args(["bench", "--help"])
        parser.print_help()
        return 0 if (not args_list or wants_help) else 2
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        sys.stderr.write(
            f"mapless: this subcommand needs {exc.name!r}, which is not installed; install "
            "the matching extra, e.g. pip install 'mapless[all]'\n"
        )
        return 2
    # Rebuild with the module's options attached to its subparser.
    parser = argparse.ArgumentParser(prog="mapless")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command")
    if known.command == "bench":
        bench = sub.add_parser("bench")
        target = bench.add_subparsers(dest="bench").add_parser(
            known.bench, description=BENCHES[known.bench][1]
        )
    else:
        target = sub.add_parser(known.command, description=COMMANDS[known.command][1])
    module.configure(target)
    args = parser.parse_args(args_list)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
    )
    try:
        return int(module.run(args) or 0)
    except MaplessError as exc:
        sys.stderr.write(f"mapless {known.command}: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("mapless: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
