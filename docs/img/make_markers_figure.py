"""docs/img/markers.png: the node's ~/sectors markers, written to an MCAP and rendered from it.

No Foxglove is available where this runs, so the screenshot is rendered with matplotlib: the
example bag's scans go through the Controller with the shipped policy and a goal 2 m ahead,
each step's markers (``mapless.runtime.markers.policy_markers``, the same data the node
publishes) are written as ``visualization_msgs/msg/MarkerArray`` on ``/mapless/sectors`` into an
MCAP with rosbags, and the figure draws what it reads back from that MCAP for one step.

    .venv/bin/python docs/img/make_markers_figure.py [--mcap out.mcap] [--step 40]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import Polygon
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from mapless.runtime.controller import Controller, yaw_from_quaternion
from mapless.runtime.markers import MarkerData, goal_polar, policy_markers
from mapless.runtime.onnx_policy import OnnxPolicy

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
BAG = REPO / "tests" / "fixtures" / "example_bag"
POLICY = REPO / "train" / "pretrained" / "policy.onnx"
TOPIC = "/mapless/sectors"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"


def _marker_msg(store: Any, m: MarkerData, t_ns: int) -> Any:
    t = store.types
    stamp = t["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
    point = t["geometry_msgs/msg/Point"]
    color = t["std_msgs/msg/ColorRGBA"]
    return t["visualization_msgs/msg/Marker"](
        header=t["std_msgs/msg/Header"](stamp=stamp, frame_id=m.frame_id),
        ns=m.ns,
        id=m.id,
        type=m.type,
        action=m.action,
        pose=t["geometry_msgs/msg/Pose"](
            position=point(x=m.position[0], y=m.position[1], z=m.position[2]),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
        scale=t["geometry_msgs/msg/Vector3"](x=m.scale[0], y=m.scale[1], z=m.scale[2]),
        color=color(r=m.color[0], g=m.color[1], b=m.color[2], a=m.color[3]),
        lifetime=t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
        frame_locked=True,
        points=[point(x=p[0], y=p[1], z=p[2]) for p in m.points],
        colors=[color(r=c[0], g=c[1], b=c[2], a=c[3]) for c in m.colors],
        texture_resource="",
        texture=t["sensor_msgs/msg/CompressedImage"](
            header=t["std_msgs/msg/Header"](stamp=stamp, frame_id=""),
            format="",
            data=np.zeros(0, np.uint8),
        ),
        uv_coordinates=[],
        text="",
        mesh_resource="",
        mesh_file=t["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False,
    )


def write_mcap(out: Path) -> int:
    """Replay the example bag through the Controller; write each step's markers to ``out``."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    controller = Controller(OnnxPolicy(POLICY))
    goal_set = False
    steps = 0
    with (
        AnyReader([BAG], default_typestore=store) as reader,
        Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer,
    ):
        conn = writer.add_connection(TOPIC, MARKER_ARRAY, typestore=store)
        wanted = [c for c in reader.connections if c.topic in ("/scan", "/odom")]
        for c, t_ns, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, c.msgtype)
            now = t_ns * 1e-9
            if c.topic == "/odom":
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                yaw = yaw_from_quaternion(q.x, q.y, q.z, q.w)
                controller.update_odom(p.x, p.y, yaw, now)
                if not goal_set:
                    controller.set_goal(p.x + 2.0, p.y + 0.5)
                    goal_set = True
                continue
            result = controller.on_scan(msg, now)
            sectors = result.sectors
            distance, bearing = goal_polar(controller.pose, controller.goal)
            markers = policy_markers(
                None if sectors is None else sectors.distances,
                None if sectors is None else sectors.blind,
                distance,
                bearing,
                float(result.command.linear_x),
                float(result.command.angular_z),
                controller.contract.max_range_m,
            )
            messages = [_marker_msg(store, m, t_ns) for m in markers]
            array = store.types[MARKER_ARRAY](markers=messages)
            writer.write(conn, t_ns, store.serialize_cdr(array, MARKER_ARRAY))
            steps += 1
    return steps


def render(mcap: Path, step: int, png: Path) -> None:
    """Draw the ``step``-th MarkerArray of ``mcap`` as Foxglove's 3D panel would, top-down."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    with AnyReader([mcap], default_typestore=store) as reader:
        for k, (c, _t_ns, raw) in enumerate(reader.messages()):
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
    ax.set_xlim(-0.5, 3.8)
    ax.set_ylim(-2.2, 2.2)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x forward (m)")
    ax.set_ylabel("y left (m)")
    ax.set_title(
        f"/mapless/sectors, example bag step {step}\n"
        "(rendered from the MCAP with matplotlib; no Foxglove here)",
        fontsize=10,
    )
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mcap", type=Path, help="where to write the MCAP (default: temporary)")
    parser.add_argument("--step", type=int, default=40)
    parser.add_argument("--png", type=Path, default=HERE / "markers.png")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        mcap = args.mcap or Path(tmp) / "markers"
        steps = write_mcap(mcap)
        files = sorted(mcap.glob("*.mcap")) if mcap.is_dir() else [mcap]
        render(mcap, args.step, args.png)
        print(f"{steps} marker arrays in {files[0] if files else mcap}; wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
