"""Geofence geometry from stored fence items, in local NED metres (shapely)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav
from shapely import Point, Polygon, prepared

from fakevehicle.geodesy import LocalFrame
from fakevehicle.missionitems import StoredItem


class Geofence:
    """Inclusion/exclusion polygons and circles; ``breached(n, e)`` tests a position."""

    def __init__(self, items: Sequence[StoredItem], frame: LocalFrame) -> None:
        self.inclusions: list = []
        self.exclusions: list = []
        i = 0
        items = list(items)
        while i < len(items):
            item = items[i]
            if item.command in (
                mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
            ):
                count = max(int(item.param1), 3)
                group = items[i : i + count]
                ned = frame.to_ned(
                    np.array([g.lat_deg for g in group]), np.array([g.lon_deg for g in group]), 0.0
                )
                shape = Polygon([(float(p[1]), float(p[0])) for p in ned])
                if not shape.is_valid:
                    shape = shape.buffer(0)
                target = (
                    self.inclusions
                    if item.command == mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
                    else self.exclusions
                )
                target.append(prepared.prep(shape))
                i += count
                continue
            if item.command in (
                mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
            ):
                c = frame.to_ned(item.lat_deg, item.lon_deg, 0.0)
                shape = Point(float(c[1]), float(c[0])).buffer(float(item.param1), 64)
                target = (
                    self.inclusions
                    if item.command == mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
                    else self.exclusions
                )
                target.append(prepared.prep(shape))
            i += 1

    @property
    def empty(self) -> bool:
        return not self.inclusions and not self.exclusions

    def breached(self, north_m: float, east_m: float) -> bool:
        """True if (north, east) is outside every inclusion zone or inside an exclusion zone."""
        p = Point(east_m, north_m)
        if self.inclusions and not any(z.contains(p) for z in self.inclusions):
            return True
        return any(z.contains(p) for z in self.exclusions)
