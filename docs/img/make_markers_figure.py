"""docs/img/markers.png: the markers in `mapless replay`'s output MCAP, rendered from it.

No Foxglove is available where this runs, so the picture is rendered with matplotlib (it is
not a Foxglove screenshot): the example bag is replayed with the shipped policy exactly as

    mapless replay runtime/assets/example_bag --model runtime/assets/policy.onnx --out OUT

does (goal: the end of the recording), and the figure draws one step's
``visualization_msgs/msg/MarkerArray`` on ``/mapless/sectors`` as rosbags reads it back from
OUT/replay_bag (the node publishes the same markers on ``~/sectors``).

    .venv/bin/python docs/img/make_markers_figure.py [--out DIR] [--step 40]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import Polygon
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from mapless.runtime.assets import example_bag, policy_onnx
from mapless.runtime.replay import ReplayOptions, replay_bag

HERE = Path(__file__).resolve().parent
TOPIC = "/mapless/sectors"


def write_mcap(out: Path) -> Path:
    """Replay the example bag into ``out``; return the output bag folder."""
    replay_bag(example_bag(), policy_onnx(), out, ReplayOptions(plots=False, overwrite=True))
    return out / "replay_bag"


def render(mcap: Path, step: int, png: Path) -> None:
    """Draw the ``step``-th MarkerArray of ``mcap`` as Foxglove's 3D panel would, top-down."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    with AnyReader([mcap], default_typestore=store) as reader:
        conns = [c for c in reader.connections if c.topic == TOPIC]
        for k, (c, _t_ns, raw) in enumerate(reader.messages(connections=conns)):
            if k == step:
                array = reader.deserialize(raw, c.msgtype)
                break
        else:
            raise SystemExit(f"{mcap} has fewer than {step + 1} marker arrays")
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for m in array.markers:
        rgba = (m.color.r, m.color.g, m.color.b, m.color.a)
        if m.ns == "sectors":
            pts = [(p.x, p.y) for p in m.points]
            for i in range(0, len(pts), 3):
                ax.add_patch(Polygon(pts[i : i + 3], closed=True, color=rgba, lw=0))
        elif m.ns == "goal" and m.action == 0:
            ax.plot(m.pose.position.x, m.pose.position.y, "o", ms=12, color=rgba, label="goal")
        elif m.ns == "command":
            xs, ys = [p.x for p in m.points], [p.y for p in m.points]
            ax.plot(xs, ys, "-", lw=3, color="black", label="commanded arc (2 s)")
    ax.plot(0, 0, marker=(3, 0, -90), ms=14, color="tab:purple", label="robot (base_link)")
    goals = [m.pose.position for m in array.markers if m.ns == "goal" and m.action == 0]
    ax.set_xlim(min([-0.5] + [g.x - 0.3 for g in goals]), max([3.8] + [g.x + 0.3 for g in goals]))
    ax.set_ylim(min([-2.2] + [g.y - 0.3 for g in goals]), max([2.2] + [g.y + 0.3 for g in goals]))
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x forward (m)")
    ax.set_ylabel("y left (m)")
    ax.set_title(
        f"/mapless/sectors in mapless replay's output MCAP, example bag step {step}\n"
        "(matplotlib rendering of the MCAP's markers, not a Foxglove screenshot)",
        fontsize=10,
    )
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="replay output folder (default: temporary)")
    parser.add_argument("--step", type=int, default=40)
    parser.add_argument("--png", type=Path, default=HERE / "markers.png")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bag = write_mcap(args.out or Path(tmp) / "out")
        render(bag, args.step, args.png)
        print(f"rendered step {args.step} of {TOPIC} in {bag}; wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
