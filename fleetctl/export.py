"""File outputs of ``fleetctl mission plan``: summary, GeoJSON, QGroundControl and WPL missions.

``write_plan_outputs(plan, out_dir)`` writes, into ``out_dir``:

- ``summary.json`` — the plan's figures (:func:`summary_dict`), plain JSON (no NaN/Infinity:
  an infinite or undefined figure is ``null``);
- ``plan.geojson`` — area, no-fly zones, subregions, strips, routes and scanning segments in
  WGS84 lon/lat (:func:`plan_geojson`);
- ``<vehicle>.plan`` — a QGroundControl plan per vehicle (:func:`qgc_plan`), also accepted by
  MAVSDK's ``mission_raw.import_qgroundcontrol_mission``;
- ``<vehicle>.waypoints`` — the same mission as QGC WPL 110 text for Mission Planner/MAVProxy
  (:func:`wpl110`);
- ``heatmap.png`` — pass counts with subregions, no-fly zones and routes
  (:func:`fleetctl.heatmap.render_heatmap`).

The ``.plan`` layout follows what QGroundControl itself saves and what its loader checks
(``PlanMasterController::loadFromFile``, ``MissionController::_loadJsonMissionFileV2``,
``MissionItem::load``, ``SimpleMissionItem::load``, ``GeoFenceController::load``,
``QGCFencePolygon::loadFromJson``, ``QGCMapPolygon::loadFromJson``,
``RallyPointController::load``) and what MAVSDK's importer requires
(``src/mavsdk/plugins/mission_raw/mission_import.cpp``): root ``fileType`` "Plan", ``version``
1 and a string ``groundStation``; ``mission`` (version 2) with ``firmwareType``,
``plannedHomePosition`` [lat, lon, alt AMSL] and ``items``; ``geoFence`` (version 2, MAVSDK
refuses a plan without it) and ``rallyPoints`` (version 2). Each item is a ``SimpleItem`` with
``command``, ``frame``, ``autoContinue``, ``doJumpId`` and 7 ``params`` (NaN written as null);
positioned items also carry ``AltitudeMode`` 1 (relative), ``Altitude`` and
``AMSLAltAboveTerrain`` null, as QGroundControl writes them (its loader wants all three or none).

``firmwareType`` is 12 (``MAV_AUTOPILOT_PX4``) or 3 (``MAV_AUTOPILOT_ARDUPILOTMEGA``) per the
vehicle's ``autopilot``; ``"auto"`` (the stack is only known from the HEARTBEAT) writes 0
(``MAV_AUTOPILOT_GENERIC``), which QGroundControl loads as its "Generic" firmware class
(``QGCMAVLink::firmwareClass`` maps every value that is neither PX4 nor ArduPilot to it).
MAVSDK ignores the field (it takes the autopilot from the connected system).

The geofence has one inclusion polygon — the area's outer boundary, the vehicle's whole route,
home and a corridor from home to every part of the area, buffered by
max(20 m, largest scan width / 2) and simplified to at most 100 vertices (fewer for PX4, whose
fence storage holds ``PX4_FENCE_ITEM_BUDGET`` items in all), exterior ring only — and one
exclusion polygon per no-fly zone (its exterior). Rings are clockwise, as the QGC file-format
guide asks, and open (no repeated first vertex), as QGroundControl stores them; vertices are
[lat, lon]. Holes of the area are not fenced: they are not scanned, but not forbidden either.

The WPL text is tab separated, 12 fields a line (QGroundControl's ``MissionItem::load`` splits
on single tabs and wants exactly 12); line 0 is home (current 1, frame 0 = absolute, AMSL),
as Mission Planner and ArduPilot expect; NaN is written "NaN".
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from shapely.geometry import (
    GeometryCollection,
    LineString,
    MultiLineString,
    MultiPolygon,
    Point,
    Polygon,
    mapping,
)
from shapely.geometry.base import BaseGeometry
from shapely.geometry.polygon import orient
from shapely.ops import nearest_points, unary_union

from fleetctl.mission_items import MissionItem, build_mission_items
from mission.model import Plan, VehiclePlan

__all__ = [
    "FENCE_MAX_VERTICES",
    "FENCE_MIN_MARGIN_M",
    "GROUND_STATION",
    "PX4_FENCE_ITEM_BUDGET",
    "fence_margin_m",
    "firmware_type",
    "inclusion_fence_en",
    "plan_geojson",
    "qgc_plan",
    "read_qgc_plan",
    "read_wpl110",
    "summary_dict",
    "vehicle_file_stem",
    "wpl110",
    "write_plan_outputs",
]

GROUND_STATION = "fleetctl"
FENCE_MIN_MARGIN_M = 20.0
"""Smallest distance between the inclusion fence and the area, route or home, metres."""
FENCE_MAX_VERTICES = 100
"""Most vertices of one fence polygon (autopilots store fence vertices in a small table)."""
PX4_FENCE_ITEM_BUDGET = 128
"""Fence items (vertices of all polygons + circles) PX4 can store: ``DM_KEY_FENCE_POINTS_MAX``
in ``src/modules/dataman/dataman.h`` is 128 on current PX4 (64 on older releases, 16 on
memory-constrained boards); a larger fence upload is refused. Applied to "px4" and "auto"
vehicles: the inclusion fence gets what the exclusion polygons leave, at most 100."""
MIN_INCLUSION_VERTICES = 8

PLAN_FILE_VERSION = 1
MISSION_VERSION = 2
GEOFENCE_VERSION = 2
FENCE_POLYGON_VERSION = 1
RALLY_VERSION = 2
QGC_ALTITUDE_MODE_RELATIVE = 1
"""``QGroundControlQmlGlobal::AltMode``: Mixed 0, Relative 1, Absolute 2, CalcAboveTerrain 3,
TerrainFrame 4, None 5."""

WPL_HEADER = "QGC WPL 110"

_LATLON_DECIMALS = 8  # 1.1 mm
_VALUE_DECIMALS = 6


# --------------------------------------------------------------------------------------------
# JSON helpers


def _num(value: Any, decimals: int | None = None) -> float | None:
    """A plain JSON number (rounded), or None for NaN/±inf/None."""
    if value is None:
        return None
    x = float(value)
    if not math.isfinite(x):
        return None
    if decimals is not None:
        x = round(x, decimals)
    return x + 0.0  # turns -0.0 into 0.0


def _clean(obj: Any) -> Any:
    """Recursively turn numpy scalars/arrays and tuples into JSON types; NaN/inf → None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_clean(v) for v in obj.tolist()]
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return _num(obj)
    return obj


