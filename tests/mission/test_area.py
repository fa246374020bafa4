"""Area model: GeoJSON parsing, validation messages, local frame, no-fly zones, coverability."""

from __future__ import annotations

import json
import pickle
from typing import Any

import pyproj
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import MultiPolygon, Point, Polygon

from mission.area import Area, build_area, check_coverable, parse_geojson_polygons
from mission.errors import AreaError, MissionError
from mission.recipes import parse_fleet

HOME = (30.5234, 50.4501)  # lon, lat
# A ~700 m x 1100 m square north-east of home, and a hole / no-fly zone inside it.
SQ = [[30.525, 50.452], [30.535, 50.452], [30.535, 50.462], [30.525, 50.462], [30.525, 50.452]]
HOLE = [[30.528, 50.455], [30.530, 50.455], [30.530, 50.457], [30.528, 50.457], [30.528, 50.455]]
NOFLY = [[30.532, 50.458], [30.538, 50.458], [30.538, 50.460], [30.532, 50.460], [30.532, 50.458]]

FLEET_YAML = """
home: {lat: 50.4501, lon: 30.5234}
altitude_m: 40
recipes:
  r:
    perception_radius_m: 100
    speed_mps: 10
    cohesion: 0.1
    alignment: 0.1
    separation: 1
    random_steering: 0.01
    self_propulsion: 0.5
    scan_width_m: 50
    endurance_s: 1200
vehicles:
  - {id: a, recipe: r, connection: "udpin://0.0.0.0:14541"}
  - {id: b, recipe: r, connection: "udpin://0.0.0.0:14542"}
"""


def polygon(*rings: list[list[float]]) -> dict[str, Any]:
    return {"type": "Polygon", "coordinates": [list(r) for r in rings]}


def feature(geom: dict[str, Any] | None, **props: Any) -> dict[str, Any]:
    return {"type": "Feature", "properties": props, "geometry": geom}


def collection(*features: dict[str, Any]) -> dict[str, Any]:
    return {"type": "FeatureCollection", "features": list(features)}


def error_of(text: str, role: str = "area") -> str:
    with pytest.raises(AreaError) as info:
        parse_geojson_polygons(text, "bad.geojson", role)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("bad.geojson: ")
    return message


def one_line(exc: pytest.ExceptionInfo[AreaError]) -> str:
    message = str(exc.value)
    assert "\n" not in message and message
    return message


# --------------------------------------------------------------------------- valid inputs


def test_polygon_feature_and_collection_forms_agree() -> None:
    forms = [
        polygon(SQ, HOLE),
        feature(polygon(SQ, HOLE), name="x"),
        collection(feature(polygon(SQ, HOLE)), feature({"type": "Point", "coordinates": HOME})),
        {"type": "MultiPolygon", "coordinates": [[SQ, HOLE]]},
        {"type": "GeometryCollection", "geometries": [polygon(SQ, HOLE)]},
    ]
    results = [parse_geojson_polygons(json.dumps(f), "a.geojson") for f in forms]
    for r in results:
        assert isinstance(r, MultiPolygon) and len(r.geoms) == 1
        assert len(r.geoms[0].interiors) == 1
        assert r.equals(results[0])


def test_altitude_coordinate_is_ignored_and_open_rings_are_closed() -> None:
    ring3d = [[x, y, 120.0] for x, y in SQ]
    r = parse_geojson_polygons(json.dumps(polygon(ring3d)), "a.geojson")
    assert not r.has_z
    open_ring = SQ[:-1]
    assert parse_geojson_polygons(json.dumps(polygon(open_ring)), "a.geojson").equals(r)


def test_overlapping_features_are_merged() -> None:
    shifted = [[x + 0.005, y] for x, y in SQ]
    r = parse_geojson_polygons(
        json.dumps(collection(feature(polygon(SQ)), feature(polygon(shifted)))), "a.geojson"
    )
    assert r.is_valid and len(r.geoms) == 1


