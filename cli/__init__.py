"""The ``mapless`` command line: one entry point, one subcommand per job.

Subcommand modules are imported only when their subcommand runs, so ``mapless replay`` on a
robot with only the runtime extra never imports torch. Each module defines
``configure(parser)`` and ``run(args) -> int``. A subcommand whose optional dependency is not
installed exits 2 with one line naming the extra to install; any mapless error exits 2 with one
line naming the file and the problem.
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

#: the extra each subcommand needs (pip install 'mapless[EXTRA]'); bench kinds as "bench KIND"
COMMAND_EXTRAS: dict[str, str] = {
    "demo": "export,replay,ros",
    "contract": "runtime",
    "sim": "sim",
    "train": "train",
    "eval": "train",
    "experiment": "train",
    "export": "export",
    "inspect": "runtime",
    "replay": "replay",
    "node": "ros",
    "bench sim": "sim",
    "bench train": "train",
    "bench replay": "replay",
    "bench latency": "runtime",
}

#: optional third-party module -> the extra that installs it (when the subcommand's own extra
#: does not: e.g. ``contract --bag`` needs rosbags, from ``replay``)
MODULE_EXTRAS: dict[str, str] = {
    "onnxruntime": "runtime",
    "onnx": "runtime",
    "rosbags": "replay",
    "matplotlib": "replay",
    "rclpy": "ros",
    "gymnasium": "sim",
    "pymunk": "sim",
    "imageio": "sim",
    "PIL": "sim",
    "torch": "train",
    "tensorboard": "train",
    "tqdm": "train",
    "onnxscript": "export",
    "ray": "cluster",
}

#: ``mapless bench KIND`` -> (module, help)
BENCHES: dict[str, tuple[str, str]] = {
    "sim": ("mapless.bench.sim", "simulator env-steps/s"),
    "train": ("mapless.bench.train", "training throughput"),
    "replay": ("mapless.bench.replay", "bag replay scans/s"),
    "latency": ("mapless.bench.latency", "scan-to-command latency"),
    "node": ("mapless.bench.node_latency", "ROS 2 node vs a bare rclpy relay, scan -> cmd_vel"),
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


def _extra_for(missing: str, command: str) -> str | None:
    """The extra that provides the missing module ``missing``, or None when it is no optional
    dependency of ours (then the error is a bug, not a missing install)."""
    top = missing.split(".")[0]
    if top in MODULE_EXTRAS or top.endswith("_msgs"):
        own = COMMAND_EXTRAS.get(command, "")
        needed = MODULE_EXTRAS.get(top, "ros")
        # the subcommand's own extra, if it includes the missing module's extra
        return own if own and needed in _extra_closure(own) else needed
    return None


def _extra_closure(extras: str) -> set[str]:
    """Extras that ``mapless[extras]`` installs (they build on each other)."""
    builds_on = {
        "replay": {"runtime"},
        "ros": {"runtime"},
        "sim": {"runtime"},
        "train": {"sim", "runtime"},
        "export": {"train", "sim", "runtime"},
        "cluster": {"train", "sim", "runtime"},
    }
    out: set[str] = set()
    for extra in extras.split(","):
        out |= {extra, *builds_on.get(extra, set())}
    return out


def _missing_extra(exc: ModuleNotFoundError, command: str) -> int | None:
    """Report a missing optional dependency in one line (exit 2), or None if it is none."""
    missing = (exc.name or "").split(".")[0]
    extra = _extra_for(missing, command) if missing else None
    if extra is None:
        return None
    sys.stderr.write(
        f"mapless {command}: needs the {missing!r} module, which is not installed: "
        f"pip install 'mapless[{extra}]'\n"
    )
    return 2


def one_line(text: str) -> str:
    """``text`` as one line (an error message must not span several)."""
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())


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
    command = f"bench {known.bench}" if known.command == "bench" else str(known.command)
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        code = _missing_extra(exc, command)
        if code is None:
            raise
        return code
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
        sys.stderr.write(f"mapless {command}: error: {one_line(str(exc))}\n")
        return 2
    except ModuleNotFoundError as exc:  # a lazy import inside the subcommand
        code = _missing_extra(exc, command)
        if code is None:
            raise
        return code
    except KeyboardInterrupt:
        sys.stderr.write("mapless: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
