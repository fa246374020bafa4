"""The bundled configs/: they load, have the stated sizes, and every fleet can cover its areas."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import pytest
from shapely.geometry import Point

from mission.area import Area, build_area, check_coverable, parse_geojson_polygons
from mission.recipes import Fleet, parse_fleet

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
HOME_LONLAT = (30.5234, 50.4501)
FLEETS_5 = ["fleet_homogeneous5.yaml", "fleet_heterogeneous5.yaml"]
# name → (area file, no-fly file, expected scan area m², expected boundary area m²)
AREAS = {
    "pentagon": ("pentagon.geojson", None, 1.0e6, 1.0e6),
    "campus": ("campus_with_hole.geojson", "campus_no_fly.geojson", 1.27e6, 1.34e6),
    "district": ("district_25km2.geojson", None, 25.0e6, 25.0e6),
}


@cache
def fleet(name: str) -> Fleet:
    return parse_fleet((CONFIGS / name).read_text(), f"configs/{name}")


@cache
def area(name: str) -> Area:
    area_file, no_fly_file, _, _ = AREAS[name]
    area_ll = parse_geojson_polygons((CONFIGS / area_file).read_text(), f"configs/{area_file}")
    no_fly_ll = None
    if no_fly_file:
        no_fly_ll = parse_geojson_polygons(
            (CONFIGS / no_fly_file).read_text(), f"configs/{no_fly_file}", "no-fly zone"
        )
    return build_area(area_ll, no_fly_ll, source=area_file, reference_lonlat=HOME_LONLAT)


def home_en(a: Area) -> Point:
    e, n = a.frame.to_en(*HOME_LONLAT)
    return Point(float(e), float(n))


@pytest.mark.parametrize("name", list(AREAS))
def test_area_sizes_and_home_just_outside(name: str) -> None:
    a = area(name)
    _, _, scan_m2, boundary_m2 = AREAS[name]
    assert a.area_m2 == pytest.approx(scan_m2, rel=0.10)
    assert a.boundary_en.area == pytest.approx(boundary_m2, rel=0.10)
    home = home_en(a)
    assert not a.boundary_en.contains(home)
    assert 50.0 <= a.boundary_en.distance(home) <= 150.0
    assert a.no_fly_en.is_empty or a.no_fly_en.distance(home) > 150.0


def test_pentagon_is_regular_with_the_papers_size() -> None:
    poly = area("pentagon").boundary_en
    coords = list(poly.exterior.coords)[:-1]
    assert len(coords) == 5
    c = poly.centroid
    radii = [Point(p).distance(c) for p in coords]
    assert max(radii) - min(radii) < 0.05
    assert sum(radii) / 5 == pytest.approx(648.5, abs=0.5)
    assert poly.area == pytest.approx(1.0e6, rel=0.001)


def test_campus_is_concave_with_a_lake_and_an_inner_no_fly_zone() -> None:
    a = area("campus")
    b = a.boundary_en
    assert b.geom_type == "Polygon" and len(b.interiors) == 1
    assert b.convex_hull.area > 1.15 * b.area  # U-shaped
    lake = type(b)(b.interiors[0])
    outer = type(b)(b.exterior)
    assert 0.03 <= lake.area / outer.area <= 0.05
    assert 1.2e6 <= outer.area <= 1.6e6
    nf = a.no_fly_en
    assert len(nf.geoms) == 1 and b.contains(nf)
    assert 0.04 <= nf.area / outer.area <= 0.06
    assert nf.distance(lake) > 10.0
    assert a.scan_en.geom_type == "Polygon" and len(a.scan_en.interiors) == 2


@pytest.mark.parametrize("name", [*FLEETS_5, "fleet_50.yaml"])
def test_fleets_common_settings(name: str) -> None:
    f = fleet(name)
    assert (f.home_lat_deg, f.home_lon_deg, f.altitude_m, f.sidelap) == (50.4501, 30.5234, 40, 0.05)
    ports = [int(v.connection.rsplit(":", 1)[1]) for v in f.vehicles]
    assert all(v.connection.startswith("udpin://0.0.0.0:") for v in f.vehicles)
    assert ports == list(range(14541, 14541 + len(f.vehicles)))


def test_homogeneous_fleet() -> None:
    f = fleet("fleet_homogeneous5.yaml")
    assert len(f.vehicles) == 5 and len({v.recipe_name for v in f.vehicles}) == 1
    (recipe,) = f.recipes.values()
    assert recipe.speed_mps.min == 4 and recipe.speed_mps.max == 12
    assert all((v.scan_width_m, v.speed_mps) == (40, 12) for v in f.vehicles)


def test_heterogeneous_fleet() -> None:
    f = fleet("fleet_heterogeneous5.yaml")
    expected = {"scout": (20, 15), "mapper": (30, 13), "survey": (40, 12), "wide": (50, 10),
                "heavy": (60, 8)}  # fmt: skip
    assert {v.recipe_name: (v.scan_width_m, v.speed_mps) for v in f.vehicles} == expected
    for name, recipe in f.recipes.items():
        w, v = expected[name]
        assert recipe.speed_mps.max == recipe.speed_mps.default == v and recipe.speed_mps.min < v
        assert recipe.scan_width_m.min == pytest.approx(0.8 * w)
        assert recipe.scan_width_m.max == pytest.approx(1.2 * w)
        assert 1500 <= recipe.endurance_s <= 2400


def test_fleet_50_has_ten_of_each_heterogeneous_recipe() -> None:
    f50, f5 = fleet("fleet_50.yaml"), fleet("fleet_heterogeneous5.yaml")
    assert [v.id for v in f50.vehicles] == [f"uav{i:02d}" for i in range(1, 51)]
    counts = {name: sum(v.recipe_name == name for v in f50.vehicles) for name in f50.recipes}
    assert counts == {name: 10 for name in f5.recipes}
    assert dict(f50.recipes) == dict(f5.recipes)


@pytest.mark.parametrize("fleet_name", FLEETS_5)
@pytest.mark.parametrize("area_name", ["pentagon", "campus"])
def test_five_drone_fleets_can_cover_the_small_areas(fleet_name: str, area_name: str) -> None:
    check_coverable(area(area_name), fleet(fleet_name))


def test_fifty_drones_can_cover_the_district() -> None:
    check_coverable(area("district"), fleet("fleet_50.yaml"))
