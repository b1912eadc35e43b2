"""The training subpackage's exception type."""

from __future__ import annotations

from mapless.runtime.errors import MaplessError


class TrainError(MaplessError):
    """Raised by :mod:`mapless.train` for a bad configuration, checkpoint or environment.

    Messages say what was expected and what arrived (e.g. which file, which key, which shape).
    """
