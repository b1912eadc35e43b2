"""Regenerate the example replay report in docs/replay.md (figures and numbers).

    .venv/bin/python docs/img/make_replay_figures.py [--model POLICY.onnx] [--bag BAG]

Replays the real Neato recording in ../shared/data (default) with the shipped policy
(train/pretrained/policy.onnx by default), exactly as ``mapless replay BAG --model POLICY
--out DIR`` does, copies its plots to docs/img/replay_*.png, and prints the summary numbers
the document quotes.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

from mapless.runtime.replay import replay_bag

REPO = Path(__file__).resolve().parents[2]
IMG = REPO / "docs" / "img"
DEFAULT_BAG = (
    REPO.parent / "shared" / "data" / "bags" / "neato-real-comprobo24" / "obstacle-avoider"
)
DEFAULT_MODEL = REPO / "train" / "pretrained" / "policy.onnx"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bag", type=Path, default=DEFAULT_BAG)
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--prefix", default="replay_neato")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "report"
        summary = replay_bag(args.bag, args.model, out)
        for name in ("sectors.png", "commands.png", "trajectory.png"):
            if (out / name).exists():
                shutil.copy(out / name, IMG / f"{args.prefix}_{name}")
        head = (out / "steps.csv").read_text().splitlines()[:3]
    keep = (
        "n_scans",
        "n_policy_steps",
        "states",
        "n_faults",
        "faults",
        "n_scan_faults",
        "blind_sector_rate",
        "commands",
        "inference_us",
        "agreement",
        "goal",
        "controller",
        "warnings",
        "scan",
        "topics",
    )
    print(json.dumps({k: summary[k] for k in keep}, indent=2))
    print("\n".join(head))


if __name__ == "__main__":
    main()
