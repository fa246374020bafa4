"""Chemistry in flight: two fakevehicles on crossing scan legs at the same altitude.

The scenario: a planned two-vehicle fleet in one altitude layer whose routes are replaced by
two crossing diagonals (the same length from home, so both vehicles reach the crossing
together). Flown through ``fly_mission`` against real fakevehicle processes (PX4 profile, one
process, so the ground-truth rows of both share one clock), with the chemistry at 10× and
without it at 20×. With the chemistry they keep the
safety radius by ground truth and both complete; without it they come closer than the radius,
so the first check can fail.
"""

from __future__ import annotations

import asyncio
import csv
import dataclasses
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from fleetctl.corrections import ChemistryConfig
from fleetctl.fly import fly_mission
from mission.area import build_area, parse_geojson_polygons
from mission.model import LegKind, Plan, Route
from mission.plan import plan as make_plan
from mission.recipes import parse_fleet

HOME = (50.4501, 30.5234)
SPEED = 12.0
ALTITUDE = 30.0
FLEET_YAML = f"""
home: {{lat: {HOME[0]}, lon: {HOME[1]}, alt: 0}}
altitude_m: {ALTITUDE}
altitude_layers: 1
recipes:
  quad:
    perception_radius_m: 150
    speed_mps: {SPEED}
    max_speed_mps: 15
    cohesion: 0.2
    alignment: 0.3
    separation: 1.0
    random_steering: 0.02
    self_propulsion: 0.5
    scan_width_m: 30
    endurance_s: 1800
    accel_mps2: 3.0
    climb_rate_mps: 3.0
vehicles:
  - {{id: uav1, recipe: quad, connection: "udpin://0.0.0.0:14541", autopilot: px4}}
  - {{id: uav2, recipe: quad, connection: "udpin://0.0.0.0:14542", autopilot: px4}}
"""
# ENU metres from home: uav1 scans south-west → north-east, uav2 south-east → north-west;
# the scan legs cross at (0, 150) at the same time. uav2 comes home by way of a point west of
# it, so the two do not arrive together (they land on pads metres apart).
ROUTES = {
    "uav1": [(0, 0), (-100, 50), (100, 250), (0, 0)],
    "uav2": [(0, 0), (100, 50), (-100, 250), (-120, 0), (0, 0)],
}
SCAN_LEG = 1  # segment index of the crossing scan leg in both routes


def _area_geojson() -> str:
    d_lat, d_lon = 1 / 111_132, 1 / (111_132 * math.cos(math.radians(HOME[0])))
    # a small square around the crossing: only the geofence (the hull of the area and the
    # routes) and the plan's vehicles come from it; the planner is quick on it
    x0, y0 = HOME[1] - 80 * d_lon, HOME[0] + 70 * d_lat
    x1, y1 = HOME[1] + 80 * d_lon, HOME[0] + 230 * d_lat
    ring = [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]
    return json.dumps({"type": "Polygon", "coordinates": [ring]})


def _route(points_en: np.ndarray, climb_s: float) -> Route:
    lengths = np.linalg.norm(np.diff(points_en, axis=0), axis=1)
    n = len(lengths)
    t_end = climb_s + np.cumsum(lengths) / SPEED
    kinds = tuple(LegKind.LANE if k == SCAN_LEG else LegKind.TRANSIT for k in range(n))
    return Route(
        points_en=points_en,
        kinds=kinds,
        scanning=np.array([k == SCAN_LEG for k in range(n)]),
        strip_index=np.array([0 if k == SCAN_LEG else -1 for k in range(n)]),
        t_start_s=np.concatenate([[climb_s], t_end[:-1]]),
        t_end_s=t_end,
    )


def crossing_plan() -> Plan:
    """The planner's plan for the two-vehicle fleet, with the crossing routes flown instead."""
    fleet = parse_fleet(FLEET_YAML, "crossing-fleet")
    area = build_area(
        parse_geojson_polygons(_area_geojson(), "crossing-area"),
        reference_lonlat=fleet.home_lonlat,
    )
    base = make_plan(area, fleet)
    he, hn = area.frame.to_en(fleet.home_lon_deg, fleet.home_lat_deg)
    home = np.array([float(he), float(hn)])
    climb_s = ALTITUDE / 3.0
    vehicles = []
    for vp in base.vehicles:
        route = _route(np.asarray(ROUTES[vp.vehicle.id], dtype=float) + home, climb_s)
        scan_end = float(route.t_end_s[SCAN_LEG])
        vehicles.append(
            dataclasses.replace(
                vp,
                route=route,
                scan_end_s=scan_end,
                return_s=float(route.t_end_s[-1]) - scan_end + ALTITUDE / 1.0,
            )
        )
    return dataclasses.replace(base, vehicles=tuple(vehicles))


def _fly(
    tmp_path: Path, chemistry: ChemistryConfig | None, speedup: float
) -> tuple[int, dict, Plan]:
    the_plan = crossing_plan()
    text = io.StringIO()
    code = asyncio.run(
        fly_mission(
            the_plan,
            tmp_path / "out",
            sim=True,
            speedup=speedup,
            # the two crossing lanes scan about half the area: a target under what they
            # cover, so that a flight that flies them is completed (a plan's 95 % would make
            # it incomplete, exit 4)
            target_coverage=0.4,
            console=Console(file=text, width=200),
            chemistry=chemistry,
        )
    )
    assert (tmp_path / "out" / "report.json").exists(), text.getvalue()[-3000:]
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    return code, report, the_plan


