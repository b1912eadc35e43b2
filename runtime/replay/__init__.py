"""Bag replay: run a policy on a robot's own recordings, offline, without ROS.

:func:`replay_bag` reads a ROS 1 ``.bag`` or a ROS 2 bag (sqlite3 or MCAP storage) with the
pure-Python ``rosbags`` library, feeds its messages in recording-time order to the same
:class:`~mapless.runtime.controller.Controller` the ROS 2 node runs, with the latest odometry
at each scan (through ``Controller.on_scan_batch``, which gives exactly what one ``on_scan``
call per scan gives, faster), and writes into one output folder:

``steps.csv``
    one row per scan: recording time, the 9 sectors (m) and their blind flags, the state
    vector, the policy's raw and commanded action, wheel and twist commands, controller state
    and fault, the pose used, the recorded command in effect, and the inference time.
``summary.json``
    counts, faults, blind-sector rate, command statistics, inference latency percentiles and,
    where the bag has recorded commands, their agreement with the policy's.
``sectors.png``, ``commands.png`` (and ``trajectory.png`` with odometry)
    the sectors over time as a heat map; policy vs recorded velocities.
``replay_bag/``
    a ROS 2 bag in MCAP storage with the original scan and odometry topics plus the policy's
    commands on :data:`POLICY_TOPICS`, for Foxglove or RViz.

Everything is written into a hidden temporary folder next to the output and renamed at the
end, so a failed or interrupted replay never leaves a folder that looks complete.

Times: all alignment uses the bag's recording time (when the message reached the recorder),
not header stamps, which may be simulation time or another machine's clock.

The modules, one job each:

- :mod:`~mapless.runtime.replay.bag`: opening bags, choosing topics, the LiDAR mount from /tf;
- :mod:`~mapless.runtime.replay.cdr`: the fields replay needs, read from serialized bytes;
- :mod:`~mapless.runtime.replay.table`: the per-scan step table and ``steps.csv``;
- :mod:`~mapless.runtime.replay.summary`: the numbers of ``summary.json``;
- :mod:`~mapless.runtime.replay.plots`: the PNG plots (matplotlib, imported when used);
- :mod:`~mapless.runtime.replay.output_bag`: the MCAP output bag;
- :mod:`~mapless.runtime.replay.outdir`: the atomically renamed output folder;
- :mod:`~mapless.runtime.replay.loop`: :class:`ReplayLoop`, one pass over a bag's messages;
- :mod:`~mapless.runtime.replay.run`: :func:`replay_bag` and :func:`replay_bags`.

``rosbags`` and ``matplotlib`` are the ``replay`` extra; they are imported on first use.
"""

from mapless.runtime.replay.bag import (
    BASE_FRAMES,
    EXAMPLE_BAG,
    BagTopics,
    TopicInfo,
    bag_storage,
    bag_topics,
    demo_bags,
    mount_yaw_from_tf,
    open_bag,
    resolve_bag_path,
    select_topics,
)
from mapless.runtime.replay.cdr import (
    DecodedScan,
    cdr_float64_array,
    cdr_string,
    cdr_twist,
    decode_odom_pose,
    decode_scan,
    decode_twist,
    odom_pose,
    twist_of,
)
from mapless.runtime.replay.loop import PROGRESS_EVERY_S, REPLAY_BATCH, ReplayLoop
from mapless.runtime.replay.messages import (
    FLOAT64_ARRAY,
    LASER_SCAN,
    ODOMETRY,
    POLICY_TOPICS,
    STRING,
    TF_MESSAGE,
    TF_TOPICS,
    TWIST,
    TWIST_STAMPED,
)
from mapless.runtime.replay.run import (
    FIXED_GOAL_NO_ODOM,
    ReplayOptions,
    model_contract,
    replay_bag,
    replay_bags,
    resolve_contract,
)
from mapless.runtime.replay.summary import (
    ANGULAR_DEADBAND_RADPS,
    CMD_HOLD_S,
    LINEAR_DEADBAND_MPS,
    align_recorded,
    command_agreement,
    json_safe,
    latency_percentiles,
    summarize_steps,
)
from mapless.runtime.replay.table import CSV_CHUNK, StepTable, csv_columns, write_steps_csv

__all__ = [
    "ANGULAR_DEADBAND_RADPS",
    "BASE_FRAMES",
    "CMD_HOLD_S",
    "CSV_CHUNK",
    "EXAMPLE_BAG",
    "FIXED_GOAL_NO_ODOM",
    "FLOAT64_ARRAY",
    "LASER_SCAN",
    "LINEAR_DEADBAND_MPS",
    "ODOMETRY",
    "POLICY_TOPICS",
    "PROGRESS_EVERY_S",
    "REPLAY_BATCH",
    "STRING",
    "TF_MESSAGE",
    "TF_TOPICS",
    "TWIST",
    "TWIST_STAMPED",
    "BagTopics",
    "DecodedScan",
    "ReplayLoop",
    "ReplayOptions",
    "StepTable",
    "TopicInfo",
    "align_recorded",
    "bag_storage",
    "bag_topics",
    "cdr_float64_array",
    "cdr_string",
    "cdr_twist",
    "command_agreement",
    "csv_columns",
    "decode_odom_pose",
    "decode_scan",
    "decode_twist",
    "demo_bags",
    "json_safe",
    "latency_percentiles",
    "model_contract",
    "mount_yaw_from_tf",
    "odom_pose",
    "open_bag",
    "replay_bag",
    "replay_bags",
    "resolve_bag_path",
    "resolve_contract",
    "select_topics",
    "summarize_steps",
    "twist_of",
    "write_steps_csv",
]
