"""Coverage measured from telemetry: each vehicle's footprint along its flown scan legs.

The flown track (GLOBAL_POSITION_INT samples) becomes a route in the plan's local ENU frame; a
flown segment counts as scanning while the vehicle flies to a waypoint that ends a planned
scanning leg, or while it is on one of its planned scanning legs (within a quarter scan width,
at least 2 m): the autopilot counts a waypoint reached up to its acceptance radius early, and the
camera keeps scanning to the lane's end. The planner's own raster evaluator then
gives pass counts, coverage, overlap and the time (vehicle seconds from launch) at which the
target coverage was reached, so measured and predicted figures are computed the same way.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

from fleetctl.runner import VehicleFlight
from mission.coverage import evaluate_coverage
from mission.model import CoverageReport, LegKind, Plan, Route

__all__ = ["covered_geometry", "flown_route", "measured_coverage"]


def flown_route(plan: Plan, flight: VehicleFlight) -> Route | None:
    """The flown track as a Route (ENU metres, times from launch), or None if too short."""
    track = [p for p in flight.track if flight.armed_at_s is None or p[0] >= flight.armed_at_s]
    if len(track) < 2:
        return None
    t = np.array([p[0] for p in track])
    east, north = plan.area.frame.to_en(
        np.array([p[2] for p in track]), np.array([p[1] for p in track])
    )
    points = np.column_stack([np.ravel(east), np.ravel(north)])
    legs = flight.missions
    if legs:  # each sample's seq refers to the mission current when it was taken
        scanning = np.array(
            [p[4] in legs[min(p[5], len(legs) - 1)].scan_seqs for p in track[1:]], dtype=bool
        )
    else:
        scanning = np.array([p[4] in flight.scan_seqs for p in track[1:]], dtype=bool)
    planned = _planned_scan_legs(plan, flight)
    if planned is not None:
        mid = (points[1:] + points[:-1]) / 2.0
        tolerance = max(2.0, flight.scan_width_m / 4.0)
        near = shapely.dwithin(shapely.points(mid), planned, tolerance)
        scanning |= near
    t0 = flight.armed_at_s if flight.armed_at_s is not None else float(t[0])
    n = len(track) - 1
    return Route(
        points_en=points,
        kinds=tuple(LegKind.LANE if s else LegKind.TRANSIT for s in scanning),
        scanning=scanning,
        strip_index=np.full(n, -1),
        t_start_s=t[:-1] - t0,
        t_end_s=t[1:] - t0,
    )


def _planned_scan_legs(plan: Plan, flight: VehicleFlight) -> shapely.Geometry | None:
    """The scanning legs of every route the vehicle was given (the plan's, then re-plans')."""
    routes = [leg.route for leg in flight.missions]
    if not routes:
        routes = [vp.route for vp in plan.vehicles if vp.vehicle.id == flight.vehicle_id]
    legs = [r.points_en[i : i + 2] for r in routes for i in range(r.segment_count) if r.scanning[i]]
    return shapely.multilinestrings(legs) if legs else None


def measured_coverage(
    plan: Plan, flights: Sequence[VehicleFlight], target_coverage: float
) -> CoverageReport:
    """Pass counts and coverage of the plan's area from what the vehicles actually flew."""
    routes = []
    for flight in flights:
        route = flown_route(plan, flight)
        if route is not None:
            routes.append((route, flight.scan_width_m))
    return evaluate_coverage(
        plan.area.scan_en, routes, target_coverage=target_coverage, cell_m=plan.coverage.cell_m
    )


def covered_geometry(plan: Plan, flights: Sequence[VehicleFlight]) -> shapely.Geometry:
    """The ground under some camera footprint so far (local ENU metres, the plan's frame):
    each flown scanning stretch swept by its vehicle's scan width (flat ends), all unioned.
    What the re-planner subtracts from the area to find the remaining work."""
    swaths = []
    for flight in flights:
        route = flown_route(plan, flight)
        if route is None:
            continue
        pts, scanning = route.points_en, np.asarray(route.scanning, dtype=bool)
        # runs of consecutive scanning segments: segment i joins points i and i + 1
        edges = np.flatnonzero(np.diff(np.concatenate([[0], scanning.astype(int), [0]])))
        for start, stop in zip(edges[::2], edges[1::2], strict=True):
            line = shapely.linestrings(pts[start : stop + 1])
            swaths.append(shapely.buffer(line, flight.scan_width_m / 2.0, cap_style="flat"))
    if not swaths:
        return shapely.Polygon()
    return shapely.union_all(swaths)
