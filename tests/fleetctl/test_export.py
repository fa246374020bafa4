"""File outputs of a plan: QGC .plan, WPL 110, summary.json, plan.geojson, heatmap.png.

The plan is built by hand (no planner): a 400 m × 300 m area with a no-fly zone over its
north-east corner, two vehicles sweeping its west and east halves with a few lanes each, and a
small coverage grid with one overlap strip and one gap.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from matplotlib import image as mpimg
from pymavlink import mavwp
from pymavlink.dialects.v20 import common as mavlink
from shapely.geometry import LineString, MultiPolygon, Point, Polygon, box, shape

from fleetctl import export
from fleetctl.export import (
    inclusion_fence_en,
    plan_geojson,
    qgc_plan,
    read_qgc_plan,
    read_wpl110,
    summary_dict,
    wpl110,
    write_plan_outputs,
)
from fleetctl.mission_items import MissionItem, build_mission_items
from mission.area import build_area
from mission.geo import LocalFrame
from mission.model import (
    CoverageReport,
    LegKind,
    Plan,
    Route,
    Subregion,
    TourReport,
    VehiclePlan,
)
from mission.recipes import parse_fleet

ORIGIN_LON, ORIGIN_LAT = 30.5234, 50.4501
HOME_EN = (0.0, -350.0)
AREA_EN = box(-200.0, -150.0, 200.0, 150.0)
NO_FLY_EN = box(160.0, 110.0, 240.0, 190.0)  # over the NE corner, partly outside the area
ALTITUDE_M = 40.0

FLEET_YAML = """
home: {{lat: {lat:.9f}, lon: {lon:.9f}, alt: 152.5}}
altitude_m: {alt}
sidelap: 0.1
recipes:
  wide:
    scan_width_m: {{min: 40, max: 60, default: 50}}
    speed_mps: {{min: 6, max: 12, default: 10}}
    perception_radius_m: 200
    cohesion: 0.2
    alignment: 0.3
    separation: 0.8
    random_steering: 0.02
    self_propulsion: 0.5
    endurance_s: 1800
    corner_tolerance_m: 3
  narrow:
    scan_width_m: {{min: 20, max: 30, default: 20}}
    speed_mps: {{min: 8, max: 15, default: 12}}
    perception_radius_m: 150
    cohesion: 0.2
    alignment: 0.3
    separation: 0.8
    random_steering: 0.02
    self_propulsion: 0.5
    endurance_s: 1500
vehicles:
  - {{id: uav1, recipe: wide, connection: "udpin://0.0.0.0:14541", autopilot: px4}}
  - {{id: uav2, recipe: narrow, connection: "udpin://0.0.0.0:14542"}}
