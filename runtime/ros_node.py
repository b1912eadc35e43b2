"""Old home of the ROS 2 node, kept so that ``python -m mapless.runtime.ros_node`` and
``from mapless.runtime.ros_node import MaplessNode, PARAMETERS`` keep working.

The node now lives in :mod:`mapless.runtime.ros` (node, params, messages, cli, launch).
"""

from __future__ import annotations

from mapless.runtime.ros.cli import configure, main, run, spin
from mapless.runtime.ros.messages import stamp_to_s, status_json
from mapless.runtime.ros.node import MODEL_REJECTED, NODE_NAME, ManagedMaplessNode, MaplessNode
from mapless.runtime.ros.params import PARAMETERS, ParamSpec

__all__ = [
    "MODEL_REJECTED",
    "NODE_NAME",
    "PARAMETERS",
    "ManagedMaplessNode",
    "MaplessNode",
    "ParamSpec",
    "configure",
    "main",
    "run",
    "spin",
    "stamp_to_s",
    "status_json",
]

if __name__ == "__main__":
    raise SystemExit(main())
