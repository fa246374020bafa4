"""Batched chemistry simulation: determinism, fence, coverage, the flock baseline."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from mission.area import build_area
from mission.model import LegKind, Route
from mission.recipes import parse_fleet
from mission.simulate import SimOptions, simulate_flock, simulate_routes
from mission.timing import segment_times, vertical_time

ROOT = Path(__file__).resolve().parents[2]
LON, LAT = 30.5234, 50.4501
DEG_E = 1.0 / (111_320.0 * np.cos(np.radians(LAT)))  # degrees per metre east
DEG_N = 1.0 / 110_574.0


def _square_area(side_m: float = 240.0, no_fly: bool = False):
    """A square ~side_m on a side just north of the fleet's home; optional no-fly square."""

    def sq(x0, y0, s):
        return Polygon(
            [
                (LON + x * DEG_E, LAT + y * DEG_N)
                for x, y in ((x0, y0), (x0 + s, y0), (x0 + s, y0 + s), (x0, y0 + s))
            ]
        )

    nf = sq(side_m / 2 - 30, side_m / 2 + 20, 60) if no_fly else None
    return build_area(sq(-side_m / 2, 50, side_m), nf, source="square", reference_lonlat=(LON, LAT))


def _fleet():
    return parse_fleet((ROOT / "configs/fleet_heterogeneous5.yaml").read_text(), "fleet")


def _zigzag(area, home, vehicle, x_lo, x_hi, altitude):
    """A lane route over the columns x_lo..x_hi of the area at the vehicle's spacing."""
    _, miny, _, maxy = area.scan_en.bounds
    m = int(np.ceil((x_hi - x_lo) / (vehicle.scan_width_m * 0.95)))
    xs = x_lo + (np.arange(m) + 0.5) * (x_hi - x_lo) / m
    pts, kinds = [home], []
    for i, x in enumerate(xs):
        a, b = (x, miny + 1), (x, maxy - 1)
        if i % 2:
            a, b = b, a
        kinds.append(LegKind.TRANSIT if i == 0 else LegKind.CONNECTOR)
        pts.append(np.array(a))
        kinds.append(LegKind.LANE)
        pts.append(np.array(b))
    kinds.append(LegKind.TRANSIT)
    pts.append(home)
    p = np.array(pts)
    transit = np.array([k == LegKind.TRANSIT for k in kinds])
    speeds = np.where(transit, vehicle.max_speed_mps, vehicle.speed_mps)
    dt = segment_times(p, vehicle, speeds)
    t_end = vertical_time(altitude, vehicle) + np.cumsum(dt)
    return Route(p, tuple(kinds), ~transit, np.arange(len(kinds)), t_end - dt, t_end, speeds)


@pytest.fixture(scope="module")
def setup():
    area = _square_area()
    fleet = _fleet()
    vehicles = fleet.vehicles[3:5]  # wide and heavy: few lanes
    hx, hy = area.frame.to_en(LON, LAT)
    home = np.array([float(hx), float(hy)])
    minx, _, maxx, _ = area.scan_en.bounds
    mid = (minx + maxx) / 2
    routes = [
        _zigzag(area, home, vehicles[0], minx, mid, fleet.altitude_m),
        _zigzag(area, home, vehicles[1], mid, maxx, fleet.altitude_m),
    ]
    return area, fleet, tuple(home), vehicles, routes


def test_planned_routes_are_covered_deterministically(setup) -> None:
    area, fleet, home, vehicles, routes = setup
    opts = SimOptions(drift_weight=0.05)
    a = simulate_routes(area, home, fleet.altitude_m, [routes] * 2, [vehicles] * 2, opts, seed=4)
    b = simulate_routes(area, home, fleet.altitude_m, [routes] * 2, [vehicles] * 2, opts, seed=4)
    c = simulate_routes(area, home, fleet.altitude_m, [routes] * 2, [vehicles] * 2, opts, seed=5)
    assert a[0].time_to_target_s == b[0].time_to_target_s
    assert np.array_equal(a[0].tracks, b[0].tracks)
    assert np.array_equal(a[0].pass_count, b[0].pass_count)
    assert not np.array_equal(b[0].tracks, c[0].tracks)  # the seed drives the drift
    assert a[0].time_to_target_s != a[1].time_to_target_s or a[0].coverage != a[1].coverage
    r = a[0]
    assert r.coverage > 0.97
    assert np.isfinite(r.time_to_target_s)
    last_scan = max(float(rt.t_end_s[np.flatnonzero(rt.scanning)[-1]]) for rt in routes)
    assert r.time_to_target_s <= last_scan + 2.0
    assert 0 < r.max_drift_m < 30
    assert r.energy_j > 0
    assert r.min_separation_m > 10  # side by side columns


def test_chemistry_never_leaves_the_area_or_enters_no_fly() -> None:
    area = _square_area(no_fly=True)
    fleet = _fleet()
    vehicles = fleet.vehicles[3:5]
    hx, hy = area.frame.to_en(LON, LAT)
    home = (float(hx), float(hy))
    minx, _, maxx, _ = area.scan_en.bounds
    mid = (minx + maxx) / 2
    h = np.array(home)
    routes = [
        _zigzag(area, h, vehicles[0], minx, mid, fleet.altitude_m),
        _zigzag(area, h, vehicles[1], mid, maxx, fleet.altitude_m),
    ]
    # strong drift: full chemistry with big kicks pushes vehicles about
    opts = SimOptions(drift_weight=1.0, comm_range_m=50.0)
    strong = [v.with_params(random_steering=0.5, cohesion=1.0, separation=50.0) for v in vehicles]
    r = simulate_flock(area, home, fleet.altitude_m, strong, runs=1, options=opts, seed=1)[0]
    pts = shapely.points(r.tracks.reshape(-1, 2))
    assert not shapely.intersects(area.no_fly_en.buffer(-0.5), pts).any()
    inside = shapely.contains(area.boundary_en.buffer(0.5), pts)
    first_in = np.argmax(inside.reshape(len(r.tracks), -1), axis=0)
    for j in range(len(vehicles)):
        track_in = inside.reshape(len(r.tracks), -1)[first_in[j] :, j]
        assert track_in.all()  # once in, never out
    planned = simulate_routes(area, home, fleet.altitude_m, [routes], [strong], opts, seed=1)[0]
    ppts = shapely.points(planned.tracks.reshape(-1, 2))
    assert not shapely.intersects(area.no_fly_en.buffer(-0.5), ppts).any()
    assert planned.fence_clips > 0


def test_flock_baseline_reaches_target_and_repeats() -> None:
    area = _square_area(side_m=200)
    fleet = _fleet()
    hx, hy = area.frame.to_en(LON, LAT)
    home = (float(hx), float(hy))
    opts = SimOptions(max_time_s=3000)
    a = simulate_flock(area, home, fleet.altitude_m, fleet.vehicles, runs=2, options=opts, seed=2)
    b = simulate_flock(area, home, fleet.altitude_m, fleet.vehicles, runs=2, options=opts, seed=2)
    assert [r.time_to_target_s for r in a] == [r.time_to_target_s for r in b]
    for r in a:
        assert np.isfinite(r.time_to_target_s)
        assert r.coverage >= 0.95
        assert r.overlap > 0.3  # a bunched flock sweeps the same cells again and again
