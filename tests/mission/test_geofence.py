"""The plan's geofence holds every route (with margin) and keeps the no-fly zones out."""

from __future__ import annotations

import numpy as np
from shapely import Point, Polygon, wkt
from shapely.geometry import LineString

from mission.area import build_area
from mission.geo import LocalFrame
from mission.geofence import plan_geofence
from mission.plan import plan
from mission.recipes import parse_fleet
from tests.mission.test_plan_cases import _fleet

FRAME = LocalFrame(30.52, 50.45)


def test_fence_contains_routes_home_and_excludes_the_no_fly_zone() -> None:
    # a many-sided area (a 90-gon) and a no-fly notch inside it
    circle = Point(300, 300).buffer(300, quad_segs=23)
    zone = wkt.loads("POLYGON ((250 250, 350 250, 350 350, 250 350, 250 250))")
    area = build_area(FRAME.geometry_to_lonlat(circle), FRAME.geometry_to_lonlat(zone), source="t")
    fleet = parse_fleet(_fleet((-150.0, -150.0), [(40.0, 10.0), (30.0, 12.0)]), "t")
    p = plan(area, fleet)
    fence = plan_geofence(p, margin_m=50.0, max_vertices=24)

    inclusion = fence.inclusion_en
    assert isinstance(inclusion, Polygon) and inclusion.is_valid
    assert len(inclusion.exterior.coords) - 1 <= 24
    for vp in p.vehicles:
        line = LineString(vp.route.points_en)
        # every route point (home included) with 50 m to spare
        assert inclusion.contains(line.buffer(49.0))
    assert inclusion.contains(area.scan_en.buffer(49.0))
    # it is not much bigger than it needs to be
    needed = area.scan_en.union(LineString(p.vehicles[0].route.points_en)).convex_hull
    assert inclusion.area < needed.buffer(60.0).area * 1.05

    assert len(fence.exclusions_en) == 1
    (excl,) = fence.exclusions_en
    assert excl.symmetric_difference(area.no_fly_en).area < 1.0  # the zone, in the area's frame
    for vp in p.vehicles:
        assert LineString(vp.route.points_en).intersection(excl.buffer(-0.5)).length < 1e-6


def test_fence_without_no_fly_zones_has_no_exclusions() -> None:
    square = wkt.loads("POLYGON ((0 0, 400 0, 400 400, 0 400, 0 0))")
    area = build_area(FRAME.geometry_to_lonlat(square), None, source="t")
    fleet = parse_fleet(_fleet((-100.0, 0.0), [(40.0, 10.0)]), "t")
    fence = plan_geofence(plan(area, fleet), margin_m=30.0)
    assert fence.exclusions_en == ()
    corners = np.array([(0, 0), (400, 0), (400, 400), (0, 400), (-100, 0)], dtype=float)
    lon, lat = FRAME.to_lonlat(corners[:, 0], corners[:, 1])
    east, north = area.frame.to_en(lon, lat)  # the area's own frame
    for e, n in zip(np.ravel(east), np.ravel(north), strict=True):
        assert fence.inclusion_en.contains(Point(e, n).buffer(29.0))
    # a square area and a home beside it: a few vertices, not a buffered circle's dozens
    assert len(fence.inclusion_en.exterior.coords) - 1 <= 6