def test_build_area_frame_holes_orientation_and_no_fly() -> None:
    area_ll = parse_geojson_polygons(json.dumps(polygon(SQ, HOLE)), "a.geojson")
    no_fly_ll = parse_geojson_polygons(json.dumps(polygon(NOFLY)), "z.geojson", "no-fly zone")
    area = build_area(area_ll, no_fly_ll, source="a.geojson", reference_lonlat=HOME)
    assert isinstance(area, Area)
    assert area.frame.origin_lon_deg == pytest.approx(30.530)
    assert area.frame.origin_lat_deg == pytest.approx(50.457)
    b = area.boundary_en
    assert isinstance(b, Polygon) and len(b.interiors) == 1
    assert b.exterior.is_ccw and not b.interiors[0].is_ccw
    # ~709 m x 1112 m minus a ~142 m x 222 m lake
    assert b.area == pytest.approx(709.1 * 1112.0 - 141.8 * 222.4, rel=0.01)
    # the no-fly zone extends beyond the area: kept whole, subtracted only where it overlaps
    assert isinstance(area.no_fly_en, MultiPolygon)
    assert not b.contains(area.no_fly_en)
    overlap = b.intersection(area.no_fly_en).area
    assert 0 < overlap < area.no_fly_en.area
    assert area.area_m2 == pytest.approx(b.area - overlap, rel=1e-9)
    assert area.scan_en.is_valid
    assert area.scan_en.intersection(area.no_fly_en).area < 1e-6
    back = area.to_lonlat(area.scan_en)
    assert back.bounds[0] == pytest.approx(30.525, abs=1e-9)
    assert pickle.loads(pickle.dumps(area)).area_m2 == area.area_m2


def test_build_area_without_no_fly_has_empty_multipolygon() -> None:
    area = build_area(Polygon(SQ), source="a.geojson")
    assert isinstance(area.no_fly_en, MultiPolygon) and area.no_fly_en.is_empty
    assert area.scan_en.equals(area.boundary_en)


def test_multipolygon_area_stays_multi() -> None:
    far = [[x, y + 0.02] for x, y in SQ]
    area = build_area(MultiPolygon([Polygon(SQ), Polygon(far)]), source="a.geojson")
    assert isinstance(area.scan_en, MultiPolygon) and len(area.scan_en.geoms) == 2
    assert all(p.exterior.is_ccw for p in area.scan_en.geoms)


def test_no_fly_splitting_the_area_gives_multipolygon() -> None:
    band = Polygon([(30.52, 50.456), (30.54, 50.456), (30.54, 50.457), (30.52, 50.457)])
    area = build_area(Polygon(SQ), band, source="a.geojson")
    assert isinstance(area.scan_en, MultiPolygon) and len(area.scan_en.geoms) == 2


# --------------------------------------------------------------------------- bad inputs


def test_invalid_json_names_line_and_column() -> None:
    msg = error_of('{"type": "Polygon",\n  "coordinates": [}')
    assert "not valid JSON" in msg and "line 2" in msg and "column" in msg


def test_empty_text_is_invalid_json() -> None:
    assert "not valid JSON" in error_of("")


@pytest.mark.parametrize(
    ("doc", "words"),
    [
        ({"type": "Point", "coordinates": [30.5, 50.4]}, ["'Point'", "not supported", "Polygon"]),
        ([1, 2], ["not GeoJSON", "array", "FeatureCollection"]),
        ({"coordinates": SQ}, ["not GeoJSON", "without 'type'"]),
        (feature({"type": "LineString", "coordinates": SQ}), ["'LineString'", "Polygon"]),
        (feature(None), ["no geometry"]),
    ],
)
def test_unsupported_geojson_says_what_was_found(doc: Any, words: list[str]) -> None:
    msg = error_of(json.dumps(doc))
    for w in words:
        assert w in msg


