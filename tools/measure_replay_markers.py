"""What the /mapless/sectors markers cost `mapless replay` (the numbers in docs/replay.md).

Times ``replay_bag`` on each bag with ``--no-bag``, with the output bag without markers and
with markers (interleaved repeats, medians, whole call with start-up divided by the scans),
then one step's markers: built by ``mapless.runtime.markers.policy_markers`` and encoded by
``marker_cdr.cdr_marker_array`` vs rosbags' message classes + ``serialize_cdr`` (same bytes).

    nice -n 10 taskset -c 1 .venv/bin/python tools/measure_replay_markers.py \
        --reps 3 example neato tb3 hokuyo
"""

from __future__ import annotations

import argparse
import logging
import statistics
import tempfile
import time
import timeit
from pathlib import Path
from typing import Any

import numpy as np

from mapless.runtime.assets import example_bag, policy_onnx
from mapless.runtime.data import SHARED_BAGS, shared_data_root
from mapless.runtime.markers import MarkerData, policy_markers
from mapless.runtime.replay import ReplayOptions, replay_bag
from mapless.runtime.replay.bag import typestore
from mapless.runtime.replay.marker_cdr import cdr_marker_array

MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
MODES = {
    "no_bag": ReplayOptions(plots=False, write_bag=False, overwrite=True),
    "bag_no_markers": ReplayOptions(plots=False, markers=False, overwrite=True),
    "bag_markers": ReplayOptions(plots=False, overwrite=True),
}


def replay_costs(name: str, bag: Path, reps: int) -> str:
    times: dict[str, list[float]] = {m: [] for m in MODES}
    n = 1
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(reps):
            for mode, opts in MODES.items():
                t0 = time.perf_counter()
                n = replay_bag(bag, policy_onnx(), Path(tmp) / mode, opts)["n_scans"]
                times[mode].append(time.perf_counter() - t0)
    us = {m: statistics.median(v) / n * 1e6 for m, v in times.items()}
    return (
        f"{name}: {n} scans; median us/scan "
        + ", ".join(f"{m} {v:.0f}" for m, v in us.items())
        + f"; markers add {us['bag_markers'] - us['bag_no_markers']:.0f} us/scan "
        f"({us['bag_markers'] / us['bag_no_markers']:.2f}x the bag without markers)"
    )


def rosbags_marker(store: Any, m: MarkerData, t_ns: int) -> Any:
    """The marker as rosbags' message class (the reference serialization)."""
    t = store.types
    time_cls, point, color = (
        t["builtin_interfaces/msg/Time"],
        t["geometry_msgs/msg/Point"],
        t["std_msgs/msg/ColorRGBA"],
    )
    empty = np.zeros(0, np.uint8)
    return t["visualization_msgs/msg/Marker"](
        header=t["std_msgs/msg/Header"](
            stamp=time_cls(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=m.frame_id
        ),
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
            header=t["std_msgs/msg/Header"](stamp=time_cls(sec=0, nanosec=0), frame_id=""),
            format="",
            data=empty,
        ),
        uv_coordinates=[],
        text="",
        mesh_resource="",
        mesh_file=t["visualization_msgs/msg/MeshFile"](filename="", data=empty),
        mesh_use_embedded_materials=False,
    )


def step_costs() -> list[str]:
    store = typestore()
    d = np.array([0.45, 0.55, 0.84, 0.92, 0.93, 1.06, 1.43, 2.48, 2.34], np.float32)
    blind = np.zeros(9, bool)
    markers = policy_markers(d, blind, 1.5, 0.3, 0.2, 0.5, 3.5)
    stamp = 1_700_000_000_123_456_789

    def with_rosbags() -> bytes:
        msgs = [rosbags_marker(store, m, stamp) for m in markers]
        return bytes(store.serialize_cdr(store.types[MARKER_ARRAY](markers=msgs), MARKER_ARRAY))

    assert with_rosbags() == cdr_marker_array(markers, stamp)
    cases = {
        "build: markers.policy_markers": lambda: policy_markers(d, blind, 1.5, 0.3, 0.2, 0.5, 3.5),
        "encode: marker_cdr.cdr_marker_array": lambda: cdr_marker_array(markers, stamp),
        "encode: rosbags classes + serialize_cdr": with_rosbags,
    }
    results: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(15):  # interleaved
        for k, fn in cases.items():
            results[k].append(min(timeit.repeat(fn, number=50, repeat=3)) / 50 * 1e6)
    return [f"{k}: median {statistics.median(v):.0f} us per step" for k, v in results.items()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bags", nargs="*", default=["example"], help="example or shared names")
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args()
    logging.disable(logging.WARNING)
    for name in args.bags:
        bag = example_bag() if name == "example" else shared_data_root() / SHARED_BAGS[name]
        print(replay_costs(name, bag, args.reps))
    print("\n".join(step_costs()))


if __name__ == "__main__":
    main()
