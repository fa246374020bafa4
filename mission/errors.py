"""Errors raised by the planning library.

Every message is one line an operator can act on: what is wrong, where, and how to fix it.
The CLI prints ``str(error)`` and exits with status 2; no traceback reaches the operator.
"""

from __future__ import annotations

__all__ = ["AreaError", "FleetConfigError", "MissionError", "PlanError"]


class MissionError(ValueError):
    """Base class of every planning-library error; ``str()`` is one operator-readable line."""


class AreaError(MissionError):
    """The scan area or a no-fly zone is unusable (bad GeoJSON, invalid ring, too big, ...)."""


class FleetConfigError(MissionError):
    """The fleet/recipes configuration is invalid (names the file, key path, allowed range)."""


class PlanError(MissionError):
    """A plan cannot be made for this area and fleet (e.g. a vehicle cannot reach its work)."""
