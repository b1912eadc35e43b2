"""``mapless export CHECKPOINT -o policy.onnx [--check]``: export and verify a policy.

Without ``--check`` the checkpoint's deterministic policy is exported, verified (onnx.checker
and PyTorch-vs-onnxruntime parity on simulator, random and real-bag states) and only then
written, atomically. With ``--check`` nothing is written: the existing ``-o`` file is verified
against the checkpoint.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mapless.export.parity import LARGE_BATCH
from mapless.export.sources import SOURCES


def _sources(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [n for n in names if n not in SOURCES]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"expected a comma-separated subset of {','.join(SOURCES)}, got {text!r}"
        )
    return names


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", type=Path, help="training checkpoint (.pt)")
    parser.add_argument(
        "-o", "--output", type=Path, required=True, help="ONNX file to write (or to --check)"
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="verify the existing --output file against CHECKPOINT; write nothing",
    )
    parser.add_argument(
        "--states",
        type=int,
        default=10_000,
        metavar="N",
        help="states per source for the parity check (default 10000; 10000 in total needed)",
    )
    parser.add_argument(
        "--sources",
        type=_sources,
        default=list(SOURCES),
        help=f"state sources for parity (default {','.join(SOURCES)})",
    )
    parser.add_argument(
        "--bags",
        type=Path,
        nargs="+",
        default=None,
        metavar="BAG",
        help="rosbags for the 'bags' source (default: every bag in ../shared/data/bags)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the state sources")
    parser.add_argument(
        "--batch", type=int, default=LARGE_BATCH, help="batch size of the batched comparison"
    )
    parser.add_argument(
        "--threads", type=int, default=1, help="onnxruntime intra-op threads for the check"
    )
    parser.add_argument("--json", type=Path, default=None, help="also write the report as JSON")


def run(args: argparse.Namespace) -> int:
    from mapless.export.exporter import check_export, export_checkpoint

    verify = {
        "n_states": args.states,
        "seed": args.seed,
        "sources": args.sources,
        "bags": args.bags,
        "large_batch": args.batch,
        "intra_op_threads": args.threads,
    }
    if args.check:
        report = check_export(args.output, args.checkpoint, **verify)
        print(f"checked {args.output} against {args.checkpoint} (nothing written)")
    else:
        report = export_checkpoint(args.checkpoint, args.output, **verify)
        print(f"exported {args.checkpoint} -> {args.output}")
    print("\n".join(report.lines()))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps(
                {
                    "path": str(report.path),
                    "checkpoint": str(report.checkpoint),
                    "size_bytes": report.size_bytes,
                    "seconds": report.seconds,
                    "parity": report.parity.to_dict(),
                    "notes": report.notes,
                },
                indent=2,
            )
            + "\n"
        )
    return 0