def test_feature_collection_without_polygon() -> None:
    doc = collection(
        feature({"type": "Point", "coordinates": [30.5, 50.4]}),
        feature({"type": "LineString", "coordinates": SQ}),
    )
    msg = error_of(json.dumps(doc))
    assert "no Polygon" in msg and "1 'Point'" in msg and "1 'LineString'" in msg
    assert "no Polygon" in error_of(json.dumps(collection()))


def test_coordinate_outside_range_is_named() -> None:
    ring = [[30.52, 50.45], [190.5, 50.45], [30.53, 50.46], [30.52, 50.45]]
    msg = error_of(json.dumps(collection(feature(polygon(SQ)), feature(polygon(ring)))))
    assert "features[1].geometry.coordinates[0][1]" in msg
    assert "[190.5, 50.45]" in msg and "±180" in msg


def test_latitude_out_of_range_that_swaps_to_valid_is_reported_as_swapped() -> None:
    tokyo = [[35.68, 139.69], [35.69, 139.69], [35.69, 139.70], [35.68, 139.69]]
    msg = error_of(json.dumps(polygon(tokyo)))
    assert "looks like [lat, lon] order; GeoJSON wants [lon, lat]" in msg
    assert "coordinates[0]" in msg


def test_swap_detected_against_reference_home() -> None:
    swapped = Polygon([(y, x) for x, y in SQ])  # valid ranges both ways: Kyiv read as [lat, lon]
    with pytest.raises(AreaError) as info:
        build_area(swapped, source="a.geojson", reference_lonlat=HOME)
    msg = one_line(info)
    assert "looks like [lat, lon] order; GeoJSON wants [lon, lat]" in msg and "km" in msg
    # without the reference there is no way to tell: accepted
    build_area(swapped, source="a.geojson")
    # a far area that is not near home either way is not called swapped
    build_area(Polygon([(x + 10, y) for x, y in SQ]), source="a.geojson", reference_lonlat=HOME)


def test_no_fly_swap_detected_against_reference_home() -> None:
    with pytest.raises(AreaError) as info:
        build_area(
            Polygon(SQ), Polygon([(y, x) for x, y in NOFLY]), source="a", reference_lonlat=HOME
        )
    assert "no-fly zone" in one_line(info) and "[lat, lon]" in str(info.value)


@pytest.mark.parametrize(
    "ring",
    [
        [[30.52, 50.45], [30.53, 50.45], [30.52, 50.45]],
        [[30.52, 50.45], [30.53, 50.45], [30.53, 50.45], [30.52, 50.45]],
        [[30.52, 50.45]],
    ],
)
def test_fewer_than_three_distinct_points(ring: list[list[float]]) -> None:
    msg = error_of(json.dumps(polygon(ring)))
    assert "distinct point" in msg and "at least 3" in msg


def test_empty_ring() -> None:
    assert "empty" in error_of(json.dumps(polygon([])))


def test_zero_area_ring() -> None:
    collinear = [[30.52, 50.45], [30.53, 50.45], [30.54, 50.45], [30.52, 50.45]]
    msg = error_of(json.dumps(polygon(collinear)))
    assert "no area" in msg and "collinear" in msg
    msg = error_of(json.dumps(polygon(SQ, collinear)))
    assert "hole 1" in msg and "no area" in msg


def test_ring_across_the_antimeridian_is_asked_to_be_split() -> None:
    # 179.996 E to 179.996 W the short way (900 m), but as one ring it is ambiguous: GeoJSON
    # (RFC 7946 §3.1.9) reads it as going round the globe the long way
    ring = [[179.996, -16.5], [-179.996, -16.5], [-179.996, -16.495], [179.996, -16.495],
            [179.996, -16.5]]  # fmt: skip
    msg = error_of(json.dumps(polygon(ring)))
    assert "crosses the antimeridian" in msg and "coordinates[0][0]" in msg
    assert "split it there into two polygons" in msg


