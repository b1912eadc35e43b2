"""Regenerate the example replay report in docs/replay.md (figures and numbers).

    .venv/bin/python docs/img/make_replay_figures.py [--model POLICY.onnx] [--bag BAG]

Replays the real Neato recording in ../shared/data (default) with the shipped policy
(train/pretrained/policy.onnx by default), exactly as ``mapless replay BAG --model POLICY
--out DIR`` does, copies its plots to docs/img/replay_neato_*.png, and prints the Markdown
table of numbers that docs/replay.md quotes.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

from mapless.runtime.data import SHARED_BAGS, existing_shared
from mapless.runtime.replay import ReplayOptions, demo_bags, replay_bag, replay_bags

REPO = Path(__file__).resolve().parents[2]
IMG = REPO / "docs" / "img"
DEFAULT_BAG = existing_shared(SHARED_BAGS).get("neato")
DEFAULT_MODEL = REPO / "train" / "pretrained" / "policy.onnx"


def _f(value: Any, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def markdown(summary: dict[str, Any]) -> str:
    """The numbers of one replay as a Markdown table."""
    c = summary["commands"]
    a = summary["agreement"] or {}
    i = summary["inference_us"]
    rows = [
        ("scans replayed", f"{summary['n_scans']} (policy ran on {summary['n_policy_steps']})"),
        ("controller states", ", ".join(f"{k} {v}" for k, v in summary["states"].items() if v)),
        ("faults", f"{summary['n_faults']} {summary['faults'] or ''}".strip()),
        ("blind-sector rate", _f(summary["blind_sector_rate"], ".3f")),
        (
            "goal",
            f"({summary['goal']['x']:.2f}, {summary['goal']['y']:.2f}) m, "
            f"{summary['goal']['source']}",
        ),
        (
            "LiDAR mount yaw",
            f"{summary['controller']['mount_yaw_rad']:.3f} rad "
            f"({summary['controller']['mount_yaw_source']})",
        ),
        (
            "policy linear_x (m/s), mean / min / max",
            f"{_f(c['running_linear_x_mps']['mean'], '.3f')} / "
            f"{_f(c['running_linear_x_mps']['min'], '.3f')} / "
            f"{_f(c['running_linear_x_mps']['max'], '.3f')}",
        ),
        (
            "policy angular_z (rad/s), mean / min / max",
            f"{_f(c['running_angular_z_radps']['mean'], '.2f')} / "
            f"{_f(c['running_angular_z_radps']['min'], '.2f')} / "
            f"{_f(c['running_angular_z_radps']['max'], '.2f')}",
        ),
        (
            "inference (µs), p50 / p99 / max",
            f"{_f(i['p50'], '.1f')} / {_f(i['p99'], '.1f')} / {_f(i['max'], '.1f')}",
        ),
        ("vs recorded /cmd_vel: scans compared", str(a.get("n", 0))),
        (
            "angular sign agreement / correlation",
            f"{_f(a.get('angular_sign_agreement'), '.2f')} / "
            f"{_f(a.get('angular_correlation'), '.2f')}",
        ),
        (
            "linear sign agreement / correlation",
            f"{_f(a.get('linear_sign_agreement'), '.2f')} / "
            f"{_f(a.get('linear_correlation'), '.2f')}",
        ),
        (
            "mean abs. difference angular (rad/s) / linear (m/s)",
            f"{_f(a.get('angular_mae'), '.2f')} / {_f(a.get('linear_mae'), '.3f')}",
        ),
    ]
    lines = ["| quantity | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in rows]
    return "\n".join(lines)


def overview(model: Path) -> str:
    """One line per recording (the example bag and the shared ones): a Markdown table."""
    lines = [
        "| recording | scans | policy ran | faults | blind rate | angular sign agr. / corr. "
        "| inference p50 / p99 (µs) |",
        "|---|---|---|---|---|---|---|",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        result = replay_bags(demo_bags(), model, Path(tmp) / "all", ReplayOptions(plots=False))
    for s in result["bags"]:
        a = s["agreement"] or {}
        agreement = (
            f"{_f(a.get('angular_sign_agreement'), '.2f')} / "
            f"{_f(a.get('angular_correlation'), '.2f')}"
            if a
            else "no recorded commands"
        )
        lines.append(
            f"| `{Path(s['bag']['path']).name}` ({s['bag']['storage']}) | {s['n_scans']} | "
            f"{s['n_policy_steps']} | {s['n_faults']} | {_f(s['blind_sector_rate'], '.3f')} | "
            f"{agreement} | {_f(s['inference_us']['p50'], '.1f')} / "
            f"{_f(s['inference_us']['p99'], '.1f')} |"
        )
    return "\n".join(lines)


def _between(text: str, marker: str, body: str) -> str:
    """Replace what lies between <!-- marker:start --> and <!-- marker:end --> with body."""
    start, end = f"<!-- {marker}:start -->", f"<!-- {marker}:end -->"
    head, rest = text.split(start, 1)
    return head + start + "\n" + body + "\n" + end + rest.split(end, 1)[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bag", type=Path, default=DEFAULT_BAG, required=DEFAULT_BAG is None)
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--prefix", default="replay_neato")
    parser.add_argument("--json", action="store_true", help="also print the summary numbers")
    parser.add_argument(
        "--write-doc", action="store_true", help="put the tables into docs/replay.md"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "report"
        summary = replay_bag(args.bag, args.model, out)
        for name in ("sectors.png", "commands.png", "trajectory.png"):
            if (out / name).exists():
                shutil.copy(out / name, IMG / f"{args.prefix}_{name}")
    report = markdown(summary)
    table = overview(args.model)
    print(report, table, sep="\n\n")
    if args.json:
        print(json.dumps(summary, indent=2))
    if args.write_doc:
        doc = REPO / "docs" / "replay.md"
        text = _between(doc.read_text(), "replay-report", report)
        text = _between(text, "replay-overview", table)
        ratio = summary["agreement"]["angular_sign_agreement"] if summary["agreement"] else None
        start, end = "<!-- replay-ratio -->", "<!-- /replay-ratio -->"
        head, rest = text.split(start, 1)
        text = head + start + _f(None if ratio is None else 100 * ratio, ".0f") + "%" + end
        text += rest.split(end, 1)[1]
        doc.write_text(text)
        print(f"updated {doc}")


if __name__ == "__main__":
    main()
