"""Planner behaviour on hand-picked situations an operator meets (beyond the random properties)."""

from __future__ import annotations

import numpy as np
import pytest
from shapely import wkt

from mission.area import build_area
from mission.geo import LocalFrame
from mission.model import LegKind
from mission.plan import PlanOptions, plan
from mission.recipes import parse_fleet

FRAME = LocalFrame(30.52, 50.45)


def _fleet(home_en: tuple[float, float], vehicles: list[tuple[float, float]]) -> str:
    lon, lat = FRAME.to_lonlat(*home_en)
    lines = [
        f"home: {{lat: {float(lat)}, lon: {float(lon)}, alt: 0}}",
        "altitude_m: 40",
        "sidelap: 0.05",
        "recipes:",
    ]
    for k, (w, v) in enumerate(vehicles):
        lines.append(
            f"  r{k}: {{perception_radius_m: 150, speed_mps: {v}, max_speed_mps: {1.25 * v},"
            " cohesion: 0.2, alignment: 0.3, separation: 1.0, random_steering: 0.02,"
            f" self_propulsion: 0.5, scan_width_m: {w}, endurance_s: 20000}}"
        )
    lines.append("vehicles:")
    for k in range(len(vehicles)):
        lines.append(
            f'  - {{id: uav{k + 1}, recipe: r{k}, connection: "udpin://0.0.0.0:{14541 + k}"}}'
        )
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("strategy", ["regions", "swarm"])
def test_area_cut_in_two_by_a_no_fly_band_is_planned_around_it(strategy: str) -> None:
    """A no-fly band right across the area leaves two pieces: both are scanned, and the
    transit between them goes around the band, never through it."""
    square = wkt.loads("POLYGON ((0 0, 600 0, 600 600, 0 600, 0 0))")
    band = wkt.loads("POLYGON ((-50 250, 650 250, 650 350, -50 350, -50 250))")
    area = build_area(FRAME.geometry_to_lonlat(square), FRAME.geometry_to_lonlat(band), source="t")
    assert len(getattr(area.scan_en, "geoms", [area.scan_en])) == 2
    fleet = parse_fleet(_fleet((-100.0, -100.0), [(30.0, 10.0), (30.0, 10.0)]), "t")
    p = plan(area, fleet, PlanOptions(strategy=strategy))
    assert p.coverage.coverage >= 0.99
    inside_band = area.no_fly_en.buffer(-1e-3)
    for v in p.vehicles:
        assert v.route.line().intersection(inside_band).length < 1e-3


def test_transits_fly_faster_than_scanning() -> None:
    """Nothing is scanned on a transit, so it is planned at the vehicle's maximum speed."""
    tri = wkt.loads("POLYGON ((0 0, 500 0, 250 400, 0 0))")
    area = build_area(FRAME.geometry_to_lonlat(tri), None, source="t")
    fleet = parse_fleet(_fleet((-300.0, -300.0), [(30.0, 8.0)]), "t")
    vp = plan(area, fleet, PlanOptions(strategy="regions")).vehicles[0]
    speeds = vp.route.segment_speeds(vp.vehicle.speed_mps)
    transit = np.array([k == LegKind.TRANSIT for k in vp.route.kinds])
    assert transit.any() and (~transit).any()
    assert np.all(speeds[transit] == pytest.approx(10.0))
    assert np.all(speeds[~transit] == pytest.approx(8.0))


def test_plan_is_deterministic() -> None:
    """Same input, same seed: the same routes (plans are reviewed and versioned as files)."""
    poly = wkt.loads("POLYGON ((0 0, 700 0, 700 300, 300 300, 300 700, 0 700, 0 0))")
    area = build_area(FRAME.geometry_to_lonlat(poly), None, source="t")
    fleet = parse_fleet(_fleet((-80.0, -80.0), [(20.0, 12.0), (45.0, 9.0)]), "t")
    a = plan(area, fleet)
    b = plan(area, fleet)
    assert a.strategy == b.strategy
    for va, vb in zip(a.vehicles, b.vehicles, strict=True):
        np.testing.assert_array_equal(va.route.points_en, vb.route.points_en)


def test_the_vehicle_order_search_moves_a_vehicle_as_well_as_swapping_two() -> None:
    """The bundled pentagon with the heterogeneous fleet: the fastest order of the vehicles'
    regions found is one vehicle moved from the end of a screened order to its front, which no
    single swap reaches (with swaps only the plan reaches 95 % at 561.9 s, efficiency 0.846).
    The issue's target there is efficiency ≥ 0.85."""
    from pathlib import Path

    from mission.area import parse_geojson_polygons

    configs = Path(__file__).resolve().parents[2] / "configs"
    fleet = parse_fleet((configs / "fleet_heterogeneous5.yaml").read_text(), "fleet")
    polys = parse_geojson_polygons((configs / "pentagon.geojson").read_text(), "pentagon")
    area = build_area(polys, reference_lonlat=fleet.home_lonlat)
    p = plan(area, fleet, PlanOptions(strategy="regions", workers=2))
    assert p.coverage.coverage >= 0.995
    assert p.predicted_mission_time_s <= 560.0, p.predicted_mission_time_s
    assert p.efficiency >= 0.85, p.efficiency