def _truth_tracks(out: Path, the_plan: Plan) -> dict[int, np.ndarray]:
    """Ground truth per system id: rows (t, east, north, height above home, armed)."""
    frame = the_plan.area.frame
    tracks: dict[int, list[tuple[float, ...]]] = {}
    for path in (out / "sim").glob("truth_*.csv"):
        for row in csv.DictReader(path.open()):
            e, n = frame.to_en(float(row["lon"]), float(row["lat"]))
            tracks.setdefault(int(row["sysid"]), []).append(
                (float(row["t"]), float(e), float(n), float(row["alt"]), float(row["armed"]))
            )
    return {k: np.array(v) for k, v in tracks.items()}


def _min_separation(tracks: dict[int, np.ndarray], home: np.ndarray) -> float:
    """The closest the two vehicles came (horizontal metres, ground truth) while both flew at
    the mission altitude, except where both were in the 50 m launch zone around home."""
    a, b = tracks[1], tracks[2]
    t = np.intersect1d(a[:, 0], b[:, 0])
    a = a[np.isin(a[:, 0], t)]
    b = b[np.isin(b[:, 0], t)]
    at_alt = (np.abs(a[:, 3] - ALTITUDE) < 2.0) & (np.abs(b[:, 3] - ALTITUDE) < 2.0)
    far = (np.hypot(*(a[:, 1:3] - home).T) > 50) | (np.hypot(*(b[:, 1:3] - home).T) > 50)
    keep = at_alt & far
    assert keep.sum() > 100  # the crossing legs are in the window (10 Hz rows)
    return float(np.min(np.hypot(*(a[keep, 1:3] - b[keep, 1:3]).T)))


def _home(the_plan: Plan) -> np.ndarray:
    fleet = the_plan.fleet
    he, hn = the_plan.area.frame.to_en(fleet.home_lon_deg, fleet.home_lat_deg)
    return np.array([float(he), float(hn)])


@pytest.mark.slow
def test_crossing_vehicles_keep_the_safety_radius_and_complete(tmp_path: Path) -> None:
    config = ChemistryConfig()
    # 10×: a correction needs command round trips, which under a speedup cost that many
    # times more vehicle time
    code, report, the_plan = _fly(tmp_path, config, speedup=10)
    assert code == 0, report
    assert [v["completed"] for v in report["vehicles"]] == [True, True]
    tracks = _truth_tracks(tmp_path / "out", the_plan)
    home = _home(the_plan)
    separation = _min_separation(tracks, home)
    assert separation >= config.safety_radius_m, separation
    chem = report["chemistry"]
    assert chem["enabled"] and chem["min_separation_m"] >= config.safety_radius_m
    corrections = chem["corrections"]
    assert corrections, "the crossing needed a correction"
    for c in corrections:
        # bounded, and the mission resumed at the item the vehicle was flying to
        assert c["duration_s"] is not None and c["duration_s"] <= c["bound_s"], c
        # cleared (the bound may only be reached while the mission mode is coming back)
        assert c["ended"] in ("clear", "bound: clear") and c["resumed_seq"] == c["seq"], c
        assert c["max_setpoint_mps"] <= 15.0 + 1e-6  # the recipe's Vmax
        assert c["setpoint_rate_hz"] >= 5.0, c
    yielder = next(c for c in corrections if c["reason"] == "separation")
    assert yielder["vehicle"] == "uav2" and yielder["other"] == "uav1"
    assert yielder["scanning_leg"] and yielder["min_distance_m"] >= config.safety_radius_m
    # no part of uav2's scan leg was left unflown: its true track at altitude passes within a
    # few metres of every point of the leg
    leg = the_plan.vehicles[1].route.points_en[SCAN_LEG : SCAN_LEG + 2]
    samples = leg[0] + np.linspace(0.0, 1.0, 57)[:, None] * (leg[1] - leg[0])
    flown = tracks[2][np.abs(tracks[2][:, 3] - ALTITUDE) < 2.0, 1:3]
    gaps = np.min(np.hypot(*(samples[:, None, :] - flown[None, :, :]).transpose(2, 0, 1)), axis=1)
    assert gaps.max() < 6.0, gaps.max()
    # both landed and disarmed back home
    for sysid, track in tracks.items():
        assert track[-1, 4] == 0 and track[-1, 3] < 0.5, sysid
        assert np.hypot(*(track[-1, 1:3] - home)) < 10, sysid


@pytest.mark.slow
def test_without_chemistry_the_crossing_loses_separation(tmp_path: Path) -> None:
    code, report, the_plan = _fly(tmp_path, None, speedup=20)
    assert code == 0
    assert report["chemistry"] == {"enabled": False}
    separation = _min_separation(_truth_tracks(tmp_path / "out", the_plan), _home(the_plan))
    assert separation < ChemistryConfig().safety_radius_m, separation