"""

EXPECTED_SUMMARY_KEYS = {
    "coverage",
    "overlap",
    "gap_area_m2",
    "predicted_mission_time_s",
    "lower_bound_time_s",
    "efficiency",
    "strategy",
    "alternatives",
    "target_coverage",
    "scan_complete_s",
    "mission_with_return_s",
    "planning_time_s",
    "tour",
    "subregions",
    "vehicles",
    "area_m2",
    "notes",
}
EXPECTED_VEHICLE_KEYS = {
    "id",
    "recipe",
    "waypoint_count",
    "path_length_m",
    "predicted_time_s",
    "return_s",
    "area_m2",
    "energy_j",
}


# ------------------------------------------------------------------------------------ fixture


def _route(points: list[tuple[float, float]], kinds: list[LegKind], speed: float) -> Route:
    pts = np.asarray(points, dtype=float)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    t_end = 10.0 + np.cumsum(seg / speed)  # 10 s climb
    t_start = np.concatenate([[10.0], t_end[:-1]])
    scanning = np.array([k is LegKind.LANE for k in kinds])
    strip = np.array([-1 if k is LegKind.TRANSIT else 0 for k in kinds])
    return Route(
        points_en=pts,
        kinds=tuple(kinds),
        scanning=scanning,
        strip_index=strip,
        t_start_s=t_start,
        t_end_s=t_end,
        # Transits faster than scanning, as the planner does: exports must carry the changes.
        speeds_mps=np.where([k is LegKind.TRANSIT for k in kinds], 1.5 * speed, speed),
    )


def _lanes(home: tuple[float, float], xs: list[float], y0: float, y1: float, speed: float):
    pts = [home]
    kinds: list[LegKind] = []
    for i, x in enumerate(xs):
        a, b = (y0, y1) if i % 2 == 0 else (y1, y0)
        if i > 0:
            kinds.append(LegKind.CONNECTOR)
        else:
            kinds.append(LegKind.TRANSIT)
        pts += [(x, a), (x, b)]
        kinds.append(LegKind.LANE)
    pts.append(home)
    kinds.append(LegKind.TRANSIT)
    return _route(pts, kinds, speed)


def _coverage(scan_en, cell: float = 10.0) -> CoverageReport:
    x0, y0, x1, y1 = AREA_EN.bounds
    cols, rows = int((x1 - x0) / cell), int((y1 - y0) / cell)
    cx = x0 + (np.arange(cols) + 0.5) * cell
    cy = y0 + (np.arange(rows) + 0.5) * cell
    gx, gy = np.meshgrid(cx, cy)
    inside = shapely.contains_xy(scan_en, gx, gy)
    passes = np.where(inside, 1, 0)
    passes[(np.abs(gx) < 15) & inside] = 2  # the two halves overlap along x = 0
    passes[(gx > 180) & (gy < -120) & inside] = 0  # a gap in the SE corner
    seen = np.where(passes > 0, 30.0 + (gx - x0) / 4.0, np.inf)
    n_in = int(inside.sum())
    return CoverageReport(
        cell_m=cell,
        x0_m=x0,
        y0_m=y0,
        inside=inside,
        pass_count=passes,
        first_seen_s=seen,
        coverage=float((passes[inside] > 0).sum() / n_in),
        overlap=float((passes[inside] > 1).sum() / n_in),
        gap_area_m2=float((passes[inside] == 0).sum() * cell * cell),
        target_coverage=0.95,
        time_to_target_s=120.0,
        time_to_full_s=float("inf"),
    )


def make_plan(area_en: Polygon = AREA_EN, no_fly_en: Polygon | None = NO_FLY_EN) -> Plan:
    builder = LocalFrame(ORIGIN_LON, ORIGIN_LAT)
    area_ll = builder.geometry_to_lonlat(area_en)
    no_fly_ll = builder.geometry_to_lonlat(no_fly_en) if no_fly_en is not None else None
    home_lon, home_lat = builder.to_lonlat(*HOME_EN)
    area = build_area(area_ll, no_fly_ll, source="test-area")
    fleet = parse_fleet(
        FLEET_YAML.format(lat=float(home_lat), lon=float(home_lon), alt=ALTITUDE_M), "fleet.yaml"
    )
    hx, hy = area.frame.to_en(float(home_lon), float(home_lat))
    home = (float(hx), float(hy))
    v1, v2 = fleet.vehicles
    west = box(-200, -150, 0, 150).intersection(area.scan_en)
    east = box(0, -150, 200, 150).intersection(area.scan_en)
    r1 = _lanes(home, [-180.0, -135.0, -90.0, -45.0, -10.0], -140.0, 140.0, v1.speed_mps)
    r2 = _lanes(home, [10.0, 40.0, 70.0, 100.0, 130.0], -140.0, 100.0, v2.speed_mps)
    vps = (
        VehiclePlan(
            vehicle=v1,
            route=r1,
            strips=(west,),
            area_m2=west.area,
            scan_end_s=float(r1.t_end_s[-2]),
            return_s=float(r1.t_end_s[-1] - r1.t_end_s[-2]) + 10.0,
            energy_j=123456.7,
        ),
        VehiclePlan(
            vehicle=v2,
            route=r2,
            strips=(east,),
            area_m2=east.area,
            scan_end_s=float(r2.t_end_s[-2]),
            return_s=float(r2.t_end_s[-1] - r2.t_end_s[-2]) + 10.0,
            energy_j=98765.4,
        ),
    )
    return Plan(
        area=area,
        fleet=fleet,
        strategy="swarm",
        subregions=(
            Subregion(id=0, order=1, polygon_en=east),
            Subregion(id=1, order=0, polygon_en=west),
        ),
        tour=TourReport((1, 0), 900.0, (1, 0), 880.0),
        vehicles=vps,
        coverage=_coverage(area.scan_en),
        predicted_mission_time_s=max(v.scan_end_s for v in vps),
        lower_bound_time_s=150.0,
        alternatives={"swarm": 200.0, "regions": float("inf")},
        planning_time_s=0.05,
        notes=("hand-made plan",),
    )


@pytest.fixture(scope="module")
def plan() -> Plan:
    return make_plan()


@pytest.fixture(scope="module")
def outputs(plan: Plan, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("plan_out")
    paths = write_plan_outputs(plan, out / "nested" / "dir")
    return {p.name: p for p in paths}


def _strict_json(text: str):
    def reject(name: str):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=reject)


def _same_number(a: float, b: float, tol: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= tol


def _assert_items_match(got: list[MissionItem], want: list[MissionItem]) -> None:
    assert len(got) == len(want)
    for i, (g, w) in enumerate(zip(got, want, strict=True)):
        assert (g.command, g.frame, g.autocontinue) == (w.command, w.frame, w.autocontinue), i
        assert _same_number(g.lat_deg, w.lat_deg, 1e-7), (i, g.lat_deg, w.lat_deg)
        assert _same_number(g.lon_deg, w.lon_deg, 1e-7), (i, g.lon_deg, w.lon_deg)
        assert _same_number(g.alt_m, w.alt_m, 1e-3), i
        for k, (pg, pw) in enumerate(zip(g.params[:4], w.params[:4], strict=True)):
            assert _same_number(pg, pw, 1e-6), (i, k, pg, pw)


def _fence_en(plan: Plan, ring: list[list[float]]) -> Polygon:
    lat = np.array([p[0] for p in ring])
    lon = np.array([p[1] for p in ring])
    east, north = plan.area.frame.to_en(lon, lat)
    return Polygon(np.column_stack([east, north]))


# ------------------------------------------------------------------------------ mission items


def test_vehicles_fly_staggered_altitude_layers(plan: Plan) -> None:
    # default: 3 m between layers, 5 layers, in fleet order
    for i, vp in enumerate(plan.vehicles):
        assert vp.vehicle.altitude_m == ALTITUDE_M + 3.0 * (i % 5)
        alts = {it.alt_m for it in build_mission_items(plan, vp) if it.has_position}
        assert alts == {vp.vehicle.altitude_m}


def test_mission_items_follow_the_route(plan: Plan) -> None:
    vp = plan.vehicles[0]
    items = build_mission_items(plan, vp)
    pts = vp.route.points_en
    commands = [it.command for it in items]
    assert commands[0] == mavlink.MAV_CMD_NAV_TAKEOFF
    assert commands[1] == mavlink.MAV_CMD_DO_CHANGE_SPEED
    assert commands[-1] == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
    # Speed changes sit right after the waypoint where the planned leg speed changes.
    speeds = vp.route.segment_speeds(vp.vehicle.speed_mps)
    changes = int((np.abs(np.diff(speeds)) > 1e-6).sum())
    assert len(items) == len(pts) + 2 + changes
    assert items[1].param2 == speeds[0]
    leg = 0
    for it in items[2:-1]:
        if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            assert it.param2 == speeds[leg]
        else:
            assert it.command == mavlink.MAV_CMD_NAV_WAYPOINT
            leg += 1
    items = (
        [items[0], items[1]]
        + [it for it in items[2:-1] if it.command == mavlink.MAV_CMD_NAV_WAYPOINT]
        + [items[-1]]
    )

    lon, lat = plan.area.frame.to_lonlat(pts[:, 0], pts[:, 1])
    takeoff = items[0]
    assert takeoff.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
    assert takeoff.alt_m == ALTITUDE_M  # the first vehicle flies the lowest layer
    assert abs(takeoff.lat_deg - lat[0]) < 1e-9 and abs(takeoff.lon_deg - lon[0]) < 1e-9
    assert math.isnan(takeoff.param4)

    speed = items[1]
    assert speed.param1 == mavlink.SPEED_TYPE_GROUNDSPEED

    for k, wp in enumerate(items[2:-1], start=1):
        assert wp.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
        assert abs(wp.lat_deg - lat[k]) < 1e-9 and abs(wp.lon_deg - lon[k]) < 1e-9
        assert wp.alt_m == ALTITUDE_M
        assert wp.param1 == 0.0
        assert wp.param2 == vp.vehicle.corner_tolerance_m == 3.0
        assert math.isnan(wp.param4)
        assert wp.x_int == round(lat[k] * 1e7)
    assert not items[-1].has_position


# ----------------------------------------------------------------------------------- QGC plan


def test_plan_files_parse_back_item_for_item(plan: Plan, outputs: dict[str, Path]) -> None:
    for vp in plan.vehicles:
        d = _strict_json(outputs[f"{vp.vehicle.id}.plan"].read_text())
        _assert_items_match(read_qgc_plan(d), build_mission_items(plan, vp))


def test_plan_file_structure_is_what_qgc_and_mavsdk_load(
    plan: Plan, outputs: dict[str, Path]
) -> None:
    for vp, firmware in zip(plan.vehicles, (12, 0), strict=True):
        d = _strict_json(outputs[f"{vp.vehicle.id}.plan"].read_text())
        # PlanMasterController / JsonHelper::validateExternalQGCJsonFile
        assert d["fileType"] == "Plan" and d["version"] == 1
        assert isinstance(d["groundStation"], str)
        assert {"mission", "geoFence", "rallyPoints"} <= d.keys()
        m = d["mission"]
        assert m["version"] == 2 and m["firmwareType"] == firmware and m["vehicleType"] == 2
        assert m["cruiseSpeed"] == m["hoverSpeed"] == vp.vehicle.speed_mps
        assert m["globalPlanAltitudeMode"] == 1
        home = m["plannedHomePosition"]
        assert len(home) == 3 and home[2] == plan.fleet.home_alt_m
        assert len(m["items"]) == len(build_mission_items(plan, vp))
        for n, it in enumerate(m["items"], start=1):
            # MissionItem::load + MAVSDK import_simple_mission_item
            assert it["type"] == "SimpleItem"
            assert isinstance(it["autoContinue"], bool)
            assert isinstance(it["command"], int) and isinstance(it["frame"], int)
            assert it["doJumpId"] == n
            assert len(it["params"]) == 7
            assert all(p is None or isinstance(p, int | float) for p in it["params"])
            # SimpleMissionItem::load: all three altitude keys or none
            alt_keys = {"AltitudeMode", "Altitude", "AMSLAltAboveTerrain"} & it.keys()
            if it["frame"] == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT:
                assert len(alt_keys) == 3
                assert it["AltitudeMode"] == 1 and it["Altitude"] == vp.vehicle.altitude_m
                assert it["AMSLAltAboveTerrain"] is None
            else:
                assert not alt_keys
        fence = d["geoFence"]
        assert fence["version"] == 2 and fence["circles"] == []
        inclusion = [p for p in fence["polygons"] if p["inclusion"]]
        exclusion = [p for p in fence["polygons"] if not p["inclusion"]]
        assert len(inclusion) == 1 and len(exclusion) == len(plan.area.no_fly_en.geoms) == 1
        for p in fence["polygons"]:
            assert p["version"] == 1
            assert 3 <= len(p["polygon"]) <= export.FENCE_MAX_VERTICES
            assert all(len(v) == 2 for v in p["polygon"])
            assert p["polygon"][0] != p["polygon"][-1]  # QGC stores open rings
        assert d["rallyPoints"] == {"points": [], "version": 2}


def test_inclusion_fence_holds_home_area_and_route(plan: Plan, outputs: dict[str, Path]) -> None:
    margin = export.fence_margin_m(plan)
    assert margin == 25.0  # widest scan width 50 m / 2 > 20 m
    for vp in plan.vehicles:
        d = _strict_json(outputs[f"{vp.vehicle.id}.plan"].read_text())
        ring = next(p for p in d["geoFence"]["polygons"] if p["inclusion"])["polygon"]
        fence = _fence_en(plan, ring)
        assert fence.is_valid and not fence.interiors
        assert not fence.exterior.is_ccw  # clockwise, as the QGC docs ask
        home_lat, home_lon, _ = d["mission"]["plannedHomePosition"]
        hx, hy = plan.area.frame.to_en(home_lon, home_lat)
        home = Point(float(hx), float(hy))
        assert fence.contains(home.buffer(margin - 1.0))
        route = LineString(vp.route.points_en)
        assert fence.contains(route.buffer(margin - 1.0))
        assert fence.contains(plan.area.boundary_en)
        # and every mission waypoint, as written
        for it in read_qgc_plan(d):
            if it.has_position:
                x, y = plan.area.frame.to_en(it.lon_deg, it.lat_deg)
                assert fence.contains(Point(float(x), float(y)))


def test_fence_is_simplified_to_100_vertices_for_a_round_area() -> None:
    circle = Point(0.0, 0.0).buffer(180.0, quad_segs=200)  # 800 vertices
    plan = make_plan(area_en=circle, no_fly_en=None)
    for vp in plan.vehicles:
        fence = inclusion_fence_en(plan, vp)
        assert len(fence.exterior.coords) - 1 <= export.FENCE_MAX_VERTICES
        assert fence.contains(plan.area.boundary_en)
        assert fence.contains(LineString(vp.route.points_en))
        d = qgc_plan(plan, vp)
        assert [p["inclusion"] for p in d["geoFence"]["polygons"]] == [True]


def test_px4_fence_fits_its_fence_storage() -> None:
    circle = Point(0.0, 0.0).buffer(180.0, quad_segs=200)
    zone = Point(200.0, 150.0).buffer(60.0, quad_segs=20)  # 80 vertices
    plan = make_plan(area_en=circle, no_fly_en=zone)
    for vp in plan.vehicles:  # uav1 is px4, uav2 "auto" (may be PX4)
        polygons = qgc_plan(plan, vp)["geoFence"]["polygons"]
        assert [p["inclusion"] for p in polygons] == [True, False]
        assert len(polygons[1]["polygon"]) == 80
        assert sum(len(p["polygon"]) for p in polygons) <= export.PX4_FENCE_ITEM_BUDGET
        fence = _fence_en(plan, polygons[0]["polygon"])
        assert fence.contains(LineString(vp.route.points_en))
        assert fence.contains(plan.area.boundary_en)


# ------------------------------------------------------------------------------------ WPL 110


def test_waypoints_files_parse_back_item_for_item(plan: Plan, outputs: dict[str, Path]) -> None:
    for vp in plan.vehicles:
        path = outputs[f"{vp.vehicle.id}.waypoints"]
        text = path.read_text()
        want = build_mission_items(plan, vp)
        assert text == wpl110(plan, vp)
        lines = text.splitlines()
        assert lines[0] == "QGC WPL 110"
        # QGroundControl splits on single tabs and needs exactly 12 fields
        assert all(len(line.split("\t")) == 12 for line in lines[1:])
        home = lines[1].split("\t")
        assert home[:4] == ["0", "1", "0", "16"] and float(home[10]) == plan.fleet.home_alt_m
        _assert_items_match(read_wpl110(text), want)

        loader = mavwp.MAVWPLoader()
        assert loader.load(str(path)) == len(want) + 1
        assert loader.wp(0).frame == mavlink.MAV_FRAME_GLOBAL and loader.wp(0).current == 1
        assert abs(loader.wp(0).x - plan.fleet.home_lat_deg) < 1e-7
        for seq, w in enumerate(want, start=1):
            got = loader.wp(seq)
            assert got.seq == seq and got.current == 0
            assert (got.command, got.frame) == (w.command, w.frame)
            assert _same_number(got.x, w.lat_deg, 1e-7) and _same_number(got.y, w.lon_deg, 1e-7)
            assert _same_number(got.z, w.alt_m, 1e-3)
            assert _same_number(got.param4, w.param4, 1e-6)


def test_readers_reject_other_files() -> None:
    with pytest.raises(ValueError, match="QGC WPL 110"):
        read_wpl110("QGC WPL 120\n")
    with pytest.raises(ValueError, match="fileType"):
        read_qgc_plan({"fileType": "Mission"})


# ------------------------------------------------------------------------------- summary.json


def test_summary_json_has_every_key(plan: Plan, outputs: dict[str, Path]) -> None:
    s = _strict_json(outputs["summary.json"].read_text())
    assert s.keys() >= EXPECTED_SUMMARY_KEYS
    assert s == summary_dict(plan)
    assert s["strategy"] == "swarm"
    assert s["alternatives"] == {"swarm": 200.0, "regions": None}
    assert 0.0 < s["coverage"] < 1.0 and s["gap_area_m2"] > 0
    assert s["efficiency"] == round(plan.efficiency, 4)
    assert s["tour"]["improved_order"] == [1, 0]
    assert [r["order"] for r in s["subregions"]] == [0, 1]
    assert {r["id"] for r in s["subregions"]} == {0, 1}
    assert s["notes"] == ["hand-made plan"]
    assert [v["id"] for v in s["vehicles"]] == ["uav1", "uav2"]
    for v, vp in zip(s["vehicles"], plan.vehicles, strict=True):
        assert v.keys() >= EXPECTED_VEHICLE_KEYS
        assert v["recipe"] == vp.vehicle.recipe_name
        assert v["waypoint_count"] == len(build_mission_items(plan, vp))
        assert v["predicted_time_s"] == round(vp.scan_end_s, 1)
        assert abs(v["path_length_m"] - vp.path_length_m) < 0.1


# ------------------------------------------------------------------------------- plan.geojson


def test_plan_geojson_is_valid_with_every_kind(plan: Plan, outputs: dict[str, Path]) -> None:
    g = _strict_json(outputs["plan.geojson"].read_text())
    assert g == plan_geojson(plan)
    assert g["type"] == "FeatureCollection"
    kinds = [f["properties"]["kind"] for f in g["features"]]
    assert set(kinds) == {"area", "no_fly", "subregion", "strip", "route", "scan"}
    assert kinds.count("route") == kinds.count("scan") == 2
    assert kinds.count("subregion") == 2
    expected_type = {
        "area": {"Polygon", "MultiPolygon"},
        "no_fly": {"Polygon"},
        "subregion": {"Polygon", "MultiPolygon"},
        "strip": {"Polygon", "MultiPolygon"},
        "route": {"LineString"},
        "scan": {"MultiLineString"},
    }
    for f in g["features"]:
        assert f["type"] == "Feature"
        kind = f["properties"]["kind"]
        assert f["geometry"]["type"] in expected_type[kind]
        geom = shape(f["geometry"])
        assert geom.is_valid and not geom.is_empty
        lon0, lat0, lon1, lat1 = geom.bounds
        assert 30.50 < lon0 <= lon1 < 30.55 and 50.44 < lat0 <= lat1 < 50.46  # lon first
        if isinstance(geom, Polygon):
            assert geom.exterior.is_ccw  # RFC 7946 right-hand rule
        if isinstance(geom, MultiPolygon):
            assert all(p.exterior.is_ccw for p in geom.geoms)
    routes = {
        f["properties"]["vehicle"]: f for f in g["features"] if f["properties"]["kind"] == "route"
    }
    assert routes["uav1"]["properties"]["recipe"] == "wide"
    assert len(routes["uav1"]["geometry"]["coordinates"]) == len(plan.vehicles[0].route.points_en)
    scan = next(f for f in g["features"] if f["properties"]["kind"] == "scan")
    assert len(scan["geometry"]["coordinates"]) == 5  # five lanes, connectors not scanning
    sub = next(f for f in g["features"] if f["properties"]["kind"] == "subregion")
    assert {"id", "order", "area_m2"} <= sub["properties"].keys()
    strip = next(f for f in g["features"] if f["properties"]["kind"] == "strip")
    assert {"vehicle", "index", "area_m2"} <= strip["properties"].keys()


# -------------------------------------------------------------------------------- heatmap.png


def test_heatmap_is_written_and_not_blank(outputs: dict[str, Path]) -> None:
    path = outputs["heatmap.png"]
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 300
    rgb = img[..., :3].reshape(-1, 3)
    assert rgb.std() > 0.05
    colours = np.unique((rgb * 255).astype(np.uint8), axis=0)
    assert len(colours) > 50


def test_outputs_are_all_written(plan: Plan, outputs: dict[str, Path]) -> None:
    expected = {"summary.json", "plan.geojson", "heatmap.png"}
    for vp in plan.vehicles:
        expected |= {f"{vp.vehicle.id}.plan", f"{vp.vehicle.id}.waypoints"}
    assert set(outputs) == expected
    assert all(p.is_file() and p.stat().st_size > 0 for p in outputs.values())


def test_rewriting_an_output_dir_removes_stale_missions(plan: Plan, tmp_path: Path) -> None:
    """A second plan into the same directory leaves no mission of a vehicle it no longer has,
    and never deletes files it did not write."""
    out = tmp_path / "out"
    write_plan_outputs(plan, out)
    (out / "notes.txt").write_text("operator notes", encoding="utf-8")
    stale = plan.vehicles[1].vehicle.id
    assert (out / f"{stale}.plan").exists() and (out / f"{stale}.waypoints").exists()
    fewer = dataclasses.replace(plan, vehicles=plan.vehicles[:1])
    write_plan_outputs(fewer, out)
    assert not (out / f"{stale}.plan").exists()
    assert not (out / f"{stale}.waypoints").exists()
    assert (out / f"{plan.vehicles[0].vehicle.id}.plan").exists()
    assert (out / "notes.txt").read_text(encoding="utf-8") == "operator notes"
