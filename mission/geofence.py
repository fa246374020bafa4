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

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from shapely import MultiPoint, Point, Polygon, convex_hull, get_parts, unary_union

from mission.area import Area
from mission.model import Plan

__all__ = ["Geofence", "area_geofence", "fence_allows", "plan_geofence", "widened_geofence"]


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
    routes = [vp.route.points_en for vp in plan.vehicles]
    return area_geofence(plan.area, routes, margin_m, max_vertices, tolerance_m)


def area_geofence(
    area: Area,
    routes: Sequence[np.ndarray],
    margin_m: float = 50.0,
    max_vertices: int = 40,
    tolerance_m: float = 1.0,
) -> Geofence:
    """The fence for ``area`` (its scan zone and no-fly zones, ENU metres) flown along
    ``routes`` (arrays of ENU points, metres): e.g. after a re-plan changed the area."""
    routes = [np.asarray(r, float) for r in routes if len(r)]
    points = MultiPoint(np.vstack(routes)) if routes else MultiPoint()
    inclusion = _outward_hull(unary_union([area.scan_en, points]), margin_m, max_vertices)
    exclusions = []
    for zone in get_parts(area.no_fly_en):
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


def widened_geofence(before: Geofence, after: Geofence, max_vertices: int = 40) -> Geofence:
    """A fence that allows what either allows (for the moments between two fences, while the
    vehicles' missions are replaced): the convex hull of both inclusions, at most
    ``max_vertices`` vertices (never smaller), and only the exclusions that are in both."""
    inclusion = _outward_hull(
        unary_union([before.inclusion_en, after.inclusion_en]), 0.0, max_vertices
    )
    kept = tuple(
        z for z in before.exclusions_en if any(z.equals_exact(n, 1e-6) for n in after.exclusions_en)
    )
    return Geofence(inclusion, kept)


def fence_allows(fence: Geofence, east_m: float, north_m: float) -> bool:
    """Whether the point (ENU metres) is inside the inclusion and outside every exclusion."""
    p = Point(east_m, north_m)
    return fence.inclusion_en.contains(p) and not any(z.contains(p) for z in fence.exclusions_en)