def test_area_split_at_the_antimeridian_is_one_area_across_it() -> None:
    west = Polygon([(179.996, -16.5), (180, -16.5), (180, -16.495), (179.996, -16.495)])
    east = Polygon([(-180, -16.5), (-179.996, -16.5), (-179.996, -16.495), (-180, -16.495)])
    area = build_area(MultiPolygon([west, east]), reference_lonlat=(179.999, -16.497))
    assert abs(abs(area.frame.origin_lon_deg) - 180.0) < 0.01  # not on the far side (0°)
    # one 855 m × 553 m rectangle, the seam fused (a geodesic check of the projection)
    assert area.scan_en.geom_type == "Polygon", area.scan_en
    geod = pyproj.Geod(ellps="WGS84")
    expected = sum(abs(geod.geometry_area_perimeter(p)[0]) for p in (west, east))
    assert area.scan_en.area == pytest.approx(expected, rel=1e-3)
    min_e, _, max_e, _ = area.scan_en.bounds
    assert max_e - min_e == pytest.approx(855.0, abs=5.0)


def test_self_intersecting_ring_names_point_and_ring() -> None:
    bowtie = [[30.52, 50.45], [30.53, 50.46], [30.53, 50.45], [30.52, 50.46], [30.52, 50.45]]
    doc = collection(feature({"type": "MultiPolygon", "coordinates": [[SQ], [bowtie]]}, name="N"))
    msg = error_of(json.dumps(doc))
    assert "self-intersecting" in msg
    assert "features[0].geometry.coordinates[1][0] (outer ring of feature 'N')" in msg
    assert "lon 30.525000, lat 50.455000" in msg


def test_self_intersecting_hole_and_touching_ring() -> None:
    bow_hole = [[30.527, 50.454], [30.529, 50.456], [30.529, 50.454], [30.527, 50.456]]
    msg = error_of(json.dumps(polygon(SQ, bow_hole)))
    assert "coordinates[1] (hole 1)" in msg and "self-intersecting" in msg
    assert "lon 30.528000, lat 50.455000" in msg
    figure8 = [[0, 0], [2, 0], [1, 1], [2, 2], [0, 2], [1, 1], [0, 0]]
    msg = error_of(json.dumps(polygon([[30 + x / 100, 50 + y / 100] for x, y in figure8])))
    assert "touches itself" in msg and "lon 30.010000, lat 50.010000" in msg


@pytest.mark.parametrize(
    ("hole", "words"),
    [
        ([[30.54, 50.45], [30.55, 50.45], [30.55, 50.46], [30.54, 50.45]], ["outside the outer"]),
        ([[30.53, 50.455], [30.54, 50.455], [30.54, 50.456], [30.53, 50.455]], ["crosses"]),
    ],
)
def test_hole_outside_or_crossing_the_shell(hole: list[list[float]], words: list[str]) -> None:
    msg = error_of(json.dumps(polygon(SQ, hole)))
    assert "coordinates[1] (hole 1)" in msg
    for w in words:
        assert w in msg


@pytest.mark.parametrize(
    ("pos", "words"),
    [
        ([30.52, "50.45"], ["not a [lon, lat] pair"]),
        ([30.52], ["not a [lon, lat] pair"]),
        (True, ["not a [lon, lat] pair"]),
    ],
)
def test_malformed_positions(pos: Any, words: list[str]) -> None:
    msg = error_of(json.dumps(polygon([pos, *SQ[1:]])))
    assert "coordinates[0][0]" in msg
    for w in words:
        assert w in msg


def test_non_finite_coordinate() -> None:
    text = (
        '{"type":"Polygon","coordinates":[[[30.52,NaN],[30.53,50.45],[30.53,50.46],[30.52,50.45]]]}'
    )
    assert "finite" in error_of(text)


