"""Exception types.

Each subpackage has one exception type (``MaplessRuntimeError`` here, ``SimError``,
``TrainError`` and ``ExportError`` in the others); all derive from :class:`MaplessError` so the
CLI can report any of them as a one-line message instead of a traceback.
"""

from __future__ import annotations


class MaplessError(Exception):
    """Base of every mapless exception: a problem with input, configuration or a file."""


class MaplessRuntimeError(MaplessError):
    """Raised by :mod:`mapless.runtime` for input it cannot turn into a safe result.

    Messages say what was expected and what arrived, so that the person debugging a robot
    can fix the sensor driver, the parameter or the file without reading our source.
    """
