"""LocalFrame: WGS84 lon/lat ↔ local east/north metres."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pyproj import Geod
from shapely import orient_polygons
from shapely.geometry import MultiPolygon, Point, Polygon

from mission.geo import LocalFrame

GEOD = Geod(ellps="WGS84")
KYIV = LocalFrame(30.5234, 50.4501)

origins = st.tuples(
    st.floats(-179.0, 179.0, allow_nan=False), st.floats(-80.0, 80.0, allow_nan=False)
)


def test_origin_maps_to_zero_and_axes_point_east_and_north() -> None:
    e, n = KYIV.to_en(30.5234, 50.4501)
    assert abs(float(e)) < 1e-9 and abs(float(n)) < 1e-9
    e, n = KYIV.to_en([30.5334, 30.5234], [50.4501, 50.4601])
    assert e[0] > 700 and abs(n[0]) < 1.0  # 0.01° east ≈ 709 m at 50.45° N
    assert abs(e[1]) < 1e-6 and 1100 < n[1] < 1115  # 0.01° north ≈ 1112 m


@settings(max_examples=60, deadline=None)
@given(
    origins,
    st.lists(st.tuples(st.floats(-0.4, 0.4), st.floats(-0.4, 0.4)), min_size=1, max_size=20),
)
def test_lonlat_round_trip(origin: tuple[float, float], offsets: list[tuple[float, float]]) -> None:
    frame = LocalFrame(*origin)
    d = np.asarray(offsets)
    lon = origin[0] + d[:, 0]
    lat = origin[1] + d[:, 1]
    back_lon, back_lat = frame.to_lonlat(*frame.to_en(lon, lat))
    assert np.max(np.abs(back_lon - lon)) < 1e-9
    assert np.max(np.abs(back_lat - lat)) < 1e-9


@settings(max_examples=60, deadline=None)
@given(
    origins,
    st.lists(
        st.tuples(st.floats(-50_000, 50_000), st.floats(-50_000, 50_000)), min_size=1, max_size=20
    ),
)
def test_en_round_trip(origin: tuple[float, float], points: list[tuple[float, float]]) -> None:
    frame = LocalFrame(*origin)
    p = np.asarray(points)
    e, n = frame.to_en(*frame.to_lonlat(p[:, 0], p[:, 1]))
    assert np.max(np.abs(e - p[:, 0])) < 1e-6
    assert np.max(np.abs(n - p[:, 1])) < 1e-6


@settings(max_examples=30, deadline=None)
@given(origins, st.floats(0, 360), st.floats(100, 5000))
def test_local_distances_match_geodesic(origin: tuple[float, float], az: float, d: float) -> None:
    frame = LocalFrame(*origin)
    lon2, lat2, _ = GEOD.fwd(origin[0], origin[1], az, d)
    e, n = frame.to_en(lon2, lat2)
    assert abs(float(np.hypot(e, n)) - d) < 1e-6 * d + 1e-6


def test_geometry_round_trip_keeps_holes_and_area() -> None:
    shell = [(30.50, 50.44), (30.54, 50.44), (30.54, 50.47), (30.50, 50.47)]
    hole = [(30.51, 50.45), (30.52, 50.45), (30.52, 50.46), (30.51, 50.46)]
    poly = orient_polygons(
        MultiPolygon(
            [Polygon(shell, [hole]), Polygon([(30.6, 50.5), (30.61, 50.5), (30.6, 50.51)])]
        )
    )
    frame = LocalFrame.around(poly)
    en = frame.geometry_to_en(poly)
    assert en.geom_type == "MultiPolygon" and len(en.geoms[0].interiors) == 1
    geodesic_area = abs(GEOD.geometry_area_perimeter(poly)[0])
    assert en.area == pytest.approx(geodesic_area, rel=2e-5)
    back = frame.geometry_to_lonlat(en)
    assert (
        np.max(
            np.abs(
                np.asarray(back.geoms[0].exterior.coords)
                - np.asarray(poly.geoms[0].exterior.coords)
            )
        )
        < 1e-9
    )


def test_around_uses_bounds_centre() -> None:
    frame = LocalFrame.around(Polygon([(10, 40), (12, 40), (12, 41), (10, 41)]))
    assert (frame.origin_lon_deg, frame.origin_lat_deg) == (11.0, 40.5)
    with pytest.raises(ValueError):
        LocalFrame.around(Point())


def test_frame_is_frozen_hashable_and_picklable() -> None:
    clone = pickle.loads(pickle.dumps(KYIV))
    assert clone == KYIV and hash(clone) == hash(KYIV)
    assert clone.to_en(31.0, 50.0)[0] == KYIV.to_en(31.0, 50.0)[0]
    with pytest.raises(AttributeError):
        KYIV.origin_lat_deg = 0.0  # type: ignore[misc]


def test_tiny_origin_values_are_not_misparsed() -> None:
    # Transformer.from_crs rounds the projection parameters (lat_0 = 3.7e-9 became 0).
    frame = LocalFrame(1e-9, 3.7e-9)
    lon2, lat2, _ = GEOD.fwd(1e-9, 3.7e-9, 0.0, 100.0)
    e, n = frame.to_en(lon2, lat2)
    assert abs(float(n) - 100.0) < 1e-6 and abs(float(e)) < 1e-6


def test_invalid_origin_is_rejected() -> None:
    with pytest.raises(ValueError, match="outside"):
        LocalFrame(30.0, 95.0)
    with pytest.raises(ValueError, match="outside"):
        LocalFrame(float("nan"), 50.0)