def _dumps(obj: Any, indent: int) -> str:
    return json.dumps(obj, indent=indent, allow_nan=False, ensure_ascii=False) + "\n"


# --------------------------------------------------------------------------------------------
# summary.json


def summary_dict(plan: Plan) -> dict[str, Any]:
    """The plan's figures as plain JSON types (floats rounded; inf/NaN → None)."""
    cov = plan.coverage
    tour = None
    if plan.tour is not None:
        tour = {
            "greedy_order": [int(i) for i in plan.tour.greedy_order],
            "greedy_length_m": _num(plan.tour.greedy_length_m, 1),
            "improved_order": [int(i) for i in plan.tour.improved_order],
            "improved_length_m": _num(plan.tour.improved_length_m, 1),
        }
    subregions = [
        {"id": int(s.id), "order": int(s.order), "area_m2": _num(s.area_m2, 1)}
        for s in sorted(plan.subregions, key=lambda s: (s.order, s.id))
    ]
    vehicles = [
        {
            "id": vp.vehicle.id,
            "recipe": vp.vehicle.recipe_name,
            "autopilot": vp.vehicle.autopilot,
            "waypoint_count": len(build_mission_items(plan, vp)),
            "path_length_m": _num(vp.path_length_m, 1),
            "predicted_time_s": _num(vp.scan_end_s, 1),
            "return_s": _num(vp.return_s, 1),
            "area_m2": _num(vp.area_m2, 1),
            "energy_j": _num(vp.energy_j, 0),
            "strip_count": len(vp.strips),
            "scan_width_m": _num(vp.vehicle.scan_width_m, 3),
            "speed_mps": _num(vp.vehicle.speed_mps, 3),
        }
        for vp in plan.vehicles
    ]
    summary = {
        "coverage": _num(cov.coverage, 5),
        "overlap": _num(cov.overlap, 5),
        "gap_area_m2": _num(cov.gap_area_m2, 1),
        "predicted_mission_time_s": _num(plan.predicted_mission_time_s, 1),
        "lower_bound_time_s": _num(plan.lower_bound_time_s, 1),
        "efficiency": _num(plan.efficiency, 4),
        "strategy": plan.strategy,
        "alternatives": {str(k): _num(v, 1) for k, v in plan.alternatives.items()},
        "target_coverage": _num(cov.target_coverage, 5),
        "time_to_target_s": _num(cov.time_to_target_s, 1),
        "time_to_full_s": _num(cov.time_to_full_s, 1),
        "scan_complete_s": _num(plan.scan_complete_s, 1),
        "mission_with_return_s": _num(plan.mission_with_return_s, 1),
        "planning_time_s": _num(plan.planning_time_s, 3),
        "coverage_cell_m": _num(cov.cell_m, 3),
        "tour": tour,
        "subregions": subregions,
        "vehicles": vehicles,
        "area_m2": _num(plan.area.scan_en.area, 1),
        "altitude_m": _num(plan.fleet.altitude_m, 2),
        "sidelap": _num(plan.sidelap, 4),
        "notes": [str(n) for n in plan.notes],
    }
    return _clean(summary)