def test_no_fly_role_appears_in_messages() -> None:
    bowtie = [[30.52, 50.45], [30.53, 50.46], [30.53, 50.45], [30.52, 50.46], [30.52, 50.45]]
    assert error_of(json.dumps(polygon(bowtie)), role="no-fly zone").startswith(
        "bad.geojson: no-fly zone ring"
    )


def test_build_area_reports_invalid_shapely_input_instead_of_fixing_it() -> None:
    bowtie = Polygon([(30.52, 50.45), (30.53, 50.46), (30.53, 50.45), (30.52, 50.46)])
    with pytest.raises(AreaError) as info:
        build_area(bowtie, source="a.geojson")
    msg = one_line(info)
    assert "self-intersecting" in msg and "polygon outer ring" in msg and "lon 30.525" in msg
    with pytest.raises(AreaError) as info:
        build_area(Polygon(SQ), MultiPolygon([Polygon(SQ), bowtie]), source="a.geojson")
    assert "no-fly zone ring polygon 2 outer ring" in one_line(info)
    with pytest.raises(AreaError) as info:
        build_area(Point(1, 2), source="a.geojson")  # type: ignore[arg-type]
    assert "Polygon or MultiPolygon" in one_line(info)
    with pytest.raises(AreaError):
        build_area(Polygon(), source="a.geojson")


def test_empty_scan_zone_after_no_fly() -> None:
    bigger = Polygon([(30.52, 50.45), (30.54, 50.45), (30.54, 50.47), (30.52, 50.47)])
    with pytest.raises(AreaError) as info:
        build_area(Polygon(SQ), bigger, source="a.geojson")
    msg = one_line(info)
    assert "nothing left to scan" in msg and "no-fly" in msg
    assert isinstance(info.value, MissionError) and isinstance(info.value, ValueError)


def test_tiny_slivers_left_by_no_fly_are_dropped() -> None:
    # a no-fly zone covering the area except a ~0.1 m strip along the west edge
    eps = 0.1 / 71_000  # degrees of longitude for ~0.1 m at 50.45 N
    nf = Polygon(
        [(30.525 + eps, 50.451), (30.536, 50.451), (30.536, 50.463), (30.525 + eps, 50.463)]
    )
    with pytest.raises(AreaError, match="nothing left to scan"):
        build_area(Polygon(SQ), nf, source="a.geojson")
    # the same sliver beside a real remainder: dropped, one polygon left
    nf = Polygon(
        [(30.525 + eps, 50.451), (30.530, 50.451), (30.530, 50.463), (30.525 + eps, 50.463)]
    )
    area = build_area(Polygon(SQ), nf, source="a.geojson")
    assert isinstance(area.scan_en, Polygon)
    assert area.area_m2 == pytest.approx(area.boundary_en.area / 2, rel=0.01)


# --------------------------------------------------------------------------- coverability


def test_check_coverable_passes_and_fails_on_capacity() -> None:
    fleet = parse_fleet(FLEET_YAML, "f.yaml")
    small = build_area(Polygon(SQ), source="small.geojson")
    check_coverable(small, fleet)  # 0.79 km² vs 2 x 50 x 10 x (1200 - 2 x 190 / 10) = 1.16 km²
    big = build_area(
        Polygon([(30.525, 50.452), (30.575, 50.452), (30.575, 50.482), (30.525, 50.482)]),
        source="big.geojson",
    )
    with pytest.raises(AreaError) as info:
        check_coverable(big, fleet)
    msg = one_line(info)
    assert msg.startswith("big.geojson: ")
    assert "km²" in msg and "split the area" in msg and "add vehicles" in msg
    assert "f.yaml" in msg


def test_check_coverable_counts_transit() -> None:
    fleet = parse_fleet(FLEET_YAML, "f.yaml")
    # 0.79 km² at ~3 km from home: 2 x 50 x 10 x (1200 - 600) = 0.6 km² only
    far = [[x, y + 0.025] for x, y in SQ]
    area = build_area(Polygon(far), source="far.geojson")
    with pytest.raises(AreaError, match="too big"):
        check_coverable(area, fleet)


