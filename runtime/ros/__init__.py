"""The ROS 2 side of the runtime: the only modules of :mod:`mapless.runtime` that import rclpy.

* :mod:`~mapless.runtime.ros.node`: :class:`MaplessNode` and the lifecycle
  :class:`ManagedMaplessNode`;
* :mod:`~mapless.runtime.ros.params`: the declared parameters;
* :mod:`~mapless.runtime.ros.messages`: message translation (status, markers, diagnostics);
* :mod:`~mapless.runtime.ros.cli`: ``mapless node``;
* :mod:`~mapless.runtime.ros.launch`: start the node as its own process (tests, demo, fleets).
"""

from __future__ import annotations

from mapless.runtime.ros.node import ManagedMaplessNode, MaplessNode
from mapless.runtime.ros.params import PARAMETERS, ParamSpec

__all__ = ["PARAMETERS", "ManagedMaplessNode", "MaplessNode", "ParamSpec"]