# --------------------------------------------------------------------------------------------
# Geometry helpers


def _polygons(geom: Any) -> list[Polygon]:
    """The non-empty polygons of a geometry, a sequence of geometries, or None."""
    if geom is None:
        return []
    if isinstance(geom, Polygon):
        return [] if geom.is_empty else [geom]
    if isinstance(geom, MultiPolygon | GeometryCollection):
        return [p for g in geom.geoms for p in _polygons(g)]
    if isinstance(geom, BaseGeometry):
        return []
    if isinstance(geom, Iterable):
        return [p for g in geom for p in _polygons(g)]
    return []


def _home_en(plan: Plan) -> tuple[float, float]:
    east, north = plan.area.frame.to_en(plan.fleet.home_lon_deg, plan.fleet.home_lat_deg)
    return float(np.asarray(east).reshape(-1)[0]), float(np.asarray(north).reshape(-1)[0])


def _round_coords(coords: Any, decimals: int) -> Any:
    if isinstance(coords, list | tuple) and coords and isinstance(coords[0], int | float):
        return [round(float(c), decimals) for c in coords[:2]]
    return [_round_coords(c, decimals) for c in coords]


def _geojson_geometry(geom_en: BaseGeometry, plan: Plan) -> dict[str, Any] | None:
    """ENU geometry → GeoJSON geometry dict in lon/lat (RFC 7946 ring orientation)."""
    if geom_en is None or geom_en.is_empty:
        return None
    if isinstance(geom_en, Polygon):
        geom_en = orient(geom_en, sign=1.0)
    elif isinstance(geom_en, MultiPolygon):
        geom_en = MultiPolygon([orient(p, sign=1.0) for p in geom_en.geoms])
    geom_ll = plan.area.frame.geometry_to_lonlat(geom_en)
    m = mapping(geom_ll)
    return {"type": m["type"], "coordinates": _round_coords(m["coordinates"], _LATLON_DECIMALS)}


def _feature(geometry: dict[str, Any] | None, **properties: Any) -> dict[str, Any] | None:
    if geometry is None:
        return None
    return {"type": "Feature", "geometry": geometry, "properties": _clean(properties)}


