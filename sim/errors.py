"""The simulator's exception type."""

from __future__ import annotations

from mapless.runtime.errors import MaplessError


class SimError(MaplessError):
    """Raised by :mod:`mapless.sim` for a configuration, scenario or map it cannot use.

    Messages say what was expected and what arrived (the option, the file, the value).
    """
