"""``mapless node`` whose Controller raises on marked inputs: the guard test's fault injection.

The real node code runs unchanged (the same ``mapless.runtime.ros.cli.main``); only the
Controller, which the safety rules make exception-free, is patched to raise an
``OverflowError`` (what a Python int above the float range used to raise) when a scan has
``range_max == 77`` or odometry has ``x == 77``. This is how the test proves that an
exception anywhere below a callback stops the robot, is reported, and is survived.
"""

from __future__ import annotations

import sys
from typing import Any

from mapless.runtime.controller import Controller

MARK = 77.0
_on_scan = Controller.on_scan
_update_odom = Controller.update_odom


def on_scan(self: Controller, scan: Any, stamp_s: float) -> Any:
    if float(scan.range_max) == MARK:
        raise OverflowError("int too large to convert to float (injected)")
    return _on_scan(self, scan, stamp_s)


def update_odom(self: Controller, x: float, y: float, yaw: float, stamp_s: float) -> None:
    if x == MARK:
        raise OverflowError("int too large to convert to float (injected)")
    _update_odom(self, x, y, yaw, stamp_s)


Controller.on_scan = on_scan  # type: ignore[method-assign]
Controller.update_odom = update_odom  # type: ignore[method-assign]

if __name__ == "__main__":
    from mapless.runtime.ros.cli import main

    sys.exit(main())