def test_check_coverable_unreachable_area() -> None:
    fleet = parse_fleet(FLEET_YAML, "f.yaml")
    area = build_area(Polygon([(x + 1.0, y) for x, y in SQ]), source="far.geojson")
    with pytest.raises(AreaError) as info:
        check_coverable(area, fleet)
    msg = one_line(info)
    assert "km from home" in msg and "there and back" in msg


def test_check_coverable_home_in_no_fly_zone() -> None:
    fleet = parse_fleet(FLEET_YAML, "f.yaml")
    around_home = Polygon([(30.52, 50.449), (30.527, 50.449), (30.527, 50.453), (30.52, 50.453)])
    area = build_area(Polygon(SQ), around_home, source="a.geojson")
    with pytest.raises(AreaError) as info:
        check_coverable(area, fleet)
    msg = one_line(info)
    assert "home" in msg and "no-fly zone" in msg and msg.startswith("f.yaml: ")


def test_scan_zone_is_valid_and_oriented_for_random_no_fly_boxes() -> None:
    base = Polygon(SQ, [HOLE])
    for k in range(12):
        dx, dy = 0.0009 * k, 0.0007 * k
        nf = shapely.box(30.524 + dx, 50.451 + dy, 30.527 + dx, 50.453 + dy)
        area = build_area(base, nf, source="a.geojson")
        parts = area.scan_en.geoms if isinstance(area.scan_en, MultiPolygon) else [area.scan_en]
        assert area.scan_en.is_valid
        assert all(p.exterior.is_ccw and all(not r.is_ccw for r in p.interiors) for p in parts)


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-400, 400)
    | st.floats(-400, 400)
    | st.sampled_from(["Polygon", "Feature", "FeatureCollection", "Point", "\n"]),
    lambda children: (
        st.lists(children, max_size=5)
        | st.dictionaries(
            st.sampled_from(["type", "coordinates", "geometry", "features", "properties", "x"]),
            children,
            max_size=4,
        )
    ),
    max_leaves=25,
)


@settings(max_examples=200, deadline=None)
@given(json_values)
def test_any_json_parses_or_gives_one_line_area_error(doc: Any) -> None:
    try:
        result = parse_geojson_polygons(json.dumps(doc), "f.geojson")
    except AreaError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("f.geojson: ")
    else:
        assert isinstance(result, MultiPolygon) and result.is_valid


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.tuples(st.floats(30.52, 30.54), st.floats(50.45, 50.47)), min_size=0, max_size=7)
)
def test_random_rings_parse_build_or_give_one_line_area_error(
    pts: list[tuple[float, float]],
) -> None:
    doc = polygon([list(p) for p in pts])
    try:
        area = build_area(parse_geojson_polygons(json.dumps(doc), "f.geojson"), source="f.geojson")
    except AreaError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("f.geojson: ")
    else:
        assert area.scan_en.is_valid and area.area_m2 >= 1.0


def test_nested_holes_and_disconnecting_holes() -> None:
    outer_hole = [[30.526, 50.453], [30.534, 50.453], [30.534, 50.461], [30.526, 50.461]]
    inner_hole = [[30.528, 50.455], [30.530, 50.455], [30.530, 50.457], [30.528, 50.457]]
    msg = error_of(json.dumps(polygon(SQ, outer_hole, inner_hole)))
    assert "coordinates[2] (hole 2)" in msg and "inside another hole" in msg
    # a diamond hole touching all four sides cuts the square into four corners
    diamond = [[30.530, 50.452], [30.535, 50.457], [30.530, 50.462], [30.525, 50.457]]
    msg = error_of(json.dumps(polygon(SQ, diamond)))
    assert "cut the polygon into pieces" in msg and "separate polygons" in msg
