"""The geofence of a plan: where its vehicles may fly, and the no-fly zones they must not enter.

Pure geometry in the area's local ENU frame (metres east/north of the area's origin). The
inclusion polygon is the convex hull of the scan area and every vehicle's planned route (so it
holds home, the transits and the straight RTL line from anywhere inside back to home), grown by
``margin_m`` for corner overshoot and GPS error. The exclusion polygons are the no-fly zones as
given (their outer rings). Autopilots keep few fence vertices (ArduPilot stores them in a small
EEPROM area), so both are limited to ``max_vertices`` each: the inclusion polygon is simplified
outward (never inside the true hull), an exclusion zone only by ``tolerance`` metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapely import MultiPoint, Polygon, convex_hull, get_parts, unary_union

from mission.model import Plan

__all__ = ["Geofence", "plan_geofence"]


@dataclass(frozen=True)
class Geofence:
    """Fence polygons in the area's ENU frame (metres): one inclusion, any exclusions."""

    inclusion_en: Polygon
    exclusions_en: tuple[Polygon, ...]


def _outward_hull(geom: object, margin_m: float, max_vertices: int) -> Polygon:
    """A convex polygon of at most ``max_vertices`` vertices containing ``geom`` grown by
    ``margin_m``: simplifying the hull by t moves no edge more than t inward, so buffering by
    margin + t (with mitred corners, which add no vertices) still contains every point."""
    hull = convex_hull(geom)
    tolerance = 0.0
    while len(hull.exterior.coords) - 1 > max_vertices:
        tolerance = max(2.0 * tolerance, 1.0)
        hull = convex_hull(convex_hull(geom).simplify(tolerance))
    grown = hull.buffer(margin_m + tolerance, join_style="mitre", mitre_limit=10.0)
    return Polygon(grown.exterior.coords)


def plan_geofence(
    plan: Plan, margin_m: float = 50.0, max_vertices: int = 40, tolerance_m: float = 1.0
) -> Geofence:
    """The fence for ``plan``: see the module doc. ``margin_m`` in metres beyond the hull."""
    routes = [vp.route.points_en for vp in plan.vehicles if len(vp.route.points_en)]
    points = MultiPoint(np.vstack(routes)) if routes else MultiPoint()
    inclusion = _outward_hull(unary_union([plan.area.scan_en, points]), margin_m, max_vertices)
    exclusions = []
    for zone in get_parts(plan.area.no_fly_en):
        if zone.is_empty or zone.geom_type != "Polygon":
            continue
        ring = Polygon(zone.exterior.coords)
        simplified = ring.simplify(tolerance_m, preserve_topology=True)
        tol = tolerance_m
        while len(simplified.exterior.coords) - 1 > max_vertices:
            tol *= 2.0
            simplified = ring.simplify(tol, preserve_topology=True)
        exclusions.append(simplified)
    return Geofence(inclusion, tuple(exclusions))