def _scanning_runs(vp: VehiclePlan) -> list[np.ndarray]:
    """Contiguous runs of scanning segments of a route, each as a (k, 2) polyline."""
    route = vp.route
    scanning = np.asarray(route.scanning, dtype=bool).reshape(-1)
    runs: list[np.ndarray] = []
    if scanning.size == 0:
        return runs
    padded = np.concatenate([[False], scanning, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    for start, stop in zip(edges[0::2], edges[1::2], strict=True):
        # segments start..stop-1 join points start..stop
        runs.append(route.points_en[start : stop + 1])
    return runs


# --------------------------------------------------------------------------------------------
# plan.geojson


def plan_geojson(plan: Plan) -> dict[str, Any]:
    """A GeoJSON FeatureCollection (WGS84 lon/lat) of the plan, one ``kind`` per feature:
    ``area``, ``no_fly``, ``subregion``, ``strip``, ``route`` and ``scan``."""
    area = plan.area
    features: list[dict[str, Any] | None] = [
        _feature(
            _geojson_geometry(area.boundary_en, plan),
            kind="area",
            area_m2=_num(area.boundary_en.area, 1),
            scan_area_m2=_num(area.scan_en.area, 1),
        )
    ]
    for i, zone in enumerate(_polygons(area.no_fly_en)):
        features.append(
            _feature(
                _geojson_geometry(zone, plan), kind="no_fly", index=i, area_m2=_num(zone.area, 1)
            )
        )
    for sub in sorted(plan.subregions, key=lambda s: s.order):
        features.append(
            _feature(
                _geojson_geometry(sub.polygon_en, plan),
                kind="subregion",
                id=sub.id,
                order=sub.order,
                area_m2=_num(sub.area_m2, 1),
            )
        )
    for vp in plan.vehicles:
        for i, strip in enumerate(vp.strips):
            features.append(
                _feature(
                    _geojson_geometry(strip, plan),
                    kind="strip",
                    vehicle=vp.vehicle.id,
                    index=i,
                    area_m2=_num(strip.area, 1),
                )
            )
    for vp in plan.vehicles:
        pts = vp.route.points_en
        if len(pts) >= 2:
            features.append(
                _feature(
                    _geojson_geometry(LineString(pts), plan),
                    kind="route",
                    vehicle=vp.vehicle.id,
                    recipe=vp.vehicle.recipe_name,
                    length_m=_num(vp.path_length_m, 1),
                    predicted_time_s=_num(vp.scan_end_s, 1),
                    return_s=_num(vp.return_s, 1),
                    waypoint_count=len(build_mission_items(plan, vp)),
                )
            )
        runs = [r for r in _scanning_runs(vp) if len(r) >= 2]
        if runs:
            features.append(
                _feature(
                    _geojson_geometry(MultiLineString(runs), plan),
                    kind="scan",
                    vehicle=vp.vehicle.id,
                    length_m=_num(sum(LineString(r).length for r in runs), 1),
                )
            )
    return {"type": "FeatureCollection", "features": [f for f in features if f is not None]}


# --------------------------------------------------------------------------------------------
# Geofence


def fence_margin_m(plan: Plan) -> float:
    """Inclusion-fence margin: max(20 m, the fleet's largest scan width / 2)."""
    widths = [float(v.scan_width_m) for v in plan.fleet.vehicles]
    return max(FENCE_MIN_MARGIN_M, max(widths, default=0.0) / 2.0)


def _vertex_count(poly: Polygon) -> int:
    return len(poly.exterior.coords) - 1


def inclusion_fence_en(
    plan: Plan, vehicle_plan: VehiclePlan, max_vertices: int = FENCE_MAX_VERTICES
) -> Polygon:
    """The vehicle's inclusion fence in ENU metres: one simple polygon (no holes) with at most
    ``max_vertices`` vertices containing, with at least ``fence_margin_m`` to spare, the area's
    outer boundary, the vehicle's whole route, home, and a corridor from home to each part of
    the area (PX4 refuses to arm outside its inclusion fence)."""
    max_vertices = max(int(max_vertices), 4)
    margin = fence_margin_m(plan)
    home = Point(_home_en(plan))
    outer = [Polygon(p.exterior) for p in _polygons(plan.area.boundary_en)]
    parts: list[BaseGeometry] = [*outer, home]
    for poly in outer:
        near = nearest_points(poly, home)[0]
        if near.distance(home) > 1e-6:
            parts.append(LineString([home, near]))
    pts = vehicle_plan.route.points_en
    if len(pts) >= 2:
        parts.append(LineString(pts))
    elif len(pts) == 1:
        parts.append(Point(pts[0]))
    core = unary_union(parts)

    def shell(geom: BaseGeometry) -> Polygon:
        """The exterior ring of the buffered core (its convex hull should it fall apart)."""
        if not isinstance(geom, Polygon):
            geom = geom.convex_hull
        return Polygon(geom.exterior)

    quad_segs = 4
    chord = math.cos(math.pi / (4 * quad_segs))  # buffer arcs are chords inside the circle
    tol = max(margin * 0.05, 0.5)
    for _ in range(24):
        # Buffer by margin + tol (chords pushed out to that distance), then simplify by tol:
        # Douglas-Peucker moves the boundary by at most tol, so `margin` to the core remains.
        candidate = shell(core.buffer((margin + tol) / chord, quad_segs=quad_segs)).simplify(
            tol, preserve_topology=True
        )
        if (
            isinstance(candidate, Polygon)
            and candidate.is_valid
            and _vertex_count(candidate) <= max_vertices
            and candidate.contains(core)
        ):
            return orient(candidate, sign=-1.0)
        tol *= 1.6
    box = core.buffer(margin).minimum_rotated_rectangle
    return orient(Polygon(box.exterior), sign=-1.0)


def _exclusion_fences_en(plan: Plan) -> list[Polygon]:
    """One polygon per no-fly zone (its exterior), at most ``FENCE_MAX_VERTICES`` vertices."""
    fences = []
    for zone in _polygons(plan.area.no_fly_en):
        poly = Polygon(zone.exterior)
        tol = 0.1
        while _vertex_count(poly) > FENCE_MAX_VERTICES and tol < 1e4:
            simplified = Polygon(zone.exterior).simplify(tol, preserve_topology=True)
            if isinstance(simplified, Polygon) and simplified.is_valid:
                poly = simplified
            tol *= 1.6
        fences.append(orient(poly, sign=-1.0))
    return fences


def _latlon_ring(poly_en: Polygon, plan: Plan) -> list[list[float]]:
    """Exterior vertices of an ENU polygon as [[lat, lon], ...] without the closing repeat."""
    xy = np.asarray(poly_en.exterior.coords)[:-1]
    lon, lat = plan.area.frame.to_lonlat(xy[:, 0], xy[:, 1])
    return [
        [round(float(a), _LATLON_DECIMALS), round(float(o), _LATLON_DECIMALS)]
        for a, o in zip(np.reshape(lat, -1), np.reshape(lon, -1), strict=True)
    ]


# --------------------------------------------------------------------------------------------
# QGroundControl .plan


def firmware_type(autopilot: str) -> int:
    """The ``MAV_AUTOPILOT`` a plan is written for: PX4 12, ArduPilot 3, "auto" 0 (generic)."""
    return {
        "px4": mavlink.MAV_AUTOPILOT_PX4,
        "ardupilot": mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    }.get(str(autopilot).lower(), mavlink.MAV_AUTOPILOT_GENERIC)


def _qgc_item(item: MissionItem, jump_id: int) -> dict[str, Any]:
    lat_lon_decimals = _LATLON_DECIMALS if item.has_position else _VALUE_DECIMALS
    params = [
        _num(item.param1, _VALUE_DECIMALS),
        _num(item.param2, _VALUE_DECIMALS),
        _num(item.param3, _VALUE_DECIMALS),
        _num(item.param4, _VALUE_DECIMALS),
        _num(item.lat_deg, lat_lon_decimals),
        _num(item.lon_deg, lat_lon_decimals),
        _num(item.alt_m, _VALUE_DECIMALS),
    ]
    out: dict[str, Any] = {}
    if item.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT:
        out["AMSLAltAboveTerrain"] = None
        out["Altitude"] = params[6]
        out["AltitudeMode"] = QGC_ALTITUDE_MODE_RELATIVE
    out.update(
        {
            "autoContinue": bool(item.autocontinue),
            "command": int(item.command),
            "doJumpId": jump_id,
            "frame": int(item.frame),
            "params": params,
            "type": "SimpleItem",
        }
    )
    return out


def qgc_plan(plan: Plan, vehicle_plan: VehiclePlan) -> dict[str, Any]:
    """A QGroundControl ``.plan`` (JSON object) for one vehicle: its mission, the inclusion
    fence around the area/route/home and one exclusion polygon per no-fly zone."""
    vehicle = vehicle_plan.vehicle
    fleet = plan.fleet
    items = build_mission_items(plan, vehicle_plan)
    exclusions = _exclusion_fences_en(plan)
    max_vertices = FENCE_MAX_VERTICES
    if str(vehicle.autopilot).lower() != "ardupilot":
        used = sum(_vertex_count(z) for z in exclusions)
        max_vertices = min(max_vertices, max(PX4_FENCE_ITEM_BUDGET - used, MIN_INCLUSION_VERTICES))
    inclusion = inclusion_fence_en(plan, vehicle_plan, max_vertices=max_vertices)
    polygons = [
        {
            "inclusion": True,
            "polygon": _latlon_ring(inclusion, plan),
            "version": FENCE_POLYGON_VERSION,
        }
    ]
    polygons.extend(
        {"inclusion": False, "polygon": _latlon_ring(zone, plan), "version": FENCE_POLYGON_VERSION}
        for zone in exclusions
    )
    speed = _num(vehicle.speed_mps, 3)
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": polygons, "version": GEOFENCE_VERSION},
        "groundStation": GROUND_STATION,
        "mission": {
            "cruiseSpeed": speed,
            "firmwareType": firmware_type(vehicle.autopilot),
            "globalPlanAltitudeMode": QGC_ALTITUDE_MODE_RELATIVE,
            "hoverSpeed": speed,
            "items": [_qgc_item(it, i) for i, it in enumerate(items, start=1)],
            "plannedHomePosition": [
                _num(fleet.home_lat_deg, _LATLON_DECIMALS),
                _num(fleet.home_lon_deg, _LATLON_DECIMALS),
                _num(fleet.home_alt_m, 3),
            ],
            "vehicleType": mavlink.MAV_TYPE_QUADROTOR,
            "version": MISSION_VERSION,
        },
        "rallyPoints": {"points": [], "version": RALLY_VERSION},
        "version": PLAN_FILE_VERSION,
    }


def _nan_if_null(value: Any) -> float:
    return float("nan") if value is None else float(value)


def read_qgc_plan(d: dict[str, Any]) -> list[MissionItem]:
    """The mission items of a QGroundControl plan (SimpleItems only; null params → NaN)."""
    if d.get("fileType") != "Plan":
        raise ValueError(f"not a QGroundControl plan: fileType is {d.get('fileType')!r}")
    mission = d.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise ValueError("QGroundControl plan has no mission.items list")
    items = []
    for i, raw in enumerate(mission["items"]):
        if not isinstance(raw, dict) or raw.get("type") != "SimpleItem":
            kind = raw.get("type") if isinstance(raw, dict) else type(raw).__name__
            raise ValueError(f"mission item {i}: only SimpleItem is supported, found {kind!r}")
        params = raw.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise ValueError(f"mission item {i}: params must be a list of 7 values")
        p = [_nan_if_null(v) for v in params]
        items.append(
            MissionItem(
                command=int(raw["command"]),
                frame=int(raw["frame"]),
                param1=p[0],
                param2=p[1],
                param3=p[2],
                param4=p[3],
                lat_deg=p[4],
                lon_deg=p[5],
                alt_m=p[6],
                autocontinue=bool(raw.get("autoContinue", True)),
            )
        )
    return items


# --------------------------------------------------------------------------------------------
# QGC WPL 110


def _wpl_num(value: float, decimals: int) -> str:
    """A WPL field: "NaN" (the spelling Mission Planner writes and .NET parses), or the value
    rounded to ``decimals`` without trailing zeros."""
    x = float(value)
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "Infinity" if x > 0 else "-Infinity"
    x = round(x, decimals) + 0.0
    if x == int(x):
        return str(int(x))
    return f"{x:.{decimals}f}".rstrip("0").rstrip(".")


def _wpl_line(index: int, current: bool, item: MissionItem) -> str:
    latlon = _LATLON_DECIMALS if item.has_position else _VALUE_DECIMALS
    fields = [
        str(index),
        "1" if current else "0",
        str(int(item.frame)),
        str(int(item.command)),
        _wpl_num(item.param1, _VALUE_DECIMALS),
        _wpl_num(item.param2, _VALUE_DECIMALS),
        _wpl_num(item.param3, _VALUE_DECIMALS),
        _wpl_num(item.param4, _VALUE_DECIMALS),
        _wpl_num(item.lat_deg, latlon),
        _wpl_num(item.lon_deg, latlon),
        _wpl_num(item.alt_m, _VALUE_DECIMALS),
        "1" if item.autocontinue else "0",
    ]
    return "\t".join(fields)


def wpl110(plan: Plan, vehicle_plan: VehiclePlan) -> str:
    """The vehicle's mission as "QGC WPL 110" text: line 0 is home (current, frame 0 = absolute,
    altitude AMSL), then the mission items from index 1."""
    fleet = plan.fleet
    home = MissionItem(
        command=mavlink.MAV_CMD_NAV_WAYPOINT,
        frame=mavlink.MAV_FRAME_GLOBAL,
        param1=0.0,
        param2=0.0,
        param3=0.0,
        param4=0.0,
        lat_deg=float(fleet.home_lat_deg),
        lon_deg=float(fleet.home_lon_deg),
        alt_m=float(fleet.home_alt_m),
    )
    lines = [WPL_HEADER, _wpl_line(0, True, home)]
    for i, item in enumerate(build_mission_items(plan, vehicle_plan), start=1):
        lines.append(_wpl_line(i, False, item))
    return "\n".join(lines) + "\n"


def _read_wpl_rows(text: str) -> Iterator[list[str]]:
    lines = text.splitlines()
    if not lines or lines[0].strip() != WPL_HEADER:
        first = lines[0].strip() if lines else ""
        raise ValueError(f"not a {WPL_HEADER} file: first line is {first!r}")
    for n, line in enumerate(lines[1:], start=2):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = stripped.split()
        if len(fields) != 12:
            raise ValueError(f"line {n}: expected 12 fields, found {len(fields)}")
        yield fields


def read_wpl110(text: str) -> list[MissionItem]:
    """The mission items of a QGC WPL 110 text, without line 0 (the home position)."""
    items = []
    for k, f in enumerate(_read_wpl_rows(text)):
        if k == 0:
            continue  # home
        items.append(
            MissionItem(
                command=int(f[3]),
                frame=int(f[2]),
                param1=float(f[4]),
                param2=float(f[5]),
                param3=float(f[6]),
                param4=float(f[7]),
                lat_deg=float(f[8]),
                lon_deg=float(f[9]),
                alt_m=float(f[10]),
                autocontinue=int(float(f[11])) != 0,
            )
        )
    return items


# --------------------------------------------------------------------------------------------
# Output directory

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def vehicle_file_stem(vehicle_id: str) -> str:
    """A file-name-safe stem for a vehicle id (path separators and odd characters → "_")."""
    stem = _UNSAFE.sub("_", str(vehicle_id)).strip("._")
    return stem or "vehicle"


def _unique_stems(ids: Sequence[str]) -> list[str]:
    seen: dict[str, int] = {}
    stems = []
    for vid in ids:
        stem = vehicle_file_stem(vid)
        if stem in seen:
            seen[stem] += 1
            stem = f"{stem}_{seen[stem]}"
        seen.setdefault(stem, 0)
        stems.append(stem)
    return stems


def _remove_previous_missions(out: Path, keep_ids: set[str]) -> None:
    """Delete the mission files of vehicles that an earlier plan in ``out`` wrote and this one
    does not, so no stale ``.plan``/``.waypoints`` can be uploaded by mistake. Only files named
    in that earlier summary.json are touched."""
    try:
        previous = json.loads((out / "summary.json").read_text(encoding="utf-8"))
        old_ids = [str(v["id"]) for v in previous.get("vehicles", [])]
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return
    for stem, vid in zip(_unique_stems(old_ids), old_ids, strict=True):
        if vid in keep_ids:
            continue
        for suffix in (".plan", ".waypoints"):
            (out / f"{stem}{suffix}").unlink(missing_ok=True)


def write_plan_outputs(plan: Plan, out_dir: Path, *, heatmap: bool = True) -> list[Path]:
    """Write summary.json, plan.geojson, <vehicle>.plan, <vehicle>.waypoints and heatmap.png
    into ``out_dir`` (created if needed); return the paths written, in that order.
    ``heatmap=False``: no planned heatmap (``mission fly`` writes the flown one at the end),
    and a previous run's heatmap.png is removed, so none is left that this plan did not make."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _remove_previous_missions(out, {vp.vehicle.id for vp in plan.vehicles})
    written: list[Path] = []

    def write(name: str, text: str) -> None:
        path = out / name
        path.write_text(text, encoding="utf-8")
        written.append(path)

    write("summary.json", _dumps(summary_dict(plan), indent=2))
    write("plan.geojson", _dumps(plan_geojson(plan), indent=None))
    stems = _unique_stems([vp.vehicle.id for vp in plan.vehicles])
    for stem, vp in zip(stems, plan.vehicles, strict=True):
        write(f"{stem}.plan", _dumps(qgc_plan(plan, vp), indent=4))
        write(f"{stem}.waypoints", wpl110(plan, vp))
    heatmap_path = out / "heatmap.png"
    if not heatmap:
        heatmap_path.unlink(missing_ok=True)
        return written
    from fleetctl.heatmap import render_heatmap  # matplotlib is slow to import

    render_heatmap(plan, heatmap_path)
    written.append(heatmap_path)
    return written
