"""``mapless inspect policy.onnx``: what an ONNX policy is, for which contract, and is it sound.

The report and the checks are :mod:`mapless.runtime.inspection` (torch-free: onnx and
onnxruntime, the ``runtime`` extra). With ``--checkpoint CKPT`` it also re-runs the
PyTorch-vs-onnxruntime parity check against that checkpoint (``mapless export CKPT -o FILE
--check``), which needs torch (the ``export`` extra).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from mapless.runtime.contract import Contract
from mapless.runtime.errors import MaplessRuntimeError
from mapless.runtime.inspection import Inspection, format_inspection, inspect_file
from mapless.runtime.profiles import load_profile

__all__ = ["Inspection", "configure", "format_inspection", "inspect_file", "run"]


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("policy", type=Path, help="ONNX policy file (.onnx)")
    parser.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        help="also re-run the PyTorch-vs-onnxruntime parity check against this checkpoint",
    )
    parser.add_argument(
        "--profile",
        default=None,
        help="robot profile of the runtime contract to compare with (default: the default)",
    )
    parser.add_argument("--states", type=int, default=10_000, help="states per parity source")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    contract = Contract.for_profile(load_profile(args.profile)) if args.profile else None
    info = inspect_file(args.policy, contract)
    result: dict[str, Any] = info.to_dict()
    lines = format_inspection(info)
    if args.checkpoint is not None and not info.load_error:
        from mapless.export.exporter import check_export

        report = check_export(args.policy, args.checkpoint, n_states=args.states)
        result["check"] = {"checkpoint": str(args.checkpoint), "parity": report.parity.to_dict()}
        lines.append(f"  re-checked against {args.checkpoint}:")
        lines += ["    " + line for line in report.lines()[1:]]
    if args.json:
        print(json.dumps(result, indent=2, default=str))
    else:
        print("\n".join(lines))
    problems = info.problems
    if problems:
        raise MaplessRuntimeError(f"{args.policy}: " + "; ".join(problems))
    return 0
