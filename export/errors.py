"""The export subpackage's exception type."""

from __future__ import annotations

from mapless.runtime.errors import MaplessError


class ExportError(MaplessError):
    """Raised by :mod:`mapless.export` when a policy cannot be exported or fails verification.

    Messages name the file and say what was expected and what arrived: which checkpoint, which
    check failed, which state source exceeded the parity tolerance and by how much.
    """
